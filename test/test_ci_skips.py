"""Under JOINT_OBSERVER_STRICT_SKIPS=1 (.ci/run) a skip for any reason but ``slow`` fails."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
TESTS = """
import pytest


@pytest.mark.slow
def test_long():
    pass


def test_here():
    pass
"""
LOST = """

def test_lost():
    pytest.skip('network namespaces are not available here')
"""


def _session(tmp_path: Path, source: str, strict: bool) -> subprocess.CompletedProcess[str]:
    shutil.copy(HERE / 'conftest.py', tmp_path / 'conftest.py')
    (tmp_path / 'test_case.py').write_text(source, encoding='utf-8')
    env = {**os.environ, 'JOINT_OBSERVER_STRICT_SKIPS': '1' if strict else '0'}
    env.pop('JOINT_OBSERVER_SLOW', None)
    return subprocess.run([sys.executable, '-m', 'pytest', '-q', '-p', 'no:cacheprovider',
                           '-W', 'ignore::pytest.PytestUnknownMarkWarning', str(tmp_path)],
                          cwd=tmp_path, capture_output=True, text=True, timeout=120,
                          check=False, env=env)


def test_a_strict_session_fails_on_a_skip_that_is_not_slow(tmp_path: Path) -> None:
    result = _session(tmp_path, TESTS + LOST, strict=True)
    assert result.returncode == 1, result.stdout + result.stderr
    assert 'test_case.py::test_lost: Skipped: network namespaces are not available here' in (
        result.stdout)
    assert 'test_long' not in result.stdout.split('allows no skip but slow ones')[-1]


def test_a_strict_session_passes_with_only_slow_skips(tmp_path: Path) -> None:
    result = _session(tmp_path, TESTS, strict=True)
    assert result.returncode == 0, result.stdout + result.stderr
    assert '1 passed, 1 skipped' in result.stdout


def test_without_strict_skips_a_skip_is_a_skip(tmp_path: Path) -> None:
    result = _session(tmp_path, TESTS + LOST, strict=False)
    assert result.returncode == 0, result.stdout + result.stderr


def test_a_strict_session_passes_with_an_expected_failure(tmp_path: Path) -> None:
    # a strict xfail pins a known bug: it ran (and a fixed bug would fail it), not a skip
    xfail = """

@pytest.mark.xfail(strict=True, raises=ZeroDivisionError, reason='a known bug')
def test_known_bug():
    1 / 0
"""
    result = _session(tmp_path, TESTS + xfail, strict=True)
    assert result.returncode == 0, result.stdout + result.stderr
    assert '1 passed, 1 skipped, 1 xfailed' in result.stdout
