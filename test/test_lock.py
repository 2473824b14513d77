"""requirements-lock.txt pins every requirement exactly, and .venv holds exactly the lock.

The lock is pip's constraints file (scripts/_venv.sh: ``pip install -c``), written by
scripts/lock.sh from the freezes of fresh venvs on each Python of its ``# pythons:`` line.
"""

from __future__ import annotations

import sys
from importlib import metadata
from pathlib import Path

import pytest
from packaging.markers import default_environment
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

REPO_ROOT = Path(__file__).resolve().parent.parent
LOCK = REPO_ROOT / 'requirements-lock.txt'
REQUIREMENTS = ('requirements.txt', 'requirements-test.txt')
HERE = '{}.{}'.format(*sys.version_info[:2])


def _requirements(path: Path) -> list[Requirement]:
    lines = (line.split(' #')[0].strip() for line in path.read_text(encoding='utf-8').splitlines())
    return [Requirement(line) for line in lines if line and not line.startswith(('#', '-'))]


def _lock_pythons() -> list[str]:
    for line in LOCK.read_text(encoding='utf-8').splitlines():
        if line.startswith('# pythons:'):
            return line.split(':', 1)[1].split()
    pytest.fail(f'{LOCK.name} has no "# pythons:" line (scripts/lock.sh writes one)')


def _environment(minor: str) -> dict[str, str]:
    env = default_environment()
    env.update(python_version=minor, python_full_version=f'{minor}.0')
    return env


def _pins(minor: str) -> dict[str, list[Requirement]]:
    """Canonical name -> the lock's lines that apply on Python ``minor``."""
    pins: dict[str, list[Requirement]] = {}
    for pin in _requirements(LOCK):
        if pin.marker is None or pin.marker.evaluate(_environment(minor)):
            pins.setdefault(canonicalize_name(pin.name), []).append(pin)
    return pins


def _pinned_version(pin: Requirement) -> Version | None:
    """The version of an exact ``==X`` pin (one specifier, no wildcard, no extras), else None."""
    specs = list(pin.specifier)
    if pin.extras or len(specs) != 1 or specs[0].operator != '==' or '*' in specs[0].version:
        return None
    return Version(specs[0].version)


def test_lock_pins_every_requirement_exactly_on_each_python() -> None:
    pythons = _lock_pythons()
    assert HERE in pythons, (
        f"Python {HERE} is not among the lock's {pythons}: "
        f'JOINT_OBSERVER_LOCK_PYTHONS="{" ".join([*pythons, HERE])}" ./scripts/lock.sh')
    loose = [str(pin) for pin in _requirements(LOCK) if _pinned_version(pin) is None]
    assert not loose, f'{LOCK.name} lines that are not an exact name==version: {loose}'
    problems = []
    for minor in pythons:
        pins = _pins(minor)
        for file in REQUIREMENTS:
            for req in _requirements(REPO_ROOT / file):
                if req.marker is not None and not req.marker.evaluate(_environment(minor)):
                    continue
                found = pins.get(canonicalize_name(req.name), [])
                if len(found) != 1:
                    problems.append(f'{file}: {req} has {len(found)} pins on Python {minor}')
                    continue
                version = _pinned_version(found[0])
                if version is None or not req.specifier.contains(version, prereleases=True):
                    problems.append(f'{file}: {req} not met by {found[0]} on Python {minor}')
    assert not problems, '\n'.join(problems)


def _in_repo_venv() -> None:
    if Path(sys.prefix).resolve() != (REPO_ROOT / '.venv').resolve():
        pytest.skip(f"not the repository's .venv ({sys.prefix}): scripts/_venv.sh did not "
                    'install this environment from the lock')


def test_installed_versions_are_the_locks() -> None:
    _in_repo_venv()
    problems = []
    for name, pins in _pins(HERE).items():
        wanted = _pinned_version(pins[0])
        try:
            installed = metadata.version(name)
        except metadata.PackageNotFoundError:
            problems.append(f'{name}: locked at {wanted}, not installed')
            continue
        if len(pins) != 1 or wanted != Version(installed):
            problems.append(f'{name}: {installed} installed, the lock says {pins}')
    assert not problems, '\n'.join(problems)


def test_lock_pins_every_package_the_requirements_pull_in() -> None:
    """Transitive requirements too, as the installed distributions declare them."""
    _in_repo_venv()
    pins = _pins(HERE)
    pending = [req for file in REQUIREMENTS for req in _requirements(REPO_ROOT / file)]
    seen: set[str] = set()
    unpinned = []
    while pending:
        req = pending.pop()
        name = canonicalize_name(req.name)
        if name in seen:
            continue
        seen.add(name)
        if name not in pins:
            unpinned.append(name)
        try:
            declared = metadata.requires(name) or []
        except metadata.PackageNotFoundError:
            continue  # the installed-versions test names it
        for line in declared:
            dep = Requirement(line)
            extras = req.extras or {''}
            if dep.marker is None or any(dep.marker.evaluate({'extra': e}) for e in extras):
                pending.append(dep)
    assert not unpinned, f'installed for the requirements but not in {LOCK.name}: {unpinned}'
