"""The lesson's damped joint: ``x = [q, qdot]``, ``q'' = -d q' + b u`` (lesson section 2)."""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from joint_observer.core.errors import ModelError
from joint_observer.core.linear.system import LinearModel
from joint_observer.core.models.base import JointModel, ModelConfig
from joint_observer.core.schema import Param
from joint_observer.core.state import POSITION_VELOCITY, StateLayout

DAMPING = Param('damping', 'double_array', [0.5], 'viscous damping d of each joint (model '
                'damped_joint)', '1/s', 0.0, 1e6)
GAIN = Param('gain', 'double_array', [1.0], 'input gain b: acceleration per unit torque (model '
             'damped_joint)', 'rad/s^2 per N m', 1e-9, 1e9)


class DampedJoint(JointModel):
    """The linearized revolute joint, measured by its encoder.

    ``A = [[0, 1], [0, -d]]``, ``B = [[0], [b]]``, ``C = [[1, 0]]``; process noise: white
    acceleration of intensity q, ``Q = [[0, 0], [0, q]]`` ((rad/s^2)^2 s).

    Attributes:
        damping: d, viscous damping over inertia (1/s), >= 0.
        gain: b, acceleration per unit torque (rad/s^2 per N m), != 0.

    """

    name: ClassVar[str] = 'damped_joint'
    layout: ClassVar[StateLayout] = POSITION_VELOCITY
    params: ClassVar[tuple[Param, ...]] = (DAMPING, GAIN)
    damping: float
    gain: float

    def __init__(self, damping: float, gain: float) -> None:
        """Build the joint of damping d (1/s) and input gain b (rad/s^2 per N m)."""
        if not np.isfinite(damping) or damping < 0:
            msg = f'damping must be finite and >= 0 (1/s); found {damping!r}'
            raise ModelError(msg)
        if not np.isfinite(gain) or gain == 0:
            msg = f'gain must be finite and non-zero (rad/s^2 per N m); found {gain!r}'
            raise ModelError(msg)
        super().__init__(A=np.array([[0.0, 1.0], [0.0, -float(damping)]]),
                         B=np.array([[0.0], [float(gain)]]),
                         C=np.array([[1.0, 0.0]]))
        object.__setattr__(self, 'damping', float(damping))
        object.__setattr__(self, 'gain', float(gain))

    @classmethod
    def from_config(cls, config: ModelConfig) -> tuple[JointModel, ...]:
        """The joints of ``config``: its per-joint damping and gain."""
        return tuple(cls(d, b) for d, b in zip(config.damping, config.gain, strict=True))


def joint_model(damping: float, gain: float) -> LinearModel:
    """Return the lesson's linearized revolute joint, measured by its encoder.

    ``A = [[0, 1], [0, -d]]``, ``B = [[0], [b]]``, ``C = [[1, 0]]``: a
    :class:`DampedJoint`.

    Args:
        damping: d, viscous damping over inertia (1/s), >= 0.
        gain: b, acceleration per unit torque (rad/s^2 per N m), != 0.

    """
    return DampedJoint(damping, gain)
