"""The Kalman filter's step as one compiled kernel: the node's per-message path and replay's.

:func:`kalman_run` is the whole measurement step of
:class:`~joint_observer.core.estimators.kalman.Kalman` (prediction, the steady state or
the exact Joseph update, the outlier gate, the return to the steady state) as plain loops
over float64 arrays, compiled by numba where it is installed
(:mod:`joint_observer.core.compiled`), in a loop over a stream's messages. The observer
node runs it over one message per call through ``Kalman.update``; replay runs it over a
whole stream (:meth:`~joint_observer.core.stream.pipeline.ObserverPipeline.process_arrays`): the
very same code, so a replay's floats are the node's to the bit, whatever the stream's
length. Every sum runs in one fixed order (no BLAS, no reassociation, no fused
multiply-add), the same compiled or interpreted and on any CPU. The arithmetic of a
joint's step is :mod:`.kalman_step`'s, inlined (the smoother's forward pass and the
identification's scan take the same); the loop, the tables and the rules around it are
here (a compiled call with some thirty arrays would cost more than the step).

It reads and writes these arrays, owned by the filter:

- the per-dt tables (:class:`DtTables`): slot k holds dt ``dts[k]`` (ns), Ad, Bd, Qd at it
  and, once solved, the DARE's gain G, covariance P and innovation variance S;
- the state: x (N, n), P (N, n, n), ``flags`` (int64: the dt whose steady state P is at,
  steps in a row at the last dt, the last dt) and the gate's runs of rejections (N,);
- work arrays, where a step is computed before it is committed.

The run stops, the message not taken, where it would need Python: a message the pipeline
must judge, a dt without a table slot that the kernel cannot build (tables full, a euler
model, a discretization that is not finite: :data:`NEED_DT`), a DARE not solved yet where P
could settle at it (:data:`NEED_DESIGN`). A new dt of a zero-order hold is built in the
kernel, in a free slot (:func:`_build_slot`, :mod:`~joint_observer.core.linear.compiled_zoh`:
the Python build's floats to the bit), so a driver's jittered stamps cost no Python. A step
whose result is not finite stops it too, left in the work arrays, not committed
(:data:`NON_FINITE`). After a reset (flags all -1) P starts at the
filter's P0 and every step is exact until P has converged to a dt's steady state (within
the settle rtol after the settle steps at that dt): only then is the steady-state gain
taken. A dt whose DARE has no stabilizing solution is stepped exactly for ever.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple, cast

import numpy as np
from numpy.typing import NDArray

from joint_observer.core.compiled import njit
from joint_observer.core.estimators.base import dt_key
from joint_observer.core.estimators.gate import REINITIALIZED, REJECTED, judge_joints
from joint_observer.core.estimators.kalman_step import (
    correct_state,
    predict_covariance,
    predict_state,
    update,
)
from joint_observer.core.linear.compiled_zoh import process_noise_into, zoh_into

Array = NDArray[np.float64]
Ints = NDArray[np.int64]
Bools = NDArray[np.bool_]

#: why :func:`kalman_run` stopped
DONE = 0
NEED_DESIGN = -1  # the DARE at this dt is not solved yet
DESIGN_FAILED = -2  # no table slot can be built for this dt (Kalman's, not the kernel's)
NON_FINITE = -3  # the step's result is not finite (left in the work arrays)
NOT_CLEAN = -10  # the message is not one the run takes (the pipeline's reader decides)
TIME_EVENT = -11  # a gap, a step back in time: the pipeline decides
NEED_DT = -12  # no table slot for this dt yet, and none built by the kernel

#: the DARE of a slot: not tried, solved, failed (no stabilizing solution)
DESIGN_UNKNOWN = 0
DESIGN_OK = 1
DESIGN_NONE = 2

#: flags[]: the steady state's dt (-1: none), steps at the last dt, the last dt (-1: none,
#: the first step after a reset)
SETTLED, RUN, LAST_DT = 0, 1, 2
N_FLAGS = 3


class Options(NamedTuple):
    """The filter's ``options`` of :func:`kalman_run` by name; the kernel takes :meth:`array`."""

    steady: bool  # the steady-state gain once P has settled at a dt
    gate_on: bool  # the outlier gate judges every reading
    run_limit: int  # rejections in a row after which the gate re-initializes a joint
    settle_steps: int  # steps in a row at one dt before P is compared with its steady state
    adapt: bool  # q adapted from the innovations
    hold: bool  # held samples (exact repeats) predicted only

    def array(self) -> Ints:
        """options[] (int64), entry i the field i (:data:`STEADY`, ...)."""
        return np.array(self, dtype=np.int64)


