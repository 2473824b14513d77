"""Joint state estimators: finite difference, Luenberger observer, Kalman filter.

One interface for all three, vectorized over N joints (each joint with its own model,
state ``x = [q, q', ...]`` in rad, rad/s):

- ``reset(x0=None, P0=None)``: forget the state; the next sample initializes it
  (``x = [y, 0, ...]``) unless ``x0`` (N, n) is given, which is then the state at the
  next sample's stamp.
- ``update(stamp, position, effort)`` -> :class:`Estimate` at ``stamp`` (int, ns) from the
  encoder ``position`` (N,) in rad and the ``effort`` (N,) in N m applied during the
  interval that ends at ``stamp``; ``position=None`` predicts only.
- ``batch(stamps, positions, efforts)`` -> :class:`BatchEstimate` for whole arrays.

dt comes from the stamps; the discretization is recomputed only when dt changes and is
cached, keyed by the integer dt in ns rounded to whole microseconds (:func:`dt_key`, from
64 us on): a real driver's stamps, jittered by tens of microseconds, make a few dozen
distinct dts instead of a new one, and an expm, per message. Stamps on a grid of whole
microseconds (every bag in bags/) are not changed by it.
"""

from __future__ import annotations

import contextlib
import math
from collections import OrderedDict
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from joint_observer.core.design import ackermann, steady_state_kalman
from joint_observer.core.errors import ModelError
from joint_observer.core.model import (
    DISCRETIZATIONS,
    DiscreteModel,
    Discretization,
    LinearModel,
    as_matrix,
    discretize_process_noise,
    require_observable,
)
from joint_observer.core.units import NS_PER_S

Array = NDArray[np.float64]
#: steps in a row at one dt before the steady-state Kalman filter checks whether its
#: propagated P is back at that dt's steady state (a jittered stream never solves a DARE)
SETTLE_STEPS = 8
#: how close (relative to its largest entry) P must be to the DARE's to take it again
SETTLE_RTOL = 1e-6
#: how far a Luenberger observer may amplify its error under switching dts (see the class)
GROWTH_LIMIT = 100.0
#: the resolution (ns) of the dt the model is discretized at, and the dt from which it applies
DT_QUANTUM_NS = 1_000
DT_QUANTUM_FROM_NS = 64_000


