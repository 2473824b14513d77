"""The estimators' common interface and machinery: stamps, dt cache, input checks, batch loop.

Every estimator is vectorized over N joints (each joint with its own model, state
``x = [q, qdot, ...]`` in rad, rad/s, laid out as :mod:`joint_observer.core.state` says):

- ``reset(x0=None, P0=None)``: forget the state; the next sample initializes it
  (``x = [y, 0, ...]``) unless ``x0`` (N, n) is given, which is then the state at the
  next sample's stamp.
- ``update(stamp, position, effort)`` -> :class:`Estimate` at ``stamp`` (int, ns) from the
  encoder ``position`` (N,) in rad and the ``effort`` (N,) in N m applied during the
  interval that ends at ``stamp``; ``position=None`` predicts only.
- ``batch(stamps, positions, efforts)`` -> :class:`BatchEstimate` for whole arrays.

dt comes from the stamps; the discretization is recomputed only when dt changes and is
cached, keyed by the integer dt in ns rounded to whole microseconds (:func:`dt_key`, from
64 us on), so jittered stamps share a few discretizations. Stamps on a grid of whole
microseconds are not changed by it.
"""

from __future__ import annotations

import contextlib
from collections import OrderedDict
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from joint_observer.core import exact
from joint_observer.core.compiled import njit
from joint_observer.core.errors import ModelError
from joint_observer.core.estimators.gate import GateSettings, OutlierGate
from joint_observer.core.linear.compiled_zoh import process_noise_into, zoh_into
from joint_observer.core.linear.system import (
    DISCRETIZATIONS,
    DiscreteModel,
    Discretization,
    LinearModel,
    as_matrix,
    discretize_process_noise,
)
from joint_observer.core.models.base import JointNoise, shared_layout
from joint_observer.core.schema import Param
from joint_observer.core.state import ACCELERATION, POSITION, VELOCITY
from joint_observer.core.units import NS_PER_S

Array = NDArray[np.float64]


class EstimatorConfig(Protocol):
    """What an estimator reads of a checked observer config to build itself.

    The config layer's ``ObserverConfig`` is one; an estimator declares what it reads here
    and never imports the config classes.
    """

    @property
    def values(self) -> Mapping[str, Any]:
        """Every checked parameter by name, as given."""

    @property
    def settings(self) -> Mapping[str, object]:
        """Each registered estimator's own typed settings, by its name."""

    @property
    def models(self) -> tuple[LinearModel, ...]:
        """One continuous model per joint."""

    @property
    def discretization(self) -> Discretization:
        """How the models are discretized."""

    @property
    def joints(self) -> tuple[str, ...]:
        """The joints, in the order of every array."""

    @property
    def rate(self) -> float:
        """The nominal sample rate (Hz)."""

    @property
    def noise(self) -> JointNoise:
        """The joints' continuous Q (N, n, n) and encoder variance R (N,), rad^2."""
#: the resolution (ns) of the dt the model is discretized at, and the dt from which it applies
DT_QUANTUM_NS = 1_000
DT_QUANTUM_FROM_NS = 64_000


