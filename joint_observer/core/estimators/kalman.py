"""The Kalman filter: time-varying (Joseph form) or steady-state (DARE) between irregular dts."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, NamedTuple, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from joint_observer.core import exact
from joint_observer.core.estimators import kalman_kernel
from joint_observer.core.estimators.base import (
    Array,
    BatchEstimate,
    Estimate,
    Estimator,
    EstimatorConfig,
    EstimatorError,
    _DtCache,
    check_noise,
    dt_key,
    stack_models,
)
from joint_observer.core.estimators.gate import GateSettings
from joint_observer.core.linear.design import steady_state_kalman
from joint_observer.core.linear.system import DiscreteModel, Discretization, LinearModel
from joint_observer.core.models.base import ENCODER_NOISE
from joint_observer.core.schema import Param, refuse
from joint_observer.core.state import POSITION
from joint_observer.core.units import NS_PER_S

#: steps in a row at one dt before the steady-state Kalman filter checks whether its
#: propagated P is back at that dt's steady state (a jittered stream never solves a DARE)
SETTLE_STEPS = 8
#: how close (relative to its largest entry) P must be to the DARE's to take it again
SETTLE_RTOL = 1e-6
Ints = NDArray[np.int64]
#: a timeout that never comes: Kalman.update leaves gaps to the pipeline
_FOREVER = np.iinfo(np.int64).max
#: a filter's arguments of kalman_run from ``dts`` to ``work`` (:meth:`Kalman.kernel_arrays`)
KernelArrays = tuple[Ints, int, Array, Array, Array, Array, Array, Array, Ints, Array, Ints,
                     Array, Array, Ints, Array, Array, Array, Ints, Ints,
                     kalman_kernel.WorkTuple]

KALMAN_STEADY_STATE = Param('kalman_steady_state', 'bool', True, 'use the steady-state (DARE) '
                            'gain while samples come at one period (the covariance is '
                            'propagated across irregular ones until it settles again); false '
                            'always propagates the covariance (Joseph form)')
INITIAL_VELOCITY_STD = Param('initial_velocity_std', 'double', 1.0, 'velocity uncertainty at '
                             "initialization (kalman, and the luenberger outlier gate's)",
                             'rad/s', 1e-9, 1e9)

PROCESS_NOISE_ADAPTATION = Param(
    'process_noise_adaptation', 'bool', False, "scale each joint's process_noise by the "
    'consistency of its innovations (windowed normalized innovation squared): lowered while '
    'they are consistent (the joint holds still or a constant speed), back up at once when '
    'not (it moves, turns), within [process_noise / adaptation_range, process_noise]; every '
    'step exact (no steady state). What tune writes (docs/TUNING.md)')
ADAPTATION_WINDOW = Param('adaptation_window', 'double', 10.0, 'process_noise_adaptation: '
                          'the samples the innovations are averaged over', 'samples',
                          2.0, 1e6)
ADAPTATION_RANGE = Param('adaptation_range', 'double', 100.0, 'process_noise_adaptation: '
                         'the adapted q stays within [process_noise / this, process_noise]',
                         '', 1.0, 1e12)
HELD_SAMPLES = Param('held_samples', 'bool', False, "a joint's reading exactly equal to its "
                     'last one is a held sample (a driver slower than its topic republishing '
                     'its value): predicted only, not fused, counted (held in /diagnostics). '
                     'tune turns it on where it finds holding (docs/TUNING.md)')
#: the adaptation's fixed rule (measured by bench/modes.py, docs/TUNING.md): the NIS band
#: [low, high], the factors of one change up (at once back to q) and down (slowly)
NIS_LOW, NIS_HIGH, SCALE_UP, SCALE_DOWN = 0.8, 1.5, 10.0, 1.02


@dataclass(frozen=True)
class Adaptation:
    """process_noise_adaptation's window (samples) and range (q within [q / range, q])."""

    window: float = ADAPTATION_WINDOW.default
    range: float = ADAPTATION_RANGE.default


