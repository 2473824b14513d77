"""Parameters: their declaration (:class:`Param`) and the coercion of raw values against it.

Models, estimators and nodes declare their parameters as :class:`Param` entries;
:mod:`joint_observer.core.config` assembles them into each node's schema. Every refusal is
a :class:`ConfigError` that names the parameter, the value given and what is allowed.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any, Literal, cast

import numpy as np
from numpy.typing import NDArray

from joint_observer.core.errors import ConfigError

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


def refuse(param: Param, value: object, why: str = '') -> ConfigError:
    """The error refusing ``value`` for ``param``: the name, the value, why, what is allowed."""
    detail = f' ({why})' if why else ''
    return ConfigError(f'parameter {param.name!r}: {value!r} is not allowed{detail}; '
                       f'expected {param.allowed()}')


def _scalar(param: Param, value: object, kind: str) -> Scalar:
    if kind == 'bool':
        if not isinstance(value, bool):
            raise refuse(param, value)
        return value
    if kind == 'string':
        if not isinstance(value, str) or (param.choices and value not in param.choices):
            raise refuse(param, value)
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise refuse(param, value)
    if kind == 'integer' and not float(value).is_integer():
        raise refuse(param, value)
    number = int(value) if kind == 'integer' else float(value)
    if not math.isfinite(number):
        raise refuse(param, value, 'not finite')
    if not param.low <= number <= param.high:
        raise refuse(param, value, 'out of range')
    return number


def coerce(param: Param, value: object) -> Scalar | list[Scalar]:
    """Check one raw value against its parameter; return it as int, float, bool, str or list."""
    if param.kind.endswith('_array'):
        if isinstance(value, (str, bytes)) or not hasattr(value, '__iter__'):
            raise refuse(param, value)
        item_kind = param.kind.removesuffix('_array')
        items = list(cast('Iterable[object]', value))  # it has __iter__: checked above
        try:
            return [_scalar(param, v, item_kind) for v in items]
        except ConfigError:
            raise refuse(param, items) from None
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


def by_name(schema: tuple[Param, ...], name: str) -> Param:
    """The parameter ``name`` of ``schema``."""
    return next(p for p in schema if p.name == name)


def per_joint(schema: tuple[Param, ...], values: Mapping[str, Any], name: str, n: int) -> Array:
    """The per-joint array ``name`` broadcast to n joints (1 or n values given)."""
    v = values[name]
    if len(v) not in (1, n):
        raise refuse(by_name(schema, name), v, f'give 1 value, or 1 for each of the {n} joints')
    return np.broadcast_to(np.asarray(v, dtype=np.float64), (n,)).copy()


def per_joint_gain(schema: tuple[Param, ...], values: Mapping[str, Any], name: str,
                   n: int, *, width: int) -> Array:
    """The flat array ``name`` as (n, width): width values for every joint, or width per joint.

    A gain or a state of a model with ``width`` states (L, K, x_hat0: 2 for [q, qdot]).
    """
    v = values[name]
    if len(v) not in (width, width * n):
        raise refuse(by_name(schema, name), v,
                     f'give {width} values, or {width} for each of the {n} joints')
    return np.broadcast_to(np.asarray(v, dtype=np.float64).reshape(-1, width),
                           (n, width)).copy()
