"""ROS parameters from the core's schemas: declared, read, watched, and params files checked.

Every :class:`~joint_observer.core.config.Param` of a node's schema becomes a ROS parameter
with a :class:`ParameterDescriptor` (type, description with unit and allowed values,
range for scalars, read-only where the schema says so). The declared values are parsed by
the core (:func:`joint_observer.core.config.parse`), so a bad value is refused with the
core's words: the parameter, the value and what is allowed. At start that is one line on
stderr and exit code 2 (:func:`joint_observer.nodes.runtime.run`); at run time it is the
``reason`` of an unsuccessful ``SetParametersResult`` and nothing changes (:func:`watch`).

A statically typed array parameter left empty (an empty list in a params file arrives as
NOT_SET, and ``[]`` cannot be declared as a typed value in rclpy) reads as ``[]``.

The nodes' topics take ROS 2's QoS overrides (:data:`OVERRIDABLE`).
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from typing import Any

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos_overriding_options import QoSOverridingOptions

from joint_observer.core import config
from joint_observer.core.config import JointModelConfig, Param
from joint_observer.core.errors import ConfigError

#: the nodes' topics take ROS 2's QoS overrides (``qos_overrides./TOPIC.publisher.depth``,
#: ``...subscription.reliability``: history, depth and reliability), as lockstep sets them
OVERRIDABLE = QoSOverridingOptions.with_default_policies()

TYPES = {
    'double': Parameter.Type.DOUBLE, 'integer': Parameter.Type.INTEGER,
    'bool': Parameter.Type.BOOL, 'string': Parameter.Type.STRING,
    'double_array': Parameter.Type.DOUBLE_ARRAY, 'integer_array': Parameter.Type.INTEGER_ARRAY,
    'string_array': Parameter.Type.STRING_ARRAY,
}


def descriptor(param: Param) -> ParameterDescriptor:
    """The ROS descriptor of one schema parameter."""
    unit = f' [{param.unit}]' if param.unit else ''
    desc = ParameterDescriptor(
        name=param.name, type=TYPES[param.kind].value,
        description=f'{param.description}{unit}', additional_constraints=param.allowed(),
        read_only=param.read_only)
    if param.kind == 'double' and param.low > -config.INF and param.high < config.INF:
        desc.floating_point_range = [
            FloatingPointRange(from_value=float(param.low), to_value=float(param.high), step=0.0)]
    if param.kind == 'integer' and param.low > -config.INF and param.high < config.INF:
        desc.integer_range = [
            IntegerRange(from_value=int(param.low), to_value=int(param.high), step=0)]
    return desc


def _initial(param: Param) -> object:
    """The default as the exact Python type ROS expects, or the bare type for an empty list."""
    if param.kind.endswith('_array') and not param.default:
        return TYPES[param.kind]
    if param.kind == 'double':
        return float(param.default)
    if param.kind == 'double_array':
        return [float(v) for v in param.default]
    return param.default


def as_raw(param: Param, value: object) -> object:
    """A ROS parameter value as the core's raw value (arrays as lists, NOT_SET arrays as [])."""
    if param.kind.endswith('_array'):
        return [] if value is None else list(value)  # type: ignore[call-overload]
    return value


def _refusal(param: Param, value: object) -> ConfigError:
    """The core's refusal of ``value``; for an integer given to a double, say so."""
    try:
        config.coerce(param, value)
    except ConfigError as exc:
        return exc
    hint = ''
    if param.kind == 'double' and isinstance(value, int):
        hint = f'; write {float(value)!r}'
    elif param.kind == 'double_array' and isinstance(value, (list, tuple)):
        hint = f'; write {[float(v) for v in value]!r}'
    return ConfigError(f'parameter {param.name!r}: {value!r} is not allowed (wrong type for a '
                       f'{param.kind} parameter{hint}); expected {param.allowed()}')


def declare(node: Node, kind: str) -> JointModelConfig:
    """Declare the schema of node ``kind`` on ``node``, read and parse it; raise ConfigError."""
    schema = config.SCHEMAS[kind]
    overrides = node._parameter_overrides  # noqa: SLF001 - the only view of unused overrides
    for param in schema:
        _declare_one(node, param, overrides.get(param.name))
    unknown = {name: p.value for name, p in overrides.items()
               if not node.has_parameter(name) and not config.ros_own(name)}
    if unknown:
        config.check_values(schema, unknown)  # raises, naming the nearest known parameter
    return config.parse(kind, read(node, schema))


def _declare_one(node: Node, param: Param, override: Parameter | None) -> None:
    """Declare one parameter; turn rclpy's refusal of its override into the core's words."""
    try:
        node.declare_parameter(param.name, _initial(param), descriptor(param))
    except (InvalidParameterTypeException, InvalidParameterValueException):
        raise _refusal(param, None if override is None else override.value) from None


def read(node: Node, schema: tuple[Param, ...]) -> dict[str, Any]:
    """The node's current values of ``schema`` as a raw dict for the core."""
    return {p.name: as_raw(p, node.get_parameter_or(p.name).value) for p in schema}


def watch(node: Node, kind: str, current: Callable[[], JointModelConfig],
          apply: Callable[[JointModelConfig], None]) -> None:
    """Validate every runtime change with the core as a whole; apply the new config after it.

    ``current()`` returns the config in force; ``apply(new)`` is called once the change
    has been stored, so the node and its parameters never disagree.
    """
    by_name = {p.name: p for p in config.SCHEMAS[kind]}

    def changes(params: list[Parameter]) -> dict[str, Any]:
        return {p.name: as_raw(by_name[p.name], p.value) for p in params if p.name in by_name}

    def validate(params: list[Parameter]) -> SetParametersResult:
        change = changes(params)
        if change:
            try:
                config.updated(current(), kind, change)
            except ConfigError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def commit(params: list[Parameter]) -> None:
        change = changes(params)
        if change:
            apply(config.updated(current(), kind, change))

    node.add_on_set_parameters_callback(validate)
    node.add_post_set_parameters_callback(commit)


def params_files(args: Sequence[str]) -> list[str]:
    """The files named by ``--params-file`` in ``args``."""
    return [args[i + 1] for i, arg in enumerate(args[:-1]) if arg == '--params-file']


def applies(section: str, node_name: str) -> bool:
    """Whether a params file ``section`` applies to the fully qualified ``node_name``.

    As rcl matches them: the section is a fully qualified name (a leading '/' is implied),
    ``**`` stands for any number of namespace levels and ``*`` for one name.
    """
    pattern = re.escape('/' + section.lstrip('/'))
    pattern = pattern.replace(r'/\*\*', '(?:/[^/]+)*').replace(r'\*', '[^/]*')
    return re.fullmatch(pattern, node_name) is not None


def check_section(path: str, node: Node) -> None:
    """Refuse a params file none of whose sections applies to ``node``."""
    name, full = node.get_name(), node.get_fully_qualified_name()
    sections = config.read_params_file(path)
    if not any(applies(section, full) for section in sections):
        msg = (f'params file {path} has no section for node {name!r} ({full}) (found: '
               f'{", ".join(sections) or "none"}); a section applies to the fully qualified '
               f'name: /**/{name} in any namespace, {full}, or /**')
        raise ConfigError(msg)
