"""The robot launch files, read without ros2launch (not on PyPI): arguments, remaps, executables.

``scripts/ros2_smoke.sh`` runs them with the real ``ros2 launch``; here, in CI, their source
is checked for what would fail only at launch time or silently: an argument read but not
declared (``LaunchConfiguration`` raises at launch), one declared but never used, a remap of
a topic the node does not have (a remap that matches nothing does nothing), an executable
that is no console script, a usage line in the docstring that leaves an argument out.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parent.parent
ROBOT_FILES = ('observer.launch.py', 'velocity_filler.launch.py')
#: the node module of each executable a launch file starts
MODULES = {'observer': 'observer', 'controller': 'controller',
           'velocity_filler': 'velocity_filler'}


def _tree(path: Path) -> ast.Module:
    return ast.parse(path.read_text(encoding='utf-8'))


def _constants(tree: ast.Module) -> dict[str, str]:
    """Module-level NAME = 'string' assignments."""
    found = {}
    for node in tree.body:
        if not isinstance(node, ast.Assign):
            continue
        for target in node.targets:
            pairs = ([(target, node.value)] if isinstance(target, ast.Name) else
                     list(zip(target.elts, node.value.elts, strict=False))
                     if isinstance(target, ast.Tuple) and isinstance(node.value, ast.Tuple)
                     else [])
            for name, value in pairs:
                if (isinstance(name, ast.Name) and isinstance(value, ast.Constant)
                        and isinstance(value.value, str)):
                    found[name.id] = value.value
    return found


def _string(node: ast.AST, names: dict[str, str]) -> str | None:
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        return node.value
    if isinstance(node, ast.Name):
        return names.get(node.id)
    if isinstance(node, ast.JoinedStr):  # f'{ESTIMATES}/covariance'
        parts = []
        for value in node.values:
            part = (_string(value.value, names) if isinstance(value, ast.FormattedValue)
                    else _string(value, names))
            if part is None:
                return None
            parts.append(part)
        return ''.join(parts)
    return None


def _calls(tree: ast.Module, name: str) -> list[ast.Call]:
    return [n for n in ast.walk(tree) if isinstance(n, ast.Call)
            and getattr(n.func, 'id', getattr(n.func, 'attr', None)) == name]


def _read_by_helper() -> set[str]:
    """The launch arguments joint_observer.live.launch_args.robot_node reads itself."""
    tree = _tree(REPO_ROOT / 'joint_observer' / 'live' / 'launch_args.py')
    robot_node = next(n for n in tree.body
                      if isinstance(n, ast.FunctionDef) and n.name == 'robot_node')
    where = {'LaunchConfiguration': 0, 'boolean': 1}  # the argument's name among the call's
    return {c.args[where[c.func.id]].value for c in ast.walk(robot_node)
            if isinstance(c, ast.Call) and isinstance(c.func, ast.Name) and c.func.id in where
            and isinstance(c.args[where[c.func.id]], ast.Constant)}


def _declared_by_helper() -> list[str | None]:
    """The launch arguments joint_observer.live.launch_args.arguments declares itself."""
    tree = _tree(REPO_ROOT / 'joint_observer' / 'live' / 'launch_args.py')
    function = next(n for n in tree.body
                    if isinstance(n, ast.FunctionDef) and n.name == 'arguments')
    return [c.args[0].value for c in ast.walk(function) if isinstance(c, ast.Call)
            and getattr(c.func, 'id', None) == 'DeclareLaunchArgument'
            and isinstance(c.args[0], ast.Constant)]


def _topic_literals(module: str) -> set[str]:
    source = (REPO_ROOT / 'joint_observer' / 'nodes' / f'{module}.py').read_text(
        encoding='utf-8')
    tree = ast.parse(source)
    names = _constants(tree)
    found = set()
    for call in (*_calls(tree, 'create_subscription'), *_calls(tree, 'create_publisher')):
        if len(call.args) >= 2 and (topic := _string(call.args[1], names)) is not None:
            found.add(topic)
    return found


@pytest.mark.parametrize('name', ROBOT_FILES)
def test_every_argument_read_is_declared_and_every_declared_one_read(name: str) -> None:
    tree = _tree(REPO_ROOT / 'launch' / name)
    names = _constants(tree)
    declared = [_string(c.args[0], names) for c in _calls(tree, 'DeclareLaunchArgument')]
    for call in _calls(tree, 'arguments'):  # launch_args.arguments: its own and the topics
        declared += _declared_by_helper()
        assert isinstance(call.args[1], ast.Dict), ast.dump(call.args[1])
        declared += [_string(k, names) for k in call.args[1].keys if k is not None]
    assert None not in declared, declared
    read = set(_read_by_helper())
    for call in _calls(tree, 'robot_node'):
        for arg in call.args[2:]:
            assert isinstance(arg, ast.Tuple), ast.dump(arg)
            topics = [_string(e, names) for e in arg.elts]
            assert None not in topics, ast.dump(arg)
            if arg is call.args[2]:  # the topics: each a launch argument
                read.update(t for t in topics if t)
    read.update(c.args[1].value for c in _calls(tree, 'boolean')
                if isinstance(c.args[1], ast.Constant))
    assert sorted(declared) == sorted(read), (
        f'declared {sorted(declared)}, read {sorted(read)}')
    assert len(set(declared)) == len(declared), declared
    usage = (ast.get_docstring(tree) or '').split('\n\n')[1]
    for arg in declared:
        assert f'{arg}:=' in usage, f'the usage line of {name} does not show {arg}:='


@pytest.mark.parametrize('name', ROBOT_FILES)
def test_remapped_topics_are_the_nodes_own_and_executables_are_scripts(name: str) -> None:
    tree = _tree(REPO_ROOT / 'launch' / name)
    names = _constants(tree)
    setup = (REPO_ROOT / 'setup.py').read_text(encoding='utf-8')
    scripts = set(re.findall(r"'([\w-]+) = joint_observer\.[\w.]+:main'", setup))
    calls = _calls(tree, 'robot_node')
    assert calls
    for call in calls:
        executable = _string(call.args[1], names)
        assert executable in scripts, f'{executable} is no console script in setup.py'
        own = _topic_literals(MODULES[executable])
        for arg in call.args[2:]:
            assert isinstance(arg, ast.Tuple)
            for element in arg.elts:
                topic = _string(element, names)
                assert topic in own, (
                    f'{name} remaps {topic!r}, which {executable} neither publishes nor '
                    f'subscribes (its topics: {sorted(own)})')

