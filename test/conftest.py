"""Session set-up shared by every test: a private ROS graph, the ``slow`` switch, paths.

DDS discovery is machine-wide, so before anything can import rclpy the session is put on
localhost-only discovery and on a ROS domain of its own (the one scripts/_venv.sh
claimed, or one picked here the same way). Fixtures live in ``test/*_fixtures.py``
modules, which are loaded as plugins below: add a file, not a line here.
"""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import pytest

from joint_observer.live.launcher import DomainClaim, GraphError, claim_domain

REPO_ROOT = Path(__file__).resolve().parent.parent
_HELD_CLAIMS: list[DomainClaim] = []  # held for the whole session: the locks are the claim


def _claim_ros_domain() -> str:
    """A ROS_DOMAIN_ID no other joint_observer run holds (the package's own claim, by pid)."""
    try:
        claim = claim_domain()
    except GraphError:  # all held: share the pid's domain rather than not run
        return str(os.getpid() % 101 + 1)
    _HELD_CLAIMS.append(claim)
    return str(claim.domain_id)


os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
# Small matrices only: BLAS threads cost time (and node subprocesses inherit this).
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
if not os.environ.get('ROS_DOMAIN_ID'):
    os.environ['ROS_DOMAIN_ID'] = _claim_ros_domain()

pytest_plugins = sorted(path.stem for path in Path(__file__).parent.glob('*_fixtures.py'))


def pytest_addoption(parser: pytest.Parser) -> None:
    """Add ``--slow``."""
    parser.addoption(
        '--slow', action='store_true', default=False,
        help='also run tests marked slow (long soak / fuzz); same as JOINT_OBSERVER_SLOW=1')


def pytest_report_header() -> str:
    """Say which ROS graph the session uses."""
    return (f'ROS_DOMAIN_ID={os.environ["ROS_DOMAIN_ID"]} '
            f'ROS_AUTOMATIC_DISCOVERY_RANGE={os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"]}')


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Skip ``slow`` tests unless asked for, and ``ros`` tests where rclpy is missing."""
    run_slow = config.getoption('--slow') or os.environ.get('JOINT_OBSERVER_SLOW') == '1'
    skip_slow = pytest.mark.skip(reason=SLOW_REASON)
    have_rclpy = importlib.util.find_spec('rclpy') is not None
    skip_ros = pytest.mark.skip(reason='ros: rclpy is not installed in this environment')
    for item in items:
        if not run_slow and item.get_closest_marker('slow'):
            item.add_marker(skip_slow)
        if not have_rclpy and item.get_closest_marker('ros'):
            item.add_marker(skip_ros)


#: with this set to 1 (.ci/run does), a skip for any reason but ``slow`` fails the session:
#: CI installs everything and runs as root, so a test it skipped is one it lost
STRICT_SKIPS = 'JOINT_OBSERVER_STRICT_SKIPS'
SLOW_REASON = 'slow: run with --slow or JOINT_OBSERVER_SLOW=1'
_UNEXPECTED_SKIPS: list[str] = []


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    """Under :data:`STRICT_SKIPS`, keep every skip that is not the ``slow`` one.

    An expected failure (a strict xfail pinning a known bug) ran: it is not a skip.
    """
    if not report.skipped or os.environ.get(STRICT_SKIPS) != '1' or hasattr(report, 'wasxfail'):
        return
    reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
    if not reason.removeprefix('Skipped: ').startswith(SLOW_REASON):
        _UNEXPECTED_SKIPS.append(f'{report.nodeid}: {reason}')


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter) -> None:
    """Name the skips that fail a strict session."""
    if _UNEXPECTED_SKIPS:
        terminalreporter.section(f'skipped, and {STRICT_SKIPS}=1 allows no skip but slow ones')
        for line in _UNEXPECTED_SKIPS:
            terminalreporter.write_line(line)


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    """Fail a strict session that skipped a test it could run."""
    if _UNEXPECTED_SKIPS and exitstatus == pytest.ExitCode.OK:
        session.exitstatus = pytest.ExitCode.TESTS_FAILED


@pytest.fixture(scope='session')
def repo_root() -> Path:
    """The repository checkout the tests run from."""
    return REPO_ROOT
