"""Typed, validated configuration of the three nodes: one source of truth for every parameter.

Each node has a schema (:data:`SIM_JOINT`, :data:`OBSERVER`, :data:`CONTROLLER`): the
parameter names, ROS types, defaults, units, allowed ranges and descriptions, assembled
here from the node's own parameters and those its model (:mod:`joint_observer.core.models`)
and the estimators (:mod:`joint_observer.core.estimators`) declare, as
:mod:`joint_observer.core.config.registry` lists them. The nodes declare their ROS parameters
from it; the CLI reads the same ROS 2 params YAML (``node_name: {ros__parameters: {...}}``).
:func:`parse` turns raw values into a frozen config (coercion: :mod:`.schema`), and every
refusal is a :class:`ConfigError` that names the parameter, the value given and what is
allowed. The estimators and the simulator build themselves from these configs
(``from_config``); :func:`make_estimator` and the other factories only call them.

Per-joint parameters are arrays holding one value (the same for every joint) or one per
joint in the order of ``joints``; gain matrices and states are flat arrays of n values
(every joint) or n per joint, n the number of states of the model (2 for [q, qdot]).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, cast

import numpy as np
import yaml

if TYPE_CHECKING:
    from joint_observer.core.estimators import Estimator
    from joint_observer.core.plant.control import Reference, StateFeedback
    from joint_observer.core.plant.simulation import JointSimulator

from joint_observer.core.config import registry
from joint_observer.core.errors import ConfigError, ModelError
from joint_observer.core.estimators import gate
from joint_observer.core.estimators.kalman import Kalman, kalman_noise
from joint_observer.core.estimators.luenberger import Luenberger
from joint_observer.core.linear.design import place_each
from joint_observer.core.linear.system import Discretization, LinearModel, require_observable
from joint_observer.core.models.base import (
    COUNTS_PER_REVOLUTION,
    DISCRETIZATION,
    ENCODER_NOISE,
    PROCESS_NOISE,
    JointModel,
)
from joint_observer.core.plant.faults import parse_faults
from joint_observer.core.schema import (
    INF,
    Array,
    Kind,
    Param,
    Scalar,
    by_name,
    check_values,
    coerce,
    per_joint,
    per_joint_gain,
    refuse,
)
from joint_observer.core.state import POSITION, VELOCITY, StateLayout

__all__ = [
    'CONTROLLER', 'INF', 'OBSERVER', 'PARSERS', 'ROS_OWN', 'ROS_OWN_PREFIX', 'SCHEMAS',
    'SIM_JOINT', 'VELOCITY_FILLER', 'ControllerConfig', 'JointModelConfig', 'Kind',
    'ObserverConfig', 'Param', 'Scalar', 'SimJointConfig', 'VelocityFillerConfig',
    'check_values', 'coerce', 'kalman_noise', 'load', 'make_estimator', 'make_feedback',
    'make_reference', 'make_simulator', 'node_params', 'parse', 'parse_controller',
    'parse_observer', 'parse_sim_joint', 'parse_velocity_filler', 'per_joint',
    'per_joint_gain', 'read_params_file', 'ros_own', 'updated',
]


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
_FILLER_SHARED = ('rate', 'discretization', *FILLER_PER_JOINT,
                  *(p.name for p in Kalman.params), *(p.name for p in gate.PARAMS),
                  'timeout', 'max_position', 'max_future', 'diagnostics_period')

VELOCITY_FILLER: tuple[Param, ...] = (
    Param('joints', 'string_array', [ANY_JOINT], 'the joints the per-joint values '
          '(encoder_noise, process_noise, counts_per_revolution) are for, in their order; '
          f'{ANY_JOINT!r} stands for every joint not listed (and those of messages without '
          'names); velocity is filled for every joint of each message whatever this lists',
          read_only=True),
    *(by_name(OBSERVER, name) for name in _FILLER_SHARED),
    Param('keep_reported_velocity', 'bool', False, 'keep the finite velocities the message '
          'reports and fill only the missing or non-finite ones; false fills every joint '
          'from the estimate'),
)

SCHEMAS: dict[str, tuple[Param, ...]] = {
    'sim_joint': SIM_JOINT, 'observer': OBSERVER, 'controller': CONTROLLER,
    'velocity_filler': VELOCITY_FILLER}


# -- joints ---------------------------------------------------------------------------------------
def _check_joints(schema: tuple[Param, ...], joints: list[str]) -> tuple[str, ...]:
    param = by_name(schema, 'joints')
    if not joints:
        raise refuse(param, joints, 'at least one joint is needed')
    twice = sorted({j for j in joints if joints.count(j) > 1})
    if twice:
        raise refuse(param, joints, f'listed twice: {", ".join(twice)}')
    if any(not j for j in joints):
        raise refuse(param, joints, 'empty joint name')
    return tuple(joints)


def _check_model_params(values: Mapping[str, Any], model: type[JointModel]) -> None:
    """Refuse a parameter of another model set away from its default: it would do nothing."""
    own = {p.name for p in model.params}
    for param in registry.model_params():
        if param.name in own or param.name not in values:
            continue
        if values[param.name] != coerce(param, param.default):
            owners = [m.name for m in registry.MODELS.values()
                      if any(p.name == param.name for p in m.params)]
            raise refuse(param, values[param.name],
                         f'model {model.name!r} has no {param.name}; set model: '
                         f'{" or ".join(owners)} to use it')


# -- typed configs --------------------------------------------------------------------------------
@dataclass(frozen=True)
class JointModelConfig:
    """What the three nodes share: joints, their models and the discretization.

    ``values`` holds every checked parameter by name, as given; the typed attributes are
    what the code reads.
    """

    values: dict[str, Any] = field(repr=False)
    joints: tuple[str, ...]
    damping: Array
    gain: Array
    #: the model of every joint: the node's ``model`` parameter (the controller's:
    #: :data:`registry.PLANT_MODEL`), or the class a parser is given
    model: type[JointModel] = field(default=registry.PLANT_MODEL, kw_only=True, repr=False)

    @property
    def n_joints(self) -> int:
        """Number of joints N."""
        return len(self.joints)

    @property
    def layout(self) -> StateLayout:
        """The states of the joints' model."""
        return self.model.layout

    @property
    def models(self) -> tuple[LinearModel, ...]:
        """One continuous joint model per joint."""
        return self.model.from_config(self)


