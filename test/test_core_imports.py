"""The layers of joint_observer and which way their imports go.

- **ROS-free**: ``core`` (the math), ``bags`` (rosbag2 through rosbags and mcap), ``offline``
  (replay, figures, plots, verdict of a recorded run), ``qos`` and ``cdr`` never import
  rclpy or a ROS message package; ``core`` not the bag libraries either.
- **Downhill**: ``core`` <- ``cdr`` <- ``bags`` <- ``offline``; ``live`` and ``nodes`` build on
  core, bags, qos and cdr (``nodes`` also on ``live``'s teardown and rclpy types, never the
  other way); nothing but ``cli`` imports ``cli``; ``offline`` imports neither ``live`` nor
  ``nodes``.

Two checks: a static scan of every ``import`` in every module (what each file says, nested
and dynamic imports with a literal name included), and for each ROS-free layer a fresh
interpreter that imports all its modules and then looks at ``sys.modules`` (what they drag
in, transitively, e.g. through another joint_observer module).
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

#: top-level modules that mean "this needs a ROS install / a ROS graph"
ROS = frozenset({
    'rclpy',
    'sensor_msgs',
    'std_msgs',
    'diagnostic_msgs',
    'std_srvs',
    'rosgraph_msgs',
    'trajectory_msgs',
    'builtin_interfaces',
    'rcl_interfaces',
})
#: the bag libraries: the bags layer's, not the math's
BAG_LIBRARIES = frozenset({'rosbags', 'mcap', 'mcap_ros2'})
#: per ROS-free layer, the top-level modules it must not import
FORBIDDEN_EXTERNAL: dict[str, frozenset[str]] = {
    'core': ROS | BAG_LIBRARIES,
    'bags': ROS,
    'offline': ROS,
    'qos': ROS,
    'cdr': ROS,
}
#: per layer, the joint_observer layers it may import (besides itself and the bare package)
ALLOWED: dict[str, frozenset[str]] = {
    'core': frozenset(),
    'qos': frozenset(),
    'cdr': frozenset({'core'}),
    'resources': frozenset({'core'}),
    'bags': frozenset({'core', 'qos', 'cdr'}),  # the bulk reader decodes CDR with cdr's rules
    'offline': frozenset({'core', 'bags', 'qos', 'cdr'}),
    'live': frozenset({'core', 'bags', 'qos', 'cdr'}),
    'nodes': frozenset({'core', 'bags', 'qos', 'cdr', 'live'}),
    'cli': frozenset({'core', 'bags', 'qos', 'cdr', 'resources', 'offline', 'live', 'nodes'}),
}
ROS_FREE = tuple(FORBIDDEN_EXTERNAL)

REPO_ROOT = Path(__file__).resolve().parent.parent
PACKAGE = REPO_ROOT / 'joint_observer'


def layer_files(layer: str) -> list[Path]:
    """Every .py file of a layer: the package ``joint_observer/<layer>/`` or the module."""
    folder, module = PACKAGE / layer, PACKAGE / f'{layer}.py'
    if folder.is_dir():
        return sorted(folder.rglob('*.py'))
    return [module] if module.is_file() else []


def all_files() -> list[Path]:
    """Every module of the package but its bare ``__init__``, each in a layer."""
    return [path for layer in ALLOWED for path in layer_files(layer)]


def module_name(path: Path) -> str:
    """Dotted module name of a file under the repository (``joint_observer/core/x.py``)."""
    parts = list(path.relative_to(REPO_ROOT).with_suffix('').parts)
    if parts[-1] == '__init__':
        parts.pop()
    return '.'.join(parts)


def layer_of(name: str) -> str | None:
    """The joint_observer layer a dotted name is in; None outside the package or for its root."""
    parts = name.split('.')
    if parts[0] != 'joint_observer' or len(parts) == 1:
        return None
    return parts[1]


def imported_names(source: str, module: str = '', *, is_package: bool = False) -> set[str]:
    """Absolute dotted names a source imports, relative imports resolved against ``module``.

    ``importlib.import_module('x')`` and ``__import__('x')`` with a literal name count too.
    """
    names: set[str] = set()
    package = module if is_package else module.rpartition('.')[0]
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ''
            if node.level:
                anchor = package.split('.')[: len(package.split('.')) - node.level + 1]
                base = '.'.join([*anchor, base] if base else anchor)
            names.add(base)
            names.update(f'{base}.{alias.name}' for alias in node.names)
        elif (isinstance(node, ast.Call) and _is_dynamic_import(node.func) and node.args
              and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)):
            names.add(node.args[0].value)
    return names


def _is_dynamic_import(func: ast.expr) -> bool:
    if isinstance(func, ast.Name):
        return func.id in {'__import__', 'import_module'}
    return isinstance(func, ast.Attribute) and func.attr == 'import_module'


def violations(layer: str, names: set[str]) -> list[str]:
    """The imported names that a module of ``layer`` must not import, sorted."""
    forbidden = FORBIDDEN_EXTERNAL.get(layer, frozenset())
    bad = {name for name in names if name.split('.')[0] in forbidden}
    allowed = ALLOWED[layer] | {layer}
    bad |= {name for name in names
            if (other := layer_of(name)) is not None and other not in allowed}
    return sorted(bad)


@pytest.mark.parametrize(
    ('layer', 'source', 'expected'),
    [
        ('core', 'import rclpy', ['rclpy']),
        ('core', 'import rclpy.node', ['rclpy.node']),
        ('core', 'from rclpy.qos import qos_profile_sensor_data',
         ['rclpy.qos', 'rclpy.qos.qos_profile_sensor_data']),
        ('core', 'from sensor_msgs.msg import JointState',
         ['sensor_msgs.msg', 'sensor_msgs.msg.JointState']),
        ('core', 'def f():\n    import std_msgs.msg as m\n', ['std_msgs.msg']),
        ('core', 'try:\n    import diagnostic_msgs\nexcept ImportError:\n    pass\n',
         ['diagnostic_msgs']),
        ('core', "import importlib\nimportlib.import_module('rosgraph_msgs.msg')",
         ['rosgraph_msgs.msg']),
        ('core', "__import__('builtin_interfaces')", ['builtin_interfaces']),
        ('core', 'from rosbags.typesys import Stores',
         ['rosbags.typesys', 'rosbags.typesys.Stores']),
        ('core', 'from ..nodes import observer',
         ['joint_observer.nodes', 'joint_observer.nodes.observer']),
        ('core', 'from joint_observer.bags import BagWriter',
         ['joint_observer.bags', 'joint_observer.bags.BagWriter']),
        ('core', 'from joint_observer import qos', ['joint_observer.qos']),
        ('core', 'import numpy as np\nfrom scipy import linalg\nfrom . import model\n', []),
        ('core', 'import rclpy_free_lookalike\nimport sensor_msgs_like\n', []),
        ('bags', 'from rosbags.typesys import Stores\nfrom joint_observer import qos\n', []),
        ('bags', 'from joint_observer.offline import replay',
         ['joint_observer.offline', 'joint_observer.offline.replay']),
        ('offline', 'from joint_observer.live.player import Player',
         ['joint_observer.live.player', 'joint_observer.live.player.Player']),
        ('offline', 'from joint_observer.nodes import runtime',
         ['joint_observer.nodes', 'joint_observer.nodes.runtime']),
        ('offline', 'import rclpy', ['rclpy']),
        ('offline', 'from joint_observer.bags import read_messages\nfrom ..core import config\n',
         []),
        ('live', 'import rclpy\nfrom joint_observer.bags import BagWriter\n', []),
        ('live', 'from joint_observer.nodes.observer import encoder_qos',
         ['joint_observer.nodes.observer', 'joint_observer.nodes.observer.encoder_qos']),
        ('nodes', 'from joint_observer.cli import CliError',
         ['joint_observer.cli', 'joint_observer.cli.CliError']),
        ('nodes', 'from joint_observer.live.teardown import bounded_teardown\nimport rclpy\n', []),
    ],
)
def test_scanner_catches_imports_against_the_layers(layer: str, source: str,
                                                    expected: list[str]) -> None:
    names = imported_names(source, f'joint_observer.{layer}.example')
    assert violations(layer, names) == expected


def test_every_module_is_in_a_layer() -> None:
    assert (PACKAGE / 'core' / '__init__.py').is_file()
    for layer in ('core', 'bags', 'offline', 'live', 'nodes', 'cli', 'qos', 'cdr'):
        assert layer_files(layer), f'no module found for the {layer} layer'
    every = {path for path in PACKAGE.rglob('*.py') if path != PACKAGE / '__init__.py'}
    stray = sorted(str(p.relative_to(REPO_ROOT)) for p in every - set(all_files()))
    assert not stray, f'modules in no layer of this test (add them to ALLOWED): {stray}'


@pytest.mark.parametrize('path', all_files(), ids=lambda path: str(path.relative_to(REPO_ROOT)))
def test_module_imports_only_what_its_layer_may(path: Path) -> None:
    layer = layer_of(module_name(path)) or ''
    names = imported_names(
        path.read_text(encoding='utf-8'), module_name(path), is_package=path.name == '__init__.py')
    bad = violations(layer, names)
    assert not bad, (
        f'{path.relative_to(REPO_ROOT)} ({layer}) imports {", ".join(bad)}; the {layer} layer '
        f'may import joint_observer.{{{", ".join(sorted(ALLOWED[layer]))}}}'
        + (f' and none of {", ".join(sorted(FORBIDDEN_EXTERNAL[layer]))}'
           if layer in FORBIDDEN_EXTERNAL else ''))


def _allowed_closure(layer: str) -> set[str]:
    """The layer and every layer it may import, and those they may, and so on."""
    seen, todo = set(), [layer]
    while todo:
        current = todo.pop()
        if current not in seen:
            seen.add(current)
            todo.extend(ALLOWED[current])
    return seen


@pytest.mark.parametrize('layer', ROS_FREE)
def test_importing_a_ros_free_layer_loads_no_ros_and_nothing_uphill(layer: str) -> None:
    modules = [module_name(path) for path in layer_files(layer)]
    probe = textwrap.dedent(f"""
        import importlib, json, sys
        for name in {modules!r}:
            importlib.import_module(name)
        print(json.dumps(sorted(sys.modules)))
    """)
    result = subprocess.run(
        [sys.executable, '-c', probe], cwd=REPO_ROOT, capture_output=True, text=True,
        timeout=120, check=False)
    assert result.returncode == 0, f'importing {modules} failed:\n{result.stderr}'
    loaded = set(json.loads(result.stdout.splitlines()[-1]))
    ros = sorted(name for name in loaded if name.split('.')[0] in FORBIDDEN_EXTERNAL[layer])
    assert not ros, f'importing joint_observer.{layer} loads {", ".join(ros)}'
    reach = _allowed_closure(layer)
    uphill = sorted(name for name in loaded
                    if (other := layer_of(name)) is not None and other not in reach)
    assert not uphill, f'importing joint_observer.{layer} loads {", ".join(uphill)}'
