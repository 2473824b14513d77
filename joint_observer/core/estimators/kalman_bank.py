"""A bank of Kalman filters of one model at several process noises: the likeliest one followed.

Each joint runs M time-varying Kalman filters (the members) of its model, member m with the
process noise ``bank_factors[m] x process_noise``, all on the same readings and R. Each
member keeps its log-likelihood averaged over ``bank_window`` samples (a running mean of
weight 1 / window of ``-(ln S + nu^2 / S)``, nu its innovation, S its variance); the estimate
is the state and P of the member whose average is highest (the first on a tie). A member
more than ``bank_gap`` nats below the best takes the best one's state and its average is
raised to best - gap: a member of small q that lost the joint does not lag on behind it.
Still stretches are followed by the small q (the noise averaged), a move by the large one
(no lag): what one filter of one q cannot do (docs/TUNING.md, "A rule for the bank from the
tuning alone", bench/lag_floor.py --rules, whose prototype this is).

Every member starts at a reset from x = [y, 0, ...] (or the x0 handed to reset), P = P0
(diag(R, initial_velocity_std^2, 0, ...), or the P0 handed to reset), average 0. With
``held_samples``, a reading exactly equal to the joint's last one is predicted only in every
member (no update, its average unchanged) and counted (:attr:`KalmanBank.held`). The bank
has no outlier gate (an ``outlier_threshold`` above 0 is refused) and no adapted q (its
members are its modes: ``process_noise_adaptation`` and ``kalman_steady_state`` are the
single filter's and not read).

Replay steps a stream's plain messages by :func:`bank_run` (``KalmanBank.run_kernel``, the
pipeline's compiled path, as the single filter's kernel): the very floats of ``update``
message by message. The per-sample step (:func:`bank_step`) is compiled and in fixed-order
basic arithmetic (+ - * / in the order written, :mod:`joint_observer.core.exact`), except
the log of S: libm's ``log`` is not correctly rounded and may differ between CPUs, so a
bank's estimates are not promised bit for bit across CPUs (the single filter's are). No bag
of bags/ uses the bank.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from joint_observer.core.compiled import njit
from joint_observer.core.estimators.base import (
    Array,
    BatchEstimate,
    Estimate,
    Estimator,
    EstimatorConfig,
    check_noise,
    dt_key,
)
from joint_observer.core.estimators.gate import OUTLIER_THRESHOLD
from joint_observer.core.estimators.kalman import (
    HELD_SAMPLES,
    INITIAL_VELOCITY_STD,
    Kalman,
    batch_by_kernel,
)
from joint_observer.core.estimators.kalman_kernel import (
    DESIGN_FAILED,
    DONE,
    N_COUNTS,
    NEED_DT,
    NON_FINITE,
    ROWS,
    USED,
    find_slot,
    finite_state,
    message_key,
    write_row,
)
from joint_observer.core.linear.system import Discretization, LinearModel
from joint_observer.core.schema import Param, refuse
from joint_observer.core.units import NS_PER_S

BANK_FACTORS = Param('bank_factors', 'double_array', [10.0, 0.1, 0.001], 'kalman_bank: the '
                     "members' process noise, each a factor of the joint's process_noise "
                     '(at least one)', '', 1e-12, 1e12)
BANK_WINDOW = Param('bank_window', 'double', 5.0, "kalman_bank: the samples each member's "
                    'log-likelihood is averaged over (the highest average is followed)',
                    'samples', 1.0, 1e6)
BANK_GAP = Param('bank_gap', 'double', 5.0, 'kalman_bank: a member whose average '
                 "log-likelihood falls more than this below the best's restarts from the "
                 "best's state", 'nats', 0.0, 1e6)


@dataclass(frozen=True)
class BankSettings:
    """The bank's parameters of a config."""

    factors: tuple[float, ...]
    window: float  # samples
    gap: float  # nats
    initial_velocity_std: float  # rad/s
    held_samples: bool


