"""Beside: the observer and the velocity filler, each a process of its own, beside a driver.

The case of a robot: a driver publishes ``/joint_states`` (``--joints`` joints, 1 kHz by
default, sensor-data QoS, the stamp its clock right before publish, or with ``--stamping
grid`` the nominal time of its schedule) and three systems
take it at once, each in its own process on ``--executor``: the observer node
(``python -m joint_observer.nodes.observer`` with ``joints`` set, every other parameter
its default: kalman), the velocity filler (``python -m joint_observer.nodes.velocity_filler``)
and the bare deserializing relay of bench/_ros.py (rclpy's JointState in, the same message
out). A probe process keeps each output message with its DDS source timestamp (the
writer's send time).

Per joint count, after ``--warmup`` s of flow, ``--repeats`` windows of ``--seconds`` s.
The three systems run in every window side by side, so they share its load: each
process's CPU time (psutil: user + system, all threads) over the window divided by the
driver's messages it answered gives the CPU per message, and node / relay compares the two of
the same window. Latency: the send time of the output with a message's stamp minus the
driver's send time of that message, p50 and p99; lost: the driver's messages with no
output. ``--floors`` adds a relay of the serialized bytes (raw in, the same bytes out)
and a bare raw callback that does nothing: what any Python node costs at least. The
targets (the issue's): node / relay CPU per message <= 1, p99 / relay's
p99 <= 1.2, 0 lost. ``--busy N`` (default 1) runs N busy loops beside it all, the loaded
machine.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from multiprocessing.connection import Connection
from typing import Any

import numpy as np
import psutil
from _common import REPO_ROOT, figure, header, parser, private_ros_graph
from _ros import (
    EXECUTOR_ENV,
    RAW_RELAY_OUTPUT,
    Helper,
    Probe,
    publisher_main,
    serve_probe,
    stop_system,
)

from joint_observer.core.estimators.base import DT_QUANTUM_FROM_NS, dt_key
from joint_observer.core.units import NS_PER_S

#: the systems under test and the topic each publishes
OUTPUTS = {'relay': 'joint_states_relayed', 'observer': 'joint_states_estimated',
           'filler': 'joint_states_filled'}
NODES = ('observer', 'filler')
#: with --floors, two more relays (bench/_ros.py's modes): the bytes relayed unchanged, and
#: a callback that does nothing (no output: its CPU is per message the driver sent)
FLOORS = {'raw relay': RAW_RELAY_OUTPUT, 'bare callback': None}
INPUT_NS = ''  # the driver publishes /joint_states


def _summary(kept: dict[str, list[Any]], t0: int, t1: int) -> dict[str, list[tuple[int, int]]]:
    """Per output topic, (stamp, send time) of each message sent from t0 to t1 + 1 s (ns)."""
    import struct

    out = {}
    for topic, messages in kept.items():
        pairs = []
        for raw, info in messages:
            sent = info['source_timestamp']
            if t0 <= sent <= t1 + NS_PER_S:  # t1: the last input's send time
                sec, nanosec = struct.unpack_from('<iI', raw, 4)
                pairs.append((sec * NS_PER_S + nanosec, sent))
        out[topic] = pairs
    return out


def probe_main(conn: Connection, _: list[str]) -> None:
    """Run a :class:`_ros.Probe` of the three outputs until 'stop'."""
    from sensor_msgs.msg import JointState

    topics = [*OUTPUTS.values(), *(t for t in FLOORS.values() if t)]
    serve_probe(conn, Probe(dict.fromkeys(topics, JointState), _summary))


def command(system: str, joints: int, executor: str) -> list[str]:
    """The command line of a system under test."""
    if system in ('relay', *FLOORS):
        mode = {'relay': 'deserialize', 'raw relay': 'raw', 'bare callback': 'bare'}[system]
        return [sys.executable, str(REPO_ROOT / 'bench' / '_ros.py'), 'relay', '--ns', '/',
                '--executor', executor, '--mode', mode]
    names = ','.join(f'joint{i + 1}' for i in range(joints))
    module = {'observer': 'observer', 'filler': 'velocity_filler'}[system]
    extra = ['-p', f'joints:=[{names}]'] if system == 'observer' else []
    return [sys.executable, '-m', f'joint_observer.nodes.{module}', '--ros-args', *extra,
            '--log-level', 'error']


def cpu(pid: int) -> float:
    """CPU time of process ``pid`` so far (s): user + system, all its threads."""
    times = psutil.Process(pid).cpu_times()
    return float(times.user + times.system)


def wait_flowing(driver: Helper, probe: Helper, processes: dict[str, subprocess.Popen[bytes]],
                 outputs: dict[str, str | None], joints: int, stamping: str,
                 timeout: float = 90.0) -> None:
    """Wait until every system takes the driver's messages and its output reaches the probe."""
    deadline = time.monotonic() + timeout
    while True:
        for name, process in processes.items():
            if process.poll() is not None:
                msg = f'{name} exited with code {process.returncode}'
                raise RuntimeError(msg)
        if driver.ask('matched', INPUT_NS) >= len(processes):
            driver.ask('burst', INPUT_NS, 100.0, 5, stamping, joints)
            time.sleep(0.3)
            first = probe.ask('first')
            if all(first[t] is not None for t in outputs.values() if t):
                return
        if time.monotonic() > deadline:
            msg = f'not every system answered within {timeout} s'
            raise RuntimeError(msg)
        time.sleep(0.2)


