"""Typed, validated configuration of the three nodes: one source of truth for every parameter.

Each node has a schema (:data:`SIM_JOINT`, :data:`OBSERVER`, :data:`CONTROLLER`): the
parameter names, ROS types, defaults, units, allowed ranges and descriptions. The nodes
declare their ROS parameters from it; the CLI reads the same ROS 2 params YAML
(``node_name: {ros__parameters: {...}}``). :func:`parse` turns raw values into a frozen
config, and every refusal is a :class:`ConfigError` that names the parameter, the value
given and what is allowed.

Per-joint parameters are arrays holding one value (the same for every joint) or one per
joint in the order of ``joints``; gain matrices are flat arrays of 2 values (every joint)
or 2 per joint.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, cast

import numpy as np
import yaml
from numpy.typing import NDArray

if TYPE_CHECKING:
    from joint_observer.core.control import Reference, StateFeedback
    from joint_observer.core.estimators import Estimator
    from joint_observer.core.simulation import JointSimulator

from joint_observer.core.design import observer_gain, place, white_acceleration_noise
from joint_observer.core.errors import ConfigError, ModelError
from joint_observer.core.faults import parse_faults
from joint_observer.core.model import LinearModel, joint_model, require_observable, spectral_radius

Array = NDArray[np.float64]
Kind = Literal['double', 'integer', 'bool', 'string',
               'double_array', 'integer_array', 'string_array']
Scalar = bool | int | float | str  # one checked parameter value, or one item of an array
INF = math.inf


@dataclass(frozen=True)
class Param:
    """One parameter: name, ROS type, default, unit, inclusive range or choices, description."""

    name: str
    kind: Kind
    default: Any
    description: str
    unit: str = ''
    low: float = -INF
    high: float = INF
    choices: tuple[str, ...] = ()
    read_only: bool = False  # cannot change while the node runs

    def allowed(self) -> str:
        """What the parameter accepts, in words."""
        if self.choices:
            return 'one of ' + ', '.join(repr(c) for c in self.choices)
        what = {'double': 'a number', 'integer': 'an integer', 'bool': 'true or false',
                'string': 'a string', 'double_array': 'a list of numbers',
                'integer_array': 'a list of integers',
                'string_array': 'a list of strings'}[self.kind]
        if self.low > -INF or self.high < INF:
            what += f' in [{self.low:g}, {self.high:g}]'
        return what + (f' ({self.unit})' if self.unit else '')


def _joints(default: tuple[str, ...] = ('joint1',)) -> Param:
    return Param('joints', 'string_array', list(default), 'names of the joints, in the order of '
                 'every per-joint array and of effort_commands', read_only=True)


def _model_params() -> list[Param]:
    return [
        Param('damping', 'double_array', [0.5], 'viscous damping d of each joint', '1/s',
              0.0, 1e6),
        Param('gain', 'double_array', [1.0], 'input gain b: acceleration per unit torque',
              'rad/s^2 per N m', 1e-9, 1e9),
        Param('discretization', 'string', 'zoh', 'how the continuous model is discretized',
              choices=('zoh', 'euler')),
    ]


def _noise_params() -> list[Param]:
    return [
        Param('encoder_noise', 'double_array', [0.01], 'encoder noise standard deviation sigma',
              'rad', 0.0, 1e3),
        Param('counts_per_revolution', 'integer_array', [0],
              'encoder resolution; 0 for an unquantized reading', 'counts', 0, 2 ** 40),
        Param('process_noise', 'double_array', [1.0],
              'white acceleration noise intensity q', '(rad/s^2)^2 s', 0.0, 1e12),
    ]


SIM_JOINT: tuple[Param, ...] = (
    _joints(),
    Param('rate', 'double', 1000.0, 'integration and encoder sample rate', 'Hz', 1.0, 100000.0),
    *_model_params(),
    *_noise_params(),
    Param('initial_position', 'double_array', [0.5], 'initial joint position', 'rad', -1e4, 1e4),
    Param('initial_velocity', 'double_array', [0.0], 'initial joint velocity', 'rad/s', -1e4, 1e4),
    Param('seed', 'integer', 0, 'seed of every random draw', '', 0, 2 ** 63 - 1),
    Param('command_timeout', 'double', 0.1, 'zero torque when effort_commands stop this long',
          's', 1e-6, 3600.0),
    Param('publish_truth', 'bool', True, 'publish joint_states_true (ground truth)'),
    Param('faults', 'string_array', [], 'faults to inject, KIND@T[+ARG] (see core.faults): '
          'dropout, nan, inf, duplicate, reorder, jump'),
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
    Param('estimator', 'string', 'kalman', 'estimation algorithm',
          choices=('kalman', 'luenberger', 'finite_difference')),
    Param('rate', 'double', 1000.0, "nominal encoder rate, at which the observer's "
          'stability is checked', 'Hz', 1.0, 100000.0),
    *_model_params(),
    *_noise_params(),
    Param('output_matrix', 'double_array', [1.0, 0.0], 'C of y = C x: what the sensor measures '
          '(an encoder: [1, 0])', '', -1e9, 1e9),
    Param('observer_gain', 'double_array', [5.0, 6.0], 'Luenberger gain L = [l1, l2] of the '
          'continuous observer, for every joint or per joint', '1/s, 1/s^2', -1e9, 1e9),
    Param('observer_poles', 'double_array', [], 'if set: continuous observer poles (real, '
          '1/s, negative) placed instead of observer_gain', '1/s', -1e9, 1e9),
    Param('kalman_steady_state', 'bool', True, 'use the steady-state (DARE) gain while '
          'samples come at one period (the covariance is propagated across irregular ones '
          'until it settles again); false always propagates the covariance (Joseph form)'),
    Param('initial_velocity_std', 'double', 1.0, 'velocity uncertainty at initialization',
          'rad/s', 1e-9, 1e9),
    Param('input_source', 'string', 'joint_states', 'where the torque for the prediction comes '
          'from', choices=('joint_states', 'effort_commands', 'none')),
    Param('timeout', 'double', 0.1, 'a gap in the samples longer than this resets the estimate',
          's', 1e-6, 3600.0),
    Param('max_effort', 'double', 1e6, 'efforts beyond +-this are rejected (input_source '
          'joint_states or effort_commands)', 'N m', 0.0, 1e308),
    Param('max_position', 'double', 1e4, 'positions beyond +-this are rejected', 'rad', 0.0, 1e12),
    Param('max_future', 'double', 1.0, 'stamps ahead of the node clock by more than this are '
          'rejected', 's', 0.0, 1e9),
    Param('diagnostics_period', 'double', 1.0, 'period of /diagnostics', 's', 0.01, 3600.0),
    Param('initial_estimate', 'double_array', [], 'x_hat at the first sample after start, '
          "[q, qdot] for every joint or per joint (the lesson's lab: [0, 0]); empty: from the "
          'first reading. After a reset the estimate starts from the reading', 'rad, rad/s',
          -1e4, 1e4),
)

CONTROLLER: tuple[Param, ...] = (
    _joints(),
    Param('feedback_gain', 'double_array', [3.0, 2.0], 'state-feedback gain K = [k1, k2], for '
          'every joint or per joint', 'N m/rad, N m s/rad', -1e9, 1e9),
    Param('feedback_poles', 'double_array', [], 'if set: closed-loop poles (real, 1/s) placed '
          'instead of feedback_gain', '1/s', -1e9, 1e9),
    *_model_params()[:2],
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
)

SCHEMAS: dict[str, tuple[Param, ...]] = {
    'sim_joint': SIM_JOINT, 'observer': OBSERVER, 'controller': CONTROLLER}


# -- raw values ---------------------------------------------------------------------------------
def _refuse(param: Param, value: object, why: str = '') -> ConfigError:
    detail = f' ({why})' if why else ''
    return ConfigError(f'parameter {param.name!r}: {value!r} is not allowed{detail}; '
                       f'expected {param.allowed()}')


def _scalar(param: Param, value: object, kind: str) -> Scalar:
    if kind == 'bool':
        if not isinstance(value, bool):
            raise _refuse(param, value)
        return value
    if kind == 'string':
        if not isinstance(value, str) or (param.choices and value not in param.choices):
            raise _refuse(param, value)
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _refuse(param, value)
    if kind == 'integer' and not float(value).is_integer():
        raise _refuse(param, value)
    number = int(value) if kind == 'integer' else float(value)
    if not math.isfinite(number):
        raise _refuse(param, value, 'not finite')
    if not param.low <= number <= param.high:
        raise _refuse(param, value, 'out of range')
    return number


def coerce(param: Param, value: object) -> Scalar | list[Scalar]:
    """Check one raw value against its parameter; return it as int, float, bool, str or list."""
    if param.kind.endswith('_array'):
        if isinstance(value, (str, bytes)) or not hasattr(value, '__iter__'):
            raise _refuse(param, value)
        item_kind = param.kind.removesuffix('_array')
        items = list(cast('Iterable[object]', value))  # it has __iter__: checked above
        try:
            return [_scalar(param, v, item_kind) for v in items]
        except ConfigError:
            raise _refuse(param, items) from None
    return _scalar(param, value, param.kind)


def check_values(schema: tuple[Param, ...], raw: Mapping[str, Any]) -> dict[str, Any]:
    """Refuse unknown names (suggesting the nearest) and bad values; fill in defaults."""
    names = [p.name for p in schema]
    for key in raw:
        if key not in names:
            near = difflib.get_close_matches(str(key), names, n=1)
            hint = f"; did you mean '{near[0]}'?" if near else ''
            msg = f'unknown parameter {key!r}{hint} (known: {", ".join(names)})'
            raise ConfigError(msg)
    return {p.name: coerce(p, raw.get(p.name, p.default)) for p in schema}


# -- per-joint helpers ---------------------------------------------------------------------------
def _by_name(schema: tuple[Param, ...], name: str) -> Param:
    return next(p for p in schema if p.name == name)


def _check_joints(schema: tuple[Param, ...], joints: list[str]) -> tuple[str, ...]:
    param = _by_name(schema, 'joints')
    if not joints:
        raise _refuse(param, joints, 'at least one joint is needed')
    twice = sorted({j for j in joints if joints.count(j) > 1})
    if twice:
        raise _refuse(param, joints, f'listed twice: {", ".join(twice)}')
    if any(not j for j in joints):
        raise _refuse(param, joints, 'empty joint name')
    return tuple(joints)


def per_joint(schema: tuple[Param, ...], values: Mapping[str, Any], name: str, n: int) -> Array:
    """The per-joint array ``name`` broadcast to n joints (1 or n values given)."""
    v = values[name]
    if len(v) not in (1, n):
        raise _refuse(_by_name(schema, name), v, f'give 1 value, or 1 for each of the {n} joints')
    return np.broadcast_to(np.asarray(v, dtype=np.float64), (n,)).copy()


def per_joint_gain(schema: tuple[Param, ...], values: Mapping[str, Any], name: str,
                   n: int) -> Array:
    """The flat gain array ``name`` as (n, 2): 2 values for every joint, or 2 per joint."""
    v = values[name]
    if len(v) not in (2, 2 * n):
        raise _refuse(_by_name(schema, name), v,
                      f'give 2 values, or 2 for each of the {n} joints')
    return np.broadcast_to(np.asarray(v, dtype=np.float64).reshape(-1, 2), (n, 2)).copy()


def _models(damping: Array, gain: Array) -> tuple[LinearModel, ...]:
    return tuple(joint_model(d, b) for d, b in zip(damping, gain, strict=True))


# -- typed configs --------------------------------------------------------------------------------
@dataclass(frozen=True)
class JointModelConfig:
    """What the three nodes share: joints, their models and the discretization."""

    values: dict[str, Any] = field(repr=False)
    joints: tuple[str, ...]
    damping: Array
    gain: Array

    @property
    def n_joints(self) -> int:
        """Number of joints N."""
        return len(self.joints)

    @property
    def models(self) -> tuple[LinearModel, ...]:
        """One continuous joint model per joint."""
        return _models(self.damping, self.gain)


@dataclass(frozen=True)
class SimJointConfig(JointModelConfig):
    """Validated sim_joint parameters (see :data:`SIM_JOINT`)."""

    dt: float
    encoder_noise: Array
    process_noise: Array
    counts_per_revolution: Array
    x0: Array


@dataclass(frozen=True)
class ObserverConfig(JointModelConfig):
    """Validated observer parameters (see :data:`OBSERVER`); L is (N, 2) when luenberger."""

    encoder_noise: Array
    process_noise: Array
    counts_per_revolution: Array
    L: Array
    initial_estimate: Array | None = None  # (N, 2) rad, rad/s; None: from the first reading

    @property
    def measurement_variance(self) -> Array:
        """R per joint (rad^2): sigma^2 plus the quantization variance delta^2 / 12."""
        delta = np.where(self.counts_per_revolution > 0,
                         2 * np.pi / np.maximum(self.counts_per_revolution, 1), 0.0)
        return self.encoder_noise ** 2 + delta ** 2 / 12.0


@dataclass(frozen=True)
class ControllerConfig(JointModelConfig):
    """Validated controller parameters (see :data:`CONTROLLER`); K is (N, 2)."""

    K: Array
    effort_min: Array
    effort_max: Array


def _base(schema: tuple[Param, ...], raw: Mapping[str, Any]) -> dict[str, Any]:
    values = check_values(schema, raw)
    joints = _check_joints(schema, values['joints'])
    n = len(joints)
    return {'values': values, 'joints': joints,
            'damping': per_joint(schema, values, 'damping', n),
            'gain': per_joint(schema, values, 'gain', n)}


def parse_sim_joint(raw: Mapping[str, Any]) -> SimJointConfig:
    """Validate sim_joint parameters."""
    base = _base(SIM_JOINT, raw)
    v, n = base['values'], len(base['joints'])
    parse_faults(v['faults'])
    x0 = np.stack([per_joint(SIM_JOINT, v, 'initial_position', n),
                   per_joint(SIM_JOINT, v, 'initial_velocity', n)], axis=1)
    return SimJointConfig(**base, dt=1.0 / v['rate'],
                          encoder_noise=per_joint(SIM_JOINT, v, 'encoder_noise', n),
                          process_noise=per_joint(SIM_JOINT, v, 'process_noise', n),
                          counts_per_revolution=per_joint(SIM_JOINT, v,
                                                          'counts_per_revolution', n),
                          x0=x0)


def parse_observer(raw: Mapping[str, Any]) -> ObserverConfig:
    """Validate observer parameters, including the observer's stability at the nominal rate."""
    base = _base(OBSERVER, raw)
    v, n = base['values'], len(base['joints'])
    models = _models(base['damping'], base['gain'])
    _check_output_matrix(v, models)
    L = per_joint_gain(OBSERVER, v, 'observer_gain', n)
    if v['observer_poles']:
        L = _place_each(OBSERVER, v, 'observer_poles', models, observer=True)
    x_hat0 = (per_joint_gain(OBSERVER, v, 'initial_estimate', n) if v['initial_estimate']
              else None)
    config = ObserverConfig(**base, L=L, initial_estimate=x_hat0,
                            encoder_noise=per_joint(OBSERVER, v, 'encoder_noise', n),
                            process_noise=per_joint(OBSERVER, v, 'process_noise', n),
                            counts_per_revolution=per_joint(OBSERVER, v,
                                                            'counts_per_revolution', n))
    if v['estimator'] == 'kalman' and np.any(config.measurement_variance <= 0):
        raise _refuse(_by_name(OBSERVER, 'encoder_noise'), v['encoder_noise'],
                      'the Kalman filter needs sigma > 0 or a quantized encoder')
    if v['timeout'] < 1.0 / v['rate']:  # every sample would be a gap and reset the estimate
        raise _refuse(_by_name(OBSERVER, 'timeout'), v['timeout'],
                      f'shorter than the sample period 1 / rate = {1.0 / v["rate"]:g} s')
    if v['estimator'] == 'luenberger':
        _check_observer_stable(config)
    return config