@dataclass(frozen=True, kw_only=True)
class SimJointConfig(JointModelConfig):
    """Validated sim_joint parameters (see :data:`SIM_JOINT`)."""

    dt: float
    encoder_noise: Array
    process_noise: Array
    counts_per_revolution: Array
    x0: Array
    seed: int
    discretization: Discretization
    rate: float  # Hz
    command_timeout: float  # s
    publish_truth: bool
    faults: tuple[str, ...]
    start_subscribers: int
    lockstep: bool
    lockstep_subscribers: int


@dataclass(frozen=True, kw_only=True)
class ObserverConfig(JointModelConfig):
    """Validated observer parameters (see :data:`OBSERVER`).

    ``settings`` holds each registered estimator's own parameters, by its name
    (``Estimator.settings_of(config)``); ``L`` is the Luenberger gain (N, n), which the
    analysis reports whatever the estimator.
    """

    estimator: str
    rate: float  # Hz
    discretization: Discretization
    encoder_noise: Array
    process_noise: Array
    counts_per_revolution: Array
    input_source: str
    joints_by_index: bool
    timeout: float  # s
    max_effort: float  # N m
    max_position: float  # rad
    max_future: float  # s
    diagnostics_period: float  # s
    settings: Mapping[str, object] = field(repr=False)
    initial_estimate: Array | None = None  # (N, n) rad, rad/s; None: from the first reading

    @property
    def L(self) -> Array:
        """The Luenberger gain (N, n): observer_gain, or placed at observer_poles.

        Raises:
            ConfigError: the config gives no gain for its model's states.

        """
        return Luenberger.settings_of(self).gain()

    @property
    def measurement_variance(self) -> Array:
        """R per joint (rad^2): sigma^2 plus the quantization variance delta^2 / 12."""
        delta: Array = np.where(self.counts_per_revolution > 0,
                                2 * np.pi / np.maximum(self.counts_per_revolution, 1), 0.0)
        return self.encoder_noise ** 2 + delta ** 2 / 12.0