def window(driver: Helper, probe: Helper, pids: dict[str, int], outputs: dict[str, str | None],
           joints: int, rate: float, seconds: float, stamping: str
           ) -> dict[str, dict[str, float]]:
    """One window: CPU per message, latencies and losses of each system."""
    probe.ask('reset')
    count = round(rate * seconds)
    before = {name: cpu(pid) for name, pid in pids.items()}
    burst = driver.ask('burst', INPUT_NS, rate, count, stamping, joints, timeout=seconds + 120)
    used = {name: cpu(pid) - before[name] for name, pid in pids.items()}
    got = probe.ask('take', burst.send_times[0], burst.send_times[-1] + 1)
    dts = np.diff(np.asarray(burst.stamps, dtype=np.int64))
    out: dict[str, dict[str, float]] = {'stamps': {
        'exact': float(np.mean(dts < DT_QUANTUM_FROM_NS)),
        'keys': float(len({dt_key(int(d)) for d in dts}))}}
    for name, topic in outputs.items():
        if topic is None:  # the bare callback: per message sent
            out[name] = {'cpu': used[name] / count * 1e6, 'p50': np.nan, 'p99': np.nan,
                         'lost': 0, 'rate': burst.rate}
            continue
        sent = dict(got[topic])
        latency = np.array([sent[s] - t for s, t in zip(burst.stamps, burst.send_times,
                                                          strict=True) if s in sent]) / 1e3
        p50, p99 = np.percentile(latency, [50, 99]) if len(latency) else (np.nan, np.nan)
        handled = max(len(latency), 1)  # per message handled: a starved system loses some
        out[name] = {'cpu': used[name] / handled * 1e6, 'p50': float(p50), 'p99': float(p99),
                     'lost': count - len(latency), 'rate': burst.rate}
    return out


def measure(driver: Helper, probe: Helper, joints: int, args: Any) -> list[dict[str, Any]]:  # noqa: ANN401 - argparse
    """Start the three systems for ``joints``; print and return each window's figures."""
    env = {**os.environ, EXECUTOR_ENV: args.executor}
    outputs: dict[str, str | None] = {**OUTPUTS, **(FLOORS if args.floors else {})}
    processes = {name: subprocess.Popen(command(name, joints, args.executor), cwd=REPO_ROOT,  # noqa: S603
                                        env=env, stdout=subprocess.DEVNULL)
                 for name in outputs}
    results = []
    try:
        probe.ask('subscribe')
        wait_flowing(driver, probe, processes, outputs, joints, args.stamping)
        driver.ask('burst', INPUT_NS, args.rate, round(args.rate * args.warmup), args.stamping,
                   joints, timeout=args.warmup + 120)
        pids = {name: p.pid for name, p in processes.items()}
        for r in range(args.repeats):
            w = window(driver, probe, pids, outputs, joints, args.rate, args.seconds,
                       args.stamping)
            load = os.getloadavg()[0]
            label = f'{joints} joints, window {r + 1}'
            print(f'-- {label} (driver at {w["relay"]["rate"]:.0f} Hz, load {load:.2f}) --')
            figure("driver's dts below the dt quantum's start (exact: each a new dt)",
                   100 * w['stamps']['exact'], '%', f'{w["stamps"]["keys"]:.0f} distinct dts')
            for name in outputs:
                f = w[name]
                figure(f'{name} CPU per message', f['cpu'], 'us')
                figure(f'{name} latency p50 / p99', f['p50'], 'us', f'p99 {f["p99"]:.0f} us')
                figure(f'{name} lost', f['lost'], 'messages')
            for name in (*NODES, *(FLOORS if args.floors else ())):
                figure(f'{name} / relay CPU per message', w[name]['cpu'] / w['relay']['cpu'], '',
                       'target <= 1' if name in NODES else 'a floor')
                if name in NODES:
                    figure(f'{name} / relay p99', w[name]['p99'] / w['relay']['p99'], '',
                           'target <= 1.2')
            results.append({'joints': joints, 'load': load, **w})
    finally:
        probe.ask('unsubscribe')
        for process in processes.values():
            stop_system(process)
    return results