@njit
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
        innovation: y - C x_pred (N,), rad, where the estimator has one, else None; also
            for a reading the outlier gate rejected.
        rejected: (N,) bool, the joints whose reading the outlier gate rejected (predicted
            only); None if none.
        reinitialized: (N,) bool, the joints re-initialized from their reading after a run
            of rejections (:mod:`.gate`); None if none.

    """

    stamp: int
    state: Array
    effort: Array
    covariance: Array | None = None
    innovation: Array | None = None
    rejected: NDArray[np.bool_] | None = None
    reinitialized: NDArray[np.bool_] | None = None

    @property
    def position(self) -> Array:
        """q_hat (N,), rad."""
        return self.state[:, POSITION]

    @property
    def velocity(self) -> Array:
        """qdot_hat (N,), rad/s."""
        return self.state[:, VELOCITY]

    @property
    def acceleration(self) -> Array | None:
        """qddot_hat (N,), rad/s^2; None for a model without it ([q, qdot])."""
        return self.state[:, ACCELERATION] if self.state.shape[1] > ACCELERATION else None


@dataclass(frozen=True)
class BatchEstimate:
    """Estimates for T stamps and N joints: ``state`` (T, N, n), ``innovation`` (T, N) or None."""

    stamps: NDArray[np.int64]
    state: Array
    innovation: Array | None = None

    @property
    def position(self) -> Array:
        """q_hat (T, N), rad."""
        return self.state[:, :, POSITION]

    @property
    def velocity(self) -> Array:
        """qdot_hat (T, N), rad/s."""
        return self.state[:, :, VELOCITY]

    @property
    def acceleration(self) -> Array | None:
        """qddot_hat (T, N), rad/s^2; None for a model without it ([q, qdot])."""
        return self.state[:, :, ACCELERATION] if self.state.shape[2] > ACCELERATION else None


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


def check_noise(N: int, n: int, Q: ArrayLike, R: ArrayLike, velocity_std: float, *,
                R_name: str = 'R (encoder noise variance, rad^2)') -> tuple[Array, Array, Array]:
    """Continuous Q (N, n, n), R (N,) rad^2 and the covariance at a reset (N, n, n), checked.

    Q is (n, n) for all joints or (N, n, n), finite and positive semi-definite; R a scalar
    or (N,), finite and > 0 (``R_name`` names it in the error); ``velocity_std`` (rad/s)
    finite and > 0. The covariance at a reset is ``diag(R, velocity_std^2, 0, ...)``.
    """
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
        msg = f'{R_name} must be finite and > 0; found {Rv.tolist()}'
        raise ModelError(msg)
    if not np.isfinite(velocity_std) or velocity_std <= 0:
        msg = f'initial_velocity_std must be finite and > 0 (rad/s); found {velocity_std!r}'
        raise ModelError(msg)
    P0 = np.zeros((N, n, n))
    P0[:, POSITION, POSITION] = Rv
    P0[:, VELOCITY, VELOCITY] = float(velocity_std) * float(velocity_std)  # not libm's pow
    return Qc, Rv, P0


def _mv(M: Array, v: Array) -> Array:
    """Batched matrix-vector product: (N, a, b) @ (N, b) -> (N, a), summed in one order."""
    return exact.bmv(M, v)


class _DtCache:
    """LRU cache of per-dt matrices, keyed by the integer dt in ns, built from that dt (ns)."""

    def __init__(self, build: Callable[[int], tuple[Array, ...]], size: int = 32) -> None:
        self._build = build
        self._size = size
        self._items: OrderedDict[int, tuple[Array, ...]] = OrderedDict()

    def get(self, dt_ns: int) -> tuple[Array, ...]:
        item = self._items.get(dt_ns)
        if item is None:
            item = self._build(dt_ns)
            self._items[dt_ns] = item
            if len(self._items) > self._size:
                self._items.popitem(last=False)
        else:
            self._items.move_to_end(dt_ns)
        return item

    def clear(self) -> None:
        self._items.clear()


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
    """Base of the estimators: state bookkeeping, stamps, input checks, batch loop.

    A subclass, one per file, sets ``name`` (its value of the observer's ``estimator``
    parameter), ``has_covariance`` (its estimates carry P) and ``params`` (the observer
    parameters it reads), and builds itself from an observer config in
    :meth:`from_config`, with its parameters read by :meth:`settings` and checked against
    the rest of the config by :meth:`check`.
    """

    name: ClassVar[str] = 'estimator'
    has_covariance: ClassVar[bool] = False
    has_innovation: ClassVar[bool] = True
    #: the observer parameters it reads, in the order of the observer's schema
    params: ClassVar[tuple[Param, ...]] = ()

    def __init__(self, models: Sequence[LinearModel], *, discretization: Discretization = 'zoh',
                 cache_size: int = 256, gate: GateSettings | None = None) -> None:
        """Build for ``models`` (one per joint) discretized by ``'zoh'`` or ``'euler'``.

        ``gate``: the outlier gate (:mod:`.gate`), for an estimator with an innovation
        variance to judge by; off if None.
        """
        if discretization not in DISCRETIZATIONS:
            msg = f'discretization must be one of {DISCRETIZATIONS}; found {discretization!r}'
            raise ModelError(msg)
        self.A, self.B, self.C = stack_models(models)
        self.layout = shared_layout(models)
        self.n_joints, self.n_states = self.A.shape[0], self.A.shape[1]
        self.discretization: Discretization = discretization
        # joints with the same matrices share their discretization: computed once per group
        self._unique, self._inverse = _distinct_joints(self._joint_definition())
        # the zero-order hold depends on A and B alone: joints that differ only in their
        # noise (each its own q) share it
        self._unique_ab, self._inverse_ab = _distinct_joints([self.A, self.B])
        self._cache = _DtCache(self._discretization_in_use, cache_size)
        #: the outlier gate (:mod:`.gate`), off without settings
        self.gate = OutlierGate(self.n_joints, gate)
        self.reset()

    # -- construction from a config ----------------------------------------------------------
    @classmethod
    def settings(cls, values: Mapping[str, Any], models: Sequence[LinearModel]) -> object:  # noqa: ARG003 - the interface's
        """Its parameters in ``values`` (checked raw values) for ``models``, typed; None if none.

        Called for every registered estimator while an observer config is parsed (a
        refused value raises :class:`~joint_observer.core.errors.ConfigError`); the result
        is ``config.settings[cls.name]``.
        """
        return None

    @classmethod
    def settings_of(cls, config: EstimatorConfig) -> object:
        """The settings :meth:`settings` read from ``config`` (a subclass narrows the type)."""
        return config.settings[cls.name]

    @classmethod
    def check(cls, config: EstimatorConfig) -> None:
        """Refuse (ConfigError) a config the observer cannot run with this estimator."""

    @classmethod
    def from_config(cls, config: EstimatorConfig) -> Estimator:
        """The estimator of ``config``, for its joints' models."""
        return cls(config.models, discretization=config.discretization)

    # -- state ---------------------------------------------------------------------------
    def reset(self, x0: ArrayLike | None = None, P0: ArrayLike | None = None) -> None:
        """Forget the state; ``x0`` (N, n), if given, is the state at the next sample."""
        self._x0 = None if x0 is None else as_matrix(x0, 'x0', (self.n_joints, self.n_states))
        self._P0 = None if P0 is None else self._check_P0(P0)
        self.x: Array | None = None
        self.stamp: int | None = None
        self._last_position: Array | None = None
        self.gate.reset()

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
        if not np.isfinite(v).all():  # the method, not np.all: cheaper on a few values
            msg = f'{name} must be finite; found {v.tolist()}'
            raise EstimatorError(msg)
        return v

    def _initial_state(self, position: Array) -> Array:
        if self._x0 is not None:
            return self._x0.copy()
        return self._state_from_reading(position)

    def _state_from_reading(self, position: Array) -> Array:
        """The state [y, 0, ...] (N, n) from a reading y (N,) rad."""
        x = np.zeros((self.n_joints, self.n_states))
        x[:, POSITION] = position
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

    def _discretization_in_use(self, dt_ns: int) -> tuple[Array, ...]:
        """The matrices the estimator steps with at dt_ns (ns): ``_discretize``, checked."""
        return self._discretize(dt_ns / NS_PER_S)

    def _discretize(self, dt: float) -> tuple[Array, ...]:
        """Return (Ad, Bd) for dt (s), batched over joints."""
        if self.discretization == 'euler':
            Ad = np.eye(self.n_states)[None] + dt * self.A
            return Ad, dt * self.B
        # the zero-order hold in exact's fixed-order arithmetic, once per joint group: by its
        # compiled loop (compiled_zoh, the very floats), or exact's lists where that declines
        n = self.n_states
        if self.B.shape[2] == 1:
            Ads, Bds = np.empty((len(self._unique_ab), n, n)), np.empty((len(self._unique_ab), n))
            if all(zoh_into(self.A[i], np.ascontiguousarray(self.B[i, :, 0]), float(dt), Ads[g],
                            Bds[g]) for g, i in enumerate(self._unique_ab)):
                return Ads[self._inverse_ab], Bds[self._inverse_ab][:, :, None]
        blocks = [exact.zoh(exact.mat(self.A[i]), exact.mat(self.B[i]), float(dt))
                  for i in self._unique_ab]
        Ad = np.stack([exact.array(a) for a, _ in blocks])[self._inverse_ab]
        Bd = np.stack([exact.array(b) for _, b in blocks])[self._inverse_ab]
        return Ad, Bd

    def _discrete_process_noise(self, Q: Array, dt: float) -> Array:
        """Qd (N, n, n) at dt (s) of the continuous Q (N, n, n), by Van Loan once per joint group.

        The groups are those of :meth:`_joint_definition`: each takes its first joint's Q.
        """
        Qds = np.empty((len(self._unique), self.n_states, self.n_states))
        if all(process_noise_into(self.A[i], np.ascontiguousarray(Q[i]), float(dt), Qds[g])
               for g, i in enumerate(self._unique)):  # compiled_zoh: the very floats
            return Qds[self._inverse]
        return np.stack([discretize_process_noise(self.A[i], Q[i], dt)  # raises its error
                         for i in self._unique])[self._inverse]

    def _joint_definition(self) -> list[Array]:
        """The per-joint arrays (leading axis N) that fix a joint's discretization."""
        return [self.A, self.B, self.C]

    def prepare(self, dts_ns: Iterable[int]) -> None:
        """Compute and cache the matrices for these dt (ns) now, ahead of the samples.

        A dt cache miss costs a discretization (expm, Van Loan, the DARE) inside one update;
        a dt refused here (an euler observer unstable at it, a DARE without a stabilizing
        solution) is skipped and refused when a sample brings it.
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
        """Whether batch hands a fixed-dt stream to ``_batch_fixed`` (not through a gate)."""
        return self.time_invariant and not self.gate.on

    def _batch_fixed(self, dt_ns: int, Y: Array, U: Array) -> tuple[Array, Array | None]:
        """States (T, N, n) and innovations for T samples at a fixed dt, from the current state."""
        raise NotImplementedError


