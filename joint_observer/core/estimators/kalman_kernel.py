"""The Kalman filter's step as one compiled kernel: the node's per-message path and replay's.

:func:`kalman_step` is the whole measurement step of
:class:`~joint_observer.core.estimators.kalman.Kalman` (prediction, the steady state or
the exact Joseph update, the outlier gate, the return to the steady state) as plain loops
over float64 arrays, compiled by numba where it is installed
(:mod:`joint_observer.core.compiled`). The observer node calls it once per message through
``Kalman.update``; :func:`kalman_run` calls the very same function over a whole stream,
so a replay's floats are the node's to the bit, whatever the stream's length. Every sum
runs in one fixed order (no BLAS, no reassociation), the same compiled or interpreted.

A step reads and writes these arrays, owned by the filter:

- the per-dt tables (:class:`DtTables`): slot k holds dt ``dts[k]`` (ns), Ad, Bd, Qd at it
  and, once solved, the DARE's gain G, covariance P and innovation variance S;
- the state: x (N, n), P (N, n, n), ``flags`` (int64: the dt whose steady state P is at,
  steps in a row at the last dt, the last dt, whether a gate run is on) and the gate's
  runs of rejections (N,);
- scratch arrays of the same shapes, where the step is computed before it is committed.

A step that would need Python returns a negative code with nothing changed: the DARE at
this dt is not solved yet (:data:`NEED_DESIGN`), or it failed where the step needs it
(:data:`DESIGN_FAILED`). A step whose result is not finite is left in the scratch arrays,
not committed (:data:`NON_FINITE`). Otherwise it commits and returns the gate's flags
(:data:`REJECTED`, :data:`REINITIALIZED`; 0 for a clean step).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from joint_observer.core.compiled import njit

Array = NDArray[np.float64]
Ints = NDArray[np.int64]

#: a step's codes: the gate's flags (>= 0, committed) or why it did not commit (< 0)
REJECTED = 1
REINITIALIZED = 2
NEED_DESIGN = -1
DESIGN_FAILED = -2
NON_FINITE = -3
#: why :func:`kalman_run` stopped before the end, besides a step's negative code
DONE = 0
NOT_CLEAN = -10  # the message is not one the run takes (the pipeline's reader decides)
TIME_EVENT = -11  # a gap, a step back in time: the pipeline decides
NEED_DT = -12  # no table slot for this dt yet

#: the DARE of a slot: not tried, solved, failed (no stabilizing solution)
DESIGN_UNKNOWN = 0
DESIGN_OK = 1
DESIGN_NONE = 2

#: flags[]: the steady state's dt (-1: none), steps at the last dt, the last dt (-1: none,
#: the first step after a reset)
SETTLED, RUN, LAST_DT = 0, 1, 2
N_FLAGS = 3
#: options[] (int64): steady state, gate on, gate run limit, settle steps
STEADY, GATE_ON, RUN_LIMIT, SETTLE_STEPS_AT = 0, 1, 2, 3
#: limits[] (float64): threshold^2 of the gate, settle rtol
LIMIT2, SETTLE_RTOL_AT = 0, 1


@njit
def _judge(nu: Array, S: Array, limit2: float, run_limit: int, runs: Ints, runs_new: Ints,
           rejected: NDArray[np.bool_], reinitialized: NDArray[np.bool_]) -> int:
    """The outlier gate's verdict on innovations nu with variances S: flags, runs_new set.

    d^2 = nu^2 / S > threshold^2 is beyond the gate; a joint beyond it after run_limit
    rejections in a row is re-initialized, else rejected (see :mod:`.gate`).
    """
    flags = 0
    for i in range(nu.shape[0]):
        beyond = nu[i] * nu[i] > limit2 * S[i]
        reinitialized[i] = beyond and runs[i] >= run_limit
        rejected[i] = beyond and not reinitialized[i]
        runs_new[i] = runs[i] + 1 if rejected[i] else 0
        if rejected[i]:
            flags |= REJECTED
        if reinitialized[i]:
            flags |= REINITIALIZED
    return flags


@njit
def _finite(a: Array) -> bool:
    """Whether every entry of a (N, n) or (N, n, n) array is finite."""
    if a.ndim == 2:
        for i in range(a.shape[0]):
            for r in range(a.shape[1]):
                if not np.isfinite(a[i, r]):
                    return False
        return True
    for i in range(a.shape[0]):
        for r in range(a.shape[1]):
            for c in range(a.shape[2]):
                if not np.isfinite(a[i, r, c]):
                    return False
    return True


@njit
def _copy2(a: Array, out: Array) -> None:
    """Copy a into out, both (N, n)."""
    for i in range(a.shape[0]):
        for r in range(a.shape[1]):
            out[i, r] = a[i, r]


@njit
def _steady_covariance(slot: int, P_ss: Array, out: Array) -> None:
    """Copy the DARE's P at slot into out."""
    for i in range(out.shape[0]):
        for r in range(out.shape[1]):
            for c in range(out.shape[2]):
                out[i, r, c] = P_ss[slot, i, r, c]


