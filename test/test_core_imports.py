"""The layers of joint_observer and which way their imports go.

- **ROS-free**: ``core`` (the math), ``bags`` (rosbag2 through rosbags and mcap), ``offline``
  (replay, figures, plots, verdict of a recorded run), ``qos``, ``cdr`` and ``fused`` (a
  node's message in one compiled call: CDR bytes in, CDR bytes out) never import rclpy or a
  ROS message package; ``core`` and ``fused`` not the bag libraries either.
- **Downhill**: ``core`` <- ``cdr`` <- ``bags`` <- ``offline``; ``live`` and ``nodes`` build on
  core, bags, qos and cdr (``nodes`` also on ``live``'s teardown and rclpy types, never the
  other way); nothing but ``cli`` imports ``cli``; ``offline`` imports neither ``live`` nor
  ``nodes``.

- **Inside core**, folders by job, each a layer (:data:`CORE_LAYERS`; each folder's
  ``__init__`` docstring states its rule): a module imports only its own folder and the
  folders of lower layers, with every kind of import counted (module level, under
  ``TYPE_CHECKING``, inside a function), and the import graph of core has no cycle.

Two checks: a static scan of every ``import`` in every module (what each file says, nested
and dynamic imports with a literal name included), and for each ROS-free layer a fresh
interpreter that imports all its modules and then looks at ``sys.modules`` (what they drag
in, transitively, e.g. through another joint_observer module).

``python test/test_core_imports.py`` prints the figures of core's import graph (modules,
edges, levels, edges against the order, cycles).
"""

from __future__ import annotations

