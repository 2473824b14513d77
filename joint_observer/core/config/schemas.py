"""The node schemas: every parameter of sim_joint, observer, controller and velocity_filler.

Each schema (:data:`SIM_JOINT`, :data:`OBSERVER`, :data:`CONTROLLER`,
:data:`VELOCITY_FILLER`) lists the parameter names, ROS types, defaults, units, allowed
ranges and descriptions, assembled from the node's own parameters and those its model and
the estimators declare (as :mod:`.registry` lists them). The nodes declare their ROS
parameters from these; the parsers (:mod:`.parsing`) check raw values against them.
"""

from __future__ import annotations

from joint_observer.core.config import registry
from joint_observer.core.estimators import gate
from joint_observer.core.estimators.kalman import Kalman
from joint_observer.core.models.base import (
    COUNTS_PER_REVOLUTION,
    DISCRETIZATION,
    ENCODER_NOISE,
    PROCESS_NOISE,
    JointModel,
)
from joint_observer.core.schema import Param, by_name


def _joints(default: tuple[str, ...] = ('joint1',)) -> Param:
    return Param('joints', 'string_array', list(default), 'names of the joints, in the order of '
                 'every per-joint array and of effort_commands', read_only=True)


def _models_text() -> str:
    """Each model of the registry: its name and its docstring's first line."""
    texts = []
    for cls in registry.MODELS.values():
        line = (cls.__doc__ or '').strip().split('\n', 1)[0].rstrip('.')
        texts.append(f'{cls.name} ({line[:1].lower()}{line[1:]})' if line else cls.name)
    return ' or '.join(texts)


def _model(default: type[JointModel]) -> tuple[Param, ...]:
    """The ``model`` parameter, the parameters every model declares, the discretization."""
    return (Param('model', 'string', default.name, f"the joints' model: {_models_text()}",
                  choices=tuple(registry.MODELS), read_only=True),
            *registry.model_params(), DISCRETIZATION)


#: the encoder's noise and resolution, and the model's process noise
_NOISE = (ENCODER_NOISE, COUNTS_PER_REVOLUTION, PROCESS_NOISE)


SIM_JOINT: tuple[Param, ...] = (
    _joints(),
    Param('rate', 'double', 1000.0, 'integration and encoder sample rate', 'Hz', 1.0, 100000.0),
    *_model(registry.PLANT_MODEL),
    *_NOISE,
    Param('initial_position', 'double_array', [0.5], 'initial joint position', 'rad', -1e4, 1e4),
    Param('initial_velocity', 'double_array', [0.0], 'initial joint velocity', 'rad/s', -1e4, 1e4),
    Param('seed', 'integer', 0, 'seed of every random draw', '', 0, 2 ** 63 - 1),
    Param('command_timeout', 'double', 0.1, 'zero torque when effort_commands stop this long',
          's', 1e-6, 3600.0),
    Param('publish_truth', 'bool', True, 'publish joint_states_true (ground truth)'),
    Param('faults', 'string_array', [], 'faults to inject, KIND@T[+ARG] (see core.faults): '
          'dropout, nan, inf, duplicate, reorder, jump, spike, step'),
    Param('start_subscribers', 'integer', 0, 'the first sample waits (the joint at rest) until '
          'joint_states_true has this many subscribers: a recorder that must see the run from '
          'its start; 0 starts at once', '', 0, 1000, read_only=True),
    Param('lockstep', 'bool', False, 'take sample k+1 only once the command answering sample k '
          'has come on effort_commands_stamped, and publish /clock (from 1 s): the loop runs as '
          'fast as the machine allows and loses no sample; the observer and controller need '
          'use_sim_time and reliable QoS', read_only=True),
    Param('lockstep_subscribers', 'integer', 1, 'lockstep: subscribers joint_states must have '
          'before sample 0 (the observer; 2 with a recorder that must not miss the start, '
          'which must then also subscribe joint_states_true)', '', 1, 1000, read_only=True),
)


