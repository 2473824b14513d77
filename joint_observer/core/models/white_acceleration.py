"""The kinematic white-acceleration model: ``x = [q, qdot]``, ``q'' = w``, no input."""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from joint_observer.core.models.base import JointModel, ModelConfig
from joint_observer.core.schema import Param
from joint_observer.core.state import POSITION_VELOCITY, StateLayout


class WhiteAcceleration(JointModel):
    """A joint of unknown dynamics driven by white acceleration noise, read by its encoder.

    ``A = [[0, 1], [0, 0]]``, ``B = [[0], [0]]`` (the torque is not used), ``C = [[1, 0]]``;
    ``Q = [[0, 0], [0, q]]`` ((rad/s^2)^2 s): the whole acceleration is process noise.
    """

    name: ClassVar[str] = 'white_acceleration'
    layout: ClassVar[StateLayout] = POSITION_VELOCITY
    params: ClassVar[tuple[Param, ...]] = ()

    def __init__(self) -> None:
        """Build the double integrator."""
        super().__init__(A=np.array([[0.0, 1.0], [0.0, 0.0]]), B=np.zeros((2, 1)),
                         C=np.array([[1.0, 0.0]]))

    @classmethod
    def from_config(cls, config: ModelConfig) -> tuple[JointModel, ...]:
        """One model per joint of ``config`` (it has no parameters)."""
        return tuple(cls() for _ in config.joints)