@dataclass(frozen=True)
class KalmanSettings:
    """The Kalman filter's parameters of a config."""

    steady_state: bool
    initial_velocity_std: float  # rad/s
    adaptation: Adaptation | None = None
    held_samples: bool = False


class Kalman(Estimator):
    """Kalman filter of ``x[k] = Ad x[k-1] + Bd u + w``, ``y[k] = C x[k] + v``.

    ``w ~ N(0, Qd(dt))`` from the continuous process noise Q (Van Loan), ``v ~ N(0, R)``::

        x- = Ad x + Bd u                  P- = Ad P Ad' + Qd
        S  = C P- C' + R                  G  = P- C' S^-1
        x  = x- + G (y - C x-)            P  = (I - G C) P- (I - G C)' + G R G'   (Joseph)

    ``steady_state=True`` is the fixed-gain filter, the optimum after the transient: while
    samples come at one dt it uses the DARE's steady-state gain and covariance at that dt
    once P has converged to them. At the start and after every reset P starts at P0
    (:attr:`reset_covariance`, or the P0 handed to :meth:`reset`) and is propagated exactly,
    as the time-varying filter does, until a run of :data:`SETTLE_STEPS` steps at one dt
    brings it within :data:`SETTLE_RTOL` of that dt's steady state; a step at another dt,
    or a predict-only one, leaves the steady state the same way. A joint that is already
    moving at a reset is followed within a few samples whatever q: P0's velocity variance
    (``initial_velocity_std^2``) lets the first readings set the velocity, where the
    steady-state gain of a small q would take thousands of samples. Switching between the
    fixed gains of different dts can be unstable, and the propagated covariance cannot: the
    Kalman filter is stable for any sequence of dts; with a real driver's jittered stamps,
    no DARE is solved per new dt either. ``steady_state=False`` always propagates P.

    The outlier gate (``gate``, :mod:`.gate`) judges each joint's innovation against its
    ``S = C P- C' + R`` (the steady state's at its dt while the filter is there). A rejected
    joint is predicted only (``G = 0`` for it: ``x = x-``, ``P = P-``, so its S widens while
    the run lasts); the other joints are fused with their own gains, exactly as without the
    reading, which leaves the steady state for an exact step or a few. A joint re-initialized
    after a run too long restarts at ``x = [y, 0]``, ``P = P0`` alone. The gate judges the
    first steps after a reset on the S propagated from P0: an S that assumed a converged
    estimate would reject a joint that moves at the reset.
    """

    name: ClassVar[str] = 'kalman'
    has_covariance: ClassVar[bool] = True
    params: ClassVar[tuple[Param, ...]] = (KALMAN_STEADY_STATE, INITIAL_VELOCITY_STD,
                                           PROCESS_NOISE_ADAPTATION, ADAPTATION_WINDOW,
                                           ADAPTATION_RANGE, HELD_SAMPLES)

    @classmethod
    def settings(cls, values: Mapping[str, Any], models: Sequence[LinearModel]  # noqa: ARG003 - the interface's
                 ) -> KalmanSettings:
        """kalman_steady_state, initial_velocity_std, the adaptation and held samples."""
        adaptation = (Adaptation(values[ADAPTATION_WINDOW.name], values[ADAPTATION_RANGE.name])
                      if values[PROCESS_NOISE_ADAPTATION.name] else None)
        return KalmanSettings(steady_state=values[KALMAN_STEADY_STATE.name],
                              initial_velocity_std=values[INITIAL_VELOCITY_STD.name],
                              adaptation=adaptation, held_samples=values[HELD_SAMPLES.name])

    @classmethod
    def settings_of(cls, config: EstimatorConfig) -> KalmanSettings:
        """The Kalman filter's parameters of ``config``."""
        return cast('KalmanSettings', config.settings[cls.name])

    @classmethod
    def check(cls, config: EstimatorConfig) -> None:
        """Refuse an encoder without noise: R = 0 makes the filter's S singular."""
        if np.any(config.noise.R <= 0):
            raise refuse(ENCODER_NOISE, config.values[ENCODER_NOISE.name],
                         'the Kalman filter needs sigma > 0 or a quantized encoder')

    @classmethod
    def from_config(cls, config: EstimatorConfig) -> Kalman:
        """The filter of ``config``: its noise's Q and R (:attr:`EstimatorConfig.noise`)."""
        settings, noise = cls.settings_of(config), config.noise
        return cls(config.models, noise.Q, noise.R, steady_state=settings.steady_state,
                   initial_velocity_std=settings.initial_velocity_std,
                   discretization=config.discretization, gate=GateSettings.of(config.values),
                   adaptation=settings.adaptation, held_samples=settings.held_samples)

    def __init__(self, models: Sequence[LinearModel], Q: ArrayLike, R: ArrayLike, *,
                 steady_state: bool = True, initial_velocity_std: float = 1.0,
                 discretization: Discretization = 'zoh', cache_size: int = 256,
                 gate: GateSettings | None = None, adaptation: Adaptation | None = None,
                 held_samples: bool = False) -> None:
        """Build with continuous Q ((n, n) or (N, n, n)) and R (rad^2, scalar or (N,)).

        ``gate``: the outlier gate (:mod:`.gate`) on ``S = C P- C' + R``; off if None.
        ``adaptation``: q adapted from the innovations (process_noise_adaptation), off if
        None; ``held_samples``: an exact repeat of a joint's reading is predicted only.
        """
        A, _, _ = stack_models(models)
        N, n = A.shape[0], A.shape[1]
        # P0 after a reset: diag(R, initial_velocity_std^2, 0, ...)
        self.Q, self.R, self._P_reset = check_noise(N, n, Q, R, initial_velocity_std)
        self.steady_state = steady_state
        # the DARE's (gain, P) per dt, solved only at a dt the filter settles at
        self._designs = _DtCache(self._design_at, cache_size)
        self.initial_velocity_std = float(initial_velocity_std)
        # the kernel's state flags and work arrays (kalman_kernel)
        self._flags = np.full(kalman_kernel.N_FLAGS, -1, dtype=np.int64)
        self._work = kalman_kernel.Work.allocate(N, n)
        # the one-message stream update() hands the kernel, allocated once, and the
        # kernel's call on it, rebuilt when the tables, x or P change
        self._one = _OneMessage(N, n)
        self._one_call = _OneCall(-1, None, None, ())
        super().__init__(models, discretization=discretization, cache_size=cache_size, gate=gate)
        #: the kernel's per-dt tables, filled from the dt caches
        self.tables = kalman_kernel.DtTables(N, n, self._cache.get, self._designs.get)
        if discretization == 'zoh':  # a new dt's slot built in the kernel, the same floats
            self.tables.compile_builds(self.A, self.B[:, :, 0], self.Q,
                                       self._unique[self._inverse])
        settings = self.gate.settings
        self.adaptation, self.held_samples = adaptation, bool(held_samples)
        a = adaptation or Adaptation()
        self._options = kalman_kernel.Options(
            steady=steady_state, gate_on=self.gate.on, run_limit=settings.run_limit,
            settle_steps=SETTLE_STEPS, adapt=adaptation is not None,
            hold=held_samples).array()
        self._limits = kalman_kernel.Limits(
            limit2=settings.threshold * settings.threshold, settle_rtol=SETTLE_RTOL,
            alpha=1.0 / a.window, nis_high=NIS_HIGH, nis_low=NIS_LOW, scale_up=SCALE_UP,
            scale_down=SCALE_DOWN, scale_min=1.0 / a.range, scale_max=1.0).array()
        #: the modes' state per joint (kalman_kernel.N_MODE): scale of q, windowed NIS, last
        #: reading, held samples counted
        self.mode = np.zeros((N, kalman_kernel.N_MODE))
        self._reset_mode()

    def _reset_mode(self) -> None:
        """Scale 1 of q, a consistent NIS, no last reading (the held count is kept)."""
        self.mode[:, kalman_kernel.Q_SCALE] = 1.0
        self.mode[:, kalman_kernel.NIS_MEAN] = 1.0
        self.mode[:, kalman_kernel.LAST_Y] = np.nan

    @property
    def held(self) -> NDArray[np.int64]:
        """Held samples (exact repeats, predicted only) per joint so far."""
        return self.mode[:, kalman_kernel.HELD].astype(np.int64)

    @property
    def q_scale(self) -> Array:
        """The adapted scale of each joint's q now (1 without adaptation)."""
        return self.mode[:, kalman_kernel.Q_SCALE].copy()

    def _load_kernel(self) -> None:
        """Load (or compile) the kernel now, not in the first sample's callback.

        numba loads a cached function on its first call, which the first message of a
        stream must not wait for (docs/BENCHMARKS.md, "Measurements behind the code's
        choices"). An empty run, with arrays of the very types of the real calls, loads it
        ahead (:meth:`prepare`).
        """
        work = self._work  # its x and P: stand-ins of the state's types
        one = self._one  # from message 1 of this one-message stream: nothing to step
        kalman_kernel.kalman_run(1, one.stamps, one.clean, one.has_y, one.Y, one.U, one.clock,
                                 *self.kernel_arrays(work.x_new, work.P_new), one.rows,
                                 one.states, one.efforts, one.innovations, one.counts,
                                 one.outliers, self.mode)

    def kernel_arrays(self, x: Array, P: Array) -> KernelArrays:
        """The filter's arguments of :func:`~.kalman_kernel.kalman_run`, ``dts`` to ``work``.

        Its tables, R, P0, options, limits, the state ``x``, ``P``, its flags, the gate's
        runs and the work arrays, as the kernel takes them, on the arrays of now: a new
        tuple is needed when the tables grow (``tables.version``) or x, P are replaced.
        """
        return (*self.tables.arrays(), self.R, self._P_reset, self._options, self._limits,
                x, P, self._flags, self.gate.runs, self._work.arrays())

    def reset(self, x0: ArrayLike | None = None, P0: ArrayLike | None = None) -> None:
        """Forget the state and covariance."""
        super().reset(x0, P0)
        self.P: Array | None = None
        if hasattr(self, '_flags'):  # (reset runs once inside Estimator.__init__)
            self._flags[:] = -1  # no steady state, no steps at a dt, no last dt
            self._flags[kalman_kernel.RUN] = 0
        if hasattr(self, 'mode'):
            self._reset_mode()

    @property
    def _settled(self) -> int | None:
        """The dt (ns) whose steady state P is at, None when P is propagated."""
        settled = int(self._flags[kalman_kernel.SETTLED])
        return None if settled < 0 else settled

    def _discretize(self, dt: float) -> tuple[Array, ...]:
        """Return (Ad, Bd, Qd) for dt (s)."""
        Ad, Bd = super()._discretize(dt)
        return Ad, Bd, self._discrete_process_noise(self.Q, dt)

    def matrices_at(self, dt_ns: int) -> tuple[Array, Array, Array]:
        """(Ad (N, n, n), Bd (N, n, 1), Qd (N, n, n)) the filter steps with over dt_ns (ns).

        dt_ns is rounded as every step's is (:func:`~.base.dt_key`); cached.
        """
        Ad, Bd, Qd = self._cache.get(self._dt_key(int(dt_ns)))
        return Ad, Bd, Qd

    @property
    def reset_covariance(self) -> Array:
        """P (N, n, n) after a reset: diag(R, initial_velocity_std^2, 0, ...)."""
        return self._P_reset.copy()

    def _discretization_in_use(self, dt_ns: int) -> tuple[Array, ...]:
        """(Ad, Bd, Qd) at dt_ns (ns), refusing a euler model unstable at dt for a stable joint."""
        dt = dt_ns / NS_PER_S
        Ad, Bd, Qd = self._discretize(dt)
        if self.discretization == 'euler':
            _check_euler_limit(self.A[self._unique], dt)
        return Ad, Bd, Qd

    def _design_at(self, dt_ns: int) -> tuple[Array, Array, Array]:
        """The DARE's gain (N, n, 1), filtered P (N, n, n) and innovation variance S (N,) at dt_ns.

        ``S = C P- C' + R`` with ``P- = Ad P Ad' + Qd`` (rad^2), for the outlier gate.
        """
        Ad, Bd, Qd = self._cache.get(dt_ns)
        G, P = self._steady_state(Ad, Bd, Qd, dt_ns / NS_PER_S)
        S = (exact.bmm(exact.bmm(Ad, P), Ad.swapaxes(1, 2)) + Qd)[:, POSITION, POSITION] + self.R
        return G, P, S

    def prepare(self, dts_ns: Iterable[int]) -> None:
        """Cache the matrices, and for the steady-state filter the DARE, for these dt (ns).

        The kernel is loaded here too: whoever prepares a filter (the observer's pipeline)
        steps it next, and the first step must not wait for numba.
        """
        self._load_kernel()
        for dt_ns in dts_ns:  # a dt refused here is refused when a sample brings it
            with contextlib.suppress(ValueError, ArithmeticError):
                slot = self.tables.slot(self._dt_key(int(dt_ns)))
                if self.steady_state and self.tables.design[slot] == kalman_kernel.DESIGN_UNKNOWN:
                    self.tables.solve(slot)

    def _joint_definition(self) -> list[Array]:
        return [*super()._joint_definition(), self.Q, self.R[:, None]]

    def _steady_state(self, Ad: Array, Bd: Array, Qd: Array, dt: float) -> tuple[Array, Array]:
        """The DARE's gain (N, n, 1) and filtered P (N, n, n), solved once per joint group."""
        designs = [steady_state_kalman(DiscreteModel(Ad[i], Bd[i], self.C[i], dt), Qd[i],
                                       [[self.R[i]]]) for i in self._unique]
        return (np.stack([d.gain for d in designs])[self._inverse],
                np.stack([d.P for d in designs])[self._inverse])

    def steady_state_design(self, dt: float) -> tuple[Array, Array]:
        """Steady-state gain G (N, n, 1) and filtered covariance P (N, n, n) at dt (s)."""
        Ad, Bd, Qd = self._discretize(dt)
        return self._steady_state(Ad, Bd, Qd, dt)

    def batch(self, stamps: ArrayLike, positions: ArrayLike, efforts: ArrayLike | None = None
              ) -> BatchEstimate:
        """``update`` over T samples, by the compiled kernel: the very floats of ``update``.

        stamps (T,) ns, positions and efforts (T, N). Continues from the current state.
        """
        return batch_by_kernel(self, self.run_kernel, stamps, positions, efforts)

    def run_kernel(  # noqa: PLR0917 - the kernel's arrays, by position
            self, k0: int, stamps: Ints, clean: NDArray[np.bool_], has_y: NDArray[np.bool_],
            Y: Array, U: Array, clock: Ints, rows: Ints, states: Array, efforts: Array,
            innovations: Array, counts: Ints, outliers: Ints) -> tuple[int, int]:
        """:func:`~.kalman_kernel.kalman_run` from message k0 on this filter's state.

        A dt without a table slot, or a DARE not solved yet, is prepared here and
        returned as (k, NEED_DT) or (k, NEED_DESIGN): call again from k. A dt the filter
        cannot step at is left to ``update``, which raises for it (DESIGN_FAILED).
        """
        assert self.x is not None  # noqa: S101 - the callers check
        assert self.P is not None  # noqa: S101
        stop, why = kalman_kernel.kalman_run(
            k0, stamps, clean, has_y, Y, U, clock, *self.kernel_arrays(self.x, self.P), rows,
            states, efforts, innovations, counts, outliers, self.mode)
        return self._prepare_for(stop, why, stamps, clock)

    def _prepare_for(self, stop: int, why: int, stamps: Ints, clock: Ints) -> tuple[int, int]:
        """Build the table slot, or solve the DARE, the kernel stopped for at ``stop``."""
        if why in (kalman_kernel.NEED_DT, kalman_kernel.NEED_DESIGN):
            key = dt_key(int(stamps[stop] - clock[1]))
            try:
                slot = self.tables.slot(key)
            except (ValueError, ArithmeticError):  # left to update, which raises
                return stop, kalman_kernel.DESIGN_FAILED
            if why == kalman_kernel.NEED_DESIGN:
                self.tables.solve(slot)
        return stop, why

    def _kernel_args(self, one: _OneMessage) -> tuple[object, ...]:  # (kalman_run's)
        """The kernel's arguments for the one-message stream, on the current arrays."""
        assert self.x is not None  # noqa: S101 - _step checks
        assert self.P is not None  # noqa: S101
        return (0, one.stamps, one.clean, one.has_y, one.Y, one.U, one.clock,
                *self.kernel_arrays(self.x, self.P), one.rows, one.states, one.efforts,
                one.innovations, one.counts, one.outliers, self.mode)

    def _initialize(self, stamp: int, y: Array, u: Array) -> Estimate:
        est = super()._initialize(stamp, y, u)
        self.mode[:, kalman_kernel.LAST_Y] = y
        self.P = (self._P0 if self._P0 is not None else self._P_reset).copy()
        return Estimate(stamp, est.state, u, self.P.copy(), np.zeros(self.n_joints))

    def _step(self, stamp: int, dt_ns: int, y: Array | None, u: Array) -> Estimate:
        """One step: the compiled kernel over a stream of this one message."""
        if self.x is None or self.P is None:  # update() initializes both first
            msg = 'Kalman filter stepped before its first sample'
            raise RuntimeError(msg)
        self.tables.slot(dt_ns)  # built here: an euler dt refused raises from update
        one = self._one
        one.set(stamp, dt_ns, y, u)
        while True:
            call = self._one_call
            if call.version != self.tables.version or call.x is not self.x or (
                    call.P is not self.P):
                call = self._one_call = _OneCall(self.tables.version, self.x, self.P,
                                                 self._kernel_args(one))
            stop, why = kalman_kernel.kalman_run(*call.args)
            stop, why = self._prepare_for(stop, why, one.stamps, one.clock)
            if why == kalman_kernel.DESIGN_FAILED:
                raise self.tables.errors[dt_ns]
            if stop == 1 or why == kalman_kernel.NON_FINITE:
                break
        work = self._work
        if why == kalman_kernel.NON_FINITE:  # taken as it is: the pipeline resets a NaN estimate
            self.x[:], self.P[:] = work.x_new, work.P_new
            self._flags[:], self.gate.runs[:] = work.flags_new, work.runs_new
        counts = one.counts
        return Estimate(stamp, self.x.copy(), u, self.P.copy(),
                        None if y is None else work.innovation.copy(),
                        work.rejected.copy() if counts[kalman_kernel.OUTLIER_SAMPLES] else None,
                        work.reinitialized.copy() if counts[kalman_kernel.OUTLIER_RUNS]
                        else None)


