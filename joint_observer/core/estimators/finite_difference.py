"""The finite-difference baseline: position as read, velocity as the difference quotient."""

from __future__ import annotations

from collections.abc import Iterable
from typing import ClassVar

import numpy as np

from joint_observer.core.estimators.base import Array, Estimate, Estimator
from joint_observer.core.state import POSITION, VELOCITY
from joint_observer.core.units import NS_PER_S


class FiniteDifference(Estimator):
    """The naive baseline: ``q_hat = y[k]``, ``qdot_hat = (y[k] - y[k-1]) / dt``.

    Its velocity noise has variance ``2 sigma^2 / dt^2`` (lesson section 2, Problem 3).
    A model with more states gets each further derivative as the difference quotient of
    the one before (``qddot_hat = (qdot_hat[k] - qdot_hat[k-1]) / dt``, noise variance
    ``6 sigma^2 / dt^4``), 0 until the readings since the reset define it (the k-th
    derivative needs k + 1; an ``x0`` given to reset defines them all); without a
    measurement the derivatives are held.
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
        # readings that define the state: the k-th derivative is a difference from k + 1 on
        self._readings = self.n_states if self._x0 is not None else 1
        return super()._initialize(stamp, y, u)

    def _batch_fixed(self, dt_ns: int, Y: Array, U: Array) -> tuple[Array, Array | None]:  # noqa: ARG002 - the interface's; a difference takes no input
        assert self._last_position is not None  # noqa: S101
        assert self.stamp is not None  # noqa: S101
        assert self.x is not None  # noqa: S101
        x = np.zeros((Y.shape[0], self.n_joints, self.n_states))
        x[:, :, POSITION] = Y
        dt = np.full((Y.shape[0], 1), dt_ns / NS_PER_S)
        dt[0] = (self.stamp + dt_ns - self._position_stamp) / NS_PER_S  # since the last reading
        x[:, :, VELOCITY] = np.diff(np.vstack([self._last_position, Y]), axis=0) / dt
        readings = self._readings + np.arange(1, Y.shape[0] + 1)
        for k in range(VELOCITY + 1, self.n_states):  # qddot and beyond: differences again
            x[:, :, k] = np.diff(np.vstack([self.x[None, :, k - 1], x[:, :, k - 1]]),
                                 axis=0) / dt
            x[readings <= k, :, k] = 0.0
        self._readings += Y.shape[0]
        self.x, self._last_position = x[-1].copy(), Y[-1].copy()
        self._position_stamp = self.stamp + Y.shape[0] * dt_ns
        return x, None

    def _step(self, stamp: int, dt_ns: int, y: Array | None, u: Array) -> Estimate:
        if self.x is None or self._last_position is None:  # update() initializes both first
            msg = 'finite difference stepped before its first sample'
            raise RuntimeError(msg)
        if y is None:  # no measurement: hold the derivatives, extrapolate the position
            self.x = self.x.copy()
            self.x[:, POSITION] += self.x[:, VELOCITY] * (dt_ns / NS_PER_S)
            return Estimate(stamp, self.x.copy(), u)
        x = np.zeros((self.n_joints, self.n_states))
        x[:, POSITION] = y
        # over the time since the last reading, not the last step (predict-only ones between)
        dt = (stamp - self._position_stamp) / NS_PER_S
        x[:, VELOCITY] = (y - self._last_position) / dt
        self._readings += 1
        for k in range(VELOCITY + 1, self.n_states):  # qddot and beyond: differences again
            if self._readings > k:
                x[:, k] = (x[:, k - 1] - self.x[:, k - 1]) / dt
        self.x, self._last_position, self._position_stamp = x, y, stamp
        return Estimate(stamp, x.copy(), u)