@njit
def bank_step(Ad: Array, Bd: Array, Qd: Array, R: Array, u: Array, y: Array,  # noqa: C901, PLR0912, PLR0917 - one compiled loop
              has_y: bool, held_on: bool, x: Array, P: Array, L: Array, last_y: Array,
              held: NDArray[np.int64], window: float, gap: float, out_x: Array, out_P: Array,
              out_nu: Array, nu: Array, Pp: Array, AP: Array, xp: Array) -> None:
    """One step of every member of every joint, in place; the followed member's x, P, nu out.

    Ad (N, n, n), Bd (N, n, 1), Qd (M, N, n, n) at this dt; x (M, N, n), P (M, N, n, n) and
    L (M, N) the members' states, covariances and averaged log-likelihoods; last_y (N,) the
    last fused readings, held (N,) the held samples counted; nu (M,), Pp, AP (n, n) and
    xp (n,) work arrays. Every sum in the order written; the log of S is libm's.
    """
    M, N, n = x.shape[0], x.shape[1], x.shape[2]
    for j in range(N):
        fuse = has_y and not (held_on and y[j] == last_y[j])
        if has_y and not fuse:
            held[j] += 1
        for m in range(M):
            for r in range(n):  # xp = Ad x + Bd u
                s = Ad[j, r, 0] * x[m, j, 0]
                for c in range(1, n):
                    s = s + Ad[j, r, c] * x[m, j, c]
                xp[r] = s + Bd[j, r, 0] * u[j]
            for r in range(n):  # AP = Ad P
                for c in range(n):
                    s = Ad[j, r, 0] * P[m, j, 0, c]
                    for k in range(1, n):
                        s = s + Ad[j, r, k] * P[m, j, k, c]
                    AP[r, c] = s
            for r in range(n):  # Pp = AP Ad' + Qd
                for c in range(n):
                    s = AP[r, 0] * Ad[j, c, 0]
                    for k in range(1, n):
                        s = s + AP[r, k] * Ad[j, c, k]
                    Pp[r, c] = s + Qd[m, j, r, c]
            if not fuse:  # predicted only: no update, the average as it was
                for r in range(n):
                    x[m, j, r] = xp[r]
                    for c in range(n):
                        P[m, j, r, c] = Pp[r, c]
                nu[m] = 0.0
                continue
            S = Pp[0, 0] + R[j]
            e = y[j] - xp[0]
            nu[m] = e
            for r in range(n):  # x = xp + G e, G = Pp[:, 0] / S
                x[m, j, r] = xp[r] + Pp[r, 0] / S * e
            for r in range(n):  # P = Pp - G Pp[0, :]
                for c in range(n):
                    P[m, j, r, c] = Pp[r, c] - Pp[r, 0] / S * Pp[0, c]
            L[m, j] = L[m, j] + (-(np.log(S) + e * e / S) - L[m, j]) / window
        best = 0
        for m in range(1, M):
            if L[m, j] > L[best, j]:
                best = m
        for r in range(n):
            out_x[j, r] = x[best, j, r]
            for c in range(n):
                out_P[j, r, c] = P[best, j, r, c]
        out_nu[j] = nu[best]
        top = L[best, j]
        for m in range(M):
            if L[m, j] < top - gap:  # lost the joint: restarted from the best's state
                for r in range(n):
                    x[m, j, r] = x[best, j, r]
                L[m, j] = top - gap
        if fuse:
            last_y[j] = y[j]


