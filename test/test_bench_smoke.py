"""Every benchmark in bench/ runs in its quick mode and prints its figures.

A smoke test only: the figures themselves are never checked (benchmarks never pass or
fail on time). The benchmarks run concurrently, each in its own process; the ROS ones
claim a ROS domain each (bench/_common.private_ros_graph), so they never see one another.
"""

from __future__ import annotations

import contextlib
import importlib.util
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parent.parent
BENCH = REPO_ROOT / 'bench'
HAVE_RCLPY = importlib.util.find_spec('rclpy') is not None

#: benchmark -> (extra arguments, lines its output must contain, needs rclpy)
BENCHMARKS: dict[str, tuple[list[str], list[str], bool]] = {
    'memory': ([], ['observer RSS growth'], True),
    'online': ([], ['observer / relay', 'latency observer clock p99'], True),
    'loop_cpu': ([], ['nodes total CPU', 'latency p99 observer / relay', 'probe CPU'], True),
    'beside': (['--joints', '7'], ['observer / relay CPU per message', 'filler / relay p99',
                                  'filler lost'], True),
    'callback': (['--joints', '7'], ['7 joints observer / relay', '7 joints filler callback'],
                 True),
    'accuracy': (['--plot', '{tmp}/accuracy.png'],
                 ['kalman RMSE / theory', 'luenberger RMSE / theory',
                  'finite_difference RMSE / theory',
                  'white_jerk kalman acceleration RMSE / theory', 'max |x_ours - x_filterpy|',
                  'speed ratio', 'sigma sweep'], False),
    'scaling': ([], ['pipeline kalman N=128', 'node callback kalman N=128'], True),
    'replay_rate': ([], ['replay / read N=1'], False),
    'replay_scale': ([], ['read_joint_state_arrays / read_messages_tolerant'], False),
    'batch': ([], ['kalman N=1 batch', 'lti_scan alone'], False),
    'filler_cost': ([], ['filler / observer, 14 joints 1000 Hz', 'filler via rclpy / filler'],
                    True),
    'jitter': ([], ['kalman steady state, jitter +-20 us', 'luenberger, jitter +-100 us'], False),
    'gate_cost': ([], ['kalman steady state, 1 joint(s), gate on',
                       'luenberger, 7 joint(s), gate on'], False),
    'tune_accuracy': ([], ['tune accuracy: cases', 'identify_joint 60 s at 1 kHz'], False),
    'smooth': ([], ['smoothed / filter RMSE 2 states: worst', 'smooth 3 states, 7 joints'],
               False),
    'fleet_scale': ([], ['fixed cost of a bag (fleet), CPU',
                         'a bag in a fleet / its messages in a long bag (joint_states), CPU',
                         'demo post-run, 5 s at 1 kHz: wall'],
                    False),
}
TIMEOUT = 240.0


def _selected(session: pytest.Session) -> set[str]:
    """The benchmarks whose test this session runs (``-k`` may leave some out)."""
    return {item.callspec.params['name'] for item in session.items
            if item.module.__name__ == __name__ and hasattr(item, 'callspec')}


def _stop(process: subprocess.Popen[str]) -> None:
    """End a benchmark and everything it started (its own process group)."""
    if process.poll() is None:
        for sig, wait in ((signal.SIGINT, 10), (signal.SIGKILL, 10)):
            with contextlib.suppress(ProcessLookupError):
                os.killpg(process.pid, sig)
            try:
                process.wait(wait)
                break
            except subprocess.TimeoutExpired:
                continue


@pytest.fixture(scope='module')
def runs(request, tmp_path_factory):
    """Start the selected benchmarks with --quick at once, each in a process group."""
    tmp = tmp_path_factory.mktemp('bench')
    env = dict(os.environ)
    env.pop('ROS_DOMAIN_ID', None)  # each benchmark claims a domain of its own
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    started = {}
    for name in _selected(request.session):
        extra, _, ros = BENCHMARKS[name]
        if ros and not HAVE_RCLPY:
            continue
        args = [a.format(tmp=tmp) for a in extra]
        started[name] = subprocess.Popen(
            [sys.executable, str(BENCH / f'{name}.py'), '--quick', *args], cwd=REPO_ROOT,
            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            start_new_session=True)
    yield started
    for process in started.values():
        _stop(process)


@pytest.mark.parametrize('name', list(BENCHMARKS))
def test_benchmark_quick_mode_prints_its_figures(name, runs):
    if name not in runs:
        pytest.skip('rclpy is not installed in this environment')
    process = runs[name]
    t0 = time.monotonic()
    try:
        output, _ = process.communicate(timeout=TIMEOUT)
    except subprocess.TimeoutExpired:
        _stop(process)
        output, _ = process.communicate()
        pytest.fail(f'bench/{name}.py --quick still running after {TIMEOUT} s:\n{output}')
    assert process.returncode == 0, f'bench/{name}.py --quick failed:\n{output}'
    assert output.startswith('== '), output
    assert 'machine: nproc' in output
    for line in BENCHMARKS[name][1]:
        assert line in output, f'bench/{name}.py --quick did not print {line!r}:\n{output}'
    assert time.monotonic() - t0 < TIMEOUT
