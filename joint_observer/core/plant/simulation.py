"""The simulated joints: plant with process noise, noisy quantized encoder, seeded.

Per joint, with the input u held over each period dt (s)::

    x[k+1] = Ad x[k] + Bd u[k] + w[k],      w[k] ~ N(0, Qd),  Qd from white acceleration q
    y[k]   = delta * round((q[k] + v[k]) / delta),   v[k] ~ N(0, sigma^2),  delta = 2 pi / counts

Every draw comes from generators seeded by ``seed``: the encoder noise from
``default_rng(seed)`` (so the lesson's ``default_rng(0)`` lab is reproduced draw for draw),
the process noise from an independent stream ``default_rng([seed, 1])``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from joint_observer.core.errors import ModelError
from joint_observer.core.estimators import stack_models
from joint_observer.core.linear.system import (
    Discretization,
    LinearModel,
    as_matrix,
    discretize,
    discretize_process_noise,
)
from joint_observer.core.models.base import continuous_process_noise, encoder_step
from joint_observer.core.models.damped_joint import joint_model
from joint_observer.core.models.white_jerk import WhiteJerk
from joint_observer.core.state import POSITION, VELOCITY

Array = NDArray[np.float64]


def _per_joint(value: ArrayLike, n: int, name: str, *, low: float = 0.0) -> Array:
    given = np.asarray(value, dtype=np.float64)
    if given.size not in (1, n):
        msg = f'{name} needs 1 value or 1 for each of {n} joints; found {given.tolist()}'
        raise ModelError(msg)
    v = np.broadcast_to(given.reshape(-1), (n,)).copy()
    if not np.all(np.isfinite(v)) or np.any(v < low):
        msg = f'{name} must be finite and >= {low} for each of {n} joints; found {v.tolist()}'
        raise ModelError(msg)
    return v


def quantize(position: Array, counts_per_revolution: Array) -> Array:
    """Round each position (rad) to its encoder's step 2 pi / counts; counts 0 passes through."""
    steps = encoder_step(counts_per_revolution)
    quantized = np.round(position / np.where(steps > 0, steps, 1.0)) * steps
    return np.where(steps > 0, quantized, position)


