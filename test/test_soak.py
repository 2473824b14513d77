"""Soak: the closed loop at 1 kHz for a long time; nothing lost, no memory growth, no drift.

The three nodes run as processes (:class:`joint_observer.live.launcher.Graph`) at 1 kHz, and the
package's recorder (``joint-observer record``, a process of its own) records
``joint_states_estimated``, ``joint_states_true`` and ``/diagnostics`` into an MCAP bag.
Once the loop runs (the observer's /diagnostics say OK), :data:`WARMUP` s pass, then the
soak proper; the bag is analysed afterwards:

- lost samples: the sim stamps sample k at ``t0 + k ms``, so the estimates' stamps tell
  which samples came through (sim -> observer -> recorder): at most :data:`LOSS_BOUND` of
  them may be missing; the observer's own counters (/diagnostics) must show no drop and no
  reset, and it must have received (used + dropped) at least ``1 - LOSS_BOUND`` of the
  samples due in the time between its first and last report;
- memory: VmRSS of each node (/proc/PID/status, sampled every second) grows by less than
  :data:`RSS_GROWTH_KB` from the end of the warm-up to the end;
- stationarity: the RMS velocity error (estimate vs joint_states_true, by stamp) of the
  first and of the last :data:`window` seconds are within a ratio of :data:`RMS_RATIO`.

One soak is run per module (a fixture) and checked by three tests. The default suite
soaks for ``JOINT_OBSERVER_SOAK_SECONDS`` (default 30) s; the full 10-minute soak is the
``slow`` parametrization (``--slow`` or ``JOINT_OBSERVER_SLOW=1``)::

    JOINT_OBSERVER_SLOW=1 python -m pytest test/test_soak.py -k full -s
"""

from __future__ import annotations

import itertools
import math
import os
import signal
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from reliability_fixtures import (
    NS_PER_S,
    DiagnosticsTap,
    graph_params,
    graph_velocity_errors,
    node_executable,
    stamp_of,
    vm_rss_kb,
)

pytest.importorskip('rclpy')

from joint_observer.live.launcher import NODES, Graph
from joint_observer.live.recorder import ros_session

pytestmark = pytest.mark.ros

RATE = 1000.0  # Hz
PERIOD_NS = 1_000_000
SHORT_SECONDS = float(os.environ.get('JOINT_OBSERVER_SOAK_SECONDS', '30'))
FULL_SECONDS = 600.0
WARMUP = 5.0  # s after the loop runs before memory and errors count
START_TIMEOUT = 90.0  # s for the graph and the recorder to start on a loaded machine
LOSS_BOUND = 0.01  # of the samples, end to end (sim -> observer -> recorder)
RSS_GROWTH_KB = 5 * 1024
OBSERVER_TIMEOUT = 0.1  # s, graph_params' observer timeout: a longer gap resets the estimate
RMS_RATIO = 1.5  # last window's velocity error RMS / first window's, and the inverse
# rad/s: the observer's velocity error std on this plant (the loop's Lyapunov equation:
# 0.0444 at 1 kHz; the soak measures 0.044), with a margin for one window's RMS, and far
# below finite differences' 1.41 rad/s
VELOCITY_ERROR, FD_ERROR = graph_velocity_errors(RATE, observer={'diagnostics_period': 1.0})
RMS_BOUND = 1.25 * VELOCITY_ERROR
TOPICS = ('joint_states_estimated', 'joint_states_true', '/diagnostics')


def window(seconds: float) -> float:
    """Length (s) of the first and last windows compared: a minute, or a third of a short soak."""
    return min(60.0, seconds / 3.0)


@dataclass
class Soak:
    """What a soak measured."""

    seconds: float
    rss: dict[str, list[tuple[float, int]]] = field(default_factory=dict)  # node: (t s, kB)
    bag: Path | None = None
    recorder_output: str = ''


