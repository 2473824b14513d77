"""Online: the highest encoder rate the observer node sustains with no lost sample, and latency.

Same run, same machine, a process each (bench/_ros.py): the observer node (kalman, one
joint) and a bare rclpy relay node per executor of ``--executors`` (``single``: rclpy's
SingleThreadedExecutor, ``rclpy.spin``; ``events``: rclpy's EventsExecutor, as the nodes
run it with JOINT_OBSERVER_EXECUTOR=events), a publisher and a receiver. Each observer is
compared with the relay on its own executor ("observer / relay" is the single-threaded
pair, the figure of the earlier runs; the nodes now default to events), and the events
observer also with the single-threaded relay.

Throughput: for each rate of a ladder (1k, 2k, 5k, 10k, 20k Hz, then a bisection between
the last rate passed and the first failed), a burst of fixed duration goes to the relay,
then the same to the observer. Each message's header.stamp is on the sequence grid
(t0 + k period), so the receiver knows which ones came back; a burst is sustained when
all N came back. A short burst at the same rate goes first (not counted), so the
observer's discretization for that dt is cached, as it is after the first second of a
steady stream. A rate counts as sustained if most of ``--attempts`` bursts lose nothing
(the machine is shared). The figure is observer max / relay max. Also each node's
capacity: estimates per second out of a stream at the top of the ladder.

Latency, at 1 kHz for ``--latency-seconds``: receive time minus header.stamp, p50 and
p99, with the stamp taken from the publisher's clock right before publish ('clock': the
dt between stamps then jitters by microseconds, like a real driver's), and with stamps on
the 1 ms grid ('grid': constant dt, as sim_joint stamps them); with each, the CPU time
the node process spent per message. ``--latency-only`` skips the throughput search.
"""

from __future__ import annotations

import math
import os
import signal
import sys
import time
from pathlib import Path

import numpy as np
from _common import figure, header, parser, private_ros_graph
from _ros import (
    OBSERVER_NS,
    RELAY_NS,
    Helper,
    drain,
    publisher_main,
    receiver_main,
    start_system,
    stop_system,
    wait_matched,
)

EXECUTORS = ('single', 'events')


def systems_of(executors: list[str]) -> dict[str, tuple[str, str]]:
    """The systems under test, a relay and an observer per executor: ns -> (label, executor).

    The single-threaded pair keeps the plain labels 'relay' and 'observer'.
    """
    out = {}
    for executor in executors:
        suffix = '' if executor == 'single' else f'_{executor}'
        tail = '' if executor == 'single' else f' {executor}'
        out[RELAY_NS + suffix] = (f'relay{tail}', executor)
        out[OBSERVER_NS + suffix] = (f'observer{tail}', executor)
    return out


def load() -> str:
    """The 1-minute load average now, for the note of a figure."""
    return f'load {os.getloadavg()[0]:.1f}'


def burst(publisher: Helper, receiver: Helper, ns: str, rate: float, seconds: float,
          stamping: str = 'grid') -> tuple[int, int, float, np.ndarray]:
    """Send one counted burst; return (sent, lost, achieved rate, latencies in s)."""
    publisher.ask('burst', ns, rate, max(20, round(rate * 0.05)), 'grid')  # warm-up, not counted
    time.sleep(0.25)  # longer than the observer's timeout: the burst starts a fresh estimate
    drain(receiver, ns, quiet=0.2)
    sent = publisher.ask('burst', ns, rate, max(2, round(rate * seconds)), stamping)
    stamps, received = drain(receiver, ns)
    arrived = dict(zip(stamps, received, strict=True))
    latencies = np.array([(arrived[s] - s) / 1e9 for s in sent.stamps if s in arrived])
    return len(sent.stamps), len(sent.stamps) - len(latencies), sent.rate, latencies


