"""Observer-based state feedback ``u = -K (x_hat - x_ref) + u_ff`` with limits and a watchdog.

The separation principle (lesson section 5) lets K be designed as if the state were
measured: the loop's eigenvalues are those of A - B K together with those of A - L C.
The watchdog gives zero torque whenever the estimate is older than its timeout, from the
future by more than it, or not finite: no torque is ever computed from a stale estimate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from joint_observer.core import exact
from joint_observer.core.compiled import njit
from joint_observer.core.errors import ModelError

Array = NDArray[np.float64]
Status = Literal['ok', 'stale', 'non_finite', 'no_estimate', 'multiple_estimators']


@dataclass(frozen=True)
class Command:
    """Torque for N joints (N m) and why: 'ok', or the reason it is zero."""

    effort: Array
    status: Status
    age: float | None = None  # s, now - estimate stamp


class StateFeedback:
    """Per-joint state feedback with effort limits and a stale-estimate watchdog."""

    def __init__(self, K: ArrayLike, *, effort_min: ArrayLike, effort_max: ArrayLike,
                 timeout: float) -> None:
        """Build the law.

        Args:
            K: gains (N, n): N m per rad, N m per rad/s, ...
            effort_min: lower torque limit per joint (N,), N m.
            effort_max: upper torque limit per joint (N,), N m.
            timeout: largest estimate age (s) that may drive the joint.

        """
        self.K = np.atleast_2d(np.asarray(K, dtype=np.float64))
        N = self.K.shape[0]
        self.effort_min = np.broadcast_to(np.asarray(effort_min, dtype=np.float64), (N,)).copy()
        self.effort_max = np.broadcast_to(np.asarray(effort_max, dtype=np.float64), (N,)).copy()
        if not np.all(self.effort_min <= self.effort_max):  # NaN limits too: clip would pass NaN
            msg = (f'effort_min must be <= effort_max for every joint; found '
                   f'{self.effort_min.tolist()} and {self.effort_max.tolist()}')
            raise ModelError(msg)
        if not np.isfinite(timeout) or timeout <= 0:
            msg = f'timeout must be finite and > 0 (s); found {timeout!r}'
            raise ModelError(msg)
        self.timeout_ns = round(float(timeout) * 1e9)  # an int even for a numpy 1.x scalar
        self.zero = np.zeros(N)

    def _states(self, name: str, value: ArrayLike) -> Array:
        """``value`` as float64 (N, n) or wider, as K needs it; refused otherwise."""
        x = np.asarray(value, dtype=np.float64)
        if x.ndim != 2 or x.shape[0] != self.K.shape[0] or x.shape[1] < self.K.shape[1]:
            msg = f'{name} must be (N, n) = {self.K.shape} (or wider); found shape {x.shape}'
            raise ModelError(msg)
        return x

    @property
    def n_joints(self) -> int:
        """Number of joints N."""
        return int(self.K.shape[0])

    def compute(self, now: int, stamp: int | None, x_hat: ArrayLike | None,
                x_ref: ArrayLike | None = None, u_ff: ArrayLike | None = None) -> Command:
        """Return the torque at time ``now`` (ns) from the estimate of ``stamp`` (ns)."""
        if stamp is None or x_hat is None:
            return Command(self.zero.copy(), 'no_estimate')
        age_ns = int(now) - int(stamp)
        age = age_ns * 1e-9
        if abs(age_ns) > self.timeout_ns:
            return Command(self.zero.copy(), 'stale', age)
        x = self._states('x_hat', x_hat)
        ref = _NONE if x_ref is None else self._states('x_ref', x_ref)
        ff = _NO_FEEDFORWARD if u_ff is None else np.asarray(u_ff, dtype=np.float64)
        if ff.shape not in ((0,), self.zero.shape):
            msg = f'u_ff must be ({self.n_joints},); found shape {ff.shape}'
            raise ModelError(msg)
        u = np.empty(self.K.shape[0])
        if not feedback_torque(self.K, x, ref, ff, self.effort_min, self.effort_max, u):
            return Command(self.zero.copy(), 'non_finite', age)
        return Command(u, 'ok', age)


_NONE = np.zeros((0, 0))  # an x_ref not given
_NO_FEEDFORWARD = np.zeros(0)  # a u_ff not given


@njit
def feedback_torque(K: Array, x: Array, x_ref: Array, u_ff: Array, effort_min: Array,
                    effort_max: Array, out: Array) -> bool:
    """Torques into ``out``: clip(-K (x - x_ref) + u_ff) (N,); whether they are finite.

    x, x_ref (N, n) and K (N, n), u_ff (N,); an x_ref of no rows is 0, a u_ff of none is
    no term. Each joint's product is summed over the states in order (as
    :func:`~joint_observer.core.exact.rowdot`), then negated, then u_ff added, then
    clipped as numpy's ``clip`` does: the same floats on every machine. Where a torque is
    not finite, False (``out`` then holds the unclipped torques).
    """
    N, n = K.shape
    reference, feedforward = x_ref.shape[0] > 0, u_ff.shape[0] > 0
    finite = True
    for i in range(N):
        error = x[i, 0] - x_ref[i, 0] if reference else x[i, 0]
        acc = K[i, 0] * error
        for k in range(1, n):
            error = x[i, k] - x_ref[i, k] if reference else x[i, k]
            acc = acc + K[i, k] * error
        u = -acc
        if feedforward:
            u = u + u_ff[i]
        out[i] = u
        finite = finite and math.isfinite(u)
    if finite:
        for i in range(N):
            low = out[i] if out[i] > effort_min[i] else effort_min[i]
            out[i] = low if low < effort_max[i] else effort_max[i]
    return finite


@dataclass(frozen=True)
class Reference:
    """Reference position per joint: 'constant', 'step' or 'sine'.

    ``q_ref(t) = offset + amplitude * s(t)`` with ``s = 0`` (constant), ``s = [t >= step_time]``
    (step) or ``s = sin(2 pi f t)`` (sine); t (s) from the controller's first estimate. With
    ``feedforward``, ``u_ff = (q_ref'' + d q_ref') / b`` inverts the joint model so that the
    reference is tracked with zero error in the nominal model.
    """

    kind: Literal['constant', 'step', 'sine']
    offset: Array
    amplitude: Array
    frequency: float = 0.0
    step_time: float = 0.0

    def at(self, t: float, damping: Array | None = None, gain: Array | None = None
           ) -> tuple[Array, Array]:
        """Return x_ref (N, 2) in rad, rad/s and u_ff (N,) in N m at time t (s)."""
        N = self.offset.shape[0]
        x_ref = np.zeros((N, 2))
        acc = np.zeros(N)
        if self.kind == 'step':
            x_ref[:, 0] = self.offset + self.amplitude * (t >= self.step_time)
        elif self.kind == 'sine':
            # sin and cos of exact (basic operations: libm's differ in the last bit between
            # machines), of the phase reduced to one period: 2 pi (f t - floor(f t))
            phase = self.frequency * t
            angle = 2.0 * math.pi * (phase - math.floor(phase))
            w = 2 * np.pi * self.frequency
            sin, cos = exact.sincos(angle)
            x_ref[:, 0] = self.offset + self.amplitude * sin
            x_ref[:, 1] = self.amplitude * w * cos
            acc = -self.amplitude * w * w * sin
        else:
            x_ref[:, 0] = self.offset
        if damping is None or gain is None:
            return x_ref, np.zeros(N)
        return x_ref, (acc + damping * x_ref[:, 1]) / gain