def _check_output_matrix(v: Mapping[str, Any], models: tuple[LinearModel, ...]) -> None:
    """Refuse a C of the wrong shape, one that leaves a state unobservable, or a non-encoder C."""
    param = _by_name(OBSERVER, 'output_matrix')
    C = v['output_matrix']
    if len(C) != 2:
        raise _refuse(param, C, f'expected 2 values (shape (1, 2)), found {len(C)}')
    try:
        for m in models:
            require_observable(m.A, np.array([C], dtype=np.float64), 'output_matrix')
    except ModelError as exc:
        raise _refuse(param, C, str(exc)) from None
    if C != [1.0, 0.0]:
        raise _refuse(param, C, 'the estimators take an encoder reading: C = [1, 0]')


def _place_each(schema: tuple[Param, ...], v: Mapping[str, Any], name: str,
                models: tuple[LinearModel, ...], *, observer: bool) -> Array:
    param = _by_name(schema, name)
    poles = v[name]
    if len(poles) != 2:
        raise _refuse(param, poles, 'give the 2 poles of the joint')
    if any(p >= 0 for p in poles):
        raise _refuse(param, poles, 'poles must be < 0 for a stable loop')
    try:
        if observer:
            return np.stack([observer_gain(m.A, m.C, poles)[:, 0] for m in models])
        return np.stack([place(m.A, m.B, poles)[0] for m in models])
    except ModelError as exc:
        raise _refuse(param, poles, str(exc)) from None