def summary(results: list[dict[str, Any]]) -> None:
    """Medians (and ranges) of the ratios over the windows, per joint count."""
    print('-- summary: median [min, max] over the windows --')
    for joints in sorted({r['joints'] for r in results}):
        rows = [r for r in results if r['joints'] == joints]
        loads = [r['load'] for r in rows]
        for name in NODES:
            for key, what in (('cpu', 'CPU per message'), ('p99', 'p99')):
                ratio = [r[name][key] / r['relay'][key] for r in rows]
                figure(f'{joints} joints {name} / relay {what}', float(np.median(ratio)), '',
                       f'[{min(ratio):.3g}, {max(ratio):.3g}], load {min(loads):.1f}-'
                       f'{max(loads):.1f}')
            figure(f'{joints} joints {name} lost', sum(r[name]['lost'] for r in rows),
                   'messages', f'relay {sum(r["relay"]["lost"] for r in rows)}')
        for name in rows[0]:
            if name in ('joints', 'load', 'stamps'):
                continue
            figure(f'{joints} joints {name} CPU per message',
                   float(np.median([r[name]['cpu'] for r in rows])), 'us', 'median')


def main() -> None:
    """The observer and the filler beside a driver, each against the relay of its window."""
    p = parser(__doc__.splitlines()[0])
    p.add_argument('--joints', nargs='+', type=int, default=[7, 14])
    p.add_argument('--rate', type=float, default=1000.0, help='Hz (default 1000)')
    p.add_argument('--seconds', type=float, help='window (default 10, quick 2)')
    p.add_argument('--warmup', type=float, help='s of flow first (default 3, quick 1)')
    p.add_argument('--repeats', type=int, help='windows per joint count (default 3, quick 1)')
    p.add_argument('--busy', type=int, default=1, help='busy loops beside it all (default 1)')
    p.add_argument('--floors', action='store_true',
                   help='also a raw relay and a bare callback (bench/_ros.py --mode raw, bare)')
    p.add_argument('--stamping', choices=['clock', 'grid'], default='clock',
                   help="the driver's stamps: its clock right before publish (default), or "
                        'the nominal 1/rate grid of its schedule')
    p.add_argument('--executor', choices=['events', 'single'],
                   default=os.environ.get(EXECUTOR_ENV) or 'events')
    args = p.parse_args()
    args.seconds = args.seconds or (2.0 if args.quick else 10.0)
    args.warmup = args.warmup or (1.0 if args.quick else 3.0)
    args.repeats = args.repeats or (1 if args.quick else 3)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # stop the systems on the way out
    domain = private_ros_graph()
    header('beside: the observer and the filler beside a driver, against a relay')
    print(f'ROS_DOMAIN_ID {domain}, localhost discovery; {args.rate:g} Hz; windows of '
          f'{args.seconds:g} s after {args.warmup:g} s; executor {args.executor}; busy loops '
          f'{args.busy}; stamps: {args.stamping}')
    busy = [subprocess.Popen([sys.executable, '-c', 'while True: pass'])
            for _ in range(args.busy)]
    helpers: list[Helper] = []
    try:
        helpers.append(driver := Helper(publisher_main, [INPUT_NS]))
        helpers.append(probe := Helper(probe_main, []))
        results = [r for joints in args.joints for r in measure(driver, probe, joints, args)]
        summary(results)
    finally:
        for helper in helpers:
            helper.close()
        for process in busy:
            process.kill()
            process.wait()


if __name__ == '__main__':
    main()
