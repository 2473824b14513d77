"""Memory: resident memory of the observer node after 10 minutes at 1 kHz against after 10 s.

The observer node (kalman, one joint) runs in its own process, fed at 1 kHz by the
publisher of bench/_ros.py (stamps on the 1 ms grid, as sim_joint stamps them) with a
receiver subscribed to its estimates. VmRSS of the node's process is read from
/proc/PID/status at ``--early`` s and ``--late`` s after the stream started (10 s and
600 s; --quick: 5 s and 30 s), with the curve in between. The figure is the growth in MB.

``--offline LOG --command replay|smooth [--config YAML]``: instead, where an offline
command's time and memory go, stage by stage in this process (the stages of
``joint-observer replay|smooth LOG``, with or without a config): per stage its CPU time
and the peak RSS within it (VmHWM of /proc/self/status, reset before each stage through
/proc/self/clear_refs), and the RSS after it.
"""

from __future__ import annotations

import signal
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from _common import figure, header, parser, private_ros_graph, read_rss_mb
from _ros import (
    OBSERVER_NS,
    Helper,
    drain,
    publisher_main,
    receiver_main,
    start_system,
    stop_system,
    wait_matched,
)

RATE = 1000.0


def _status_mb() -> tuple[float, float]:
    """(VmRSS, VmHWM) of this process, MB."""
    fields = dict(line.split(':', 1) for line in
                  Path('/proc/self/status').read_text(encoding='utf-8').splitlines())
    return tuple(int(fields[k].split()[0]) / 1024 for k in ('VmRSS', 'VmHWM'))  # type: ignore[return-value]


@contextmanager
def stage(name: str) -> Iterator[None]:
    """A figure line for the block: its CPU time, its peak RSS, the RSS after it."""
    Path('/proc/self/clear_refs').write_text('5', encoding='utf-8')  # VmHWM := VmRSS
    cpu, wall = time.process_time(), time.perf_counter()
    yield
    rss, peak = _status_mb()
    figure(f'stage {name}', time.process_time() - cpu, 's CPU',
           f'wall {time.perf_counter() - wall:.2f} s, peak RSS {peak:.0f} MB, after {rss:.0f} MB')


def offline_stages(log: Path, command: str, config_path: Path | None) -> None:
    """The stages of ``joint-observer replay|smooth LOG`` (see the module docstring)."""
    import joint_observer.nodes  # noqa: F401 - one BLAS thread, as the command
    with stage('imports'):
        from joint_observer.bags import open_bag
        from joint_observer.core import config as config_module
        from joint_observer.offline.estimate_files import write_bag
        from joint_observer.offline.long_default import model_free_default
        from joint_observer.offline.replay import replay
        from joint_observer.offline.smooth_bag import (
            plot_smoothed,
            smooth_stream,
            smoothed_columns,
        )
        from joint_observer.offline.streams import joint_stream, read_joint_states
    config = config_module.load(config_path, 'observer') if config_path else None
    with tempfile.TemporaryDirectory() as tmp, open_bag(log) as bag:
        with stage('read (bulk columns)'):
            topic, arrays, report = read_joint_states(bag)
        if command == 'replay' and config is not None:
            with stage('replay (the compiled filter)'):
                result = replay(bag, config, topic=topic, read=(arrays, report))
        else:
            with stage('joint_stream (the (T, N) columns)'):
                stream = joint_stream(topic, arrays, report)
            if config is None:
                with stage('the model-free default (tuning)'):
                    default = model_free_default(stream, 'auto')
                config = default.config
                print(default.how or '(the whole stream tuned)')
            if command == 'replay':
                del stream  # the tuning's: the replay reads the same columns
                with stage('replay (the compiled filter)'):
                    result = replay(bag, config, topic=topic, read=(arrays, report))
            else:
                del arrays
                stream = smoothed_columns(stream, config)
                with stage('smooth_stream'):
                    smoothed = smooth_stream(stream, config)
                with stage('the PNG'):
                    plot_smoothed(smoothed, Path(tmp) / 's.png')
                return
        with stage('write the estimates (MCAP)'):
            write_bag(result, Path(tmp) / 'estimates')


def main() -> None:
    """RSS of the observer node early and late in a 1 kHz stream."""
    p = parser(__doc__.splitlines()[0])
    p.add_argument('--early', type=float, help='first reading (s after the start)')
    p.add_argument('--late', type=float, help='last reading (s after the start)')
    p.add_argument('--estimator', default='kalman')
    p.add_argument('--offline', type=Path, help='a log: the stages of an offline command')
    p.add_argument('--command', choices=('replay', 'smooth'), default='replay')
    p.add_argument('--config', type=Path, help='with --offline: the params file (default none)')
    args = p.parse_args()
    if args.offline is not None:
        header(f'memory: the stages of {args.command} {"with" if args.config else "without"} '
               'a config')
        offline_stages(args.offline, args.command, args.config)
        return
    early = args.early or (5.0 if args.quick else 10.0)
    late = args.late or (30.0 if args.quick else 600.0)
    every = 5.0 if args.quick else 60.0
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # stop the nodes on the way out
    domain = private_ros_graph()
    header('memory: observer node RSS growth at 1 kHz')
    print(f'ROS_DOMAIN_ID {domain}; RSS at {early:g} s and {late:g} s, estimator {args.estimator}')
    node = start_system(OBSERVER_NS, args.estimator)
    publisher = receiver = None
    try:
        publisher = Helper(publisher_main, [OBSERVER_NS])
        receiver = Helper(receiver_main, [OBSERVER_NS])
        wait_matched(publisher, receiver, [OBSERVER_NS])
        print(f'  RSS before the stream: {read_rss_mb(node.pid):.2f} MB')
        count = round(RATE * (late + 1.0))
        publisher.conn.send(('burst', OBSERVER_NS, RATE, count, 'grid'))
        start = time.monotonic()
        readings: dict[float, float] = {}
        received = 0
        marks = sorted({early, late, *[every * k for k in range(1, int(late // every) + 1)]})
        for mark in marks:
            time.sleep(max(0.0, start + mark - time.monotonic()))
            readings[mark] = read_rss_mb(node.pid)
            print(f'  RSS at {mark:6.0f} s: {readings[mark]:.2f} MB')
            came = len(receiver.ask('take', OBSERVER_NS)[0])
            received += came
            if came == 0:
                print('  (no estimate came in the last interval)')
        sent = publisher.answer('burst', timeout=late + 120.0)
        received += len(drain(receiver, OBSERVER_NS)[0])
        figure(f'observer RSS at {early:g} s', readings[early], 'MB')
        figure(f'observer RSS at {late:g} s', readings[late], 'MB')
        figure('observer RSS growth', readings[late] - readings[early], 'MB',
               f'{late:g} s against {early:g} s at {sent.rate:.0f} Hz, {received} of '
               f'{len(sent.stamps)} estimates received; target < 5 MB')
    finally:
        for helper in (publisher, receiver):
            if helper is not None:
                helper.close()
        stop_system(node)


if __name__ == '__main__':
    main()