import ast
import json
import shutil
import subprocess
import sys
import textwrap
from collections.abc import Iterable, Mapping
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
    'fused': ROS | BAG_LIBRARIES,
}
#: per layer, the joint_observer layers it may import (besides itself and the bare package)
ALLOWED: dict[str, frozenset[str]] = {
    'core': frozenset(),
    'qos': frozenset(),
    'cdr': frozenset({'core'}),
    'resources': frozenset({'core'}),
    'fused': frozenset({'core', 'cdr'}),  # a node's message in one compiled call
    'bags': frozenset({'core', 'qos', 'cdr'}),  # the bulk reader decodes CDR with cdr's rules
    'offline': frozenset({'core', 'bags', 'qos', 'cdr'}),
    'live': frozenset({'core', 'bags', 'qos', 'cdr'}),
    'nodes': frozenset({'core', 'bags', 'qos', 'cdr', 'fused', 'live'}),
    'cli': frozenset({'core', 'bags', 'qos', 'cdr', 'fused', 'resources', 'offline', 'live',
                      'nodes'}),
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


def imported_names(source: str, module: str = '', *, is_package: bool = False,
                   modules: Mapping[str, object] | None = None) -> set[str]:
    """Absolute dotted names a source imports, relative imports resolved against ``module``.

    ``importlib.import_module('x')`` and ``__import__('x')`` with a literal name count too.
    ``from a import b`` names ``a`` and ``a.b``; with ``modules``, ``a.b`` alone where that
    is one of them (``from package import module`` uses the module), else ``a``.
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
            if modules is None:
                names.add(base)
                names.update(f'{base}.{alias.name}' for alias in node.names)
            else:
                names.update(full if (full := f'{base}.{alias.name}') in modules else base
                             for alias in node.names)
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
    for layer in ('core', 'bags', 'offline', 'live', 'nodes', 'cli', 'qos', 'cdr', 'fused'):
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


#: core's folders by job, bottom up: a module may import its own folder and lower layers only
#: ('' is the ground: the modules directly in core/)
CORE_LAYERS: dict[str, int] = {
    '': 0,
    'linear': 1,
    'models': 2,
    'estimators': 3,
    'identification': 4,
    'smoothing': 4,
    'plant': 4,
    'config': 5,
    'stream': 6,
    'closed_loop': 6,
}
CORE = 'joint_observer.core'
#: imports against CORE_LAYERS that are still to be taken out (importer, imported)
KNOWN_AGAINST_ORDER: frozenset[tuple[str, str]] = frozenset()


def core_modules(root: Path = REPO_ROOT) -> dict[str, Path]:
    """Every module of ``root/joint_observer/core`` (packages by their ``__init__``) by name."""
    return {module_name_under(path, root): path
            for path in sorted((root / 'joint_observer' / 'core').rglob('*.py'))}


def module_name_under(path: Path, root: Path) -> str:
    """Dotted module name of a file under ``root``."""
    parts = list(path.relative_to(root).with_suffix('').parts)
    if parts[-1] == '__init__':
        parts.pop()
    return '.'.join(parts)


def core_graph(root: Path = REPO_ROOT) -> dict[str, set[str]]:
    """The import graph of core: module -> the core modules it imports, every kind counted.

    ``import a.b`` and ``from a.b import c`` are edges to ``a.b``, the latter to ``a.b.c``
    instead where that is a module (``from package import module`` uses the module); the bare
    ``joint_observer.core`` (an empty package) is no node.
    """
    modules = core_modules(root)
    graph: dict[str, set[str]] = {name: set() for name in modules if name != CORE}
    for name, targets in graph.items():
        path = modules[name]
        for imported in imported_names(path.read_text(encoding='utf-8'), name,
                                       is_package=path.name == '__init__.py', modules=graph):
            parts = imported.split('.')
            for end in range(len(parts), 2, -1):
                target = '.'.join(parts[:end])
                if target in graph:
                    if target != name:
                        targets.add(target)
                    break
    return graph


def core_room(module: str) -> str:
    """The folder of core a module is in ('' for the ground, the modules directly in core/)."""
    rest = module.removeprefix(CORE + '.').split('.')
    return rest[0] if len(rest) > 1 or rest[0] in CORE_LAYERS else ''


def against_order(graph: Mapping[str, Iterable[str]]) -> set[tuple[str, str]]:
    """The edges that leave their folder for one of the same or a higher layer."""
    bad = set()
    for importer, targets in graph.items():
        here = core_room(importer)
        for target in targets:
            there = core_room(target)
            if there != here and CORE_LAYERS[there] >= CORE_LAYERS[here]:
                bad.add((importer, target))
    return bad


def cycles(graph: Mapping[str, Iterable[str]]) -> list[list[str]]:  # noqa: C901 - Tarjan's, whole
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        for target in graph.get(node, ()):
            if target not in index:
                visit(target)
                low[node] = min(low[node], low[target])
            elif target in stack:
                low[node] = min(low[node], index[target])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for node in graph:
        if node not in index:
            visit(node)
    return found


def levels(graph: Mapping[str, Iterable[str]]) -> int:
    """The number of levels: the longest chain of imports, each cycle counted as one node."""
    members: dict[str, tuple[str, ...]] = {node: (node,) for node in graph}
    for cycle in cycles(graph):
        for node in cycle:
            members[node] = tuple(cycle)
    depth: dict[tuple[str, ...], int] = {}

    def level(group: tuple[str, ...]) -> int:
        if group not in depth:
            below = {members[t] for node in group for t in graph.get(node, ())} - {group}
            depth[group] = 1 + max((level(other) for other in below), default=0)
        return depth[group]

    return max((level(group) for group in set(members.values())), default=0)


def figures(root: Path = REPO_ROOT) -> str:
    """One line: modules, edges, levels, edges against the order, cycles of core's graph."""
    graph = core_graph(root)
    found = cycles(graph)
    return (f'{len(graph)} modules, {sum(map(len, graph.values()))} edges, {levels(graph)} '
            f'levels, {len(against_order(graph))} against the order, {len(found)} cycles'
            + ''.join(f'; a cycle of {len(c)}: {" ".join(c)}' for c in found))


def test_every_core_folder_is_a_layer_with_its_rule() -> None:
    core = PACKAGE / 'core'
    folders = {path.name for path in core.iterdir()
               if path.is_dir() and (path / '__init__.py').is_file()}
    assert folders == set(CORE_LAYERS) - {''}
    for folder in folders:
        doc = ast.get_docstring(ast.parse((core / folder / '__init__.py').read_text()))
        assert doc, f'core/{folder}/__init__.py has no docstring'
        assert 'Rule:' in doc, f'core/{folder}/__init__.py states no rule'
        layer = CORE_LAYERS[folder]
        assert f'layer {layer}' in doc, f'core/{folder}/__init__.py: not layer {layer}'


#: file names more than one module may have: a package's face and a plugin folder's base
SHARED_FILE_NAMES = frozenset({'__init__.py', 'base.py'})


def test_no_two_modules_share_a_file_name_outside_cli() -> None:
    """A name says one job: cli/'s modules are named by their subcommands, and stand apart."""
    by_name: dict[str, list[str]] = {}
    for path in sorted(PACKAGE.rglob('*.py')):
        relative = path.relative_to(PACKAGE)
        if relative.parts[0] != 'cli' and path.name not in SHARED_FILE_NAMES:
            by_name.setdefault(path.name, []).append(str(relative))
    shared = {name: paths for name, paths in by_name.items() if len(paths) > 1}
    assert not shared, f'modules sharing a file name: {shared}'


def test_core_imports_go_down_the_layers() -> None:
    bad = against_order(core_graph()) - KNOWN_AGAINST_ORDER
    assert not bad, 'imports against the layer order of core: ' + ', '.join(
        f'{a} ({core_room(a) or "ground"}) -> {b} ({core_room(b) or "ground"})'
        for a, b in sorted(bad))


def test_known_imports_against_the_order_are_still_there() -> None:
    assert against_order(core_graph()) >= KNOWN_AGAINST_ORDER, 'take them out of the list'


def test_core_has_no_import_cycle() -> None:
    graph = core_graph()
    for importer, target in KNOWN_AGAINST_ORDER:
        graph[importer].discard(target)
    found = cycles(graph)
    assert not found, f'import cycles in core: {found}'


def test_the_graph_checks_catch_a_synthetic_graph() -> None:
    graph = {
        f'{CORE}.errors': set(),
        f'{CORE}.state': {f'{CORE}.errors'},
        f'{CORE}.linear.system': {f'{CORE}.state', f'{CORE}.models.damped_joint'},
        f'{CORE}.models.damped_joint': {f'{CORE}.linear.system'},
        f'{CORE}.config.parsing': {f'{CORE}.models.damped_joint', f'{CORE}.config.registry'},
        f'{CORE}.config.registry': set(),
    }
    assert against_order(graph) == {(f'{CORE}.linear.system', f'{CORE}.models.damped_joint')}
    assert cycles(graph) == [[f'{CORE}.linear.system', f'{CORE}.models.damped_joint']]
    assert levels(graph) == 4  # config.parsing > {system, damped_joint} > state > errors
    graph[f'{CORE}.linear.system'].discard(f'{CORE}.models.damped_joint')
    assert not against_order(graph)
    assert not cycles(graph)


PLANTS = {
    'module level': 'from joint_observer.core.stream.pipeline import ObserverPipeline\n',
    'TYPE_CHECKING': ('from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n'
                      '    from joint_observer.core.stream.pipeline import ObserverPipeline\n'),
    'in a function': 'def planted():\n    from joint_observer.core.stream import pipeline\n',
}


@pytest.mark.parametrize('kind', PLANTS)
def test_a_planted_import_back_up_is_caught(tmp_path: Path, kind: str) -> None:
    copy = tmp_path / 'joint_observer' / 'core'
    shutil.copytree(PACKAGE / 'core', copy, ignore=shutil.ignore_patterns('__pycache__'))
    planted = (f'{CORE}.linear.design', f'{CORE}.stream.pipeline')
    assert planted not in against_order(core_graph(tmp_path))
    design = copy / 'linear' / 'design.py'  # the pipeline imports it through the estimators
    design.write_text(design.read_text() + '\n' + PLANTS[kind])
    graph = core_graph(tmp_path)
    assert planted in against_order(graph)
    assert any(set(planted) <= set(c) for c in cycles(graph))


def test_a_planted_cycle_inside_one_folder_is_caught(tmp_path: Path) -> None:
    copy = tmp_path / 'joint_observer' / 'core'
    shutil.copytree(PACKAGE / 'core', copy, ignore=shutil.ignore_patterns('__pycache__'))
    errors = copy / 'errors.py'  # state.py imports errors.py: the ground folds onto itself
    errors.write_text(errors.read_text() + '\ndef planted():\n    from . import state\n')
    graph = core_graph(tmp_path)
    assert not against_order(graph) - against_order(core_graph())
    assert [f'{CORE}.errors', f'{CORE}.state'] in cycles(graph)


if __name__ == '__main__':
    print(figures(Path(sys.argv[1]) if len(sys.argv) > 1 else REPO_ROOT))  # noqa: T201
