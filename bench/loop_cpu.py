"""Loop: the CPU the live closed loop costs (sim_joint, observer, controller at 1 kHz, one joint).

Per params file of ``--configs`` (default config/default.yaml, config/kalman.yaml) and per
layout of ``--layouts`` (``separate``: a process per node; ``one``: the three in one process,
the ``loop`` executable the demo runs), the nodes run as a
:class:`joint_observer.live.launcher.Graph` beside a bare relay (bench/_ros.py's
:func:`relay_main`, root namespace: it deserializes each ``joint_states`` message, the stream
the observer gets, and publishes it on ``joint_states_relayed``), all on ``--executor``. A
probe process (EventsExecutor, reliable raw readers) keeps every message of these three
topics and ``effort_commands`` with its DDS source timestamp (the writer's send time). rclpy
7.1's EventsExecutor hands a WithMessageInfo callback (message, info) as one argument (a
two-parameter callback raises SystemError), so each reader's callback is ``list.append``
marked WithMessageInfo: one C call per message, decoding after the window.

After ``--warmup`` s of flow on every stream, a window of ``--seconds`` s: each process's CPU
time (psutil: user + system, all threads) and the messages sent in it give CPU % of one core
and CPU per message (sim_joint per sample, observer per estimate, controller per command,
relay per relayed message, probe per message of the four streams), node / relay per message,
the nodes' total, latency (send time of an estimate - that of the sample with its stamp; the
relay likewise) p50 and p99, and the commands with non-zero torque. A second window with the
probe's readers gone gives each process's CPU % without them: what the measuring costs.
Targets (the issue's, never checked): nodes <= 60 % of one core, node / relay per message
<= 1, observer p99 / relay p99 <= 1.2. ``--busy N`` runs N busy loops beside it all.
"""

from __future__ import annotations

import os
import signal
import struct
import subprocess
import sys
import tempfile
import time
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import numpy as np
import psutil
import yaml
from _common import REPO_ROOT, figure, header, parser, private_ros_graph
from _ros import EXECUTOR_ENV, Helper, Probe, serve_probe, stop_system

from joint_observer.core.units import NS_PER_S
from joint_observer.live.launcher import NODES, Graph, GraphError

STATES, ESTIMATES, RELAYED, COMMANDS = TOPICS = (
    'joint_states', 'joint_states_estimated', 'joint_states_relayed', 'effort_commands')
LOOP = ('loop',)  # the three in one process (joint_observer.nodes.loop)
PER = {'sim_joint': (STATES, 'sample'), 'observer': (ESTIMATES, 'estimate'),
       'controller': (COMMANDS, 'command'), 'relay': (RELAYED, 'relayed message'),
       'loop': (STATES, 'sample')}
RELAY_CODE = 'import sys; sys.path.insert(0, {!r}); import _ros; _ros.relay_main("/", {!r})'
Window = tuple[int, int, dict[str, float], float]  # t0, t1 (ns), CPU s per process, seconds


def _stamp(raw: bytes) -> int:
    """header.stamp (ns) of a serialized JointState: after the 4-byte CDR encapsulation."""
    sec, nanosec = struct.unpack_from('<iI', raw, 4)
    return int(sec) * NS_PER_S + int(nanosec)


def _window(kept: dict[str, list[Any]], t0: int, t1: int) -> dict[str, Any]:
    """Counts, latencies (ns) and non-zero commands of the messages sent in [t0, t1)."""
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import Float64MultiArray

    sent = {topic: [(raw, info['source_timestamp']) for raw, info in kept[topic]
                    if t0 <= info['source_timestamp'] < t1] for topic in TOPICS}
    samples = {_stamp(raw): info['source_timestamp'] for raw, info in kept[STATES]}
    out: dict[str, Any] = {topic: len(sent[topic]) for topic in TOPICS}
    for topic in (ESTIMATES, RELAYED):
        pairs = ((_stamp(raw), src) for raw, src in sent[topic])
        out[f'{topic} latency'] = [src - samples[s] for s, src in pairs if s in samples]
    out['non-zero'] = sum(any(deserialize_message(raw, Float64MultiArray).data)
                          for raw, _ in sent[COMMANDS])
    return out