def _check_observer_stable(config: ObserverConfig) -> None:
    """Refuse an L whose discrete error dynamics at the nominal rate do not decay."""
    from joint_observer.core.estimators import Luenberger

    v = config.values
    param = _by_name(OBSERVER, 'observer_poles' if v['observer_poles'] else 'observer_gain')
    try:
        observer = Luenberger(config.models, config.L[:, :, None],
                              discretization=v['discretization'])
    except ModelError as exc:  # unstable already in continuous time
        raise _refuse(param, v[param.name], str(exc)) from None
    F = observer.error_matrix(1.0 / v['rate'])
    for i, name in enumerate(config.joints):
        radius = spectral_radius(F[i])
        if radius >= 1.0:
            raise _refuse(param, v[param.name], f'the observer of {name} is unstable at '
                          f'{v["rate"]:g} Hz: spectral radius {radius:.6f} >= 1')


def parse_controller(raw: Mapping[str, Any]) -> ControllerConfig:
    """Validate controller parameters: gains, limits, watchdog against the estimate rate."""
    base = _base(CONTROLLER, raw)
    v, n = base['values'], len(base['joints'])
    K = per_joint_gain(CONTROLLER, v, 'feedback_gain', n)
    if v['feedback_poles']:
        K = _place_each(CONTROLLER, v, 'feedback_poles', _models(base['damping'], base['gain']),
                        observer=False)
    lo = per_joint(CONTROLLER, v, 'effort_min', n)
    hi = per_joint(CONTROLLER, v, 'effort_max', n)
    if np.any(lo > hi):
        raise _refuse(_by_name(CONTROLLER, 'effort_min'), v['effort_min'],
                      f'effort_min must be <= effort_max {v["effort_max"]}')
    if v['estimate_timeout'] < 1.0 / v['rate']:
        raise _refuse(_by_name(CONTROLLER, 'estimate_timeout'), v['estimate_timeout'],
                      f'shorter than the estimate period 1 / rate = {1.0 / v["rate"]:g} s')
    for name in ('reference_offset', 'reference_amplitude'):
        per_joint(CONTROLLER, v, name, n)
    return ControllerConfig(**base, K=K, effort_min=lo, effort_max=hi)


