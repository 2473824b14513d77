"""The kinematic white-jerk model: ``x = [q, qdot, qddot]``, ``q''' = w``, no input."""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from joint_observer.core.models.base import JointModel, ModelConfig
from joint_observer.core.schema import Param
from joint_observer.core.state import StateLayout, derivatives

#: the joint's [q, qdot, qddot]
POSITION_VELOCITY_ACCELERATION = derivatives(3)


class WhiteJerk(JointModel):
    """A joint of unknown dynamics driven by white jerk noise, read by its encoder.

    ``A = [[0, 1, 0], [0, 0, 1], [0, 0, 0]]`` (a chain of three integrators),
    ``B = [[0], [0], [0]]`` (the torque is not used), ``C = [[1, 0, 0]]``;
    ``Q = diag(0, 0, q)`` ((rad/s^3)^2 s): the whole jerk is process noise, and the
    acceleration a state estimated beside q and qdot.
    """

    name: ClassVar[str] = 'white_jerk'
    layout: ClassVar[StateLayout] = POSITION_VELOCITY_ACCELERATION
    params: ClassVar[tuple[Param, ...]] = ()

    def __init__(self) -> None:
        """Build the triple integrator."""
        n = self.layout.n
        super().__init__(A=np.eye(n, k=1), B=np.zeros((n, 1)),
                         C=np.eye(1, n))

    @classmethod
    def from_config(cls, config: ModelConfig) -> tuple[JointModel, ...]:
        """One model per joint of ``config`` (it has no parameters)."""
        return tuple(cls() for _ in config.joints)