def probe_main(conn: Connection, _: list[str]) -> None:
    """Run a :class:`_ros.Probe` of the four topics until 'stop' (:func:`_ros.serve_probe`)."""
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    kinds = {topic: Float64MultiArray if topic == COMMANDS else JointState for topic in TOPICS}
    serve_probe(conn, Probe(kinds, _window))


def cpu(pid: int) -> float:
    """CPU time of process ``pid`` so far (s): user + system, all its threads."""
    times = psutil.Process(pid).cpu_times()
    return float(times.user + times.system)


def measure(config: Path, probe: Helper, domain: int, executor: str, seconds: float,
            warmup: float, logs: Path, nodes: tuple[str, ...]) -> None:
    """Run the loop on ``config`` beside a relay; print the figures of the two windows."""
    params = yaml.safe_load(config.read_text(encoding='utf-8'))
    name = config.stem + (' one process' if nodes == LOOP else '')
    estimator = params.get('/**/observer', {}).get('ros__parameters', {}).get('estimator')
    where = 'one process (loop)' if nodes == LOOP else 'a process each'
    print(f'-- {config} (observer {estimator}), {where}, executor {executor} --')
    probe.ask('subscribe')
    logs = logs / f'{config.stem}-{len(nodes)}'
    with Graph(config, domain_id=domain, env={EXECUTOR_ENV: executor}, nodes=nodes,
               log_dir=logs) as graph, (logs.parent / f'{logs.name}-relay.log').open('wb') as log:
        relay = subprocess.Popen(  # noqa: S603 - our own interpreter and code
            [sys.executable, '-c', RELAY_CODE.format(str(REPO_ROOT / 'bench'), executor)],
            cwd=REPO_ROOT, env={**graph.env, EXECUTOR_ENV: executor},
            stdout=subprocess.DEVNULL, stderr=log)
        pids = {n: graph.processes[n].pid for n in nodes}
        pids |= {'relay': relay.pid, 'probe': probe.process.pid}

        def step() -> None:  # between the checks of a condition: the relay must be alive too
            if relay.poll() is not None:
                msg = f'the relay exited with code {relay.returncode}; see {log.name}'
                raise GraphError(msg)
            time.sleep(0.1)

        def steady() -> bool:
            return all(f is not None and time.time_ns() - f >= warmup * NS_PER_S
                       for f in probe.ask('first').values())

        def window() -> Window:
            t0, before, m0 = time.time_ns(), {n: cpu(p) for n, p in pids.items()}, time.monotonic()
            graph.wait_for(lambda: time.monotonic() >= m0 + seconds, timeout=seconds + 30,
                           what='the end of the window', step=step)
            used = {n: cpu(p) - before[n] for n, p in pids.items()}
            return t0, time.time_ns(), used, time.monotonic() - m0

        try:
            graph.wait_for(steady, timeout=90.0 + warmup, what=f'{warmup:g} s of every stream',
                           step=step)
            probe.ask('reset')
            probed = window()
            got = probe.ask('take', *probed[:2])
            probe.ask('unsubscribe')
            bare = window()
        finally:
            stop_system(relay)
    report(name, got, probed, bare, nodes)