#: options[]: the index of each field of :class:`Options`, in its order
N_OPTIONS = len(Options._fields)
STEADY, GATE_ON, RUN_LIMIT, SETTLE_STEPS_AT, ADAPT, HOLD = range(N_OPTIONS)


class Limits(NamedTuple):
    """The filter's ``limits`` of :func:`kalman_run` by name; the kernel takes :meth:`array`."""

    limit2: float  # threshold^2 of the outlier gate
    settle_rtol: float  # how close P must be to a dt's steady state to take it
    alpha: float  # the adaptation's: the window's weight 1 / window
    nis_high: float  # the windowed NIS above which q is raised
    nis_low: float  # and below which it is lowered
    scale_up: float  # the factor of one change up
    scale_down: float  # and of one change down
    scale_min: float  # the lowest scale of q
    scale_max: float  # and the highest

    def array(self) -> Array:
        """limits[] (float64), entry i the field i (:data:`LIMIT2`, ...)."""
        return np.array(self, dtype=np.float64)


#: limits[]: the index of each field of :class:`Limits`, in its order
N_LIMITS = len(Limits._fields)
LIMIT2, SETTLE_RTOL_AT, ALPHA, NIS_HIGH, NIS_LOW, SCALE_UP, SCALE_DOWN, SCALE_MIN, SCALE_MAX = (
    range(N_LIMITS))
#: ``work`` as :func:`kalman_run` takes it: the arrays of :class:`Work`, in its order
WorkTuple = tuple[Array, Array, Array, Bools, Bools, Ints, Ints, Array, Array]


class Work(NamedTuple):
    """The filter's work arrays, where :func:`kalman_run` computes a step before committing it.

    The kernel takes them as a plain tuple (:meth:`arrays`): numba types a named tuple
    argument more slowly, on every call.
    """

    x_new: Array  # (N, n) the step's state
    P_new: Array  # (N, n, n) its covariance
    innovation: Array  # (N,) y - C x-, rad
    rejected: Bools  # (N,) the joints whose reading the gate rejected
    reinitialized: Bools  # (N,) the joints the gate re-initialized
    flags_new: Ints  # (N_FLAGS,)
    runs_new: Ints  # (N,) the gate's runs of rejections
    S: Array  # (N,) the innovation variance, rad^2
    scratch: Array  # (3, n, n)

    @classmethod
    def allocate(cls, N: int, n: int) -> Work:
        """The work arrays of a filter of N joints of n states."""
        return cls(np.empty((N, n)), np.empty((N, n, n)), np.zeros(N),
                   np.zeros(N, dtype=np.bool_), np.zeros(N, dtype=np.bool_),
                   np.empty(N_FLAGS, dtype=np.int64), np.zeros(N, dtype=np.int64),
                   np.empty(N), np.empty((3, n, n)))

    def arrays(self) -> WorkTuple:
        """The arrays as the plain tuple :func:`kalman_run` takes."""
        return cast('WorkTuple', tuple(self))


#: counts[]: rows written, samples used, outlier samples, outlier runs (re-initializations),
#: messages with a held sample (a joint's reading an exact repeat: predicted only)
ROWS, USED, OUTLIER_SAMPLES, OUTLIER_RUNS, HELD_MESSAGES = 0, 1, 2, 3, 4
N_COUNTS = 5
#: mode[i, :] (float64, per joint): the scale of q (1 without adaptation), the windowed
#: normalized innovation squared, the last reading (NaN: none), held samples so far
Q_SCALE, NIS_MEAN, LAST_Y, HELD = 0, 1, 2, 3
N_MODE = 4


@njit(inline='always')
def finite_state(x: Array, P: Array) -> bool:
    """Whether every entry of x (N, n) and P (N, n, n) is finite."""
    for i in range(x.shape[0]):
        for r in range(x.shape[1]):
            if not np.isfinite(x[i, r]):
                return False
            for c in range(x.shape[1]):
                if not np.isfinite(P[i, r, c]):
                    return False
    return True


