"""The typed, validated configs of the nodes, and the parsers that build them from raw values.

:func:`parse` checks raw values (a params file's section, a ROS parameter set) against the
node's schema (:mod:`.schemas`; coercion: :mod:`joint_observer.core.schema`) and returns a
frozen config; every refusal is a :class:`ConfigError` that names the parameter, the value
given and what is allowed. The estimators and the models build themselves from these
configs through the protocols they declare (``from_config``); :mod:`.factories` calls them.
A type and its parser are one job here: the velocity filler's config parses the observer
config of each set of joints it meets (:meth:`VelocityFillerConfig.observer`).

Per-joint parameters are arrays holding one value (the same for every joint) or one per
joint in the order of ``joints``; gain matrices and states are flat arrays of n values
(every joint) or n per joint, n the number of states of the model (2 for [q, qdot]).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal, cast

import numpy as np

from joint_observer.core.config import registry
from joint_observer.core.config.schemas import (
    ANY_JOINT,
    CONTROLLER,
    FILLER_PER_JOINT,
    FILLER_SHARED,
    OBSERVER,
    SCHEMAS,
    SIM_JOINT,
    VELOCITY_FILLER,
)
from joint_observer.core.errors import ConfigError, ModelError
from joint_observer.core.estimators import gate
from joint_observer.core.estimators.kalman import Kalman
from joint_observer.core.estimators.luenberger import Luenberger
from joint_observer.core.linear.design import place_each
from joint_observer.core.linear.system import Discretization, LinearModel, require_observable
from joint_observer.core.models.base import JointModel, JointNoise
from joint_observer.core.plant.faults import parse_faults
from joint_observer.core.schema import (
    Array,
    Param,
    by_name,
    check_values,
    coerce,
    per_joint,
    per_joint_gain,
    refuse,
)
from joint_observer.core.state import POSITION, VELOCITY, StateLayout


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
    (``Estimator.settings_of(config)``); ``noise`` the joints' Q and R, computed once from
    process_noise, encoder_noise and counts_per_revolution (:meth:`JointNoise.of`), which
    every estimator takes; ``L`` is the Luenberger gain (N, n), which the analysis reports
    whatever the estimator.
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
    noise: JointNoise = field(repr=False)
    initial_estimate: Array | None = None  # (N, n) rad, rad/s; None: from the first reading

    @property
    def L(self) -> Array:
        """The Luenberger gain (N, n): observer_gain, or placed at observer_poles.

        Raises:
            ConfigError: the config gives no gain for its model's states.

        """
        return Luenberger.settings_of(self).gain()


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
        raw = {name: self.values[name] for name in FILLER_SHARED}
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
    encoder_noise = per_joint(OBSERVER, v, 'encoder_noise', n)
    process_noise = per_joint(OBSERVER, v, 'process_noise', n)
    counts = per_joint(OBSERVER, v, 'counts_per_revolution', n)
    config = ObserverConfig(**base, settings=settings, initial_estimate=x_hat0,
                            noise=JointNoise.of(models, process_noise, encoder_noise, counts),
                            estimator=v['estimator'], rate=v['rate'],
                            discretization=cast('Discretization', v['discretization']),
                            encoder_noise=encoder_noise, process_noise=process_noise,
                            counts_per_revolution=counts,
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