@dataclass(frozen=True, kw_only=True)
class ControllerConfig(JointModelConfig):
    """Validated controller parameters (see :data:`CONTROLLER`); K is (N, n)."""

    K: Array
    effort_min: Array
    effort_max: Array
    rate: float  # Hz
    estimate_timeout: float  # s
    reference: Literal['constant', 'step', 'sine']
    reference_offset: Array  # rad
    reference_amplitude: Array  # rad
    reference_frequency: float  # Hz
    reference_step_time: float  # s
    feedforward: bool
    allow_multiple_estimators: bool


@dataclass(frozen=True, kw_only=True)
class VelocityFillerConfig(JointModelConfig):
    """Validated velocity_filler parameters (see :data:`VELOCITY_FILLER`).

    ``joints`` are the joints the per-joint values are for (:data:`ANY_JOINT` for the
    others); the model is white acceleration (no damping, no gain, no input), estimated by
    the Kalman filter. :meth:`observer` is the observer config of one set of joints.
    """

    rate: float  # Hz, the nominal sample rate
    keep_reported_velocity: bool
    diagnostics_period: float  # s
    timeout: float  # s

    def observer(self, joints: tuple[str, ...], *, by_index: bool = False) -> ObserverConfig:
        """The observer config estimating ``joints`` (entry i of each message, ``by_index``).

        Each joint takes its own per-joint values if ``joints`` of this config lists it,
        else those of :data:`ANY_JOINT` (an unnamed joint: those of :data:`ANY_JOINT`).
        """
        listed = self.joints
        fallback = listed.index(ANY_JOINT) if ANY_JOINT in listed else 0
        where = [fallback if by_index or j not in listed else listed.index(j) for j in joints]
        raw = {name: self.values[name] for name in _FILLER_SHARED}
        for name in FILLER_PER_JOINT:
            values = self.values[name]
            raw[name] = values if len(values) == 1 else [values[i] for i in where]
        raw.update(joints=list(joints), estimator=Kalman.name, input_source='none',
                   model=self.model.name, joints_by_index=by_index)
        return parse_observer(raw)


def _base(schema: tuple[Param, ...], raw: Mapping[str, Any], model: type[JointModel] | None
          ) -> dict[str, Any]:
    values = check_values(schema, raw)
    joints = _check_joints(schema, values['joints'])
    if model is None:
        model = (registry.model_class(values['model']) if 'model' in values
                 else registry.PLANT_MODEL)
        _check_model_params(values, model)
    n = len(joints)
    return {'values': values, 'joints': joints,
            'damping': per_joint(schema, values, 'damping', n),
            'gain': per_joint(schema, values, 'gain', n), 'model': model}


def parse_sim_joint(raw: Mapping[str, Any], *,
                    model: type[JointModel] | None = None) -> SimJointConfig:
    """Validate sim_joint parameters."""
    base = _base(SIM_JOINT, raw, model)
    v, n = base['values'], len(base['joints'])
    parse_faults(v['faults'])
    x0 = np.zeros((n, base['model'].layout.n))  # the derivatives beyond qdot start at 0
    x0[:, POSITION] = per_joint(SIM_JOINT, v, 'initial_position', n)
    x0[:, VELOCITY] = per_joint(SIM_JOINT, v, 'initial_velocity', n)
    return SimJointConfig(**base, dt=1.0 / v['rate'],
                          encoder_noise=per_joint(SIM_JOINT, v, 'encoder_noise', n),
                          process_noise=per_joint(SIM_JOINT, v, 'process_noise', n),
                          counts_per_revolution=per_joint(SIM_JOINT, v,
                                                          'counts_per_revolution', n),
                          x0=x0, seed=v['seed'],
                          discretization=cast('Discretization', v['discretization']),
                          rate=v['rate'], command_timeout=v['command_timeout'],
                          publish_truth=v['publish_truth'], faults=tuple(v['faults']),
                          start_subscribers=v['start_subscribers'], lockstep=v['lockstep'],
                          lockstep_subscribers=v['lockstep_subscribers'])