def _run_soak(tmp_path: Path, seconds: float) -> Soak:
    params = graph_params(tmp_path / 'params.yaml', rate=RATE,
                          observer={'diagnostics_period': 1.0})
    result = Soak(seconds, {name: [] for name in NODES}, tmp_path / 'bag')
    with Graph(params, log_dir=tmp_path / 'logs') as graph, \
            ros_session(graph.domain_id) as session:
        tap = DiagnosticsTap(_diagnostics_node(session), 'joint1')
        graph.wait_for(lambda: tap.level == 0 and tap.number('used') > RATE, timeout=START_TIMEOUT,
                       what='the observer to report OK with 1 s of samples',
                       step=lambda: session.spin_once(0.05))
        recorder = subprocess.Popen(  # the package's recorder, as a user would run it
            [*node_executable('joint-observer'), 'record', str(result.bag), '--topics', *TOPICS],
            env=graph.env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        try:
            assert recorder.stdout is not None
            first = recorder.stdout.readline()  # 'recording ...' once subscribed
            assert first.startswith('recording'), first
            start = time.monotonic()
            end = start + WARMUP + seconds
            next_sample = start

            def sampled_to_the_end() -> bool:
                """Take an RSS sample each second; true once the soak's time is over."""
                nonlocal next_sample
                assert recorder.poll() is None, 'the recorder exited'
                now = time.monotonic()
                if now >= next_sample:
                    next_sample += 1.0
                    for name in NODES:
                        result.rss[name].append((now - start,
                                                 vm_rss_kb(graph.processes[name].pid)))
                return now >= end

            graph.wait_for(sampled_to_the_end, timeout=WARMUP + seconds + 30.0,
                           what=f'{WARMUP + seconds:g} s of soak',
                           step=lambda: session.spin_once(0.1))
        finally:
            recorder.send_signal(signal.SIGINT)
            out, _ = recorder.communicate(timeout=120)
            result.recorder_output = out
        assert recorder.returncode == 0, out
        graph.check()
    return result


def _diagnostics_node(session: Any) -> Any:
    from rclpy.node import Node

    node = Node('soak_diagnostics', context=session.context, start_parameter_services=False)
    session.executor.add_node(node)
    return node


@dataclass
class Analysis:
    """The bag of a soak, reduced."""

    stamps: int = 0  # distinct estimate stamps
    expected: int = 0  # samples due between the first and last estimate stamp
    longest_gap_ms: float = 0.0
    rms_first: float = math.nan
    rms_last: float = math.nan
    n_first: int = 0
    n_last: int = 0
    diagnostics: list[tuple[int, dict[str, str]]] = field(default_factory=list)
    non_finite: int = 0
    simulator_gaps: int = 0  # gaps longer than the observer's timeout in what sim_joint sent


def _analyse(bag: Path, seconds: float) -> Analysis:
    from joint_observer.bags import read_messages

    estimates: dict[int, float] = {}
    truth: dict[int, float] = {}
    out = Analysis()
    for m in read_messages(bag):
        msg: Any = m.msg
        if m.topic == '/diagnostics':
            for status in msg.status:
                if status.hardware_id == 'joint1' and status.name.endswith(': estimator'):
                    values = {kv.key: kv.value for kv in status.values}
                    out.diagnostics.append((m.log_time, values))
        elif m.topic == '/joint_states_estimated':
            velocity = float(msg.velocity[0])
            out.non_finite += not (math.isfinite(velocity) and math.isfinite(msg.position[0]))
            estimates[stamp_of(msg)] = velocity
        else:
            truth[stamp_of(msg)] = float(msg.velocity[0])
    stamps = sorted(estimates)
    out.stamps = len(stamps)
    out.expected = round((stamps[-1] - stamps[0]) / PERIOD_NS) + 1
    out.longest_gap_ms = max(b - a for a, b in itertools.pairwise(stamps)) / 1e6
    published = sorted(truth)  # every sample sim_joint published: its skips are gaps here
    out.simulator_gaps = sum(b - a > OBSERVER_TIMEOUT * NS_PER_S
                             for a, b in itertools.pairwise(published))
    # the recording starts WARMUP s before the soak proper
    begin = stamps[0] + int(WARMUP * NS_PER_S)
    span = int(window(seconds) * NS_PER_S)
    first = [estimates[s] - truth[s] for s in stamps if begin <= s < begin + span and s in truth]
    last = [estimates[s] - truth[s] for s in stamps if s >= stamps[-1] - span and s in truth]
    out.n_first, out.n_last = len(first), len(last)
    out.rms_first = math.sqrt(sum(e * e for e in first) / len(first)) if first else math.nan
    out.rms_last = math.sqrt(sum(e * e for e in last) / len(last)) if last else math.nan
    return out


def _grown(first: dict[str, str], last: dict[str, str], prefix: str) -> dict[str, int]:
    """The counters named ``prefix``... that grew from the ``first`` diagnostics to the last."""
    grown = {k: int(v) - int(first.get(k, 0)) for k, v in last.items() if k.startswith(prefix)}
    return {k: n for k, n in grown.items() if n}


def _figures(soak: Soak, out: Path) -> dict[str, Any]:
    """Reduce a soak to its figures (also written to ``out``/soak.txt and printed)."""
    assert soak.bag is not None
    a = _analyse(soak.bag, soak.seconds)
    first_t, first = a.diagnostics[0]
    last_t, last = a.diagnostics[-1]
    received = (int(last['used']) + int(last['dropped'])
                - int(first['used']) - int(first['dropped']))
    due = (last_t - first_t) / PERIOD_NS
    growth = {}
    for name, samples in soak.rss.items():
        after = [kb for t, kb in samples if t >= WARMUP]
        growth[name] = max(after[-5:]) - min(after[:5])
    figures = {
        'seconds': soak.seconds, 'estimates': a.stamps, 'expected': a.expected,
        'end_to_end_loss': round(1.0 - a.stamps / a.expected, 5),
        'longest_stamp_gap_ms': a.longest_gap_ms,
        'observer_received_of_due': round(received / due, 5) if due else math.nan,
        # counted over the recording, as the gaps are: the observer's counters run from its
        # start, and a simulator starved while the three processes start may skip before it
        'observer_drops': _grown(first, last, 'dropped '),
        'observer_resets': _grown(first, last, 'resets '),
        'rss_growth_kb': growth, 'rss_kb_end': {n: s[-1][1] for n, s in soak.rss.items()},
        'velocity_rms_first': a.rms_first, 'velocity_rms_last': a.rms_last,
        'window_samples': (a.n_first, a.n_last), 'non_finite': a.non_finite,
        'simulator_gaps_over_timeout': a.simulator_gaps,
    }
    (out / 'soak.txt').write_text(repr(figures) + '\n', encoding='utf-8')
    print(f'soak {soak.seconds:g} s: {figures}')  # noqa: T201 - the figures, shown with -s
    return figures


@pytest.fixture(scope='module')
def short_soak(tmp_path_factory):
    """The CI version: JOINT_OBSERVER_SOAK_SECONDS (default 30) s of soak, run once."""
    path = tmp_path_factory.mktemp('soak_short')
    return _figures(_run_soak(path, SHORT_SECONDS), path)


@pytest.fixture(scope='module')
def full_soak(tmp_path_factory):
    """The full soak: 10 minutes of the closed loop at 1 kHz, run once."""
    path = tmp_path_factory.mktemp('soak_full')
    return _figures(_run_soak(path, FULL_SECONDS), path)


def shown(figures: dict[str, Any]) -> str:
    """All the figures, for a failed assertion (pytest cuts a dict's repr at 240 characters)."""
    return repr(figures)


SOAKS = ['short', pytest.param('full', marks=pytest.mark.slow)]


@pytest.mark.parametrize('which', SOAKS)
def test_soak_keeps_memory_flat_and_publishes_nothing_non_finite(request, which):
    figures = request.getfixturevalue(f'{which}_soak')
    assert figures['non_finite'] == 0, shown(figures)
    assert all(g < RSS_GROWTH_KB for g in figures['rss_growth_kb'].values()), shown(figures)


@pytest.mark.parametrize('which', SOAKS)
def test_soak_estimate_error_is_stationary(request, which):
    figures = request.getfixturevalue(f'{which}_soak')
    assert min(figures['window_samples']) >= 500, shown(figures)
    assert figures['velocity_rms_last'] < RMS_BOUND < FD_ERROR / 10, shown(figures)
    ratio = figures['velocity_rms_last'] / figures['velocity_rms_first']
    assert 1.0 / RMS_RATIO <= ratio <= RMS_RATIO, shown(figures)


@pytest.mark.parametrize('which', SOAKS)
def test_soak_loses_no_samples_beyond_the_bound(request, which):
    figures = request.getfixturevalue(f'{which}_soak')
    assert figures['end_to_end_loss'] <= LOSS_BOUND, shown(figures)
    assert figures['observer_received_of_due'] >= 1.0 - LOSS_BOUND, shown(figures)
    assert not figures['observer_drops'], shown(figures)
    # a reset only where the simulator, starved of CPU, skipped more than the observer's
    # timeout of samples (as a real driver that misses them): never for another reason
    resets = dict(figures['observer_resets'])
    gap_resets = int(resets.pop('resets gap', 0))
    assert not resets, shown(figures)
    assert gap_resets <= figures['simulator_gaps_over_timeout'], shown(figures)
