"""What every benchmark shares: the machine line, timing, figure lines, a private ROS graph.

A benchmark prints figures, never passes or fails: each figure is a line
``<name>  <value> <unit>  (<what it is>)`` and each ratio is taken against a baseline
measured in the same process or the same run. The header says which command ran and on
what machine (nproc, CPU model, python/numpy/scipy, load average at the start: the
machine is shared, so the load is part of the figure).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

REPO_ROOT = Path(__file__).resolve().parent.parent
if str(REPO_ROOT) not in sys.path:  # run from a checkout without an install
    sys.path.insert(0, str(REPO_ROOT))

if TYPE_CHECKING:
    from joint_observer.live.launcher import DomainClaim

_HELD: list[DomainClaim] = []  # the domain claims this process holds


def cpu_model() -> str:
    """The CPU model name from /proc/cpuinfo ('unknown' where there is none)."""
    try:
        for line in Path('/proc/cpuinfo').read_text(encoding='utf-8').splitlines():
            if line.startswith('model name'):
                return line.split(':', 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or 'unknown'


def machine() -> str:
    """One line: nproc, CPU, python, numpy, scipy, load average now."""
    import numpy as np
    import scipy

    load = ' '.join(f'{v:.1f}' for v in os.getloadavg())
    return (f'machine: nproc {os.cpu_count()}, {cpu_model()}, python {platform.python_version()}, '
            f'numpy {np.__version__}, scipy {scipy.__version__}, load average {load}')


def parser(description: str) -> argparse.ArgumentParser:
    """An argument parser with ``--quick`` (the smoke-test size)."""
    p = argparse.ArgumentParser(description=description)
    p.add_argument('--quick', action='store_true', help='small sizes: runs in seconds')
    return p


def header(title: str) -> None:
    """Print the benchmark's title, the command that ran it and the machine."""
    command = ' '.join(['python', *[a if ' ' not in a else repr(a) for a in sys.argv]])
    print(f'== {title} ==')
    print(f'command: {command}')
    print(machine())


def figure(name: str, value: float, unit: str = '', note: str = '') -> None:
    """Print one figure line."""
    text = f'{value:.4g}' if isinstance(value, float) else str(value)
    tail = f'  ({note})' if note else ''
    print(f'{name:<48} {text:>12} {unit}{tail}')


#: the estimator variants the pipeline benches compare, by name: their observer params
VARIANTS: dict[str, dict[str, Any]] = {
    'kalman steady state': {'estimator': 'kalman'},
    'kalman time-varying': {'estimator': 'kalman', 'kalman_steady_state': False},
    'luenberger': {'estimator': 'luenberger'}}


def joint_states(stamps: Sequence[int], names: Sequence[str],
                 positions: Iterable[Sequence[float]]) -> list[Any]:
    """JointState-like messages (what ObserverPipeline.process reads): a zero effort each."""
    from types import SimpleNamespace

    return [SimpleNamespace(header=SimpleNamespace(stamp=SimpleNamespace(
        sec=int(s) // 1_000_000_000, nanosec=int(s) % 1_000_000_000)), name=list(names),
        position=list(q), velocity=[], effort=[0.0] * len(names))
        for s, q in zip(stamps, positions, strict=True)]


def markdown_table(columns: Sequence[str], rows: Iterable[Sequence[str]]) -> list[str]:
    """The lines of a markdown table: its header, the rule, a line per row."""
    return ['| ' + ' | '.join(columns) + ' |', '|' + '---|' * len(columns),
            *('| ' + ' | '.join(row) + ' |' for row in rows)]


def write_doc(path: Path, lines: Sequence[str]) -> None:
    """Write a doc's lines (``path`` relative to the repository) and say where."""
    path = path if path.is_absolute() else REPO_ROOT / path
    path.write_text('\n'.join(lines), encoding='utf-8')
    print(f'wrote {path}')


def write_marked(path: Path, begin: str, end: str, lines: Sequence[str],
                 heading: Sequence[str] = ()) -> None:
    """Replace the block between the markers ``begin`` and ``end`` of ``path`` by ``lines``.

    Appended (after ``heading``'s lines, outside the markers) if the markers are not there.
    """
    text = path.read_text(encoding='utf-8') if path.exists() else ''
    block = '\n'.join([begin, *lines, end]) + '\n'
    if begin in text and end in text:
        head, rest = text.split(begin, 1)
        text = head + block + rest.split(end, 1)[1].lstrip('\n')
    else:
        text = text.rstrip('\n') + '\n\n' + ''.join(f'{h}\n' for h in heading) + block
    path.write_text(text, encoding='utf-8')


def best_time(fn: Callable[[], object], repeats: int = 5) -> float:
    """The shortest of ``repeats`` wall-clock times of ``fn()`` (s): the least disturbed run."""
    best = float('inf')
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def pipeline_cost(make: Callable[[], Any], msgs: list[Any], warmup: int, repeats: int
                  ) -> tuple[float, Any]:
    """Best seconds per message of a fresh ``make()`` pipeline over msgs[warmup:].

    Each repeat builds the pipeline, feeds it the warm-up messages untimed, then times the
    rest; returns the best and the last repeat's pipeline (for its drop counts).
    """
    best, pipeline = float('inf'), None
    for _ in range(repeats):
        pipeline = make()
        for m in msgs[:warmup]:
            pipeline.process(m)
        t0 = time.perf_counter()
        for m in msgs[warmup:]:
            pipeline.process(m)
        best = min(best, (time.perf_counter() - t0) / (len(msgs) - warmup))
    return best, pipeline


def private_ros_graph() -> str:
    """Put this process (and its children) on localhost discovery and a domain of its own.

    Keeps a ROS_DOMAIN_ID already set; else claims one in 1..101 the way test/conftest.py
    and scripts/_venv.sh do (a held lock file: :func:`joint_observer.live.launcher.claim_domain`),
    so benchmarks and tests never share one. With all 101 held it takes one by pid.
    """
    from joint_observer.live.launcher import GraphError, claim_domain

    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    if not os.environ.get('ROS_DOMAIN_ID'):
        try:
            claim = claim_domain()
        except GraphError:
            os.environ['ROS_DOMAIN_ID'] = str(os.getpid() % 101 + 1)
        else:
            _HELD.append(claim)  # held for the life of the process
            os.environ['ROS_DOMAIN_ID'] = str(claim.domain_id)
    return os.environ['ROS_DOMAIN_ID']


def read_rss_mb(pid: int) -> float:
    """Resident memory of process ``pid`` from /proc/PID/status (VmRSS), MB."""
    for line in Path(f'/proc/{pid}/status').read_text(encoding='utf-8').splitlines():
        if line.startswith('VmRSS:'):
            return int(line.split()[1]) / 1024.0
    msg = f'/proc/{pid}/status has no VmRSS line'
    raise RuntimeError(msg)