@njit(inline='always')
def kalman_step(  # noqa: C901, PLR0912, PLR0915, PLR0917 - one step, its arrays by position
        slot: int, dt_ns: int, Ad: Array, Bd: Array, Qd: Array, G_ss: Array,
                P_ss: Array, S_ss: Array, design: Ints, R: Array, P_reset: Array,
                options: Ints, limits: Array, x: Array, P: Array, flags: Ints, runs: Ints,
                y: Array, has_y: bool, u: Array, x_new: Array, P_new: Array, nu: Array,
                rejected: NDArray[np.bool_], reinitialized: NDArray[np.bool_],
                flags_new: Ints, runs_new: Ints, S: Array, scratch: Array) -> int:
    """One step at table ``slot`` (dt_ns) from x, P with reading y (if has_y), effort u.

    The step of :class:`~joint_observer.core.estimators.kalman.Kalman` (its docstring has
    the equations and the steady-state rule); returns the module's codes. ``S`` (N,) takes
    the innovation variances of an exact step; ``scratch`` is (3, n, n) of work space.
    """
    N, n = x.shape[0], x.shape[1]
    steady = options[STEADY] != 0
    gate_on = options[GATE_ON] != 0
    settled, run, last_dt = flags[SETTLED], flags[RUN], flags[LAST_DT]
    run_new = run + 1 if dt_ns == last_dt else 1
    # through a gate, the first step after a reset propagates P0: S must be honest
    first = last_dt == -1 and not gate_on
    state = design[slot]
    settling = run_new >= options[SETTLE_STEPS_AT]
    if steady and state == DESIGN_UNKNOWN and ((first and has_y) or settling):
        return NEED_DESIGN
    if steady and has_y and first and state != DESIGN_OK:
        return DESIGN_FAILED
    # x- = Ad x + Bd u, into x_new
    for i in range(N):
        for r in range(n):
            acc = Ad[slot, i, r, 0] * x[i, 0]
            for c in range(1, n):
                acc += Ad[slot, i, r, c] * x[i, c]
            x_new[i, r] = acc + Bd[slot, i, r] * u[i]
    for i in range(N):
        runs_new[i] = runs[i]
        rejected[i] = False
        reinitialized[i] = False
    verdict = -1  # not judged yet
    if has_y:
        for i in range(N):
            nu[i] = y[i] - x_new[i, 0]  # y - C x- with C = [1, 0, ...]
    if steady and has_y and (first or settled == dt_ns):
        if gate_on:
            verdict = _judge(nu, S_ss[slot], limits[LIMIT2], options[RUN_LIMIT], runs,
                             runs_new, rejected, reinitialized)
        if verdict <= 0:  # clean: the steady state's gain and covariance
            for i in range(N):
                for r in range(n):
                    x_new[i, r] += G_ss[slot, i, r] * nu[i]
            if not _finite(x_new):
                _steady_covariance(slot, P_ss, P_new)
                return _commit(dt_ns, dt_ns, run_new, 0, x, P, flags, runs, x_new, P_new,
                               flags_new, runs_new)
            _copy2(x_new, x)  # P is the DARE's already if the filter was at this steady state
            if settled != dt_ns:
                _steady_covariance(slot, P_ss, P)
            flags[SETTLED], flags[RUN], flags[LAST_DT] = dt_ns, run_new, dt_ns
            if gate_on:
                for i in range(N):
                    runs[i] = runs_new[i]
            return 0
    # the exact step: P- = Ad P Ad' + Qd
    AP = scratch[0]
    for i in range(N):
        for r in range(n):
            for c in range(n):
                acc = Ad[slot, i, r, 0] * P[i, 0, c]
                for k in range(1, n):
                    acc += Ad[slot, i, r, k] * P[i, k, c]
                AP[r, c] = acc
        for r in range(n):
            for c in range(n):
                acc = AP[r, 0] * Ad[slot, i, c, 0]
                for k in range(1, n):
                    acc += AP[r, k] * Ad[slot, i, c, k]
                P_new[i, r, c] = acc + Qd[slot, i, r, c]
    if not has_y:  # predict only: x = x-, P = P-
        return _commit(-1, dt_ns, run_new, 0, x, P, flags, runs, x_new, P_new, flags_new,
                       runs_new)
    for i in range(N):  # S = C P- C' + R
        S[i] = P_new[i, 0, 0] + R[i]
    if verdict < 0 and gate_on:
        verdict = _judge(nu, S, limits[LIMIT2], options[RUN_LIMIT], runs, runs_new, rejected,
                         reinitialized)
    gain = scratch[2, 0]
    IGC = scratch[0]
    for i in range(N):
        Si = S[i]
        for r in range(n):  # G = P- C' S^-1, 0 for a rejected joint (predict only)
            gain[r] = 0.0 if rejected[i] else P_new[i, r, 0] / Si
        for r in range(n):  # I - G C, C = [1, 0, ...]
            for c in range(n):
                IGC[r, c] = (1.0 if r == c else 0.0) - (gain[r] if c == 0 else 0.0)
        # Joseph form: P = (I - G C) P- (I - G C)' + G R G'
        _joseph(IGC, P_new[i], gain, R[i], scratch[1])
        for r in range(n):  # x = x- + G (y - C x-)
            x_new[i, r] += gain[r] * nu[i]
        if reinitialized[i]:  # x = [y, 0, ...], P = P0, as at a reset
            for r in range(n):
                x_new[i, r] = y[i] if r == 0 else 0.0
                for c in range(n):
                    P_new[i, r, c] = P_reset[i, r, c]
    settled_new = -1
    if steady and run_new >= options[SETTLE_STEPS_AT] and design[slot] == DESIGN_OK:
        close = True
        rtol = limits[SETTLE_RTOL_AT]
        for i in range(N):
            scale = 0.0
            worst = 0.0
            for r in range(n):
                for c in range(n):
                    scale = max(scale, abs(P_ss[slot, i, r, c]))
                    worst = max(worst, abs(P_new[i, r, c] - P_ss[slot, i, r, c]))
            if not worst <= rtol * scale:
                close = False
        if close:
            settled_new = dt_ns
            for i in range(N):
                for r in range(n):
                    for c in range(n):
                        P_new[i, r, c] = P_ss[slot, i, r, c]
    return _commit(settled_new, dt_ns, run_new, max(verdict, 0), x, P, flags, runs, x_new,
                   P_new, flags_new, runs_new)