@njit
def bank_run(  # noqa: PLR0917 - one compiled loop, the arrays by position
        k0: int, stamps: NDArray[np.int64], clean: NDArray[np.bool_],
        has_y: NDArray[np.bool_], Y: Array, U: Array, clock: NDArray[np.int64],
        dts: NDArray[np.int64], n_slots: int, Ad: Array, Bd: Array, Qd: Array, R: Array,
        held_on: bool, x: Array, P: Array, L: Array, last_y: Array, held: NDArray[np.int64],
        window: float, gap: float, out_x: Array, out_P: Array, out_nu: Array,
        saved: tuple[Array, Array, Array, Array, NDArray[np.int64], Array, Array],
        work: tuple[Array, Array, Array, Array], rows: NDArray[np.int64], states: Array,
        efforts: Array, innovations: Array, counts: NDArray[np.int64]) -> tuple[int, int]:
    """:func:`bank_step` over messages k0, k0 + 1, ... of a stream while each is plain.

    The message protocol of :func:`.kalman_kernel.kalman_run` (its ``clock``, the stop codes
    NOT_CLEAN, TIME_EVENT, NEED_DT, NON_FINITE, the outputs and counts), with the bank's
    tables: slot s holds dt ``dts[s]`` (ns, -1 unused) and its Ad (n, n), Bd (n, 1) and the
    members' Qd (M, n, n) per joint. A step whose followed estimate is not finite is undone
    (``saved`` holds x, P, L, last_y, held, out_x and out_P from before it) and returned as
    NON_FINITE: the caller's Python step then takes that message as it would have.
    """
    s_x, s_P, s_L, s_last, s_held, s_out_x, s_out_P = saved
    N = x.shape[1]
    slot = -1
    for k in range(k0, stamps.shape[0]):
        key = message_key(k, stamps, clean, clock)
        if key < 0:
            return k, key
        if slot < 0 or dts[slot] != key:
            slot = find_slot(dts, n_slots, key)[0]
            if slot < 0:
                return k, NEED_DT
        s_x[:] = x
        s_P[:] = P
        s_L[:] = L
        s_last[:] = last_y
        s_held[:] = held
        s_out_x[:] = out_x
        s_out_P[:] = out_P
        hy = has_y[k]
        bank_step(Ad[slot], Bd[slot], Qd[slot], R, U[k], Y[k], hy, held_on, x, P, L, last_y,
                  held, window, gap, out_x, out_P, out_nu, *work)
        if not finite_state(out_x, out_P):
            x[:] = s_x
            P[:] = s_P
            L[:] = s_L
            last_y[:] = s_last
            held[:] = s_held
            out_x[:] = s_out_x
            out_P[:] = s_out_P
            return k, NON_FINITE
        j = write_row(k, out_x, U, rows, states, efforts, counts)
        if innovations.shape[0]:
            for i in range(N):
                innovations[j, i] = out_nu[i] if hy else np.nan
        counts[ROWS] = j + 1
        counts[USED] += 1
        clock[0] = stamps[k]
        clock[1] = stamps[k]
    return stamps.shape[0], DONE


class BankTables:
    """The bank's per-dt matrices, one slot per dt (ns), grown as dts come (see DtTables)."""

    def __init__(self, M: int, N: int, n: int, *, capacity: int = 8, limit: int = 4096
                 ) -> None:
        """Empty tables for M members of N joints of n states."""
        self._shape, self._limit = (M, N, n), limit
        self._allocate(capacity)

    def _allocate(self, capacity: int) -> None:
        M, N, n = self._shape
        self.slots: dict[int, int] = {}
        self.dts = np.full(capacity, -1, dtype=np.int64)
        self.Ad = np.zeros((capacity, N, n, n))
        self.Bd = np.zeros((capacity, N, n, 1))
        self.Qd = np.zeros((capacity, M, N, n, n))

    def slot(self, dt_ns: int, build: Callable[[int], tuple[Array, ...]]) -> int:
        """The slot of dt_ns (ns), its matrices from ``build`` on the first call (may raise)."""
        found = self.slots.get(dt_ns)
        if found is not None:
            return found
        Ad, Bd, Qd = build(dt_ns)
        if len(self.slots) == len(self.dts):
            old = (self.dts, self.Ad, self.Bd, self.Qd)
            used = len(self.slots)
            slots = self.slots
            if 2 * used > self._limit:  # ever new dts: start again (a slot is its dt's)
                self._allocate(used)
            else:
                self._allocate(2 * used)
                self.slots = slots
                for new, a in zip((self.dts, self.Ad, self.Bd, self.Qd), old, strict=True):
                    new[:used] = a[:used]
        k = len(self.slots)
        self.dts[k], self.Ad[k], self.Bd[k], self.Qd[k] = dt_ns, Ad, Bd, Qd
        self.slots[dt_ns] = k
        return k