class _OneCall(NamedTuple):
    """The kernel's call on the one-message stream, and the tables version, x, P it is on."""

    version: int
    x: Array | None
    P: Array | None
    args: tuple[Any, ...]


class _OneMessage:
    """The arrays of a one-message stream for the kernel, reused message after message."""

    def __init__(self, N: int, n: int) -> None:
        self.stamps = np.zeros(1, dtype=np.int64)
        self.clean = np.ones(1, dtype=np.bool_)
        self.has_y = np.ones(1, dtype=np.bool_)
        self.Y, self.U = np.zeros((1, N)), np.zeros((1, N))
        self.clock = np.zeros(3, dtype=np.int64)
        self.rows = np.zeros(1, dtype=np.int64)
        self.states, self.efforts = np.zeros((1, N, n)), np.zeros((1, N))
        self.innovations = np.zeros((1, N))
        self.counts = np.zeros(kalman_kernel.N_COUNTS, dtype=np.int64)
        self.outliers = np.zeros(N, dtype=np.int64)

    def set(self, stamp: int, dt_ns: int, y: Array | None, u: Array) -> None:
        """Message ``stamp`` dt_ns after the last (the key is its own key), y or predict."""
        self.stamps[0] = stamp
        # the kernel keys dt from the stamps: dt_key of a key is the key itself
        self.clock[:] = (stamp - dt_ns, stamp - dt_ns, _FOREVER)
        self.has_y[0] = y is not None
        if y is not None:
            self.Y[0] = y
        self.U[0] = u
        self.counts[:] = 0


