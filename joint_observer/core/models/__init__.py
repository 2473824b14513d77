"""Joint models, one file each: the lesson's damped joint and the kinematic chains.

The kinematic ones: white acceleration ([q, qdot]) and white jerk ([q, qdot, qddot]).

The interface and the parameters every model shares are in :mod:`.base`; the registry
(:mod:`joint_observer.core.config.registry`) lists the models by name.

Rule: layer 2 of core; imports the ground and ``linear`` only, and reads no config class.
"""

from joint_observer.core.models.base import (
    COUNTS_PER_REVOLUTION,
    DISCRETIZATION,
    ENCODER_NOISE,
    PROCESS_NOISE,
    JointModel,
    continuous_process_noise,
    layout_of,
    shared_layout,
)
from joint_observer.core.models.damped_joint import DampedJoint
from joint_observer.core.models.white_acceleration import WhiteAcceleration
from joint_observer.core.models.white_jerk import WhiteJerk
from joint_observer.core.state import StateLayout

__all__ = [
    'COUNTS_PER_REVOLUTION',
    'DISCRETIZATION',
    'ENCODER_NOISE',
    'PROCESS_NOISE',
    'DampedJoint',
    'JointModel',
    'StateLayout',
    'WhiteAcceleration',
    'WhiteJerk',
    'continuous_process_noise',
    'layout_of',
    'shared_layout',
]