class KalmanBank(Estimator):
    """The bank of Kalman filters at ``bank_factors`` x process_noise (see the module)."""

    name: ClassVar[str] = 'kalman_bank'
    has_covariance: ClassVar[bool] = True
    params: ClassVar[tuple[Param, ...]] = (BANK_FACTORS, BANK_WINDOW, BANK_GAP)

    @classmethod
    def settings(cls, values: Mapping[str, Any], models: Sequence[LinearModel]  # noqa: ARG003 - the interface's
                 ) -> BankSettings:
        """bank_factors (at least one), bank_window, bank_gap; the filter's P0 and held samples."""
        factors = tuple(float(f) for f in values[BANK_FACTORS.name])
        if not factors:
            raise refuse(BANK_FACTORS, list(factors), 'the bank needs at least one member')
        return BankSettings(factors=factors, window=float(values[BANK_WINDOW.name]),
                            gap=float(values[BANK_GAP.name]),
                            initial_velocity_std=values[INITIAL_VELOCITY_STD.name],
                            held_samples=values[HELD_SAMPLES.name])

    @classmethod
    def settings_of(cls, config: EstimatorConfig) -> BankSettings:
        """The bank's parameters of ``config``."""
        return cast('BankSettings', config.settings[cls.name])

    @classmethod
    def check(cls, config: EstimatorConfig) -> None:
        """Refuse an encoder without noise (as the filter does) and an outlier gate."""
        Kalman.check(config)
        threshold = config.values[OUTLIER_THRESHOLD.name]
        if threshold > 0:
            raise refuse(OUTLIER_THRESHOLD, threshold, 'the kalman_bank estimator has no '
                         'outlier gate: 0 with it, or estimator kalman')

    @classmethod
    def from_config(cls, config: EstimatorConfig) -> KalmanBank:
        """The bank of ``config``: its noise's Q and R (:attr:`EstimatorConfig.noise`)."""
        s, noise = cls.settings_of(config), config.noise
        return cls(config.models, noise.Q, noise.R, factors=s.factors, window=s.window, gap=s.gap,
                   initial_velocity_std=s.initial_velocity_std,
                   discretization=config.discretization, held_samples=s.held_samples)

    def __init__(self, models: Sequence[LinearModel], Q: ArrayLike, R: ArrayLike, *,
                 factors: Sequence[float] = tuple(BANK_FACTORS.default),
                 window: float = BANK_WINDOW.default, gap: float = BANK_GAP.default,
                 initial_velocity_std: float = 1.0, discretization: Discretization = 'zoh',
                 cache_size: int = 256, held_samples: bool = False) -> None:
        """Build with continuous Q ((n, n) or (N, n, n)), R (rad^2, scalar or (N,)), members."""
        N, n = len(models), models[0].n_states if models else 0
        self.Q, self.R, self._P_reset = check_noise(N, n, Q, R, initial_velocity_std)
        self.factors = np.array(factors, dtype=np.float64)
        if self.factors.ndim != 1 or not len(self.factors) or not np.all(
                np.isfinite(self.factors)) or np.any(self.factors <= 0):
            msg = f'bank factors must be one or more finite numbers > 0; found {factors!r}'
            raise ValueError(msg)
        if not (window >= 1.0 and np.isfinite(window)) or not (gap >= 0.0 and np.isfinite(gap)):
            msg = f'bank window must be >= 1 and gap >= 0, finite; found {window!r}, {gap!r}'
            raise ValueError(msg)
        self.window, self.gap = float(window), float(gap)
        self.held_samples = bool(held_samples)
        self._held = np.zeros(N, dtype=np.int64)
        M = len(self.factors)
        self._work = (np.zeros(M), np.zeros((n, n)), np.zeros((n, n)), np.zeros(n))
        self._saved = (np.zeros((M, N, n)), np.zeros((M, N, n, n)), np.zeros((M, N)),
                       np.zeros(N), np.zeros(N, dtype=np.int64), np.zeros((N, n)),
                       np.zeros((N, n, n)))
        self._tables = BankTables(M, N, n)
        super().__init__(models, discretization=discretization, cache_size=cache_size)

    @property
    def held(self) -> NDArray[np.int64]:
        """Held samples (exact repeats, predicted only) per joint so far."""
        return self._held.copy()

    def reset(self, x0: ArrayLike | None = None, P0: ArrayLike | None = None) -> None:
        """Forget every member's state, covariance and likelihood (the held count is kept)."""
        super().reset(x0, P0)
        self.P: Array | None = None
        self._members: tuple[Array, Array, Array, Array] | None = None  # x, P, L, last y

    def reset_covariance(self) -> Array:
        """P (N, n, n) after a reset: diag(R, initial_velocity_std^2, 0, ...)."""
        return self._P_reset.copy()

    def _joint_definition(self) -> list[Array]:
        return [*super()._joint_definition(), self.Q, self.R[:, None]]

    def _discretization_in_use(self, dt_ns: int) -> tuple[Array, ...]:
        """(Ad, Bd, the members' Qd (M, N, n, n)) at dt_ns (ns)."""
        dt = dt_ns / NS_PER_S
        Ad, Bd = self._discretize(dt)
        Qd = self._discrete_process_noise(self.Q, dt)
        return (np.ascontiguousarray(Ad), np.ascontiguousarray(Bd),
                np.ascontiguousarray(self.factors[:, None, None, None] * Qd[None]))

    def prepare(self, dts_ns: Iterable[int]) -> None:
        """Cache these dts' matrices and load the compiled step and run (not in a callback)."""
        super().prepare(dts_ns)
        N, n, M = self.n_joints, self.n_states, len(self.factors)
        x, P, L = np.zeros((M, N, n)), np.zeros((M, N, n, n)), np.zeros((M, N))
        eye, zero = np.zeros((N, n, n)), np.zeros(N)
        bank_step(eye, np.zeros((N, n, 1)), P.copy(), zero + 1.0, zero, zero, False, False,
                  x, P, L, zero.copy(), np.zeros(N, dtype=np.int64), 1.0, 0.0,
                  np.zeros((N, n)), np.zeros((N, n, n)), np.zeros(N), *self._work)
        t, none = self._tables, np.zeros(0, dtype=np.bool_)
        bank_run(0, np.zeros(0, dtype=np.int64), none, none, np.zeros((0, N)), np.zeros((0, N)),
                 np.zeros(3, dtype=np.int64), t.dts, len(t.dts), t.Ad, t.Bd, t.Qd, self.R,
                 self.held_samples, x, P, L, zero.copy(), np.zeros(N, dtype=np.int64), 1.0,
                 0.0, np.zeros((N, n)), np.zeros((N, n, n)), np.zeros(N), self._saved,
                 self._work, np.zeros(0, dtype=np.int64), np.zeros((0, N, n)),
                 np.zeros((0, N)), np.zeros((0, N)), np.zeros(N_COUNTS, dtype=np.int64))

    def batch(self, stamps: ArrayLike, positions: ArrayLike, efforts: ArrayLike | None = None
              ) -> BatchEstimate:
        """``update`` over T samples, by :meth:`run_kernel`: the very floats of ``update``."""
        return batch_by_kernel(self, self.run_kernel, stamps, positions, efforts)

    def run_kernel(  # noqa: PLR0917 - the kernel's arrays, by position (as Kalman's)
            self, k0: int, stamps: NDArray[np.int64], clean: NDArray[np.bool_],
            has_y: NDArray[np.bool_], Y: Array, U: Array, clock: NDArray[np.int64],
            rows: NDArray[np.int64], states: Array, efforts: Array, innovations: Array,
            counts: NDArray[np.int64], outliers: NDArray[np.int64]) -> tuple[int, int]:  # noqa: ARG002 - no gate: no outliers
        """:func:`bank_run` from message k0 on the bank's state: the very floats of ``update``.

        The pipeline's compiled path (as :meth:`.kalman.Kalman.run_kernel`). A dt without a
        table slot is built here and returned as (k, NEED_DT): call again from k; a dt whose
        matrices cannot be built is left to ``update`` (DESIGN_FAILED), which raises for it.
        """
        if self._members is None:  # update() initializes first
            msg = 'Kalman bank run before its first sample'
            raise RuntimeError(msg)
        x, P, L, last_y = self._members
        N, tables = self.n_joints, self._tables
        out_x = np.array(self.x, dtype=np.float64)
        out_P = np.array(self.P, dtype=np.float64)
        out_nu = np.zeros(N)
        before = int(counts[ROWS])
        stop, why = bank_run(k0, stamps, clean, has_y, Y, U, clock, tables.dts,
                             len(tables.dts), tables.Ad, tables.Bd, tables.Qd, self.R,
                             self.held_samples, x, P, L, last_y, self._held, self.window,
                             self.gap, out_x, out_P, out_nu, self._saved, self._work, rows,
                             states, efforts, innovations, counts)
        if counts[ROWS] > before:
            self.x, self.P = out_x, out_P
            last = int(rows[counts[ROWS] - 1])
            if has_y[last]:
                self._last_position = Y[last].copy()
        if why == NEED_DT:
            try:
                tables.slot(dt_key(int(stamps[stop] - clock[1])), self._cache.get)
            except (ValueError, ArithmeticError):  # left to update, which raises
                return stop, DESIGN_FAILED
        return stop, why

    def _initialize(self, stamp: int, y: Array, u: Array) -> Estimate:
        est = super()._initialize(stamp, y, u)
        M = len(self.factors)
        P0 = self._P0 if self._P0 is not None else self._P_reset
        self.P = P0.copy()
        self._members = (np.repeat(est.state[None], M, axis=0), np.repeat(P0[None], M, axis=0),
                         np.zeros((M, self.n_joints)), y.copy())
        return Estimate(stamp, est.state, u, self.P.copy(), np.zeros(self.n_joints))

    def _step(self, stamp: int, dt_ns: int, y: Array | None, u: Array) -> Estimate:
        if self._members is None:  # update() initializes first
            msg = 'Kalman bank stepped before its first sample'
            raise RuntimeError(msg)
        Ad, Bd, Qd = self._cache.get(dt_ns)
        x, P, L, last_y = self._members
        N, n = self.n_joints, self.n_states
        out_x, out_P, out_nu = np.empty((N, n)), np.empty((N, n, n)), np.empty(N)
        reading = np.zeros(N) if y is None else np.ascontiguousarray(y, dtype=np.float64)
        bank_step(Ad, Bd, Qd, self.R, np.ascontiguousarray(u, dtype=np.float64), reading,
                  y is not None, self.held_samples, x, P, L, last_y, self._held, self.window,
                  self.gap, out_x, out_P, out_nu, *self._work)
        self.x, self.P = out_x, out_P
        if y is not None:
            self._last_position = y
        return Estimate(stamp, out_x.copy(), u, out_P.copy(), None if y is None else out_nu)