def parse_observer(raw: Mapping[str, Any], *,
                   model: type[JointModel] | None = None) -> ObserverConfig:
    """Validate observer parameters, including the observer's stability at the nominal rate.

    Each registered estimator reads its own parameters (``Estimator.settings``); the
    configured one then checks the whole config (``Estimator.check``).
    """
    base = _base(OBSERVER, raw, model)
    v, n = base['values'], len(base['joints'])
    models = JointModelConfig(**base).models
    model = base['model']
    _check_output_matrix(v, models, model.layout)
    settings = {name: cls.settings(v, models) for name, cls in registry.ESTIMATORS.items()}
    x_hat0 = (per_joint_gain(OBSERVER, v, 'initial_estimate', n, width=model.layout.n)
              if v['initial_estimate'] else None)
    config = ObserverConfig(**base, settings=settings, initial_estimate=x_hat0,
                            estimator=v['estimator'], rate=v['rate'],
                            discretization=cast('Discretization', v['discretization']),
                            encoder_noise=per_joint(OBSERVER, v, 'encoder_noise', n),
                            process_noise=per_joint(OBSERVER, v, 'process_noise', n),
                            counts_per_revolution=per_joint(OBSERVER, v,
                                                            'counts_per_revolution', n),
                            input_source=v['input_source'],
                            joints_by_index=v['joints_by_index'], timeout=v['timeout'],
                            max_effort=v['max_effort'], max_position=v['max_position'],
                            max_future=v['max_future'],
                            diagnostics_period=v['diagnostics_period'])
    if config.timeout < 1.0 / config.rate:  # every sample would be a gap and reset the estimate
        raise refuse(by_name(OBSERVER, 'timeout'), config.timeout,
                     f'shorter than the sample period 1 / rate = {1.0 / config.rate:g} s')
    gate.check_gate(v[gate.OUTLIER_THRESHOLD.name])
    registry.estimator_class(config.estimator).check(config)
    return config


def _check_output_matrix(v: Mapping[str, Any], models: tuple[LinearModel, ...],
                         layout: StateLayout) -> None:
    """Refuse a C of the wrong shape, one that leaves a state unobservable, or a non-encoder C."""
    param = by_name(OBSERVER, 'output_matrix')
    n = layout.n
    encoder = [1.0 if i == POSITION else 0.0 for i in range(n)]
    C = v['output_matrix'] or encoder
    if len(C) != n:
        raise refuse(param, C, f'expected {n} values (shape (1, {n})), found {len(C)}')
    try:
        for m in models:
            require_observable(m.A, np.array([C], dtype=np.float64), 'output_matrix')
    except ModelError as exc:
        raise refuse(param, C, str(exc)) from None
    if encoder != C:
        shown = ', '.join('1' if i == POSITION else '0' for i in range(n))
        raise refuse(param, C, f'the estimators take an encoder reading: C = [{shown}]')


