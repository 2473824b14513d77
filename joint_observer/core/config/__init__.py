"""Every node's configuration: schemas, parsing, params files, registry, factories (layer 5).

The factories build the algorithms from a checked config.

Rule: the only folder of core that knows the configs. It imports every layer below it
(the ground, ``linear``, ``models``, ``estimators``, ``identification``, ``smoothing``,
``plant``) and is imported by ``stream`` and ``closed_loop`` only; the algorithms below take
plain values, and the config hands them those.

This package's namespace is the config's API: its public names are re-exported here.
"""


from joint_observer.core.config.factories import (
    make_estimator,
    make_feedback,
    make_reference,
    make_simulator,
)
from joint_observer.core.config.params_file import (
    ROS_OWN,
    ROS_OWN_PREFIX,
    load,
    node_params,
    read_params_file,
    ros_own,
)
from joint_observer.core.config.parsing import (
    PARSERS,
    ControllerConfig,
    JointModelConfig,
    ObserverConfig,
    SimJointConfig,
    VelocityFillerConfig,
    parse,
    parse_controller,
    parse_observer,
    parse_sim_joint,
    parse_velocity_filler,
    updated,
)
from joint_observer.core.config.schemas import (
    ANY_JOINT,
    CONTROLLER,
    FILLER_PER_JOINT,
    OBSERVER,
    SCHEMAS,
    SIM_JOINT,
    VELOCITY_FILLER,
)
from joint_observer.core.errors import ConfigError
from joint_observer.core.schema import (
    INF,
    Kind,
    Param,
    Scalar,
    by_name,
    check_values,
    coerce,
    per_joint,
    per_joint_gain,
)

__all__ = [
    'ANY_JOINT',
    'CONTROLLER',
    'FILLER_PER_JOINT',
    'INF',
    'OBSERVER',
    'PARSERS',
    'ROS_OWN',
    'ROS_OWN_PREFIX',
    'SCHEMAS',
    'SIM_JOINT',
    'VELOCITY_FILLER',
    'ConfigError',
    'ControllerConfig',
    'JointModelConfig',
    'Kind',
    'ObserverConfig',
    'Param',
    'Scalar',
    'SimJointConfig',
    'VelocityFillerConfig',
    'by_name',
    'check_values',
    'coerce',
    'load',
    'make_estimator',
    'make_feedback',
    'make_reference',
    'make_simulator',
    'node_params',
    'parse',
    'parse_controller',
    'parse_observer',
    'parse_sim_joint',
    'parse_velocity_filler',
    'per_joint',
    'per_joint_gain',
    'read_params_file',
    'ros_own',
    'updated',
]