@njit
def _joseph(IGC: Array, Pi: Array, gain: Array, Ri: float, T: Array) -> None:
    """Pi = IGC Pi IGC' + gain gain' Ri in place, through T (n, n)."""
    n = Pi.shape[0]
    for r in range(n):
        for c in range(n):
            acc = IGC[r, 0] * Pi[0, c]
            for k in range(1, n):
                acc += IGC[r, k] * Pi[k, c]
            T[r, c] = acc
    for r in range(n):
        for c in range(n):
            acc = T[r, 0] * IGC[c, 0]
            for k in range(1, n):
                acc += T[r, k] * IGC[c, k]
            Pi[r, c] = acc + gain[r] * gain[c] * Ri


@njit
def _commit(  # noqa: PLR0917 - a numba kernel takes its arrays by position
        settled: int, dt_ns: int, run: int, code: int, x: Array, P: Array, flags: Ints,
            runs: Ints, x_new: Array, P_new: Array, flags_new: Ints, runs_new: Ints) -> int:
    """Take the step computed in the scratch arrays, unless it is not finite."""
    flags_new[SETTLED] = settled
    flags_new[RUN] = run
    flags_new[LAST_DT] = dt_ns
    if not (_finite(x_new) and _finite(P_new)):
        return NON_FINITE
    _copy2(x_new, x)
    for i in range(P.shape[0]):
        for r in range(P.shape[1]):
            for c in range(P.shape[2]):
                P[i, r, c] = P_new[i, r, c]
        runs[i] = runs_new[i]
    flags[SETTLED], flags[RUN], flags[LAST_DT] = settled, run, dt_ns
    return code