class JointSimulator:
    """N simulated joints stepped at a fixed period, measured by noisy quantized encoders."""

    def __init__(self, models: Sequence[LinearModel], *, dt: float,
                 encoder_noise: ArrayLike = 0.0, process_noise: ArrayLike = 0.0,
                 counts_per_revolution: ArrayLike = 0, x0: ArrayLike | None = None,
                 seed: int = 0, discretization: Discretization = 'zoh') -> None:
        """Build the plant.

        Args:
            models: one continuous model per joint.
            dt: integration and sample period (s).
            encoder_noise: sigma (rad), scalar or per joint.
            process_noise: white acceleration intensity q ((rad/s^2)^2 s), scalar or per joint.
            counts_per_revolution: encoder resolution, 0 for none, scalar or per joint.
            x0: initial state (N, n); zeros if None.
            seed: seed of every random draw.
            discretization: 'zoh' (exact) or 'euler' (the lesson's lab).

        """
        A, _, _ = stack_models(models)
        self.n_joints, self.n_states = A.shape[0], A.shape[1]
        N = self.n_joints
        steps = [discretize(m, dt, discretization) for m in models]
        self.Ad = np.stack([s.Ad for s in steps])
        self.Bd = np.stack([s.Bd for s in steps])
        self.dt = float(dt)
        self.sigma = _per_joint(encoder_noise, N, 'encoder_noise')
        self.q = _per_joint(process_noise, N, 'process_noise')
        self.counts = _per_joint(counts_per_revolution, N, 'counts_per_revolution')
        self._w_factor = np.stack([
            _psd_sqrt(discretize_process_noise(
                A[i], continuous_process_noise(models[i], self.q[i]), dt))
            for i in range(N)])
        self.x = (np.zeros((N, self.n_states)) if x0 is None
                  else as_matrix(x0, 'x0', (N, self.n_states)).copy())
        # fixed per plant, not per step: a per-sample numpy call costs 3-5x its warm cost in
        # a loop that wakes every millisecond (docs/BENCHMARKS.md, "The live loop")
        self._Bd_u = self.Bd[:, :, 0]
        self._process_noise = bool(np.any(self.q > 0))
        self._quantized = bool(np.any(self.counts > 0))
        self._encoder_rng = np.random.default_rng(seed)
        self._process_rng = np.random.default_rng([seed, 1])

    @property
    def position(self) -> Array:
        """True q (N,), rad."""
        return self.x[:, POSITION]

    @property
    def velocity(self) -> Array:
        """True q' (N,), rad/s."""
        return self.x[:, VELOCITY]

    def measure(self) -> Array:
        """Return the encoder reading (N,), rad: noisy, then quantized."""
        noisy = self.x[:, POSITION] + self.sigma * self._encoder_rng.standard_normal(self.n_joints)
        return quantize(noisy, self.counts) if self._quantized else noisy

    def step(self, effort: ArrayLike) -> Array:
        """Advance one period with ``effort`` (N,) N m held; returns the new true state."""
        u = effort  # the node's own float64 (N,) as it is; anything else broadcast
        if not (isinstance(u, np.ndarray) and u.dtype == np.float64
                and u.shape == (self.n_joints,)):
            u = np.broadcast_to(np.asarray(effort, dtype=np.float64), (self.n_joints,))
        x: Array = np.einsum('nab,nb->na', self.Ad, self.x) + self._Bd_u * u[:, None]
        if self._process_noise:  # w ~ N(0, Qd)
            z = self._process_rng.standard_normal((self.n_joints, self.n_states))
            x = x + np.einsum('nab,nb->na', self._w_factor, z)
        self.x = x
        return x


def _psd_sqrt(M: Array) -> Array:
    """A factor F with F F' = M for a positive semi-definite M."""
    w, V = np.linalg.eigh(0.5 * (M + M.T))
    return np.asarray(V * np.sqrt(np.clip(w, 0.0, None)))


# -- recorded-like streams: one joint at jittered stamps, for the identification ------------
def jittered_stamps(rate: float, seconds: float, rng: np.random.Generator, *,
                    jitter: float = 0.2) -> NDArray[np.int64]:
    """Stamps (ns) from 0 for ``seconds`` at ``rate`` (Hz): dt = T (1 + U(-jitter, jitter))."""
    if not (rate > 0 and seconds > 0 and 0 <= jitter < 1):
        msg = (f'jittered_stamps needs rate > 0 (Hz), seconds > 0 and 0 <= jitter < 1; found '
               f'rate {rate!r}, seconds {seconds!r}, jitter {jitter!r}')
        raise ModelError(msg)
    n = max(round(seconds * rate), 1)
    dt = (1.0 + rng.uniform(-jitter, jitter, n - 1)) / rate
    dt_ns = np.maximum(np.round(dt * 1e9).astype(np.int64), 1)
    return np.concatenate([[0], np.cumsum(dt_ns)]).astype(np.int64)


def white_acceleration_path(stamps_ns: NDArray[np.int64], q: float, rng: np.random.Generator,
                            *, velocity0: float = 0.0) -> tuple[Array, Array]:
    """True (position rad, velocity rad/s) of ``q'' = w`` at the stamps, exactly discretized.

    Over each dt: ``w_v = sqrt(q dt) z1`` and ``w_p = dt / 2 w_v + sqrt(q dt^3 / 12) z2``,
    which has the covariance ``q [[dt^3/3, dt^2/2], [dt^2/2, dt]]`` of the exact Qd; the
    path starts at position 0, velocity ``velocity0``.
    """
    dt = np.diff(stamps_ns) / 1e9
    z = rng.standard_normal((2, len(dt)))
    w_v = np.sqrt(q * dt) * z[0]
    w_p = 0.5 * dt * w_v + np.sqrt(q * dt ** 3 / 12.0) * z[1]
    velocity = np.concatenate([[velocity0], velocity0 + np.cumsum(w_v)])
    position = np.concatenate([[0.0], np.cumsum(dt * velocity[:-1] + w_p)])
    return position, velocity