def _check_euler_limit(A: Array, dt: float) -> None:
    """Refuse a dt at which euler maps a stable continuous eigenvalue outside the unit circle.

    The joint's ``-damping`` becomes ``1 - damping dt``: beyond ``dt = 2 / damping`` the
    euler model of a stable joint diverges (and the filter built on it).
    """
    for i, Ai in enumerate(A):
        lam = np.linalg.eigvals(Ai)
        stable = lam.real <= 0.0
        radius = np.abs(1.0 + lam[stable] * dt)
        if np.any(radius > 1.0 + 1e-12):
            msg = (f'the euler model of joint group {i} is unstable at dt = {dt:g} s: its stable '
                   f'eigenvalue(s) {np.round(lam[stable], 6).tolist()} map to |1 + lambda dt| = '
                   f'{float(radius.max()):.6g} > 1 (dt must be < 2 / |lambda| = '
                   f'{2.0 / float(np.abs(lam[stable]).max()):.6g} s); zoh has no such limit')
            raise EstimatorError(msg)


def batch_by_kernel(est: Estimator, run_kernel: Callable[..., tuple[int, int]],
                    stamps: ArrayLike, positions: ArrayLike, efforts: ArrayLike | None = None
                    ) -> BatchEstimate:
    """``est.update`` over T samples, by its compiled ``run_kernel`` (Kalman's or the bank's).

    stamps (T,) ns, positions and efforts (T, N). Continues from the current state; the
    first sample and a refused one go through ``update``, as a dt the kernel cannot step.
    """
    t = np.asarray(stamps, dtype=np.int64)
    Y = np.ascontiguousarray(positions, dtype=np.float64).reshape(len(t), est.n_joints)
    U = (np.zeros_like(Y) if efforts is None
         else np.ascontiguousarray(efforts, dtype=np.float64).reshape(Y.shape))
    T, N, n = len(t), est.n_joints, est.n_states
    states, innovations = np.empty((T, N, n)), np.full((T, N), np.nan)
    finite = np.asarray(np.isfinite(Y).all(axis=1) & np.isfinite(U).all(axis=1),
                        dtype=np.bool_)
    k = 0
    while k < T:
        if est.x is None or not finite[k]:  # the first sample, or a refused one
            est._store(k, est.update(int(t[k]), Y[k], U[k]), states, innovations)  # noqa: SLF001
            k += 1
            continue
        assert est.stamp is not None  # noqa: S101 - set with x
        clock = np.array([est.stamp, est.stamp, _FOREVER], dtype=np.int64)
        counts = np.zeros(kalman_kernel.N_COUNTS, dtype=np.int64)
        stop, why = run_kernel(k, t, finite, finite, Y, U, clock,
                               np.empty(T - k, dtype=np.int64), states[k:],
                               np.empty((T - k, N)), innovations[k:], counts,
                               np.zeros(N, dtype=np.int64))
        est.stamp = int(clock[1])
        k = stop
        # a dt or DARE prepared: go on from k; anything else: the Python step says what
        # it is (an error, a NaN)
        if k < T and why not in (kalman_kernel.NEED_DT, kalman_kernel.NEED_DESIGN):
            est._store(k, est.update(int(t[k]), Y[k], U[k]), states, innovations)  # noqa: SLF001
            k += 1
    return BatchEstimate(t, states, innovations)