def sustained(publisher: Helper, receiver: Helper, ns: str, rate: float, seconds: float,
              attempts: int) -> tuple[bool, float, str]:
    """Whether most of ``attempts`` bursts at ``rate`` lose nothing; the rate achieved.

    The majority, not one lucky burst and not every one: on a shared machine a burst is
    lost now and then to another process's load, at any rate.
    """
    notes, clean, achieved = [], 0, []
    for _ in range(attempts):
        sent, lost, rate_sent, _ = burst(publisher, receiver, ns, rate, seconds)
        notes.append(f'{lost}/{sent}')
        achieved.append(rate_sent)
        clean += lost == 0
        if 2 * clean > attempts or 2 * (len(notes) - clean) >= attempts:
            break  # the majority is decided
    ok = 2 * clean > attempts
    return ok, min(achieved), f'lost {", ".join(notes)} at {min(achieved):.0f} Hz'


def capacity(publisher: Helper, receiver: Helper, ns: str, rate: float, seconds: float
             ) -> tuple[float, float]:
    """Estimates per second that come out when ``rate`` (far too fast) goes in; rate sent."""
    sent, lost, achieved, _ = burst(publisher, receiver, ns, rate, seconds)
    return (sent - lost) / (sent / achieved), achieved


def search(publisher: Helper, receiver: Helper, labels: dict[str, str], ladder: list[float],
           seconds: float, attempts: int, refine: int) -> dict[str, float]:
    """The highest sustained rate of each system, interleaved rate by rate."""
    best = dict.fromkeys(labels, 0.0)
    failed: dict[str, float] = {}
    width = max(len(label) for label in labels.values())
    for rate in ladder:
        for ns, label in labels.items():
            if ns in failed:
                continue
            ok, achieved, note = sustained(publisher, receiver, ns, rate, seconds, attempts)
            print(f'  {label:<{width}} {rate:8.0f} Hz: {"sustained" if ok else "LOST"} ({note}; '
                  f'{load()})')
            if ok:
                best[ns] = max(best[ns], achieved)
            else:
                failed[ns] = rate
    for _ in range(refine):
        for ns, high in list(failed.items()):
            low = best[ns] or ladder[0] / 2
            rate = math.sqrt(low * high)
            ok, achieved, note = sustained(publisher, receiver, ns, rate, seconds, attempts)
            print(f'  {labels[ns]:<{width}} {rate:8.0f} Hz: {"sustained" if ok else "LOST"} '
                  f'({note}; {load()})')
            if ok:
                best[ns] = max(best[ns], achieved)
            else:
                failed[ns] = rate
    for ns, label in labels.items():
        if ns not in failed:
            print(f'  {label}: no loss even at the top of the ladder: its max is a lower bound')
    return best


def cpu_seconds(pid: int) -> float:
    """CPU time of process ``pid`` so far (s), from /proc/PID/schedstat."""
    return int(Path(f'/proc/{pid}/schedstat').read_text(encoding='utf-8').split()[0]) / 1e9


def latency(publisher: Helper, receiver: Helper, labels: dict[str, str], seconds: float,
            pids: dict[str, int]) -> None:
    """p50 and p99 of receive time - stamp at 1 kHz, for every system and both stampings.

    Also the CPU time each node spent per message during the run.
    """
    for stamping in ('clock', 'grid'):
        for ns, label in labels.items():
            before = cpu_seconds(pids[ns])
            sent, lost, _, lat = burst(publisher, receiver, ns, 1000.0, seconds, stamping)
            figure(f'CPU per message {label} {stamping}',
                   (cpu_seconds(pids[ns]) - before) / sent * 1e6, 'us',
                   f'node process, warm-up and drain included; {load()}')
            if len(lat) == 0:
                figure(f'latency {label} {stamping} p50', float('nan'), 'ms', f'all {sent} lost')
                continue
            p50, p99 = np.percentile(lat, [50, 99]) * 1e3
            figure(f'latency {label} {stamping} p50', float(p50), 'ms')
            figure(f'latency {label} {stamping} p99', float(p99), 'ms',
                   f'max {lat.max() * 1e3:.2f} ms, {lost}/{sent} lost, target p99 <= 1 ms '
                   'for the observer')