def parse_controller(raw: Mapping[str, Any], *,
                     model: type[JointModel] | None = None) -> ControllerConfig:
    """Validate controller parameters: gains, limits, watchdog against the estimate rate."""
    base = _base(CONTROLLER, raw, model)
    v, n = base['values'], len(base['joints'])
    K = per_joint_gain(CONTROLLER, v, 'feedback_gain', n, width=base['model'].layout.n)
    if v['feedback_poles']:
        try:
            K = place_each(JointModelConfig(**base).models, v['feedback_poles'], observer=False)
        except ModelError as exc:
            raise refuse(by_name(CONTROLLER, 'feedback_poles'), v['feedback_poles'],
                         str(exc)) from None
    lo = per_joint(CONTROLLER, v, 'effort_min', n)
    hi = per_joint(CONTROLLER, v, 'effort_max', n)
    if np.any(lo > hi):
        raise refuse(by_name(CONTROLLER, 'effort_min'), v['effort_min'],
                     f'effort_min must be <= effort_max {v["effort_max"]}')
    if v['estimate_timeout'] < 1.0 / v['rate']:
        raise refuse(by_name(CONTROLLER, 'estimate_timeout'), v['estimate_timeout'],
                     f'shorter than the estimate period 1 / rate = {1.0 / v["rate"]:g} s')
    return ControllerConfig(**base, K=K, effort_min=lo, effort_max=hi, rate=v['rate'],
                            estimate_timeout=v['estimate_timeout'],
                            reference=v['reference'],
                            reference_offset=per_joint(CONTROLLER, v, 'reference_offset', n),
                            reference_amplitude=per_joint(CONTROLLER, v,
                                                          'reference_amplitude', n),
                            reference_frequency=v['reference_frequency'],
                            reference_step_time=v['reference_step_time'],
                            feedforward=v['feedforward'],
                            allow_multiple_estimators=v['allow_multiple_estimators'])


def parse_velocity_filler(raw: Mapping[str, Any], *,
                          model: type[JointModel] | None = None) -> VelocityFillerConfig:
    """Validate velocity_filler parameters, as the observer of its listed joints would.

    The per-joint arrays hold one value or one per entry of ``joints``; with one per
    entry, ``joints`` must list :data:`ANY_JOINT`, whose values every other joint takes.
    """
    if model is not None and model is not registry.OBSERVER_MODEL:
        msg = (f'the velocity filler is model-free ({registry.OBSERVER_MODEL.name}), '
               f'not {model.name}')
        raise ConfigError(msg)
    values = check_values(VELOCITY_FILLER, raw)
    joints = _check_joints(VELOCITY_FILLER, values['joints'])
    for name in FILLER_PER_JOINT:
        if len(values[name]) not in (1, len(joints)):
            raise refuse(by_name(VELOCITY_FILLER, name), values[name],
                         f'give 1 value (every joint), or 1 per entry of joints {list(joints)}')
        if len(values[name]) > 1 and ANY_JOINT not in joints:
            raise refuse(by_name(VELOCITY_FILLER, 'joints'), values['joints'],
                         f'{name} gives a value per joint: list {ANY_JOINT!r} too, for '
                         'the joints not named')
    empty = np.zeros(0)
    config = VelocityFillerConfig(values=values, joints=joints, damping=empty, gain=empty,
                                  model=registry.OBSERVER_MODEL, rate=values['rate'],
                                  keep_reported_velocity=values['keep_reported_velocity'],
                                  diagnostics_period=values['diagnostics_period'],
                                  timeout=values['timeout'])
    config.observer(joints)  # refuses what the observer of these joints would
    return config


PARSERS = {'sim_joint': parse_sim_joint, 'observer': parse_observer,
           'controller': parse_controller, 'velocity_filler': parse_velocity_filler}


def parse(node: str, raw: Mapping[str, Any], *,
          model: type[JointModel] | None = None) -> JointModelConfig:
    """Validate the raw parameters of ``node`` (a key of :data:`PARSERS`).

    The joints' model is the node's ``model`` parameter (the controller's is
    :data:`registry.PLANT_MODEL`); ``model`` gives a class instead, one not registered.
    """
    if node not in PARSERS:
        msg = f'unknown node {node!r}; expected one of {", ".join(PARSERS)}'
        raise ConfigError(msg)
    return PARSERS[node](raw, model=model)


def updated(config: JointModelConfig, node: str, changes: Mapping[str, Any]) -> JointModelConfig:
    """Validate ``changes`` to a running node's config as a whole; read-only ones are refused."""
    schema = SCHEMAS[node]
    for name, value in changes.items():
        param = next((p for p in schema if p.name == name), None)
        if param is not None and param.read_only and coerce(param, value) != config.values[name]:
            msg = (f'parameter {name!r} cannot change while the node runs '
                   '(restart it with the new value)')
            raise ConfigError(msg)
    return parse(node, {**config.values, **changes}, model=config.model)


