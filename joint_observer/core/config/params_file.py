"""ROS 2 params YAML files: read one, take a node's section, parse it into its config.

The file is ``node_name: {ros__parameters: {...}}`` (``/**`` for every node), as
``ros2 run --params-file`` reads it; the parameters ROS itself declares on every node
(:func:`ros_own`) are no node's own and are left out.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from joint_observer.core.config.parsing import JointModelConfig, parse
from joint_observer.core.errors import ConfigError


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
