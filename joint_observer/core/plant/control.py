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
        x = np.asarray(x_hat, dtype=np.float64)
        error = x if x_ref is None else x - np.asarray(x_ref, dtype=np.float64)
        u = -exact.rowdot(self.K, error)  # u = -K (x_hat - x_ref), summed in one order
        if u_ff is not None:
            u = u + np.asarray(u_ff, dtype=np.float64)  # + u_ff
        if not np.all(np.isfinite(u)):
            return Command(self.zero.copy(), 'non_finite', age)
        return Command(np.clip(u, self.effort_min, self.effort_max), 'ok', age)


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
