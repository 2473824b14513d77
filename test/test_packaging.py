"""The package installs the way a ROS 2 workspace expects, and declares what it imports.

``colcon build`` runs on a copy of the checkout in tmp_path/ws/src/joint_observer, with
this environment's python (so its setuptools), then the installed layout is checked:
executables in lib/joint_observer, the ament index marker, share/ files. ros2cli, launch
and rosbag2 are not on PyPI, so this is what keeps `ros2 run` / `ros2 launch` honest.
"""

from __future__ import annotations

import ast
import importlib.util
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import xml.etree.ElementTree as ET
from importlib import metadata
from pathlib import Path

import pytest

PACKAGE = 'joint_observer'
NODES = ('sim_joint', 'observer', 'controller')
#: the executables colcon builds from this checkout (the pip check reads the venv's install)
EXECUTABLES = (*NODES, 'loop', 'velocity_filler')
REPO_ROOT = Path(__file__).resolve().parent.parent

#: top-level import name -> rosdep key that provides it
ROSDEP_KEYS = {
    'rclpy': 'rclpy',
    'sensor_msgs': 'sensor_msgs',
    'std_msgs': 'std_msgs',
    'std_srvs': 'std_srvs',
    'diagnostic_msgs': 'diagnostic_msgs',
    'rosgraph_msgs': 'rosgraph_msgs',
    'trajectory_msgs': 'trajectory_msgs',
    'builtin_interfaces': 'builtin_interfaces',
    'rcl_interfaces': 'rcl_interfaces',
    'ament_index_python': 'ament_index_python',
    'launch': 'launch',
    'launch_ros': 'launch_ros',
    'numpy': 'python3-numpy',
    'scipy': 'python3-scipy',
    'numba': 'python3-numba',
    'yaml': 'python3-yaml',
    'matplotlib': 'python3-matplotlib',
    'rosbags': 'python3-rosbags-pip',
    'mcap': 'python3-mcap-pip',
    'mcap_ros2': 'python3-mcap-ros2-support-pip',
    # Imported directly by joint_observer.bags but installed as requirements of rosbags and
    # mcap (pip); no rosdep key of their own is known, so the bag library's key covers them.
    'lz4': 'python3-rosbags-pip',
    'backports': 'python3-rosbags-pip',  # backports.zstd, Python < 3.14
}
#: rosdep key of an exec_depend -> the pip distribution that provides it; None: a ROS
#: package, from the ROS install (or the ros-jazzy-* wheels of requirements.txt), never
#: from setup.py's install_requires
PIP_NAMES: dict[str, str | None] = {
    **{key: None for key in ROSDEP_KEYS.values() if not key.startswith('python3-')},
    'python3-numpy': 'numpy',
    'python3-scipy': 'scipy',
    'python3-yaml': 'PyYAML',
    'python3-matplotlib': 'matplotlib',
    'python3-numba': 'numba',
    'python3-rosbags-pip': 'rosbags',
    'python3-mcap-pip': 'mcap',
    'python3-mcap-ros2-support-pip': 'mcap-ros2-support',
}
#: optional imports with no rosdep key (ros/rosdistro rosdep/python.yaml has none): imported
#: only behind an ImportError that names the pip packages, which requirements.txt lists and a
#: package.xml comment names; top-level import name -> pip packages
OPTIONAL_PIP = {'distributed': ('dask', 'distributed')}  # joint-observer replay|tune --scheduler
#: standard library in a newer Python than this one, imported behind a version check
NEWER_STDLIB = frozenset({'compression'})  # compression.zstd, Python 3.14
#: copied into the workspace: never the environment, build products or caches
IGNORED_PARTS = frozenset({
    '.git', '.venv', 'build', 'install', 'log', 'out', '__pycache__', '.pytest_cache',
    '.mypy_cache', '.ruff_cache', '.hypothesis',
})


def _source_files(root: Path) -> list[Path]:
    """Files a fresh clone would have (tracked + untracked-but-not-ignored), else a walk."""
    if (root / '.git').exists() and shutil.which('git'):
        result = subprocess.run(
            ['git', 'ls-files', '-z', '--cached', '--others', '--exclude-standard'],
            cwd=root, capture_output=True, check=False)
        if result.returncode == 0:
            names = [n for n in result.stdout.decode().split('\0') if n]
            return [Path(n) for n in names if (root / n).is_file()]
    return [
        path.relative_to(root) for path in root.rglob('*')
        if path.is_file() and not IGNORED_PARTS.intersection(path.relative_to(root).parts)
        and not path.name.endswith(('.pyc', '.egg-info'))
    ]


def _package_xml() -> ET.Element:
    return ET.parse(REPO_ROOT / 'package.xml').getroot()  # noqa: S314 - our own file


def _declared_depends(root: ET.Element) -> set[str]:
    tags = ('depend', 'exec_depend', 'build_export_depend')
    return {(el.text or '').strip() for tag in tags for el in root.iter(tag)}