@njit(inline='always')
def _adapt(nu: Array, S: Array, held: NDArray[np.bool_], reinitialized: NDArray[np.bool_],
           limits: Array, gate_on: bool, mode: Array) -> None:
    """Move each joint's scale of q by its windowed NIS (see :func:`kalman_run`).

    A reading beyond the gate counts as the gate's threshold^2 (a glitch raises q by a
    bounded amount; a real manoeuvre, rejected sample after sample, raises it until its
    innovations are inside the gate again). A held or re-initialized joint is left as it is.
    """
    alpha = limits[ALPHA]
    for i in range(nu.shape[0]):
        if held[i]:
            continue
        if reinitialized[i]:
            mode[i, Q_SCALE], mode[i, NIS_MEAN] = 1.0, 1.0
            continue
        e = nu[i] * nu[i] / S[i]
        if gate_on and e > limits[LIMIT2]:
            e = limits[LIMIT2]
        m = mode[i, NIS_MEAN] + alpha * (e - mode[i, NIS_MEAN])
        mode[i, NIS_MEAN] = m
        scale = mode[i, Q_SCALE]
        if m > limits[NIS_HIGH]:
            scale = min(scale * limits[SCALE_UP], limits[SCALE_MAX])
        elif m < limits[NIS_LOW]:
            scale = max(scale / limits[SCALE_DOWN], limits[SCALE_MIN])
        mode[i, Q_SCALE] = scale


@njit(inline='always')
def _build_slot(k: int, key: int, Ad: Array, Bd: Array, Qd: Array, design: Ints,
                model: Array, group: Ints) -> bool:
    """Fill slot k's Ad, Bd, Qd at dt ``key`` (ns) as :class:`DtTables` builds them in Python.

    ``model`` (N, n, 2n + 1) holds each joint's [A | B | Q] and ``group[i]`` the first joint
    whose matrices joint i shares (computed once per group, copied), -1 everywhere when the
    tables are not built here (a euler model, whose dt may be refused: Python's). False,
    slot k left free, where the Python build raises (:mod:`.compiled_zoh`).
    """
    N = group.shape[0]
    if N == 0 or group[0] < 0:
        return False
    n = Ad.shape[2]
    dt = key / 1_000_000_000  # the Python build's dt_ns / NS_PER_S: one rounding
    for i in range(N):
        g = group[i]
        if g == i:
            A = model[i, :, :n]
            if not zoh_into(A, model[i, :, n], dt, Ad[k, i], Bd[k, i]):
                return False
            if not process_noise_into(A, model[i, :, n + 1:], dt, Qd[k, i]):
                return False
        else:
            Ad[k, i] = Ad[k, g]
            Bd[k, i] = Bd[k, g]
            Qd[k, i] = Qd[k, g]
    design[k] = DESIGN_UNKNOWN
    return True


@njit(inline='always')
def write_row(k: int, x: Array, U: Array, rows: Ints, states: Array, efforts: Array,
              counts: Ints) -> int:
    """Message k's estimate x (N, n) and its effort U[k] into output row counts[ROWS]; the row.

    The caller counts the row (counts[ROWS] + 1) once the rest of it is written.
    """
    j = counts[ROWS]
    rows[j] = k
    for i in range(x.shape[0]):
        for r in range(x.shape[1]):
            states[j, i, r] = x[i, r]
        efforts[j, i] = U[k, i]
    return int(j)


@njit(inline='always')
def find_slot(dts: Ints, n_slots: int, key: int) -> tuple[int, int]:
    """(the slot of dt ``key``, -1 if none; the first free slot, -1 if none) in ``dts``.

    The slots in use come first, then the free ones (dt -1): the search stops at the first.
    """
    for s in range(n_slots):
        if dts[s] == key:
            return s, -1
        if dts[s] < 0:
            return -1, s
    return -1, -1


@njit(inline='always')
def message_key(k: int, stamps: Ints, clean: NDArray[np.bool_], clock: Ints) -> int:
    """Message k's dt key (ns, :func:`.base.dt_key`), or why a compiled run stops at it.

    ``clock`` is [last used stamp, the estimator's stamp, timeout] (ns). NOT_CLEAN: the
    caller's reader did not take the message as it is; TIME_EVENT: 0 < dt <= timeout does
    not hold from the last used stamp (or the message is not after the estimator's stamp).
    A key is positive, a stop code negative.
    """
    if not clean[k]:
        return NOT_CLEAN
    dt = stamps[k] - clock[0]
    key = dt_key(stamps[k] - clock[1])
    if dt <= 0 or dt > clock[2] or key <= 0:  # (key <= 0: the estimator's stamp is ahead)
        return TIME_EVENT
    return key