# -- params files ---------------------------------------------------------------------------------
def read_params_file(path: str | Path) -> dict[str, dict[str, Any]]:
    """Read a ROS 2 params YAML: {node name: ros__parameters} (names without a leading '/')."""
    path = Path(path)
    try:
        text = path.read_text(encoding='utf-8')
    except OSError as exc:
        msg = f'cannot read params file {path}: {exc.strerror or exc}'
        raise ConfigError(msg) from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, 'problem_mark', None)
        where = f' at line {mark.line + 1}, column {mark.column + 1}' if mark else ''
        msg = f'params file {path} is not valid YAML{where}: {getattr(exc, "problem", exc)}'
        raise ConfigError(msg) from None
    if not isinstance(data, dict):
        msg = f'params file {path}: expected a mapping of node names to ros__parameters'
        raise ConfigError(msg)
    sections: dict[str, dict[str, Any]] = {}
    for node, body in data.items():
        if not isinstance(body, dict) or not isinstance(body.get('ros__parameters'), dict):
            msg = f'params file {path}: section {node!r} has no ros__parameters mapping'
            raise ConfigError(msg)
        sections[str(node).lstrip('/')] = dict(body['ros__parameters'])
    return sections


#: parameters rclpy itself declares or accepts on every node, and the QoS overrides' prefix
ROS_OWN = ('use_sim_time', 'start_type_description_service')
ROS_OWN_PREFIX = 'qos_overrides.'


def ros_own(name: str) -> bool:
    """Whether parameter ``name`` is rclpy's (``use_sim_time``, a QoS override), not ours."""
    return name in ROS_OWN or name.startswith(ROS_OWN_PREFIX)


def node_params(path: str | Path, node: str) -> dict[str, Any]:
    """The raw parameters for ``node`` in a params file: its section over the ``/**`` one.

    A section named with a namespace (``ns/observer``) also matches. Refuses a file that
    has neither, naming the sections it has. rclpy's own parameters (:func:`ros_own`) are
    left out: the node's rclpy takes them.
    """
    sections = read_params_file(path)
    mine = [k for k in sections if k == node or k.endswith('/' + node)]
    if not mine and '**' not in sections:
        msg = (f'params file {path} has no section for node {node!r} '
               f'(found: {", ".join(sections) or "none"})')
        raise ConfigError(msg)
    merged = dict(sections.get('**', {}))
    for key in mine:
        merged.update(sections[key])
    return {name: value for name, value in merged.items() if not ros_own(name)}


def load(path: str | Path, node: str) -> JointModelConfig:
    """Read and validate ``node``'s parameters from a params file."""
    try:
        return parse(node, node_params(path, node))
    except ConfigError as exc:
        msg = f'{path} [{node}]: {exc}'
        raise ConfigError(msg) from None


def make_estimator(config: ObserverConfig) -> Estimator:
    """The estimator the observer config asks for, built by its class from the config."""
    return registry.estimator_class(config.estimator).from_config(config)


def make_simulator(config: SimJointConfig) -> JointSimulator:
    """The simulated joints of a sim_joint config."""
    from joint_observer.core.plant.simulation import JointSimulator

    return JointSimulator.from_config(config)


def make_feedback(config: ControllerConfig) -> StateFeedback:
    """The control law of a controller config."""
    from joint_observer.core.plant.control import StateFeedback

    return StateFeedback(config.K, effort_min=config.effort_min, effort_max=config.effort_max,
                         timeout=config.estimate_timeout)


def make_reference(config: ControllerConfig) -> Reference:
    """The reference trajectory of a controller config."""
    from joint_observer.core.plant.control import Reference

    return Reference(kind=config.reference, offset=config.reference_offset,
                     amplitude=config.reference_amplitude,
                     frequency=config.reference_frequency, step_time=config.reference_step_time)
