"""Fixed-interval smoothing: a forward Kalman pass, then the Rauch-Tung-Striebel backward pass.

The model is the Kalman filter's (:class:`~joint_observer.core.estimators.kalman.Kalman`),
``x[k] = Ad x[k-1] + Bd u[k] + w``, ``w ~ N(0, Qd(dt))``, ``y[k] = C x[k] + v``,
``v ~ N(0, R)``, ``C = [1, 0, ...]``, discretized at each step's dt by the filter's own
cache (Ad, Bd, Qd: :meth:`Kalman.matrices_at`; the joints of one model share it, see
:func:`discrete_tables`). Forward, the time-varying filter (Joseph
form), from ``x = [y, 0, ...]``, ``P = P0`` (the filter's reset covariance) at each
segment's first sample::

    x- = Ad x + Bd u          P- = Ad P Ad' + Qd
    S  = C P- C' + R          G  = P- C' S^-1
    x  = x- + G (y - C x-)    P  = (I - G C) P- (I - G C)' + G R G'

backward, from the segment's last sample (``xs = x``, ``Ps = P`` there)::

    J  = P[k] Ad' P-[k+1]^-1
    xs[k] = x[k] + J (xs[k+1] - x-[k+1])
    Ps[k] = P[k] + J (Ps[k+1] - P-[k+1]) J'

The joints are independent (a scalar reading each, block-diagonal model), so each joint
is smoothed alone by a compiled kernel (:mod:`.compiled`) that keeps the filtered x and P
of that one joint per step: the memory is T (n + n^2) floats beside the outputs.

A stream is split into segments, each filtered from its own start and smoothed alone, by
the observer's rules (:mod:`.pipeline`): a gap longer than the timeout starts one
(``gap``), and so does a jump back in time by more than the timeout that the next sample
confirms (``time_jump_backward``; the lone far-past sample is dropped, as is any stamp not
after the last one: ``stamp_not_increasing``). A row with a non-finite position is
dropped (``non_finite``).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from joint_observer.core.compiled import njit
from joint_observer.core.errors import ModelError
from joint_observer.core.estimators.base import dt_key
from joint_observer.core.estimators.kalman import Kalman
from joint_observer.core.estimators.kalman_step import (
    predict_covariance,
    predict_state,
    update,
)
from joint_observer.core.linear.design import steady_state_kalman
from joint_observer.core.linear.system import DiscreteModel, LinearModel
from joint_observer.core.state import VELOCITY

Array = NDArray[np.float64]

#: why a segment starts, by the code :func:`split_segments` gives it
SEGMENT_REASONS: tuple[str, ...] = ('start', 'gap', 'time_jump_backward')
#: why :func:`split_segments` drops a row, by its code (0: kept)
DROPPED_STAMP = 1


@njit
def split_segments(stamps: NDArray[np.int64], timeout_ns: int
                   ) -> tuple[NDArray[np.int8], NDArray[np.int8]]:
    """Per row (in log order): whether it is dropped, and the reason a segment starts there.

    Returns ``dropped`` (T,): 1 for a stamp not after the last kept one (0: kept), and
    ``start`` (T,): -1 where no segment starts, else the index in :data:`SEGMENT_REASONS`.
    The rules are the observer pipeline's (see the module docstring).
    """
    n = stamps.shape[0]
    dropped = np.zeros(n, dtype=np.int8)
    start = np.full(n, -1, dtype=np.int8)
    have_last, last = False, 0
    have_jump, jump = False, 0
    for k in range(n):
        s = stamps[k]
        if not have_last:
            start[k] = 0
        else:
            dt = s - last
            if dt > timeout_ns:
                start[k] = 1
            elif dt < -timeout_ns and have_jump and 0 < s - jump <= timeout_ns:
                start[k] = 2
            elif dt <= 0:
                have_jump, jump = dt < -timeout_ns, s
                dropped[k] = DROPPED_STAMP
                continue
        have_last, last, have_jump = True, s, False
    return dropped, start


@njit
def forward_pass(y: Array, u: Array, step: NDArray[np.int64], Ad: Array, Bd: Array,
                 Qd: Array, R: float, P0: Array) -> tuple[Array, Array]:
    """The time-varying Kalman filter of one joint: filtered x (T, n) and P (T, n, n).

    ``y`` (T,) rad, ``u`` (T,) N m; ``step[k]`` is the row of ``Ad`` (K, n, n), ``Bd``
    (K, n) and ``Qd`` (K, n, n) for the step that ends at sample k, or -1 where a segment
    starts (``x = [y, 0, ...]``, ``P = P0``); ``R`` rad^2. The step is the Kalman filter's
    own (:mod:`~joint_observer.core.estimators.kalman_step`, inlined: one compiled loop).
    """
    T, n = y.shape[0], P0.shape[0]
    X = np.empty((T, n))
    P = np.empty((T, n, n))
    AP, IGC, W = np.empty((n, n)), np.empty((n, n)), np.empty((n, n))
    G = np.empty(n)
    for k in range(T):
        a = step[k]
        if a < 0:
            X[k] = 0.0
            X[k, 0] = y[k]
            P[k] = P0
            continue
        x, Pk = X[k], P[k]
        predict_state(Ad[a], Bd[a], X[k - 1], u[k], x)  # x- = Ad x + Bd u
        predict_covariance(Ad[a], Qd[a], 1.0, P[k - 1], AP, Pk)  # P- = Ad P Ad' + Qd
        update(Pk, x, y[k] - x[0], Pk[0, 0] + R, R, True, G, IGC, W)
    return X, P


@njit
def backward_pass(X: Array, P: Array, u: Array, step: NDArray[np.int64], Ad: Array,  # noqa: C901, PLR0912 - one compiled loop (see forward_pass)
                  Bd: Array, Qd: Array) -> tuple[Array, Array]:
    """The RTS pass over :func:`forward_pass`'s X, P: smoothed x (T, n) and its std (T, n).

    Each segment (``step[k] < 0`` starts one) is smoothed from its own last sample back.
    """
    T, n = X.shape
    Xs = np.empty((T, n))
    std = np.empty((T, n))
    Ps = np.empty((n, n))  # the smoothed P of the sample after k, then of k
    xp, Pp, FP = np.empty(n), np.empty((n, n)), np.empty((n, n))
    Jt, L = np.empty((n, n)), np.zeros((n, n))
    for k in range(T - 1, -1, -1):
        a = step[k + 1] if k < T - 1 else -1
        if a < 0:  # a segment's last sample: smoothed = filtered
            Xs[k] = X[k]
            Ps[:, :] = P[k]
        else:
            for i in range(n):  # x-[k+1] = Ad x[k] + Bd u[k+1], FP = Ad P[k]
                s = Bd[a, i] * u[k + 1]
                for m in range(n):
                    s += Ad[a, i, m] * X[k, m]
                xp[i] = Xs[k + 1, i] - s  # xs[k+1] - x-[k+1]
                for j in range(n):
                    s = 0.0
                    for m in range(n):
                        s += Ad[a, i, m] * P[k, m, j]
                    FP[i, j] = s
            for i in range(n):  # P-[k+1] = Ad P Ad' + Qd, and its Cholesky factor L
                for j in range(n):
                    s = Qd[a, i, j]
                    for m in range(n):
                        s += FP[i, m] * Ad[a, j, m]
                    Pp[i, j] = s
                for j in range(i + 1):
                    s = Pp[i, j]
                    for m in range(j):
                        s -= L[i, m] * L[j, m]
                    L[i, j] = np.sqrt(s) if i == j else s / L[j, j]
            for c in range(n):  # J' = P-^-1 Ad P by L L' J' = FP
                for i in range(n):
                    s = FP[i, c]
                    for m in range(i):
                        s -= L[i, m] * Jt[m, c]
                    Jt[i, c] = s / L[i, i]
                for i in range(n - 1, -1, -1):
                    s = Jt[i, c]
                    for m in range(i + 1, n):
                        s -= L[m, i] * Jt[m, c]
                    Jt[i, c] = s / L[i, i]
            for i in range(n):  # xs = x + J (xs[k+1] - x-[k+1]); FP <- J (Ps[k+1] - P-[k+1])
                s = X[k, i]
                for m in range(n):
                    s += Jt[m, i] * xp[m]
                Xs[k, i] = s
                for j in range(n):
                    s = 0.0
                    for m in range(n):
                        s += Jt[m, i] * (Ps[m, j] - Pp[m, j])
                    FP[i, j] = s
            for i in range(n):  # Ps = P + J (Ps[k+1] - P-[k+1]) J'
                for j in range(n):
                    s = P[k, i, j]
                    for m in range(n):
                        s += FP[i, m] * Jt[m, j]
                    Ps[i, j] = s
        for i in range(n):
            std[k, i] = np.sqrt(max(Ps[i, i], 0.0))
    return Xs, std


@dataclass(frozen=True)
class Smoothed:
    """A stream smoothed: one row per kept sample, joints in the filter's order.

    ``rows`` are the kept samples' indices in the input; ``state``, ``std`` (T, N, n) the
    smoothed x and its standard deviation (rad, rad/s, rad/s^2...), ``filtered_velocity``
    (T, N) the forward filter's qdot (rad/s); ``segment`` (T,) the index of each row's
    segment, which starts at ``starts[i]`` (a row index) for ``reasons[i]``.
    """

    stamps: NDArray[np.int64]
    rows: NDArray[np.intp]
    state: Array
    std: Array
    filtered_velocity: Array
    segment: NDArray[np.intp]
    starts: NDArray[np.intp]
    reasons: tuple[str, ...]
    drops: Counter[str]

    @property
    def velocity(self) -> Array:
        """The smoothed qdot (T, N), rad/s."""
        return self.state[:, :, VELOCITY]


def discrete_tables(kalman: Kalman, stamps: NDArray[np.int64], starts: NDArray[np.bool_]
                    ) -> tuple[NDArray[np.int64], Array, Array, Array]:
    """Each step's row of the (Ad, Bd, Qd) tables at the distinct dts of ``stamps``.

    Returns ``step`` (T,) (-1 at a segment start), and ``Ad`` (K, N, n, n), ``Bd`` (K, N, n),
    ``Qd`` (K, N, n, n) from the filter's own discretization (:func:`_unit_noise`), K the
    distinct dts (rounded by :func:`~joint_observer.core.estimators.base.dt_key`).
    """
    dt = np.diff(stamps, prepend=stamps[:1])[~starts]  # > 0 within a segment
    raw, raw_index = np.unique(dt, return_inverse=True)  # few distinct dts, even jittered
    distinct, key_index = np.unique([dt_key(int(v)) for v in raw], return_inverse=True)
    index = key_index[raw_index]
    step = np.full(len(stamps), -1, dtype=np.int64)
    step[~starts] = index
    N, n = kalman.n_joints, kalman.n_states
    shared, scale = _unit_noise(kalman)
    Ad = np.empty((len(distinct), N, n, n))
    Bd = np.empty((len(distinct), N, n))
    Qd = np.empty((len(distinct), N, n, n))
    for i, dt_ns in enumerate(distinct):
        A_i, B_i, Q_i = shared.matrices_at(int(dt_ns))
        Ad[i], Bd[i], Qd[i] = A_i, B_i[:, :, 0], Q_i * scale[:, None, None]
    return step, Ad, Bd, Qd


def _unit_noise(kalman: Kalman) -> tuple[Kalman, Array]:
    """A filter of ``kalman``'s models with each joint's Q scaled to a largest entry of 1.

    Qd is linear in the continuous Q (Van Loan's integral), so ``scale[j] * Qd_unit`` is
    joint j's Qd; the joints of one model, whatever their q and R, then share a single
    discretization per dt (the filter computes one per group of identical joints).
    Returns (that filter, scale (N,)); ``kalman`` itself where a joint has no noise.
    """
    scale = np.abs(kalman.Q).max(axis=(1, 2))
    if np.any(scale <= 0):
        return kalman, np.ones(kalman.n_joints)
    models = [LinearModel(A=kalman.A[j], B=kalman.B[j], C=kalman.C[j])
              for j in range(kalman.n_joints)]
    shared = Kalman(models, kalman.Q / scale[:, None, None], 1.0, steady_state=False,
                    discretization=kalman.discretization)
    return shared, scale


def smooth(kalman: Kalman, stamps: ArrayLike, position: ArrayLike, effort: ArrayLike | None = None,
           *, timeout_ns: int, progress: Callable[[int, int], None] | None = None) -> Smoothed:
    """Smooth a stream (rows in log order): stamps (T,) ns, position (T, N) rad, effort N m.

    The model, noise and reset covariance are ``kalman``'s; ``timeout_ns`` splits the
    segments (see the module docstring). ``progress(done, total)`` is called per joint.
    """
    t = np.asarray(stamps, dtype=np.int64)
    N = kalman.n_joints
    Y = np.asarray(position, dtype=np.float64).reshape(len(t), N)
    U = None if effort is None else np.asarray(effort, np.float64).reshape(Y.shape)
    drops: Counter[str] = Counter()
    finite = np.isfinite(Y).all(axis=1)
    usable = finite if U is None else finite & np.isfinite(U).all(axis=1)
    drops['non_finite'] = int((~finite).sum())
    drops['non_finite_effort'] = int((finite & ~usable).sum())
    candidates = np.flatnonzero(usable)
    dropped, start = split_segments(t[candidates], int(timeout_ns))
    drops['stamp_not_increasing'] = int(dropped.sum())
    rows = candidates[dropped == 0]
    start = start[dropped == 0]
    del candidates, dropped, finite, usable  # (T,) each: not kept through the joints' passes
    drops = Counter({k: v for k, v in drops.items() if v})
    T, n = len(rows), kalman.n_states
    if T == 0:
        msg = 'nothing to smooth: no sample with a finite position of every joint'
        raise ModelError(msg)
    starts = start >= 0
    step, Ad, Bd, Qd = discrete_tables(kalman, t[rows], starts)
    # one joint's readings and inputs at a time (a copy of all of them is (T, N) each)
    zero = np.zeros(T)  # the input of a smoothing without effort
    out = [np.empty((T, N, n)) for _ in range(2)]
    filtered_velocity = np.empty((T, N))
    P0 = kalman.reset_covariance
    for j in range(N):
        A_j, B_j, Q_j = (np.ascontiguousarray(M[:, j]) for M in (Ad, Bd, Qd))
        y_j = np.ascontiguousarray(Y[rows, j])
        u_j = zero if U is None else np.ascontiguousarray(U[rows, j])
        X, P = forward_pass(y_j, u_j, step, A_j, B_j, Q_j, float(kalman.R[j]), P0[j])
        filtered_velocity[:, j] = X[:, VELOCITY]
        out[0][:, j], out[1][:, j] = backward_pass(X, P, u_j, step, A_j, B_j, Q_j)
        del X, P, y_j
        if progress is not None:
            progress(j + 1, N)
    first = np.flatnonzero(starts)
    return Smoothed(stamps=t[rows], rows=rows, state=out[0], std=out[1],
                    filtered_velocity=filtered_velocity, segment=np.cumsum(starts) - 1,
                    starts=first,
                    reasons=tuple(SEGMENT_REASONS[int(start[i])] for i in first), drops=drops)


def steady_state_smoothed(Ad: ArrayLike, Qd: ArrayLike, R: float) -> tuple[Array, Array]:
    """Steady-state filtered P and smoothed Ps (n, n) of a model at one dt (no input).

    P from the DARE (:func:`~joint_observer.core.linear.design.steady_state_kalman`); ``Ps``
    solves the RTS recursion's fixed point ``Ps = P + J (Ps - P-) J'``, the discrete
    Lyapunov equation ``Ps - J Ps J' = P - J P- J'`` with ``J = P Ad' P-^-1``.
    """
    A = np.asarray(Ad, dtype=np.float64)
    n = A.shape[0]
    C = np.eye(1, n)
    design = steady_state_kalman(DiscreteModel(A, np.zeros((n, 1)), C, 1.0), Qd, [[R]])
    P, Pp = design.P, design.P_pred
    J = np.linalg.solve(Pp, A @ P).T  # J = P Ad' P-^-1
    d = np.sqrt(np.diag(P))  # solved in units of the filter's std: q, qdot, ... scale apart
    Js = J * d[None, :] / d[:, None]  # D^-1 J D
    W = (P - J @ Pp @ J.T) / np.outer(d, d)
    Ps = scipy.linalg.solve_discrete_lyapunov(Js, W) * np.outer(d, d)
    return P, np.asarray(0.5 * (Ps + Ps.T), dtype=np.float64)