@njit
def kalman_run(  # noqa: C901, PLR0912, PLR0915, PLR0917 - the arrays, by position
        k0: int, stamps: Ints, clean: NDArray[np.bool_], has_y: NDArray[np.bool_], Y: Array,
        U: Array, clock: Ints, dts: Ints, n_slots: int, Ad: Array,
        Bd: Array, Qd: Array, G_ss: Array, P_ss: Array, S_ss: Array, design: Ints,
        model: Array, group: Ints, R: Array, P_reset: Array, options: Ints, limits: Array,
        x: Array, P: Array, flags: Ints, runs: Ints, work: WorkTuple,
        rows: Ints, states: Array, efforts: Array, innovations: Array, counts: Ints,
        outliers: Ints, mode: Array) -> tuple[int, int]:
    """Step the filter over messages k0, k0 + 1, ... of a stream while each can be stepped.

    Such a message is ``clean`` (the caller's reader took it as it is) and comes
    0 < dt <= timeout after the last used one; each is one step of the filter, by the
    equations and the steady-state rule of ``Kalman``'s docstring, with reading Y[k]
    (predicted only where not ``has_y[k]``) and effort U[k]. ``clock`` is [last used
    stamp, the estimator's stamp, timeout] (ns), updated, dt rounded by :func:`.base.dt_key`;
    ``work`` the arrays of :class:`Work`. Message k's estimate goes to row ``counts[ROWS]`` of
    ``states``, the effort it used to ``efforts`` and its innovation to ``innovations``
    (unless that has no rows), its index to ``rows``; ``counts`` also counts the samples
    used, the outlier samples and runs, and ``outliers`` the rejections per joint.

    ``mode`` (N, :data:`N_MODE`) is the state of the two options of the default filter
    (docs/TUNING.md): with ``options[ADAPT]`` each joint's Qd is scaled by its
    ``mode[i, Q_SCALE]``, multiplied by :data:`SCALE_UP` when the windowed normalized
    innovation squared ``mode[i, NIS_MEAN]`` is above :data:`NIS_HIGH`, divided by
    :data:`SCALE_DOWN` below :data:`NIS_LOW`, within [SCALE_MIN, SCALE_MAX] (every step
    exact: no steady state);
    with ``options[HOLD]`` a reading equal to the joint's last one (``mode[i, LAST_Y]``) is
    a held sample, predicted only (``G = 0``, no innovation), counted in ``mode[i, HELD]``
    and ``counts[HELD_MESSAGES]``. Both only add arithmetic in a fixed order (+ - * /).
    Returns (k, why) at the first message it does not take, nothing changed by it;
    (len(stamps), DONE) at the end.
    """
    x_new, P_new, nu, rejected, reinitialized, flags_new, runs_new, S, scratch = work
    N, n = x.shape[0], x.shape[1]
    steady = options[STEADY] != 0
    gate_on = options[GATE_ON] != 0
    limit2, run_limit = limits[LIMIT2], options[RUN_LIMIT]
    adapt, hold = options[ADAPT] != 0, options[HOLD] != 0
    held = rejected.copy()  # the joints whose reading is a held sample (this step)
    AP, IGC, T_work, gain = scratch[0], scratch[0], scratch[1], scratch[2, 0]
    slot = -1
    for k in range(k0, stamps.shape[0]):
        key = message_key(k, stamps, clean, clock)
        if key < 0:
            return k, key
        if slot < 0 or dts[slot] != key:
            slot, free = find_slot(dts, n_slots, key)
            if slot < 0 and free >= 0 and _build_slot(free, key, Ad, Bd, Qd, design,
                                                      model, group):
                dts[free] = key
                slot = free
            if slot < 0:
                return k, NEED_DT
        # -- the step at slot (dt = key) -----------------------------------------------
        hy = has_y[k]
        settled, run, last_dt = flags[SETTLED], flags[RUN], flags[LAST_DT]
        run_new = run + 1 if key == last_dt else 1
        # after a reset P starts at P0 (settled -1) and is propagated until it is back at
        # the steady state: a gain taken at once would assume a converged estimate
        settling = run_new >= options[SETTLE_STEPS_AT]
        if steady and design[slot] == DESIGN_UNKNOWN and settling:
            return k, NEED_DESIGN
        for i in range(N):  # x- = Ad x + Bd u
            predict_state(Ad[slot, i], Bd[slot, i], x[i], U[k, i], x_new[i])
            runs_new[i] = runs[i]
            rejected[i] = False
            reinitialized[i] = False
            if hy:
                nu[i] = Y[k, i] - x_new[i, 0]  # y - C x- with C = [1, 0, ...]
        any_held = False
        for i in range(N):  # an exact repeat of the last reading: no new information
            held[i] = hold and hy and Y[k, i] == mode[i, LAST_Y]
            if held[i]:
                nu[i] = 0.0  # not judged by the gate, not fused
                any_held = True
        verdict = -1  # not judged
        steady_step = steady and hy and settled == key and not adapt and not any_held
        if steady_step and gate_on:
            verdict = judge_joints(nu, S_ss[slot], limit2, run_limit, runs, runs_new, rejected,
                             reinitialized)
        if steady_step and verdict <= 0:  # the steady state's gain and covariance
            finite = True
            for i in range(N):
                correct_state(x_new[i], G_ss[slot, i], nu[i])
                for r in range(n):
                    finite = finite and np.isfinite(x_new[i, r])
            flags_new[SETTLED], flags_new[RUN], flags_new[LAST_DT] = key, run_new, key
            if not finite:
                P_new[:] = P_ss[slot]
                return k, NON_FINITE
            for i in range(N):  # P is the DARE's already: the filter is at it
                for r in range(n):
                    x[i, r] = x_new[i, r]
                if gate_on:
                    runs[i] = runs_new[i]
            code = 0
        else:
            for i in range(N):  # the exact step: P- = Ad P Ad' + Qd (times q's scale)
                predict_covariance(Ad[slot, i], Qd[slot, i],
                                   mode[i, Q_SCALE] if adapt else 1.0, P[i], AP, P_new[i])
            settled_new = -1
            code = 0
            if hy:
                for i in range(N):  # S = C P- C' + R
                    S[i] = P_new[i, 0, 0] + R[i]
                if verdict < 0 and gate_on:
                    verdict = judge_joints(nu, S, limit2, run_limit, runs, runs_new, rejected,
                                     reinitialized)
                    for i in range(N):  # a held sample is no reading: the run goes on
                        if held[i]:
                            runs_new[i] = runs[i]
                code = max(verdict, 0)
                for i in range(N):  # G = 0 for a rejected or held joint; Joseph form
                    update(P_new[i], x_new[i], nu[i], S[i], R[i], not (rejected[i] or held[i]),
                           gain, IGC, T_work)
                    if reinitialized[i]:  # x = [y, 0, ...], P = P0, as at a reset
                        for r in range(n):
                            x_new[i, r] = Y[k, i] if r == 0 else 0.0
                            for c in range(n):
                                P_new[i, r, c] = P_reset[i, r, c]
                if steady and settling and design[slot] == DESIGN_OK:
                    close = True  # back at the steady state: within rtol of the DARE's P
                    for i in range(N):
                        scale, worst = 0.0, 0.0
                        for r in range(n):
                            for c in range(n):
                                scale = max(scale, abs(P_ss[slot, i, r, c]))
                                worst = max(worst, abs(P_new[i, r, c] - P_ss[slot, i, r, c]))
                        if not worst <= limits[SETTLE_RTOL_AT] * scale:
                            close = False
                    if close:
                        settled_new = key
                        P_new[:] = P_ss[slot]
            flags_new[SETTLED], flags_new[RUN], flags_new[LAST_DT] = settled_new, run_new, key
            if not finite_state(x_new, P_new):
                return k, NON_FINITE
            x[:] = x_new
            P[:] = P_new
            runs[:] = runs_new
            if adapt and hy:
                _adapt(nu, S, held, reinitialized, limits, gate_on, mode)
        flags[SETTLED], flags[RUN], flags[LAST_DT] = flags_new[0], flags_new[1], flags_new[2]
        # -- the outputs -----------------------------------------------------------------
        j = write_row(k, x, U, rows, states, efforts, counts)
        if innovations.shape[0]:
            for i in range(N):
                innovations[j, i] = nu[i] if hy and not held[i] else np.nan
        if hy:
            for i in range(N):
                mode[i, LAST_Y] = Y[k, i]
                if held[i]:
                    mode[i, HELD] += 1.0
            if any_held:
                counts[HELD_MESSAGES] += 1
        counts[ROWS] = j + 1
        clock[0] = stamps[k]
        clock[1] = stamps[k]
        if code & REINITIALIZED:
            counts[OUTLIER_RUNS] += 1
        if code & REJECTED:
            counts[OUTLIER_SAMPLES] += 1
            for i in range(N):
                if rejected[i]:
                    outliers[i] += 1
        else:
            counts[USED] += 1
    return stamps.shape[0], DONE