def white_jerk_path(stamps_ns: NDArray[np.int64], q: float, rng: np.random.Generator,
                    *, state0: ArrayLike = (0.0, 0.0, 0.0)) -> Array:
    """True states (T, 3) [q rad, qdot rad/s, qddot rad/s^2] of ``dddq = w`` at the stamps.

    Exactly discretized: over each dt ``x[k] = Ad x[k-1] + w[k]``, ``Ad = expm(A dt)`` of
    the chain of three integrators (:class:`~joint_observer.core.models.WhiteJerk`),
    ``w[k] ~ N(0, Qd(dt))`` with Qd the Van Loan discretization of ``Q = diag(0, 0, q)``
    ((rad/s^3)^2 s). The chain scales with dt: ``Qd(dt) = D Qd(1 s) D``,
    ``D = diag(dt^(5/2), dt^(3/2), dt^(1/2))``, so Qd(1 s) is computed once and each w
    drawn as ``D chol(Qd(1 s)) z``; the recursion is summed in closed form (``Ad`` is
    triangular), so jittered stamps cost no more than regular ones. The path starts at
    ``state0``.
    """
    x0 = as_matrix(state0, 'state0', (1, 3))[0]
    if not np.isfinite(q) or q < 0:
        msg = f'white_jerk_path needs q finite and >= 0 ((rad/s^3)^2 s); found {q!r}'
        raise ModelError(msg)
    model = WhiteJerk()
    root = np.linalg.cholesky(discretize_process_noise(model.A, model.process_noise(1.0), 1.0))
    dt = np.diff(stamps_ns) / 1e9
    scale = np.sqrt(q) * np.stack([dt ** 2.5, dt ** 1.5, dt ** 0.5])  # (3, T - 1)
    w = scale * (root @ rng.standard_normal((3, len(dt))))  # w_p, w_v, w_a per step
    a = np.concatenate([[x0[2]], x0[2] + np.cumsum(w[2])])
    v = np.concatenate([[x0[1]], x0[1] + np.cumsum(dt * a[:-1] + w[1])])
    p = np.concatenate([[x0[0]], x0[0] + np.cumsum(dt * v[:-1] + 0.5 * dt ** 2 * a[:-1]
                                                   + w[0])])
    return np.stack([p, v, a], axis=1)


def damped_joint_path(stamps_ns: NDArray[np.int64], damping: float, gain: float,
                      effort: Array, q: float, rng: np.random.Generator
                      ) -> tuple[Array, Array]:
    """True (position, velocity) of ``q'' = -d q' + b u + w`` at the stamps, from rest at 0.

    ``effort[k]`` (N m) is held over the interval that ends at stamp k; each step is the
    exact zoh of the joint, the process noise drawn from the Van Loan Qd at that dt.
    """
    model = joint_model(damping, gain)
    x = np.zeros(2)
    states = np.empty((len(stamps_ns), 2))
    states[0] = x
    z = rng.standard_normal((len(stamps_ns), 2))
    for k in range(1, len(stamps_ns)):  # jittered: (nearly) every dt is new
        dt = int(stamps_ns[k] - stamps_ns[k - 1]) / 1e9
        d = discretize(model, dt)
        F = _psd_sqrt(discretize_process_noise(model.A, continuous_process_noise(model, q), dt))
        x = d.Ad @ x + d.Bd[:, 0] * effort[k] + F @ z[k]
        states[k] = x
    return states[:, POSITION], states[:, VELOCITY]