def _runtime_imports(tree: ast.AST) -> list[ast.Import | ast.ImportFrom]:
    """Import statements of a module, leaving out ``if TYPE_CHECKING:`` blocks."""
    found: list[ast.Import | ast.ImportFrom] = []
    pending: list[ast.AST] = [tree]
    while pending:
        node = pending.pop()
        if isinstance(node, ast.Import | ast.ImportFrom):
            found.append(node)
        elif isinstance(node, ast.If) and _is_type_checking(node.test):
            pending.extend(node.orelse)
        else:
            pending.extend(ast.iter_child_nodes(node))
    return found


def _is_type_checking(test: ast.expr) -> bool:
    if isinstance(test, ast.Name):
        return test.id == 'TYPE_CHECKING'
    return isinstance(test, ast.Attribute) and test.attr == 'TYPE_CHECKING'


def _third_party_imports(files: list[Path]) -> dict[str, set[str]]:
    """Top-level module -> files importing it at run time, outside stdlib and the package."""
    found: dict[str, set[str]] = {}
    for path in files:
        for node in _runtime_imports(ast.parse(path.read_text(encoding='utf-8'))):
            if isinstance(node, ast.Import):
                tops = [alias.name.split('.')[0] for alias in node.names]
            elif node.level == 0 and node.module:
                tops = [node.module.split('.')[0]]
            else:
                continue
            for top in tops:
                if top in sys.stdlib_module_names or top in NEWER_STDLIB or top == PACKAGE:
                    continue
                found.setdefault(top, set()).add(str(path.relative_to(REPO_ROOT)))
    return found