def ratios(best: dict[str, float], systems: dict[str, tuple[str, str]]) -> None:
    """Observer max / relay max per executor; the events observer against the single relay."""
    for executor in dict.fromkeys(e for _, e in systems.values()):
        relay, observer = (next(ns for ns, (label, e) in systems.items()
                                if e == executor and label.startswith(kind))
                           for kind in ('relay', 'observer'))
        ratio = best[observer] / best[relay] if best[relay] else float('nan')
        name = 'observer / relay' if executor == 'single' else f'observer / relay, {executor}'
        figure(name, ratio, '', 'target >= 0.9')
        if executor != 'single' and RELAY_NS in best and best[RELAY_NS]:
            figure(f'observer {executor} / relay (single)', best[observer] / best[RELAY_NS],
                   '', 'against the relay on rclpy.spin')


def main() -> None:
    """Throughput search and latency, observer against relay, per executor."""
    p = parser(__doc__.splitlines()[0])
    p.add_argument('--burst', type=float, help='seconds per counted burst (default 2)')
    p.add_argument('--attempts', type=int, help='bursts per rate before it counts as lost')
    p.add_argument('--latency-seconds', type=float, help='seconds of the latency run')
    p.add_argument('--latency-only', action='store_true',
                   help='latency and CPU per message only, no throughput search')
    p.add_argument('--estimator', default='kalman')
    p.add_argument('--param', action='append', default=[], metavar='NAME:=VALUE',
                   help='another observer parameter (repeatable), e.g. outlier_threshold:=5.0')
    p.add_argument('--executors', default='single,events',
                   help='comma-separated executors of the nodes: single, events '
                        '(default: both)')
    p.add_argument('--blas-threads', type=int, help='OPENBLAS_NUM_THREADS of the nodes '
                   '(default: inherited, else the nodes set 1)')
    args = p.parse_args()
    executors = [e.strip() for e in args.executors.split(',') if e.strip()]
    if not executors or any(e not in EXECUTORS for e in executors):
        p.error(f'--executors: expected a comma-separated list of {", ".join(EXECUTORS)}')
    seconds = args.burst or (0.3 if args.quick else 2.0)
    attempts = args.attempts or (1 if args.quick else 3)
    ladder = [1000.0, 4000.0] if args.quick else [1000.0, 2000.0, 5000.0, 10000.0, 20000.0]
    refine = 0 if args.quick else 2
    lat_seconds = args.latency_seconds or (1.0 if args.quick else 10.0)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # stop the nodes on the way out
    domain = private_ros_graph()
    header('online: sustained encoder rate, observer node against a bare relay; latency')
    blas = args.blas_threads or os.environ.get('OPENBLAS_NUM_THREADS', 'unset (the nodes set 1)')
    print(f'ROS_DOMAIN_ID {domain}, localhost discovery; bursts of {seconds:g} s, '
          f'{attempts} attempt(s) per rate; observer estimator '
          f'{" ".join([args.estimator, *args.param])}; '
          f'executors {", ".join(executors)}; OPENBLAS_NUM_THREADS of the nodes: {blas}')
    systems = systems_of(executors)
    labels = {ns: label for ns, (label, _) in systems.items()}
    processes = {ns: start_system(ns, args.estimator, args.blas_threads, executor,
                                  tuple(args.param))
                 for ns, (_, executor) in systems.items()}
    namespaces = list(systems)
    publisher = receiver = None
    try:
        publisher = Helper(publisher_main, namespaces)
        receiver = Helper(receiver_main, namespaces)
        wait_matched(publisher, receiver, namespaces)
        if not args.latency_only:
            best = search(publisher, receiver, labels, ladder, seconds, attempts, refine)
            for ns, label in labels.items():
                figure(f'{label} max sustained rate', best[ns], 'Hz', 'no lost sample')
            ratios(best, systems)
            for ns, label in labels.items():
                out, offered = capacity(publisher, receiver, ns, ladder[-1], seconds)
                figure(f'{label} capacity', out, 'messages/s',
                       f'what comes out of {offered:.0f} Hz in; {load()}')
        latency(publisher, receiver, labels, lat_seconds,
                {ns: process.pid for ns, process in processes.items()})
    finally:
        for helper in (publisher, receiver):
            if helper is not None:
                helper.close()
        for process in processes.values():
            stop_system(process)


if __name__ == '__main__':
    main()