PARSERS = {'sim_joint': parse_sim_joint, 'observer': parse_observer,
           'controller': parse_controller}


def parse(node: str, raw: Mapping[str, Any]) -> JointModelConfig:
    """Validate the raw parameters of ``node`` ('sim_joint', 'observer' or 'controller')."""
    if node not in PARSERS:
        msg = f'unknown node {node!r}; expected one of {", ".join(PARSERS)}'
        raise ConfigError(msg)
    return PARSERS[node](raw)


def updated(config: JointModelConfig, node: str, changes: Mapping[str, Any]) -> JointModelConfig:
    """Validate ``changes`` to a running node's config as a whole; read-only ones are refused."""
    schema = SCHEMAS[node]
    for name, value in changes.items():
        param = next((p for p in schema if p.name == name), None)
        if param is not None and param.read_only and coerce(param, value) != config.values[name]:
            msg = (f'parameter {name!r} cannot change while the node runs '
                   '(restart it with the new value)')
            raise ConfigError(msg)
    return parse(node, {**config.values, **changes})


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


def kalman_noise(config: ObserverConfig) -> tuple[Array, Array]:
    """Continuous Q (N, 2, 2) and R (N,) of the observer's Kalman filter."""
    Q = np.stack([white_acceleration_noise(q) for q in config.process_noise])
    return Q, config.measurement_variance