def dt_key(dt_ns: int) -> int:
    """The dt (ns) the estimators discretize at: dt_ns to the nearest DT_QUANTUM_NS.

    1_000_137 -> 1_000_000. The prediction then spans a dt off by at most 0.5 us, which
    acts like an encoder error of 0.5 us times the joint's speed (5 urad at 10 rad/s,
    below one count of a 20-bit encoder). Below DT_QUANTUM_FROM_NS (15.6 kHz and faster)
    dt is exact: 0.5 us would be a large part of it.
    """
    if dt_ns < DT_QUANTUM_FROM_NS:
        return dt_ns
    return (dt_ns + DT_QUANTUM_NS // 2) // DT_QUANTUM_NS * DT_QUANTUM_NS


class EstimatorError(ModelError):
    """An estimator was fed a sample it cannot use: bad shape, non-finite, stamp not increasing."""


@dataclass(frozen=True)
class Estimate:
    """Estimate at one stamp, for N joints.

    Attributes:
        stamp: time of the measurement (ns).
        state: x_hat (N, n); column 0 is position (rad), column 1 velocity (rad/s).
        effort: the input used for the prediction (N,), N m.
        covariance: P (N, n, n) where the estimator has one, else None.
        innovation: y - C x_pred (N,), rad, where the estimator has one, else None.

    """

    stamp: int
    state: Array
    effort: Array
    covariance: Array | None = None
    innovation: Array | None = None

    @property
    def position(self) -> Array:
        """q_hat (N,), rad."""
        return self.state[:, 0]

    @property
    def velocity(self) -> Array:
        """qdot_hat (N,), rad/s."""
        return self.state[:, 1]


@dataclass(frozen=True)
class BatchEstimate:
    """Estimates for T stamps and N joints: ``state`` (T, N, n), ``innovation`` (T, N) or None."""

    stamps: NDArray[np.int64]
    state: Array
    innovation: Array | None = None

    @property
    def position(self) -> Array:
        """q_hat (T, N), rad."""
        return self.state[:, :, 0]

    @property
    def velocity(self) -> Array:
        """qdot_hat (T, N), rad/s."""
        return self.state[:, :, 1]


def stack_models(models: Sequence[LinearModel]) -> tuple[Array, Array, Array]:
    """Stack N single-input, single-output joint models into (N, n, n), (N, n, 1), (N, 1, n)."""
    if not models:
        msg = 'an estimator needs at least one joint model; found none'
        raise ModelError(msg)
    n = models[0].n_states
    for i, m in enumerate(models):
        if (m.n_states, m.n_inputs, m.n_outputs) != (n, 1, 1):
            msg = (f'joint {i}: expected a model with {n} states, 1 input and 1 output; '
                   f'found {m.n_states}, {m.n_inputs}, {m.n_outputs}')
            raise ModelError(msg)
    if n < 2:
        msg = f'a joint model needs states [position, velocity, ...]; found n = {n}'
        raise ModelError(msg)
    encoder = np.eye(1, n)
    for i, m in enumerate(models):
        if not np.array_equal(m.C, encoder):
            msg = (f'joint {i}: the encoder measures position, so C must be '
                   f'{encoder.tolist()}; found {m.C.tolist()}')
            raise ModelError(msg)
    return (np.stack([m.A for m in models]), np.stack([m.B for m in models]),
            np.stack([m.C for m in models]))


def _mv(M: Array, v: Array) -> Array:
    """Batched matrix-vector product: (N, a, b) @ (N, b) -> (N, a)."""
    product: Array = np.einsum('nab,nb->na', M, v)
    return product


class _DtCache:
    """LRU cache of per-dt matrices, keyed by the integer dt in ns."""

    def __init__(self, build: Callable[[float], tuple[Array, ...]], size: int = 32) -> None:
        self._build = build
        self._size = size
        self._items: OrderedDict[int, tuple[Array, ...]] = OrderedDict()

    def get(self, dt_ns: int) -> tuple[Array, ...]:
        item = self._items.get(dt_ns)
        if item is None:
            item = self._build(dt_ns / NS_PER_S)
            self._items[dt_ns] = item
            if len(self._items) > self._size:
                self._items.popitem(last=False)
        else:
            self._items.move_to_end(dt_ns)
        return item

    def clear(self) -> None:
        self._items.clear()


def _expm_blocks(top: Array, dt: float) -> Array:
    """Return expm([[top], [0]] dt) for a batch of (N, n, n + k) top blocks: (N, n + k, n + k)."""
    N, n, width = top.shape
    block = np.zeros((N, width, width))
    block[:, :n, :] = top
    return np.asarray(scipy.linalg.expm(block * dt))


def _distinct_joints(arrays: Sequence[Array]) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Group the joints whose arrays are all equal, to the bit.

    Returns the first joint of each group and, for every joint, its group: a per-joint
    result ``r`` computed for the first joints only expands to all by ``r[inverse]``.
    """
    groups: dict[bytes, int] = {}
    first: list[int] = []
    inverse = np.empty(len(arrays[0]), dtype=np.intp)
    for i in range(len(inverse)):
        key = b''.join(np.ascontiguousarray(a[i]).tobytes() for a in arrays)
        group = groups.setdefault(key, len(first))
        if group == len(first):
            first.append(i)
        inverse[i] = group
    return np.array(first, dtype=np.intp), inverse


class Estimator:
    """Base of the estimators: state bookkeeping, stamps, input checks, batch loop."""

    name: ClassVar[str] = 'estimator'
    has_covariance: ClassVar[bool] = False
    has_innovation: ClassVar[bool] = True

    def __init__(self, models: Sequence[LinearModel], *, discretization: Discretization = 'zoh',
                 cache_size: int = 256) -> None:
        """Build for ``models`` (one per joint) discretized by ``'zoh'`` or ``'euler'``."""
        if discretization not in DISCRETIZATIONS:
            msg = f'discretization must be one of {DISCRETIZATIONS}; found {discretization!r}'
            raise ModelError(msg)
        self.A, self.B, self.C = stack_models(models)
        self.n_joints, self.n_states = self.A.shape[0], self.A.shape[1]
        self.discretization: Discretization = discretization
        # joints with the same matrices share their discretization: computed once per group
        self._unique, self._inverse = _distinct_joints(self._joint_definition())
        self._cache = _DtCache(self._discretization_in_use, cache_size)
        self.reset()

    # -- state ---------------------------------------------------------------------------
    def reset(self, x0: ArrayLike | None = None, P0: ArrayLike | None = None) -> None:
        """Forget the state; ``x0`` (N, n), if given, is the state at the next sample."""
        self._x0 = None if x0 is None else as_matrix(x0, 'x0', (self.n_joints, self.n_states))
        self._P0 = None if P0 is None else self._check_P0(P0)
        self.x: Array | None = None
        self.stamp: int | None = None
        self._last_position: Array | None = None

    @property
    def initialized(self) -> bool:
        """True once a sample has set the state."""
        return self.x is not None

    def _check_P0(self, P0: ArrayLike) -> Array:
        P = np.array(P0, dtype=np.float64)
        if P.shape == (self.n_states, self.n_states):
            P = np.broadcast_to(P, (self.n_joints, self.n_states, self.n_states)).copy()
        if P.shape != (self.n_joints, self.n_states, self.n_states) or not np.all(np.isfinite(P)):
            msg = (f'P0 must be finite with shape ({self.n_states}, {self.n_states}) or '
                   f'({self.n_joints}, {self.n_states}, {self.n_states}); found {P.shape}')
            raise EstimatorError(msg)
        return P

    def _vector(self, value: ArrayLike | None, name: str) -> Array:
        if value is None:
            return np.zeros(self.n_joints)
        v = np.asarray(value, dtype=np.float64)
        if v.shape != (self.n_joints,):
            msg = f'{name}: expected {self.n_joints} values; found shape {v.shape}'
            raise EstimatorError(msg)
        if not np.isfinite(v).all():  # the method: a third of np.all's cost on a few values
            msg = f'{name} must be finite; found {v.tolist()}'
            raise EstimatorError(msg)
        return v

    def _initial_state(self, position: Array) -> Array:
        if self._x0 is not None:
            return self._x0.copy()
        x = np.zeros((self.n_joints, self.n_states))
        x[:, 0] = position
        return x

    # -- the step ------------------------------------------------------------------------
    def update(self, stamp: int, position: ArrayLike | None, effort: ArrayLike | None = None
               ) -> Estimate:
        """Return the estimate at ``stamp`` (ns) from ``position`` (rad) and ``effort`` (N m)."""
        u = self._vector(effort, 'effort')
        y = None if position is None else self._vector(position, 'position')
        stamp = int(stamp)
        if self.x is None:
            if y is None:
                msg = 'the first sample after a reset needs a position to initialize from'
                raise EstimatorError(msg)
            self.stamp = stamp
            return self._initialize(stamp, y, u)
        assert self.stamp is not None  # noqa: S101 - invariant: x and stamp are set together
        dt_ns = stamp - self.stamp
        if dt_ns <= 0:
            msg = f'stamp must increase: last {self.stamp} ns, found {stamp} ns'
            raise EstimatorError(msg)
        self.stamp = stamp
        return self._step(stamp, self._dt_key(dt_ns), y, u)

    @staticmethod
    def _dt_key(dt_ns: int) -> int:
        """The dt (ns) to discretize at for a step of dt_ns (see :func:`dt_key`)."""
        return dt_key(dt_ns)

    def _initialize(self, stamp: int, y: Array, u: Array) -> Estimate:
        self.x = self._initial_state(y)
        self._last_position = y
        return Estimate(stamp, self.x.copy(), u)

    def _step(self, stamp: int, dt_ns: int, y: Array | None, u: Array) -> Estimate:
        raise NotImplementedError

    def _discretization_in_use(self, dt: float) -> tuple[Array, ...]:
        """The matrices the estimator steps with at dt (s): ``_discretize``, checked."""
        return self._discretize(dt)

    def _discretize(self, dt: float) -> tuple[Array, ...]:
        """Return (Ad, Bd) for dt (s), batched over joints."""
        if self.discretization == 'euler':
            Ad = np.eye(self.n_states)[None] + dt * self.A
            return Ad, dt * self.B
        top = np.concatenate([self.A, self.B], axis=2)
        E = _expm_blocks(top[self._unique], dt)[self._inverse]  # expm is per matrix
        n = self.n_states
        return E[:, :n, :n], E[:, :n, n:]

    def _joint_definition(self) -> list[Array]:
        """The per-joint arrays (leading axis N) that fix a joint's discretization."""
        return [self.A, self.B, self.C]

    def prepare(self, dts_ns: Iterable[int]) -> None:
        """Compute and cache the matrices for these dt (ns) now, ahead of the samples.

        A dt cache miss costs a discretization (expm, Van Loan, the DARE: a millisecond or
        more) inside one update; a dt refused here (an euler observer unstable at it, a
        DARE without a stabilizing solution) is skipped and refused when a sample brings it.
        """
        for dt_ns in dts_ns:  # ModelError, EstimatorError and LinAlgError are ValueErrors
            with contextlib.suppress(ValueError, ArithmeticError):
                self._cache.get(self._dt_key(int(dt_ns)))

    def discrete_models(self, dt: float) -> list[DiscreteModel]:
        """The per-joint discrete models at period dt (s), as the estimator uses them."""
        Ad, Bd = self._discretize(dt)[:2]
        return [DiscreteModel(Ad[i], Bd[i], self.C[i], dt) for i in range(self.n_joints)]

    # -- whole arrays ----------------------------------------------------------------------
    def batch(self, stamps: ArrayLike, positions: ArrayLike, efforts: ArrayLike | None = None
              ) -> BatchEstimate:
        """Run ``update`` over T samples: stamps (T,) ns, positions and efforts (T, N).

        Continues from the current state; constant-dt streams of the linear time-invariant
        estimators take a vectorized path that agrees with the step-by-step form to 1e-12.
        """
        t = np.asarray(stamps, dtype=np.int64)
        Y = np.asarray(positions, dtype=np.float64).reshape(len(t), self.n_joints)
        U = (np.zeros_like(Y) if efforts is None
             else np.asarray(efforts, dtype=np.float64).reshape(Y.shape))
        states = np.empty((len(t), self.n_joints, self.n_states))
        innovations = np.full(Y.shape, np.nan) if self.has_innovation else None
        start = 0
        if len(t) and self.x is None:  # the first sample initializes, step by step
            self._store(0, self.update(int(t[0]), Y[0], U[0]), states, innovations)
            start = 1
        fixed = self._fixed_dt(t, start) if self._batch_fast_path else None
        if fixed is not None and np.all(np.isfinite(Y[start:])) and np.all(np.isfinite(U[start:])):
            x, innovation = self._batch_fixed(self._dt_key(fixed), Y[start:], U[start:])
            states[start:] = x
            if innovations is not None and innovation is not None:
                innovations[start:] = innovation
            self.stamp = int(t[-1])
            return BatchEstimate(t, states, innovations)
        for k in range(start, len(t)):
            self._store(k, self.update(int(t[k]), Y[k], U[k]), states, innovations)
        return BatchEstimate(t, states, innovations)

    @staticmethod
    def _store(k: int, est: Estimate, states: Array, innovations: Array | None) -> None:
        states[k] = est.state
        if innovations is not None and est.innovation is not None:
            innovations[k] = est.innovation

    def _fixed_dt(self, t: NDArray[np.int64], start: int) -> int | None:
        """The dt (ns) if every step from the current stamp through t[start:] has it, else None."""
        if start >= len(t) or self.stamp is None:
            return None
        steps = np.diff(np.concatenate([[self.stamp], t[start:]]))
        return int(steps[0]) if steps[0] > 0 and np.all(steps == steps[0]) else None

    @property
    def time_invariant(self) -> bool:
        """True if, at a fixed dt, the estimate is a fixed linear recursion (batch fast path)."""
        return False

    @property
    def _batch_fast_path(self) -> bool:
        """Whether batch hands a fixed-dt stream to ``_batch_fixed``."""
        return self.time_invariant

    def _batch_fixed(self, dt_ns: int, Y: Array, U: Array) -> tuple[Array, Array | None]:
        """States (T, N, n) and innovations for T samples at a fixed dt, from the current state."""
        raise NotImplementedError


def lti_scan(M: Array, N: Array, Z: Array, x0: Array, block: int = 32) -> Array:
    """Run ``x[k] = M x[k-1] + N z[k]`` for k = 1..T from ``x[0] = x0``; returns (T, n).

    Blocked: within a block of S samples ``x[i] = M^i x_start + sum_{j<=i} M^(i-j) b[j]``,
    the sums stepped for all blocks at once; the block starts obey the same kind of
    recursion (``x_start[k+1] = M^S x_start[k] + c[k]``) and are scanned the same way. The
    sums have at most S terms, so the result agrees with the step-by-step loop to rounding,
    whatever the pole locations, repeated ones included. See :func:`lti_scan_joints`.
    """
    Z = np.asarray(Z, dtype=np.float64)
    inputs = [Z[:, c:c + 1] for c in range(Z.shape[1])]
    return lti_scan_joints(M[None], N[None], inputs, np.asarray(x0)[None], block)[:, 0]


def lti_scan_joints(M: Array, N: Array | None, inputs: Sequence[Array], x0: Array,
                    block: int = 32) -> Array:
    """:func:`lti_scan` for J systems at once: ``x_j[k] = M_j x_j[k-1] + N_j z_j[k]``.

    Args:
        M: (J, n, n).
        N: (J, n, m), or None for the identity (then m = n).
        inputs: the m input channels, each (T, J): ``z_j[k] = [c[k, j] for c in inputs]``.
        x0: (J, n), the states before the first sample.
        block: samples per block S.

    Returns:
        x (T, J, n) for k = 1..T.

    Only elementwise array operations, each over all T J samples of a block position
    (no matrix products of T-long arrays, so no BLAS threads: the speed does not depend
    on a contended thread pool).
    """
    J, n = M.shape[0], M.shape[1]
    T = inputs[0].shape[0] if inputs else 0
    if T == 0:
        return np.empty((0, J, n))
    S = max(1, min(block, T))
    nb = -(-T // S)
    channels = [_to_lanes(z, S, nb) for z in inputs]  # channel[i, j, k] = z[k S + i, j]
    X = np.empty((S, n, J, nb))  # X[i, a, j, k]: state a of system j at sample k S + i
    for a in range(n):  # b = N z
        if N is None:
            X[:, a] = channels[a]
        else:
            np.multiply(N[:, a, 0, None], channels[0], out=X[:, a])
            for c in range(1, len(channels)):
                X[:, a] += N[:, a, c, None] * channels[c]
    tmp = np.empty((J, nb))
    for i in range(1, S):  # within each block, from a zero start: c[i] = M c[i-1] + b[i]
        _add_product(M, X[i - 1], X[i], tmp)
    P = np.empty((S + 1, J, n, n))  # P[i] = M^i
    P[0] = np.eye(n)
    for i in range(1, S + 1):
        P[i] = M @ P[i - 1]
    starts = _block_starts(P[S], X[S - 1], x0, block)
    for i in range(S):  # x[k S + i] = M^(i+1) x_start[k] + c[k, i]
        _add_product(P[i + 1], starts, X[i], tmp)
    return _from_lanes(X, T)


def _add_product(M: Array, v: Array, out: Array, tmp: Array) -> None:
    """``out[:, j, k] += M_j v[:, j, k]`` for M (J, n, n), v and out (n, J, nb); tmp (J, nb)."""
    for a in range(M.shape[1]):
        for c in range(M.shape[2]):
            np.multiply(M[:, a, c, None], v[c], out=tmp)
            out[a] += tmp


def _block_starts(MS: Array, last: Array, x0: Array, block: int) -> Array:
    """States before each block, (n, J, nb): ``x_start[k+1] = M^S x_start[k] + last[:, :, k]``."""
    n, _, nb = last.shape
    starts = np.empty(last.shape)
    starts[:, :, 0] = np.asarray(x0, dtype=np.float64).T
    if nb > 4 * block:  # many blocks: scanned the same way, blocked
        rest = lti_scan_joints(MS, None, [last[a, :, :-1].T for a in range(n)], x0, block)
        starts[:, :, 1:] = rest.transpose(2, 1, 0)
    else:
        for k in range(1, nb):
            starts[:, :, k] = np.einsum('jac,cj->aj', MS, starts[:, :, k - 1]) + last[:, :, k - 1]
    return starts


_LANE_CHUNK = 128  # blocks per copy in the lane transposes: the chunk stays in cache


def _to_lanes(z: Array, S: int, nb: int) -> Array:
    """(T, J) as (S, J, nb) with ``out[i, j, k] = z[k S + i, j]``, zero past T."""
    T, J = z.shape
    padded = np.zeros((nb * S, J))
    padded[:T] = z
    blocks = padded.reshape(nb, S, J)
    out = np.empty((S, J, nb))
    for k in range(0, nb, _LANE_CHUNK):  # a transposing copy chunk by chunk: 5x one big one
        out[:, :, k:k + _LANE_CHUNK] = blocks[k:k + _LANE_CHUNK].transpose(1, 2, 0)
    return out


def _from_lanes(X: Array, T: int) -> Array:
    """(S, n, J, nb) lanes back to (T, J, n) in sample order (the inverse of _to_lanes)."""
    S, n, J, nb = X.shape
    out = np.empty((nb, S, J, n))
    for k in range(0, nb, _LANE_CHUNK):
        out[k:k + _LANE_CHUNK] = X[:, :, :, k:k + _LANE_CHUNK].transpose(3, 0, 2, 1)
    return out.reshape(nb * S, J, n)[:T]


class FiniteDifference(Estimator):
    """The naive baseline: ``q_hat = y[k]``, ``qdot_hat = (y[k] - y[k-1]) / dt``.

    Its velocity noise has variance ``2 sigma^2 / dt^2`` (lesson section 2, Problem 3).
    """

    name: ClassVar[str] = 'finite_difference'
    has_innovation: ClassVar[bool] = False
    time_invariant: ClassVar[bool] = True

    def prepare(self, dts_ns: Iterable[int]) -> None:
        """Nothing to prepare: finite differences need no matrices."""

    @staticmethod
    def _dt_key(dt_ns: int) -> int:
        """The exact dt: a difference quotient discretizes nothing."""
        return dt_ns

    def _initialize(self, stamp: int, y: Array, u: Array) -> Estimate:
        self._position_stamp = stamp  # when _last_position was read (ns)
        return super()._initialize(stamp, y, u)

    def _batch_fixed(self, dt_ns: int, Y: Array, U: Array) -> tuple[Array, Array | None]:  # noqa: ARG002 - the interface's; a difference takes no input
        assert self._last_position is not None  # noqa: S101
        assert self.stamp is not None  # noqa: S101
        x = np.zeros((Y.shape[0], self.n_joints, self.n_states))
        x[:, :, 0] = Y
        dt = np.full((Y.shape[0], 1), dt_ns / NS_PER_S)
        dt[0] = (self.stamp + dt_ns - self._position_stamp) / NS_PER_S  # since the last reading
        x[:, :, 1] = np.diff(np.vstack([self._last_position, Y]), axis=0) / dt
        self.x, self._last_position = x[-1].copy(), Y[-1].copy()
        self._position_stamp = self.stamp + Y.shape[0] * dt_ns
        return x, None

    def _step(self, stamp: int, dt_ns: int, y: Array | None, u: Array) -> Estimate:
        if self.x is None or self._last_position is None:  # update() initializes both first
            msg = 'finite difference stepped before its first sample'
            raise RuntimeError(msg)
        if y is None:  # no measurement: hold the velocity, extrapolate the position
            self.x = self.x.copy()
            self.x[:, 0] += self.x[:, 1] * (dt_ns / NS_PER_S)
            return Estimate(stamp, self.x.copy(), u)
        x = np.zeros((self.n_joints, self.n_states))
        x[:, 0] = y
        # over the time since the last reading, not the last step (predict-only ones between)
        x[:, 1] = (y - self._last_position) / ((stamp - self._position_stamp) / NS_PER_S)
        self.x, self._last_position, self._position_stamp = x, y, stamp
        return Estimate(stamp, x.copy(), u)


class Luenberger(Estimator):
    """Luenberger observer ``x_hat' = A x_hat + B u + L (y - C x_hat)`` (lesson section 5).

    In discrete time, as the lesson's mini-lab runs it (the predictor form)::

        x_hat[k] = Ad x_hat[k-1] + Bd u + Ld (y[k-1] - C x_hat[k-1])
                 = F x_hat[k-1] + Gu u + Gy y[k-1],     F = Ad - Ld C, Gu = Bd, Gy = Ld

        euler (the lesson): Ad = I + dt A, Bd = dt B, Ld = dt L, so F = I + dt (A - L C)
        zoh: Ad, Bd exact, and Ld placed so that eig(Ad - Ld C) = exp(eig(A - L C) dt)

    so the error obeys ``e[k] = F e[k-1]`` exactly for the discretized plant: the zoh
    observer is unbiased at any dt and keeps the continuous design's error dynamics.
    The estimate at a stamp uses the measurements before it; the innovation is
    ``y[k] - C x_hat[k]``.

    Every F is stable, but a sequence of different ones need not be: with fast poles F is
    far from normal (|F(50 ms)| ~ 17 for repeated poles at -200), and dts alternating
    between 1 ms and 50 ms grow the error 1.14x a step. So the observer keeps the product
    M of the F since a reference step, which bounds the error: ``|e[k]| <= |M| |e[ref]|``.
    M restarts (the reference moves to now) whenever ``|M| <= 1``, and a step that would
    take ``|M|`` beyond :data:`GROWTH_LIMIT` is refused with an :class:`EstimatorError`
    before the estimate grows: the error never exceeds GROWTH_LIMIT times the error at the
    last reset. At one dt F^k decays, so a regular stream, at any rate, never trips it.
    (Frobenius norms, which bound the 2-norm from above.)
    """

    name: ClassVar[str] = 'luenberger'
    time_invariant: ClassVar[bool] = True

    def __init__(self, models: Sequence[LinearModel], L: ArrayLike, *,
                 discretization: Discretization = 'zoh', cache_size: int = 256) -> None:
        """Build with the continuous observer gain ``L``, (n, 1) for all joints or (N, n, 1)."""
        A, _, C = stack_models(models)
        N, n = A.shape[0], A.shape[1]
        gain = np.array(L, dtype=np.float64)
        if gain.shape in ((n,), (n, 1)):
            gain = np.broadcast_to(gain.reshape(n, 1), (N, n, 1)).copy()
        if gain.shape != (N, n, 1) or not np.all(np.isfinite(gain)):
            msg = (f'Incompatible dimensions of observer gain L; expected ({n}, 1) or '
                   f'({N}, {n}, 1) but found {gain.shape}')
            raise ModelError(msg)
        for i in range(N):
            require_observable(A[i], C[i], f'joint {i}')
            poles = np.linalg.eigvals(A[i] - gain[i] @ C[i])
            if not np.all(poles.real < 0):
                msg = (f'joint {i}: observer gain L = {gain[i].ravel().tolist()} is unstable: '
                       f'eig(A - L C) = {np.round(poles, 6).tolist()} must have real parts < 0')
                raise ModelError(msg)
        self.L = gain
        self._eye = np.eye(A.shape[1])
        super().__init__(models, discretization=discretization, cache_size=cache_size)
        self._peaks = _DtCache(self._peak_at, cache_size)  # the largest |F^k| over k, per dt

    def reset(self, x0: ArrayLike | None = None, P0: ArrayLike | None = None) -> None:
        """Forget the state; the error bound restarts."""
        super().reset(x0, P0)
        self._growth = np.broadcast_to(self._eye, self.A.shape).copy()

    def _guard(self, F: Array, dt_ns: int) -> Array:
        """The growth product after a step with F, refused if it passes GROWTH_LIMIT."""
        M = F @ self._growth
        squared = np.einsum('nab,nab->n', M, M)  # |M|^2, Frobenius: one reduction
        if squared.max() > GROWTH_LIMIT ** 2:
            msg = (f'the {self.discretization} observer may have amplified its error '
                   f'{float(np.sqrt(squared.max())):.3g}x since its last reset under this '
                   f'sequence of dts (now {dt_ns / NS_PER_S:g} s); more than {GROWTH_LIMIT:g}x '
                   'is refused: its poles are too fast for this jitter')
            raise EstimatorError(msg)
        return self._restarted(M, squared)

    def _restarted(self, M: Array, squared: Array) -> Array:
        """M with I for each joint whose |M|^2 (``squared``) is <= 1: its reference is now."""
        if squared.min() <= 1.0:  # the error is no larger than at the reference
            M[squared <= 1.0] = self._eye
        return M

    def _peak_at(self, dt: float) -> tuple[Array]:
        """Max over k of |F(dt)^k|, up to where it falls to 1 (inf if it does not)."""
        F = self._cache.get(round(dt * NS_PER_S))[0]
        power, peak = F, 1.0
        for _ in range(10_000):
            norm = float(np.sqrt(np.einsum('nab,nab->n', power, power)).max())
            if norm <= 1.0:
                break
            peak = max(peak, norm)
            power = F @ power
        else:
            peak = math.inf
        return (np.array(peak),)

    def _discretize(self, dt: float) -> tuple[Array, ...]:
        """Return (F, Gu, Gy) for dt (s)."""
        if self.discretization == 'euler':
            Fo = self.A - self.L @ self.C  # A - L C
            return np.eye(self.n_states)[None] + dt * Fo, dt * self.B, dt * self.L
        Ad, Bd = super()._discretize(dt)
        # det(z I - (Ad - Ld C)) = det(z I - expm((A - L C) dt)), by Ackermann on the dual
        target = scipy.linalg.expm(((self.A - self.L @ self.C) * dt)[self._unique])
        Ld = np.stack([ackermann(Ad[i].T, self.C[i].T, np.poly(target[k])).T
                       for k, i in enumerate(self._unique)])[self._inverse]
        return Ad - Ld @ self.C, Bd, Ld

    def _joint_definition(self) -> list[Array]:
        return [*super()._joint_definition(), self.L]

    def _discretization_in_use(self, dt: float) -> tuple[Array, ...]:
        """(F, Gu, Gy) at dt (s), refusing a dt at which the error would grow (euler only)."""
        F, Gu, Gy = self._discretize(dt)
        radius = np.max(np.abs(np.linalg.eigvals(F)), axis=1)
        if not np.all(radius < 1.0):
            msg = (f'the {self.discretization} observer is unstable at dt = {dt:g} s: spectral '
                   f'radius {float(radius.max()):.6f} >= 1 (zoh is stable at any dt)')
            raise EstimatorError(msg)
        return F, Gu, Gy

    def _batch_fixed(self, dt_ns: int, Y: Array, U: Array) -> tuple[Array, Array | None]:
        if self.x is None or self._last_position is None:  # batch() initializes both first
            msg = 'Luenberger batch before its first sample'
            raise RuntimeError(msg)
        F, Gu, Gy = self._cache.get(dt_ns)
        fresh = np.array_equal(self._growth, np.broadcast_to(self._eye, F.shape))
        if not fresh or self._peaks.get(dt_ns)[0] > GROWTH_LIMIT:  # the guard needs every step
            return self._batch_stepped(dt_ns, Y, U)
        power = np.linalg.matrix_power(F, len(Y))  # the growth after the run, from I
        self._growth = self._restarted(power, np.einsum('nab,nab->n', power, power))
        held = np.vstack([self._last_position, Y[:-1]])  # y[k-1]
        # x[k] = F x[k-1] + [Gu Gy] [u; y[k-1]], all joints at once
        X = lti_scan_joints(F, np.concatenate([Gu, Gy], axis=2), [U, held], self.x)
        self.x, self._last_position = X[-1].copy(), Y[-1].copy()
        return X, Y - X[:, :, 0]

    def _batch_stepped(self, dt_ns: int, Y: Array, U: Array) -> tuple[Array, Array]:
        assert self.stamp is not None  # noqa: S101 - batch() initializes first
        X = np.empty((len(Y), self.n_joints, self.n_states))
        innovation = np.empty(Y.shape)
        for k in range(len(Y)):
            est = self._step(self.stamp + (k + 1) * dt_ns, dt_ns, Y[k], U[k])
            X[k], innovation[k] = est.state, est.innovation
        return X, innovation

    def error_matrix(self, dt: float) -> Array:
        """F (N, n, n) at period dt (s): the discrete error dynamics ``e[k] = F e[k-1]``."""
        return self._discretize(dt)[0]

    def _step(self, stamp: int, dt_ns: int, y: Array | None, u: Array) -> Estimate:
        if self.x is None or self._last_position is None:  # update() initializes both first
            msg = 'Luenberger stepped before its first sample'
            raise RuntimeError(msg)
        F, Gu, Gy = self._cache.get(dt_ns)
        self._growth = self._guard(F, dt_ns)
        # x_hat[k] = F x_hat[k-1] + Gu u + Gy y[k-1]
        x = _mv(F, self.x) + Gu[:, :, 0] * u[:, None] + Gy[:, :, 0] * self._last_position[:, None]
        innovation = None
        if y is None:  # no new measurement: keep the last one held
            pass
        else:
            innovation = y - x[:, 0]  # y - C x_hat with C = [1, 0, ...]
            self._last_position = y
        self.x = x
        return Estimate(stamp, x.copy(), u, None, innovation)


class Kalman(Estimator):
    """Kalman filter of ``x[k] = Ad x[k-1] + Bd u + w``, ``y[k] = C x[k] + v``.

    ``w ~ N(0, Qd(dt))`` from the continuous process noise Q (Van Loan), ``v ~ N(0, R)``::

        x- = Ad x + Bd u                  P- = Ad P Ad' + Qd
        S  = C P- C' + R                  G  = P- C' S^-1
        x  = x- + G (y - C x-)            P  = (I - G C) P- (I - G C)' + G R G'   (Joseph)

    ``steady_state=True`` is the fixed-gain filter, the optimum after the transient: while
    samples come at one dt it uses the DARE's steady-state gain and covariance at that dt
    (from the first step after a reset on). A step at another dt, or a predict-only one,
    leaves the steady state: P is then propagated exactly from the steady-state P, as the
    time-varying filter does, until a run of :data:`SETTLE_STEPS` steps at one dt brings it
    back within :data:`SETTLE_RTOL` of that dt's steady state. Switching between the
    fixed gains of different dts can be unstable (the error grew 1.26x a step with one
    predict-only step in three), and the propagated covariance cannot: the Kalman filter is
    stable for any sequence of dts; with a real driver's jittered stamps, no DARE is solved
    per new dt either. ``steady_state=False`` always propagates P.
    """

    name: ClassVar[str] = 'kalman'
    has_covariance: ClassVar[bool] = True

    def __init__(self, models: Sequence[LinearModel], Q: ArrayLike, R: ArrayLike, *,
                 steady_state: bool = True, initial_velocity_std: float = 1.0,
                 discretization: Discretization = 'zoh', cache_size: int = 256) -> None:
        """Build with continuous Q ((n, n) or (N, n, n)) and R (rad^2, scalar or (N,))."""
        A, _, _ = stack_models(models)
        N, n = A.shape[0], A.shape[1]
        Qc = np.array(Q, dtype=np.float64)
        if Qc.shape == (n, n):
            Qc = np.broadcast_to(Qc, (N, n, n)).copy()
        if Qc.shape != (N, n, n) or not np.all(np.isfinite(Qc)):
            msg = (f'Incompatible dimensions of Q; expected ({n}, {n}) or ({N}, {n}, {n}) '
                   f'but found {Qc.shape}')
            raise ModelError(msg)
        if np.any(np.linalg.eigvalsh(0.5 * (Qc + np.swapaxes(Qc, 1, 2))) < -1e-12):
            msg = f'Q must be positive semi-definite; found {Qc.tolist()}'
            raise ModelError(msg)
        Rv = np.broadcast_to(np.asarray(R, dtype=np.float64), (N,)).copy()
        if not np.all(np.isfinite(Rv)) or np.any(Rv <= 0):
            msg = f'R (encoder noise variance, rad^2) must be finite and > 0; found {Rv.tolist()}'
            raise ModelError(msg)
        if not np.isfinite(initial_velocity_std) or initial_velocity_std <= 0:
            msg = ('initial_velocity_std must be finite and > 0 (rad/s); '
                   f'found {initial_velocity_std!r}')
            raise ModelError(msg)
        self.Q, self.R = Qc, Rv
        self.steady_state = steady_state
        # the DARE's (gain, P) per dt, solved only at a dt the filter settles at
        self._designs = _DtCache(self._design_at, cache_size)
        self._identity = np.eye(n)[None]  # built once: np.eye costs as much as the update
        self.initial_velocity_std = float(initial_velocity_std)
        super().__init__(models, discretization=discretization, cache_size=cache_size)

    def reset(self, x0: ArrayLike | None = None, P0: ArrayLike | None = None) -> None:
        """Forget the state and covariance."""
        super().reset(x0, P0)
        self.P: Array | None = None
        self._settled: int | None = None  # the dt (ns) whose steady state P is at
        self._run = 0  # steps in a row at the dt of the last one
        self._last_dt: int | None = None

    def _discretize(self, dt: float) -> tuple[Array, ...]:
        """Return (Ad, Bd, Qd) for dt (s)."""
        Ad, Bd = super()._discretize(dt)
        Qd = np.stack([discretize_process_noise(self.A[i], self.Q[i], dt)
                       for i in self._unique])[self._inverse]
        return Ad, Bd, Qd

    def _discretization_in_use(self, dt: float) -> tuple[Array, ...]:
        """(Ad, Bd, Qd) at dt (s), refusing a euler model unstable at dt for a stable joint."""
        Ad, Bd, Qd = self._discretize(dt)
        if self.discretization == 'euler':
            _check_euler_limit(self.A[self._unique], dt)
        return Ad, Bd, Qd

    def _design_at(self, dt: float) -> tuple[Array, Array]:
        """The DARE's gain (N, n, 1) and filtered P (N, n, n) at dt (s)."""
        Ad, Bd, Qd = self._cache.get(round(dt * NS_PER_S))
        return self._steady_state(Ad, Bd, Qd, dt)

    def prepare(self, dts_ns: Iterable[int]) -> None:
        """Cache the matrices, and for the steady-state filter the DARE, for these dt (ns)."""
        dts = [self._dt_key(int(dt_ns)) for dt_ns in dts_ns]
        super().prepare(dts)
        if self.steady_state:
            for dt_ns in dts:
                with contextlib.suppress(ValueError, ArithmeticError):
                    self._designs.get(dt_ns)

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

    @property
    def time_invariant(self) -> bool:
        """Only the steady-state filter: the time-varying one propagates P each step."""
        return self.steady_state

    @property
    def _batch_fast_path(self) -> bool:
        """Both filters: the time-varying one becomes a fixed recursion (see _batch_converging)."""
        return True

    def _batch_fixed(self, dt_ns: int, Y: Array, U: Array) -> tuple[Array, Array | None]:
        if self.x is None or self.P is None:  # batch() initializes both first
            msg = 'Kalman batch before its first sample'
            raise RuntimeError(msg)
        if self.steady_state and self._settled is None and self._last_dt is None:
            self._settled = dt_ns  # the first step after a reset: steady state at once
        if self.steady_state and self._settled == dt_ns:
            return self._scan_steady_state(dt_ns, Y, U)
        return self._batch_converging(dt_ns, Y, U)

    def _scan_steady_state(self, dt_ns: int, Y: Array, U: Array) -> tuple[Array, Array]:
        Ad, Bd = self._cache.get(dt_ns)[:2]
        G, P = self._designs.get(dt_ns)
        X, innovation = self._scan_fixed_gain(Ad, Bd, G, Y, U)
        self.P = P.copy()
        self._last_dt, self._run = dt_ns, self._run + len(Y)
        return X, innovation

    def _scan_fixed_gain(self, Ad: Array, Bd: Array, G: Array, Y: Array, U: Array
                         ) -> tuple[Array, Array]:
        """States and innovations of the filter with the fixed gain G (N, n, 1), from self.x."""
        assert self.x is not None  # noqa: S101 - the callers check
        I_GC = np.eye(self.n_states)[None] - G @ self.C
        # x[k] = (I - G C) Ad x[k-1] + (I - G C) Bd u[k] + G y[k], all joints at once
        X = lti_scan_joints(I_GC @ Ad, np.concatenate([I_GC @ Bd, G], axis=2), [U, Y], self.x)
        # innovation y[k] - C x-[k], with C x-[k] = Ad[0, :] x[k-1] + Bd[0] u[k]
        predicted = np.empty_like(Y)
        predicted[0] = np.einsum('jc,jc->j', Ad[:, 0], self.x)
        predicted[1:] = Ad[:, 0, 0] * X[:-1, :, 0]
        for c in range(1, self.n_states):
            predicted[1:] += Ad[:, 0, c] * X[:-1, :, c]
        predicted += Bd[:, 0, 0] * U
        self.x = X[-1].copy()
        return X, Y - predicted

    def _batch_converging(self, dt_ns: int, Y: Array, U: Array) -> tuple[Array, Array]:
        """P propagated at a fixed dt: stepped until it settles, then the rest scanned.

        At a fixed dt the floating-point Riccati recursion reaches a fixed point exactly
        (P[k] == P[k-1] to the bit; after 48 to 44000 steps for the joints tried), after
        which every step uses the very same gain: the rest is the fixed-gain filter,
        scanned. The steady-state filter settles earlier, at its DARE solution (see the
        class). If P does not settle within the samples, they are all stepped.
        """
        T = Y.shape[0]
        X = np.empty((T, self.n_joints, self.n_states))
        innovation = np.empty(Y.shape)
        k, settled = 0, False
        while k < T and not settled:
            before = self.P
            est = self._step(0, dt_ns, Y[k], U[k])  # the stamp only labels the Estimate
            X[k], innovation[k] = est.state, est.innovation
            k += 1
            settled = (self._settled == dt_ns if self.steady_state else
                       self.P is not None and before is not None
                       and np.array_equal(self.P, before))
        if k < T and self.steady_state:
            X[k:], innovation[k:] = self._scan_steady_state(dt_ns, Y[k:], U[k:])
        elif k < T and self.P is not None:
            Ad, Bd, Qd = self._cache.get(dt_ns)[:3]
            P_pred = Ad @ self.P @ Ad.swapaxes(1, 2) + Qd  # the gain as _step computes it
            PCt = P_pred[:, :, 0]
            G = (PCt / (PCt[:, 0] + self.R)[:, None])[:, :, None]
            X[k:], innovation[k:] = self._scan_fixed_gain(Ad, Bd, G, Y[k:], U[k:])
        return X, innovation

    def _initialize(self, stamp: int, y: Array, u: Array) -> Estimate:
        est = super()._initialize(stamp, y, u)
        if self._P0 is not None:
            self.P = self._P0.copy()
        else:
            self.P = np.zeros((self.n_joints, self.n_states, self.n_states))
            self.P[:, 0, 0] = self.R
            self.P[:, 1, 1] = self.initial_velocity_std ** 2
        return Estimate(stamp, est.state, u, self.P.copy(), np.zeros(self.n_joints))

    def _step(self, stamp: int, dt_ns: int, y: Array | None, u: Array) -> Estimate:
        if self.x is None or self.P is None:  # update() initializes both first
            msg = 'Kalman filter stepped before its first sample'
            raise RuntimeError(msg)
        Ad, Bd, Qd = self._cache.get(dt_ns)
        self._run = self._run + 1 if dt_ns == self._last_dt else 1
        first = self._last_dt is None
        self._last_dt = dt_ns
        x_pred = _mv(Ad, self.x) + Bd[:, :, 0] * u[:, None]  # x- = Ad x + Bd u
        if self.steady_state and y is not None and (first or self._settled == dt_ns):
            G3, P = self._designs.get(dt_ns)
            self._settled = dt_ns
            innovation = y - x_pred[:, 0]  # y - C x- with C = [1, 0, ...]
            self.x, self.P = x_pred + G3[:, :, 0] * innovation[:, None], P
            return Estimate(stamp, self.x.copy(), u, P.copy(), innovation)
        self._settled = None
        P_pred = Ad @ self.P @ Ad.swapaxes(1, 2) + Qd  # P- = Ad P Ad' + Qd
        if y is None:
            self.x, self.P = x_pred, P_pred
            return Estimate(stamp, x_pred.copy(), u, P_pred.copy(), None)
        innovation = y - x_pred[:, 0]  # y - C x- with C = [1, 0, ...]
        PCt = P_pred[:, :, 0]  # P- C'
        S = PCt[:, 0] + self.R  # S = C P- C' + R
        G = PCt / S[:, None]  # G = P- C' S^-1
        I_GC = self._identity - G[:, :, None] * self.C  # I - G C
        GRGt = (G[:, :, None] * G[:, None, :]) * self.R[:, None, None]
        P = I_GC @ P_pred @ I_GC.swapaxes(1, 2) + GRGt  # Joseph form
        x = x_pred + G * innovation[:, None]  # x = x- + G (y - C x-)
        self.x, self.P = x, P
        if self.steady_state and self._run >= SETTLE_STEPS:
            self._settle(dt_ns)
        return Estimate(stamp, x.copy(), u, self.P.copy(), innovation)

    def _settle(self, dt_ns: int) -> None:
        """Return to the steady state at dt_ns if P is within SETTLE_RTOL of it."""
        assert self.P is not None  # noqa: S101 - the caller has just set it
        try:
            P_ss = self._designs.get(dt_ns)[1]
        except (ValueError, ArithmeticError):  # no stabilizing DARE at this dt: stay exact
            return
        scale = np.abs(P_ss).max(axis=(1, 2))
        if np.all(np.abs(self.P - P_ss).max(axis=(1, 2)) <= SETTLE_RTOL * scale):
            self.P, self._settled = P_ss, dt_ns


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