OBSERVER: tuple[Param, ...] = (
    _joints(),
    Param('estimator', 'string', registry.DEFAULT_ESTIMATOR, 'estimation algorithm',
          choices=registry.ESTIMATOR_CHOICES),
    Param('rate', 'double', 1000.0, "nominal encoder rate, at which the observer's "
          'stability is checked', 'Hz', 1.0, 100000.0),
    *_model(registry.OBSERVER_MODEL),
    *_NOISE,
    Param('output_matrix', 'double_array', [], 'C of y = C x: what the sensor measures, one '
          'value per state (an encoder: [1, 0] for [q, qdot]); empty: the encoder of the '
          "model's states, [1, 0, ...]", '', -1e9, 1e9),
    *registry.estimator_params(),
    Param('input_source', 'string', 'none', 'where the torque for the prediction comes '
          'from (a model with an input: damped_joint)',
          choices=('none', 'joint_states', 'effort_commands')),
    Param('joints_by_index', 'bool', False, 'read joint i of joints from entry i of every '
          'message, whatever its name list says (a driver that publishes no names); joints '
          'then only names the outputs', read_only=True),
    Param('timeout', 'double', 0.1, 'a gap in the samples longer than this resets the estimate',
          's', 1e-6, 3600.0),
    Param('max_effort', 'double', 1e6, 'efforts beyond +-this are rejected (input_source '
          'joint_states or effort_commands)', 'N m', 0.0, 1e308),
    Param('max_position', 'double', 1e4, 'positions beyond +-this are rejected', 'rad', 0.0, 1e12),
    *gate.PARAMS,
    Param('max_future', 'double', 1.0, 'stamps ahead of the node clock by more than this are '
          'rejected', 's', 0.0, 1e9),
    Param('diagnostics_period', 'double', 1.0, 'period of /diagnostics', 's', 0.01, 3600.0),
    Param('initial_estimate', 'double_array', [], 'x_hat at the first sample after start, '
          "one value per state ([q, qdot]: the lesson's lab's [0, 0]) for every joint or per "
          'joint; empty: from the first reading. After a reset the estimate starts from the '
          'reading', 'rad, rad/s, ...',
          -1e4, 1e4),
)


CONTROLLER: tuple[Param, ...] = (
    _joints(),
    Param('feedback_gain', 'double_array', [3.0, 2.0], 'state-feedback gain K = [k1, k2], for '
          'every joint or per joint', 'N m/rad, N m s/rad', -1e9, 1e9),
    Param('feedback_poles', 'double_array', [], 'if set: closed-loop poles (real, 1/s) placed '
          'instead of feedback_gain', '1/s', -1e9, 1e9),
    *registry.PLANT_MODEL.params,
    Param('effort_min', 'double_array', [-10.0], 'lower torque limit', 'N m', -1e9, 1e9),
    Param('effort_max', 'double_array', [10.0], 'upper torque limit', 'N m', -1e9, 1e9),
    Param('rate', 'double', 1000.0, 'expected estimate rate', 'Hz', 1.0, 100000.0),
    Param('estimate_timeout', 'double', 0.05, 'zero torque when the estimate is older than '
          'this', 's', 1e-6, 3600.0),
    Param('reference', 'string', 'constant', 'reference position',
          choices=('constant', 'step', 'sine')),
    Param('reference_offset', 'double_array', [0.0], 'reference position offset', 'rad',
          -1e4, 1e4),
    Param('reference_amplitude', 'double_array', [0.0], 'step height or sine amplitude', 'rad',
          -1e4, 1e4),
    Param('reference_frequency', 'double', 0.5, 'sine frequency', 'Hz', 0.0, 1e3),
    Param('reference_step_time', 'double', 1.0, 'time of the step after the first estimate',
          's', 0.0, 1e6),
    Param('feedforward', 'bool', False, "add u_ff = (q_ref'' + d q_ref') / b"),
    Param('allow_multiple_estimators', 'bool', False, 'act on joint_states_estimated while '
          'more than one node publishes it; false: zero torque until one is left (two '
          'sources, e.g. a second observer, would be mixed)'),
)


#: the joints the velocity filler's per-joint values are for; this name stands for the others
ANY_JOINT = '*'


#: the filler's per-joint parameters: one value, or one per entry of its ``joints``
FILLER_PER_JOINT = tuple(p.name for p in _NOISE)


#: the observer parameters the velocity filler takes as they are, for every name set
FILLER_SHARED = ('rate', 'discretization', *FILLER_PER_JOINT,
                  *(p.name for p in Kalman.params), *(p.name for p in gate.PARAMS),
                  'timeout', 'max_position', 'max_future', 'diagnostics_period')


VELOCITY_FILLER: tuple[Param, ...] = (
    Param('joints', 'string_array', [ANY_JOINT], 'the joints the per-joint values '
          '(encoder_noise, process_noise, counts_per_revolution) are for, in their order; '
          f'{ANY_JOINT!r} stands for every joint not listed (and those of messages without '
          'names); velocity is filled for every joint of each message whatever this lists',
          read_only=True),
    *(by_name(OBSERVER, name) for name in FILLER_SHARED),
    Param('keep_reported_velocity', 'bool', False, 'keep the finite velocities the message '
          'reports and fill only the missing or non-finite ones; false fills every joint '
          'from the estimate'),
)


SCHEMAS: dict[str, tuple[Param, ...]] = {
    'sim_joint': SIM_JOINT, 'observer': OBSERVER, 'controller': CONTROLLER,
    'velocity_filler': VELOCITY_FILLER}