class DtTables:
    """The per-dt matrices the kernel steps with, one slot per dt (ns), grown as dts come.

    ``build(dt_ns)`` gives (Ad (N, n, n), Bd (N, n, 1), Qd (N, n, n)); ``solve(dt_ns)`` the
    DARE's (G (N, n, 1), P (N, n, n), S (N,)), or raises: the error is kept and the slot
    marked :data:`DESIGN_NONE`. Past ``limit`` slots (a stream of ever new dts) the tables
    start again empty: a slot is a pure function of its dt, so nothing but time is lost.
    The limit is small (256) because every step searches the slots in use in order: with
    4096, a driver's jittered stamps (a new dt every message or two) made a 7-joint update
    2x dearer (43-57 against 24-27 us, ``Kalman.update`` in a /tmp script); a new dt costs
    ~2 us to build in the kernel, so starting again costs little.

    With :meth:`compile_builds` (a zero-order hold, whose build ``exact.zoh`` and Van Loan
    are) the kernel fills a free slot itself for a new dt (:func:`_build_slot`, the same
    floats); the slots it filled are taken into :attr:`slots` when Python next looks.
    """

    def __init__(self, N: int, n: int, build: Callable[[int], tuple[Array, ...]],
                 solve: Callable[[int], tuple[Array, ...]], *, capacity: int = 8,
                 limit: int = 256) -> None:
        """Empty tables for N joints of n states."""
        self.N, self.n = N, n
        self._build, self._solve = build, solve
        self._limit = limit
        self.errors: dict[int, Exception] = {}
        #: each joint's [A | B | Q] and the first joint of its group (-1: not built here)
        self.model = np.zeros((N, n, 2 * n + 1))
        self.group = np.full(N, -1, dtype=np.int64)
        self._allocate(capacity)

    def compile_builds(self, A: Array, B: Array, Q: Array, group: NDArray[np.intp]) -> None:
        """Let the kernel build a new dt's slot: A (N, n, n), B (N, n), Q (N, n, n) continuous.

        ``group[i]``: the first joint with joint i's matrices. Only for a build that is the
        zero-order hold of A, B and Van Loan's Qd of A, Q at ``dt_ns / NS_PER_S``.
        """
        n = self.n
        self.model[:, :, :n], self.model[:, :, n], self.model[:, :, n + 1:] = A, B, Q
        self.group[:] = group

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
        #: counts the allocations: the arrays a caller holds are stale once it changes
        self.version = getattr(self, 'version', -1) + 1

    def _absorb(self) -> None:
        """Take the slots the kernel filled (after those Python knows, in order) into slots."""
        k = len(self.slots)
        while k < len(self.dts) and self.dts[k] >= 0:
            self.slots[int(self.dts[k])] = k
            k += 1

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
        self._absorb()
        return len(self.slots)

    def slot(self, dt_ns: int) -> int:
        """The slot of dt_ns (ns), its matrices built on the first call."""
        found = self.slots.get(dt_ns)
        if found is not None:
            return found
        self._absorb()
        found = self.slots.get(dt_ns)
        if found is not None:
            return found
        if len(self.slots) == len(self.dts):
            self._grow()
        k = len(self.slots)
        if _build_slot(k, dt_ns, self.Ad, self.Bd, self.Qd, self.design, self.model,
                       self.group):  # the kernel's build, where it builds: the same floats
            self.dts[k] = dt_ns
        else:
            Ad, Bd, Qd = self._build(dt_ns)  # may raise: nothing is added then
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

    def arrays(self) -> tuple[Ints, int, Array, Array, Array, Array, Array, Array, Ints,
                              Array, Ints]:
        """(dts, slots, Ad, Bd, Qd, G, P, S, design, model, group): as the kernel takes them.

        Every slot of the capacity is searched up to the first not in use (dt -1, which no
        dt is), which the kernel may fill (:meth:`compile_builds`).
        """
        return (self.dts, len(self.dts), self.Ad, self.Bd, self.Qd, self.G, self.P, self.S,
                self.design, self.model, self.group)