def report(name: str, got: dict[str, Any], probed: Window, bare: Window,
           nodes: tuple[str, ...]) -> None:
    """Print the figures: CPU, CPU per message, latencies, torque; CPU without the probe."""
    used, elapsed = probed[2:]

    def per(node: str) -> float:
        count = got[PER[node][0]]
        return used[node] / count * 1e6 if count else float('nan')

    for node in (*nodes, 'relay'):
        topic, what = PER[node]
        figure(f'{name} {node} CPU', 100 * used[node] / elapsed, '% of a core',
               f'{got[topic]} {what}s in {elapsed:.1f} s')
        figure(f'{name} {node} CPU per {what}', per(node), 'us')
        if node != 'relay':
            target = 'the three nodes' if node == 'loop' else 'target <= 1'
            figure(f'{name} {node} / relay per message', per(node) / per('relay'), '', target)
    figure(f'{name} nodes total CPU', 100 * sum(used[n] for n in nodes) / elapsed,
           '% of a core', 'target <= 60 %')
    p99 = {}
    for label, topic in (('observer', ESTIMATES), ('relay', RELAYED)):
        lat = np.asarray(got[f'{topic} latency'], dtype=float) / 1e3
        p50, p99[label] = np.percentile(lat, [50, 99]) if len(lat) else (np.nan, np.nan)
        figure(f'{name} latency {label} p50', float(p50), 'us', 'send time - sample send time')
        figure(f'{name} latency {label} p99', float(p99[label]), 'us',
               f'max {lat.max(initial=0):.0f} us over {len(lat)} messages')
    figure(f'{name} latency p99 observer / relay', float(p99['observer'] / p99['relay']), '',
           'target <= 1.2')
    figure(f'{name} controller non-zero torque', got['non-zero'], 'commands',
           f'of {got[COMMANDS]}')
    messages = sum(got[t] for t in TOPICS)
    figure(f'{name} probe CPU', 100 * used['probe'] / elapsed, '% of a core',
           f'{used["probe"] / max(messages, 1) * 1e6:.1f} us per message, {messages} messages')
    for node in (*nodes, 'relay'):  # the same processes, the probe's readers gone
        figure(f'{name} {node} CPU without the probe', 100 * bare[2][node] / bare[3],
               '% of a core', f'{100 * used[node] / elapsed:.1f} % with it')
    figure(f'{name} nodes total CPU without the probe',
           100 * sum(bare[2][n] for n in nodes) / bare[3], '% of a core', 'target <= 60 %')
    figure(f'{name} load average', os.getloadavg()[0], '', '1 minute, at the end')


def main() -> None:
    """The closed loop's CPU per config against the relay's, with the probe's latencies."""
    p = parser(__doc__.splitlines()[0])
    p.add_argument('--configs', nargs='+', type=Path,
                   default=[REPO_ROOT / 'config' / f'{c}.yaml' for c in ('default', 'kalman')])
    p.add_argument('--seconds', type=float, help='measurement window (default 30, quick 2)')
    p.add_argument('--warmup', type=float, help='s of flow before it (default 5, quick 1)')
    p.add_argument('--busy', type=int, default=0, help='busy loops beside the loop')
    p.add_argument('--layouts', nargs='+', choices=['separate', 'one'],
                   default=['separate', 'one'],
                   help='a process per node, and/or the three in one process (default both)')
    p.add_argument('--executor', choices=['events', 'single'],
                   default=os.environ.get(EXECUTOR_ENV) or 'events')
    args = p.parse_args()
    seconds = args.seconds or (2.0 if args.quick else 30.0)
    warmup = args.warmup or (1.0 if args.quick else 5.0)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # stop the nodes on the way out
    domain = int(private_ros_graph())
    header('loop: CPU of the closed loop at 1 kHz, per node against a bare relay')
    print(f'ROS_DOMAIN_ID {domain}, localhost discovery; window {seconds:g} s after '
          f'{warmup:g} s of flow; executor {args.executor}; busy loops {args.busy}')
    busy = [subprocess.Popen([sys.executable, '-c', 'while True: pass'])
            for _ in range(args.busy)]
    probe = None
    try:
        probe = Helper(probe_main, [])
        with tempfile.TemporaryDirectory(prefix='bench-loop-') as tmp:
            for config in args.configs:
                for layout in args.layouts:
                    measure(config, probe, domain, args.executor, seconds, warmup, Path(tmp),
                            LOOP if layout == 'one' else NODES)
    finally:
        if probe is not None:
            probe.close()
        for process in busy:
            process.kill()
            process.wait()


if __name__ == '__main__':
    main()
