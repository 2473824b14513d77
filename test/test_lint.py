"""Lint and type checks as configured in pyproject.toml: ruff on the code, strict mypy on core."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parent.parent
RUFF_TARGETS = ('joint_observer', 'test', 'bench', 'scripts')


def _run_tool(module: str, *args: str) -> subprocess.CompletedProcess[str]:
    if importlib.util.find_spec(module) is None:
        pytest.skip(f'{module} is not installed in this environment (requirements-test.txt)')
    return subprocess.run(
        [sys.executable, '-m', module, *args], cwd=REPO_ROOT, capture_output=True, text=True,
        timeout=600, check=False)


def test_ruff_finds_nothing() -> None:
    # bench/ may not exist yet (git keeps no empty folders); ruff fails on a missing path.
    targets = [name for name in RUFF_TARGETS if (REPO_ROOT / name).exists()]
    result = _run_tool('ruff', 'check', '--no-cache', '--output-format', 'concise', *targets)
    command = ' '.join(['ruff check', *targets])
    assert result.returncode == 0, f'{command}:\n{result.stdout}{result.stderr}'


def test_mypy_strict_on_core() -> None:
    import numpy as np

    if tuple(int(part) for part in np.__version__.split('.')[:2]) < (2, 4):
        pytest.skip(f'core is typed against numpy >= 2.4 and its stubs (the lock on Python '
                    f'3.11+); numpy {np.__version__} here')
    result = _run_tool('mypy', 'joint_observer/core')
    assert result.returncode == 0, (
        f'mypy (strict) joint_observer/core:\n{result.stdout}{result.stderr}')