def make_estimator(config: ObserverConfig) -> Estimator:
    """The estimator the observer config asks for."""
    from joint_observer.core.estimators import FiniteDifference, Kalman, Luenberger

    v = config.values
    if v['estimator'] == 'finite_difference':
        return FiniteDifference(config.models, discretization=v['discretization'])
    if v['estimator'] == 'luenberger':
        return Luenberger(config.models, config.L[:, :, None], discretization=v['discretization'])
    Q, R = kalman_noise(config)
    return Kalman(config.models, Q, R, steady_state=v['kalman_steady_state'],
                  initial_velocity_std=v['initial_velocity_std'],
                  discretization=v['discretization'])


def make_simulator(config: SimJointConfig) -> JointSimulator:
    """The simulated joints of a sim_joint config."""
    from joint_observer.core.simulation import JointSimulator

    v = config.values
    return JointSimulator(config.models, dt=config.dt, encoder_noise=config.encoder_noise,
                          process_noise=config.process_noise,
                          counts_per_revolution=config.counts_per_revolution, x0=config.x0,
                          seed=v['seed'], discretization=v['discretization'])


def make_feedback(config: ControllerConfig) -> StateFeedback:
    """The control law of a controller config."""
    from joint_observer.core.control import StateFeedback

    return StateFeedback(config.K, effort_min=config.effort_min, effort_max=config.effort_max,
                         timeout=config.values['estimate_timeout'])


def make_reference(config: ControllerConfig) -> Reference:
    """The reference trajectory of a controller config."""
    from joint_observer.core.control import Reference

    v, n = config.values, config.n_joints
    return Reference(kind=v['reference'],
                     offset=per_joint(CONTROLLER, v, 'reference_offset', n),
                     amplitude=per_joint(CONTROLLER, v, 'reference_amplitude', n),
                     frequency=v['reference_frequency'], step_time=v['reference_step_time'])