@pytest.fixture(scope='module')
def colcon_install(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Build a copy of the checkout with colcon; return install/joint_observer."""
    for needed in ('colcon_core', 'colcon_ros', 'setuptools'):
        if importlib.util.find_spec(needed) is None:
            pytest.skip(f'{needed} is not installed in this environment (requirements-test.txt)')
    ws = tmp_path_factory.mktemp('ws')
    src = ws / 'src' / PACKAGE
    for rel in _source_files(REPO_ROOT):
        (src / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(REPO_ROOT / rel, src / rel)
    env = _colcon_env(ws)
    cmd = [
        sys.executable, '-m', 'colcon', '--log-base', str(ws / 'log'), 'build',
        '--base-paths', 'src', '--event-handlers', 'console_cohesion+', 'desktop_notification-',
    ]
    result = subprocess.run(
        cmd, cwd=ws, env=env, capture_output=True, text=True, timeout=300, check=False)
    assert result.returncode == 0, (
        f'colcon build failed ({result.returncode}):\n{result.stdout}\n{result.stderr}')
    return ws / 'install' / PACKAGE


def _colcon_env(ws: Path) -> dict[str, str]:
    env = dict(os.environ)
    env['PATH'] = os.pathsep.join([str(Path(sys.executable).parent), env.get('PATH', '')])
    env['COLCON_HOME'] = str(ws / 'colcon_home')  # no user defaults or mixins
    for leak in ('COLCON_DEFAULTS_FILE', 'COLCON_PREFIX_PATH', 'AMENT_PREFIX_PATH'):
        env.pop(leak, None)
    return env


def _site_packages(install: Path) -> Path:
    candidates = sorted(install.glob('lib/python3*/site-packages'))
    assert candidates, f'no lib/python3*/site-packages under {install}'
    return candidates[0]


def test_colcon_installs_node_executables_in_lib(colcon_install: Path) -> None:
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join(
        [str(_site_packages(colcon_install)), env.get('PYTHONPATH', '')])
    for node in EXECUTABLES:
        exe = colcon_install / 'lib' / PACKAGE / node
        assert exe.is_file(), f'{exe} missing: setup.cfg install_scripts / entry point {node}'
        assert os.access(exe, os.X_OK), f'{exe} is not executable'
        result = subprocess.run(
            [str(exe), '--help'], env=env, capture_output=True, text=True, timeout=120,
            check=False)
        assert result.returncode == 0, f'{exe} --help exited {result.returncode}:\n{result.stderr}'


def test_colcon_installs_ament_index_marker_and_manifest(colcon_install: Path) -> None:
    marker = colcon_install / 'share' / 'ament_index' / 'resource_index' / 'packages' / PACKAGE
    assert marker.is_file(), f'{marker} missing: ros2 run / ros2 launch cannot find the package'
    assert (colcon_install / 'share' / PACKAGE / 'package.xml').is_file()


@pytest.mark.parametrize('pattern', ['config/*.yaml', 'config/scenarios/*.yaml', 'bags/*/*'])
def test_colcon_installs_data_files(colcon_install: Path, pattern: str) -> None:
    sources = sorted(p for p in REPO_ROOT.glob(pattern) if p.is_file())
    share = colcon_install / 'share' / PACKAGE
    missing = [
        str(p.relative_to(REPO_ROOT)) for p in sources
        if not (share / p.relative_to(REPO_ROOT)).is_file()
    ]
    assert not missing, f'not installed under {share}: {missing} (setup.py data_files)'


def test_colcon_installs_launch_files(colcon_install: Path) -> None:
    sources = sorted(REPO_ROOT.glob('launch/*.launch.py'))
    if not sources:
        pytest.skip('launch/ has no *.launch.py yet: nothing to install')
    share = colcon_install / 'share' / PACKAGE / 'launch'
    missing = [p.name for p in sources if not (share / p.name).is_file()]
    assert not missing, f'not installed under {share}: {missing} (setup.py data_files)'


def test_package_xml_is_format_3_ament_python() -> None:
    root = _package_xml()
    assert root.get('format') == '3'
    assert root.findtext('name') == PACKAGE
    assert root.findtext('export/build_type') == 'ament_python'
    setup_py = (REPO_ROOT / 'setup.py').read_text(encoding='utf-8')
    version = re.search(r"version='([^']+)'", setup_py)
    assert version, 'setup.py has no version= literal'
    assert root.findtext('version') == version.group(1), 'package.xml and setup.py versions differ'


def test_package_xml_declares_every_third_party_import() -> None:
    files = sorted((REPO_ROOT / PACKAGE).rglob('*.py'))
    files += sorted(REPO_ROOT.glob('launch/*.launch.py'))
    imports = _third_party_imports(files)
    for top, packages in OPTIONAL_PIP.items():
        imports.pop(top, None)
        comments = ' '.join(re.findall(r'<!--(.*?)-->', (REPO_ROOT / 'package.xml').read_text(
            encoding='utf-8'), flags=re.DOTALL))
        requirements = [re.split(r'[\[<>=!~;]', word)[0] for word in (
            REPO_ROOT / 'requirements.txt').read_text(encoding='utf-8').split()]
        for package in packages:
            assert package in comments.split(), f'no package.xml comment names {package}'
            assert package in requirements, f'requirements.txt lacks {package}'
    unknown = {top: sorted(where) for top, where in imports.items() if top not in ROSDEP_KEYS}
    assert not unknown, (
        f'no rosdep key known for {unknown}: add the key to package.xml and to ROSDEP_KEYS '
        'in test/test_packaging.py')
    declared = _declared_depends(_package_xml())
    missing = {
        ROSDEP_KEYS[top]: sorted(where) for top, where in imports.items()
        if ROSDEP_KEYS[top] not in declared
    }
    assert not missing, f'package.xml lacks <exec_depend> for {missing}'


def test_pip_install_puts_console_scripts_on_bin() -> None:
    try:
        dist = metadata.distribution(PACKAGE)
    except metadata.PackageNotFoundError:
        pytest.skip(f'{PACKAGE} is not pip-installed in this environment')
    scripts = sorted(ep.name for ep in dist.entry_points if ep.group == 'console_scripts')
    assert set(NODES) | {'joint-observer'} <= set(scripts)
    bindir = Path(sysconfig.get_path('scripts'))
    missing = [name for name in scripts if not (bindir / name).is_file()]
    assert not missing, (
        f"{missing} not in {bindir}: pip took setup.cfg's lib/joint_observer script dir "
        '(legacy `setup.py develop`); reinstall with a PEP 517 pip (`pip install -e .`)')


def _setup_keyword(name: str) -> object:
    """The literal value of keyword ``name`` of setup.py's ``setup()`` call."""
    tree = ast.parse((REPO_ROOT / 'setup.py').read_text(encoding='utf-8'))
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and getattr(node.func, 'id', None) == 'setup':
            for keyword in node.keywords:
                if keyword.arg == name:
                    return ast.literal_eval(keyword.value)
    pytest.fail(f'setup.py calls setup() without a literal {name}=')


def _exec_depends(root: ET.Element) -> list[str]:
    return [(el.text or '').strip() for tag in ('depend', 'exec_depend')
            for el in root.iter(tag)]


def test_install_requires_agrees_with_package_xml() -> None:
    """A pip install gets what a rosdep install gets: `pip install .` then runs every command."""
    depends = _exec_depends(_package_xml())
    unknown = sorted(key for key in depends if key not in PIP_NAMES)
    assert not unknown, f'no pip name known for the exec_depends {unknown}: add them to PIP_NAMES'
    wanted = sorted(PIP_NAMES[key] or '' for key in depends if PIP_NAMES[key])
    requires = _setup_keyword('install_requires')
    assert isinstance(requires, list)
    names = sorted(re.split(r'[<>=!~;\[ ]', r, maxsplit=1)[0] for r in requires)
    assert names == wanted, (
        f"setup.py install_requires {names} != package.xml's exec_depends as pip names "
        f'{wanted}: only in install_requires {sorted(set(names) - set(wanted))}, only in '
        f'package.xml {sorted(set(wanted) - set(names))}')
    extras = _setup_keyword('extras_require')
    assert isinstance(extras, dict)
    optional = sorted(p for packages in OPTIONAL_PIP.values() for p in packages)
    assert sorted(p for ps in extras.values() for p in ps) == optional, (
        f'setup.py extras_require {extras} should hold the optional pip packages {optional}')