@njit
def dt_key(dt_ns: int, quantum: int, quantum_from: int) -> int:
    """dt_ns to the nearest ``quantum`` ns from ``quantum_from`` on (see base.dt_key)."""
    if dt_ns < quantum_from:
        return dt_ns
    return (dt_ns + quantum // 2) // quantum * quantum


@njit
def kalman_run(  # noqa: C901, PLR0912, PLR0917 - a numba kernel takes its arrays by position
        k0: int, stamps: Ints, clean: NDArray[np.bool_], Y: Array, U: Array,
               clock: Ints, quantum: Ints, dts: Ints, n_slots: int, Ad: Array, Bd: Array,
               Qd: Array, G_ss: Array, P_ss: Array, S_ss: Array, design: Ints, R: Array,
               P_reset: Array, options: Ints, limits: Array, x: Array, P: Array,
               flags: Ints, runs: Ints, work: tuple[Array, Array, Array, NDArray[np.bool_],
                                                   NDArray[np.bool_], Ints, Ints, Array],
               rows: Ints, states: Array, innovations: Array, counts: Ints, outliers: Ints
               ) -> tuple[int, int]:
    """Step the filter over messages k0, k0 + 1, ... of a stream while each is plain.

    A plain message is ``clean`` (the caller's reader took it as it is) and comes
    0 < dt <= timeout after the last used one; each is stepped by :func:`kalman_step` as
    ``Kalman.update`` steps it. ``clock`` is [last used stamp, the estimator's stamp,
    timeout] (ns), updated; ``quantum`` [DT_QUANTUM_NS, DT_QUANTUM_FROM_NS]. Message k's
    estimate goes to row ``counts[0]`` of ``states`` and its innovation to ``innovations``
    (its index to ``rows``); ``counts``
    is [rows written, used, outlier samples, outlier runs] and ``outliers`` the
    rejections per joint. Returns (k, why) at the first message it cannot take
    (:data:`NOT_CLEAN`, :data:`TIME_EVENT`, :data:`NEED_DT` or a step's negative code),
    nothing changed for it; (len(stamps), DONE) at the end.
    """
    x_new, P_new, nu, rejected, reinitialized, flags_new, runs_new, S = work[:8]
    scratch = np.empty((3, x.shape[1], x.shape[1]))
    slot = -1
    for k in range(k0, stamps.shape[0]):
        if not clean[k]:
            return k, NOT_CLEAN
        dt = stamps[k] - clock[0]
        if dt <= 0 or dt > clock[2]:
            return k, TIME_EVENT
        key = dt_key(stamps[k] - clock[1], quantum[0], quantum[1])
        if slot < 0 or dts[slot] != key:
            slot = -1
            for s in range(n_slots):
                if dts[s] == key:
                    slot = s
                    break
            if slot < 0:
                return k, NEED_DT
        code = kalman_step(slot, key, Ad, Bd, Qd, G_ss, P_ss, S_ss, design, R, P_reset,
                           options, limits, x, P, flags, runs, Y[k], True, U[k], x_new,
                           P_new, nu, rejected, reinitialized, flags_new, runs_new, S,
                           scratch)
        if code < 0:
            return k, code
        j = counts[0]
        rows[j] = k
        _copy2(x, states[j])
        for i in range(nu.shape[0]):
            innovations[j, i] = nu[i]
        counts[0] = j + 1
        clock[0] = stamps[k]
        clock[1] = stamps[k]
        if code & REINITIALIZED:
            counts[3] += 1
        if code & REJECTED:
            counts[2] += 1
            for i in range(rejected.shape[0]):
                if rejected[i]:
                    outliers[i] += 1
        else:
            counts[1] += 1
    return stamps.shape[0], DONE


class DtTables:
    """The per-dt matrices the kernel steps with, one slot per dt (ns), grown as dts come.

    ``build(dt_ns)`` gives (Ad (N, n, n), Bd (N, n, 1), Qd (N, n, n)); ``solve(dt_ns)`` the
    DARE's (G (N, n, 1), P (N, n, n), S (N,)), or raises: the error is kept and the slot
    marked :data:`DESIGN_NONE`. Past ``limit`` slots (a stream of ever new dts) the tables
    start again empty: a slot is a pure function of its dt, so nothing but time is lost.
    """

    def __init__(self, N: int, n: int, build: Callable[[int], tuple[Array, ...]],
                 solve: Callable[[int], tuple[Array, ...]], *, capacity: int = 8,
                 limit: int = 4096) -> None:
        """Empty tables for N joints of n states."""
        self.N, self.n = N, n
        self._build, self._solve = build, solve
        self._limit = limit
        self.errors: dict[int, Exception] = {}
        self._allocate(capacity)

    def _allocate(self, capacity: int) -> None:
        N, n = self.N, self.n
        self.slots: dict[int, int] = {}
        self.dts = np.full(capacity, -1, dtype=np.int64)
        self.Ad = np.zeros((capacity, N, n, n))
        self.Bd = np.zeros((capacity, N, n))
        self.Qd = np.zeros((capacity, N, n, n))
        self.G = np.zeros((capacity, N, n))
        self.P = np.zeros((capacity, N, n, n))
        self.S = np.zeros((capacity, N))
        self.design = np.zeros(capacity, dtype=np.int64)
        self.errors.clear()

    def _grow(self) -> None:
        old = (self.dts, self.Ad, self.Bd, self.Qd, self.G, self.P, self.S, self.design)
        used = len(self.slots)
        if 2 * used > self._limit:
            self._allocate(len(self.dts))
            return
        slots = self.slots
        self._allocate(2 * len(old[0]))
        self.slots = slots
        for new, a in zip((self.dts, self.Ad, self.Bd, self.Qd, self.G, self.P, self.S,
                           self.design), old, strict=True):
            new[:used] = a[:used]

    @property
    def n_slots(self) -> int:
        """Slots in use (the first n_slots of every table)."""
        return len(self.slots)

    def slot(self, dt_ns: int) -> int:
        """The slot of dt_ns (ns), its matrices built on the first call."""
        found = self.slots.get(dt_ns)
        if found is not None:
            return found
        Ad, Bd, Qd = self._build(dt_ns)  # may raise: nothing is added then
        if len(self.slots) == len(self.dts):
            self._grow()
        k = len(self.slots)
        self.dts[k], self.Ad[k], self.Bd[k], self.Qd[k] = dt_ns, Ad, Bd[:, :, 0], Qd
        self.design[k] = DESIGN_UNKNOWN
        self.slots[dt_ns] = k
        return k

    def solve(self, k: int) -> None:
        """Solve slot k's DARE, or mark it :data:`DESIGN_NONE` with the error kept."""
        dt_ns = int(self.dts[k])
        try:
            G, P, S = self._solve(dt_ns)
        except (ValueError, ArithmeticError) as error:  # ModelError, LinAlgError
            self.design[k] = DESIGN_NONE
            self.errors[dt_ns] = error
            return
        self.G[k], self.P[k], self.S[k] = G[:, :, 0], P, S
        self.design[k] = DESIGN_OK

    def arrays(self) -> tuple[Array, Array, Array, Array, Array, Array, Ints]:
        """(Ad, Bd, Qd, G, P, S, design): the tables as the kernel takes them."""
        return self.Ad, self.Bd, self.Qd, self.G, self.P, self.S, self.design
