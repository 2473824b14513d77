"""``joint-observer record-scenario NAME``: a scenario's live graph, recorded into ``bags/NAME``.

Runs ``sim_joint``, ``observer`` and ``controller`` (:class:`joint_observer.live.launcher.Graph`,
private ROS domain) with ``config/scenarios/NAME.yaml`` and records the contract topics
(``joint_states``, ``joint_states_true``, ``joint_states_estimated``, ``effort_commands``,
``/diagnostics``) into a rosbag2 MCAP bag, each message at its receive time, on a clock
this command publishes and holds back while the graph lags
(:mod:`joint_observer.live.flow_clock`: how and why), so the bag holds exactly the samples
the observer received, from its first one on.

Finally the bag is replayed offline and compared with the recorded estimates; a bag that
does not reproduce them (a sample lost on its way to the observer after all) is recorded
again, up to ``--attempts`` times.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import threading
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from joint_observer.bags import BagWriter
from joint_observer.cli import CliError
from joint_observer.core.units import NS_PER_S

HELP = "run a scenario's live graph on a published clock and record it into bags/NAME"
TOPICS = ('joint_states', 'joint_states_true', 'joint_states_estimated', 'effort_commands',
          '/diagnostics')
PACE = 1.0  # scenario time per wall time, see --pace


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """NAME, --duration, --out, --pace, --attempts, --force, --timeout."""
    parser.add_argument('name', metavar='NAME',
                        help="scenario (config/scenarios/NAME.yaml), or 'all'")
    parser.add_argument('--duration', type=float, default=3.0, metavar='S',
                        help='seconds of scenario time to record (default 3)')
    parser.add_argument('--out', type=Path, default=None, metavar='DIR',
                        help="the bag directory (default bags/NAME); with 'all', the folder "
                             'the bags go into (default bags)')
    parser.add_argument('--pace', type=float, default=PACE, metavar='P',
                        help='scenario time per wall time: below 1 gives the nodes more time '
                             f'per sample on a busy machine (default {PACE:g})')
    parser.add_argument('--attempts', type=int, default=3, metavar='N',
                        help='record again, up to N times in all, while the bag does not '
                             'replay to its recorded estimates (default 3)')
    parser.add_argument('--force', action='store_true', help='replace existing bags')
    parser.add_argument('--timeout', type=float, default=30.0, metavar='S',
                        help='how long to wait for the nodes to connect (default 30)')


def scenario_names() -> list[str]:
    """The scenarios of config/scenarios/."""
    from joint_observer.resources import share_dir

    return sorted(p.stem for p in (share_dir() / 'config' / 'scenarios').glob('*.yaml'))


def plan(name: str, out: Path | None, *, force: bool) -> list[tuple[str, Path]]:
    """(scenario, bag directory) pairs; refuses an unknown name or an existing bag."""
    from joint_observer.resources import scenario_config

    names = scenario_names() if name == 'all' else [name]
    for n in names:
        scenario_config(n)
    if name == 'all':
        folder = out if out is not None else Path('bags')
        pairs = [(n, folder / n) for n in names]
    else:
        pairs = [(name, out if out is not None else Path('bags') / name)]
    existing = [str(p) for _, p in pairs if p.exists()]
    if existing and not force:
        verb = 'exists' if len(existing) == 1 else 'exist'
        msg = f'{", ".join(existing)} {verb} already, not overwriting (use --force)'
        raise CliError(msg)
    return pairs


@dataclass
class Recording:
    """What one scenario recording did."""

    name: str
    bag: Path
    counts: dict[str, int]
    first_stamp: int  # ns, of the first sample in the bag
    warmup: int  # clock ticks before the bag
    ticks: int
    held_s: float
    forced: Counter[str]
    wall_s: float
    reproduces: bool
    check: str


def record_scenario(name: str, out: Path, *, duration: float, force: bool, timeout: float,
                    stop: threading.Event, pace: float = PACE) -> Recording:
    """Record scenario ``name`` into the bag directory ``out``; see the module docstring."""
    from joint_observer.live.flow_clock import FlowClock, FlowRecorder, record_on_clock, ros_args
    from joint_observer.live.launcher import NODES, Graph
    from joint_observer.live.recorder import CONTRACT_TYPES, ros_session
    from joint_observer.resources import scenario_config

    params = scenario_config(name)
    bag = BagWriter(out, force=force)
    started = time.monotonic()
    with tempfile.TemporaryDirectory(prefix=f'joint_observer-{name}-') as logs:
        graph = Graph(params, log_dir=logs, ros_args=ros_args(NODES))
        with graph, ros_session(graph.domain_id) as session:
            recorder = FlowRecorder(bag, context=session.context)
            clock = FlowClock(recorder, recorder, pace=pace)
            session.executor.add_node(recorder)
            with bag:
                for topic in TOPICS:
                    recorder.record(topic, CONTRACT_TYPES[topic])
                warmup, ticks = record_on_clock(graph, session, recorder, clock,
                                                duration=duration, timeout=timeout, stop=stop)
                counts = recorder.finish()
            recorder.destroy_node()
    return Recording(name, out, counts, recorder.first_written or 0, warmup, ticks,
                     clock.held_ns / NS_PER_S, clock.forced_by, time.monotonic() - started,
                     *check_replay(out, params))


def check_replay(bag: Path, params: Path) -> tuple[bool, str]:
    """Replay the bag offline: does it give the recorded estimates, bit for bit? And why."""
    from joint_observer.core import config
    from joint_observer.offline.comparison import compare_recorded, format_comparison
    from joint_observer.offline.replay import replay

    c = compare_recorded(bag, replay(bag, config.load(params, 'observer')))  # type: ignore[arg-type]
    if c is None:
        return False, "the bag holds no estimates of the observer's joints to compare"
    return c.bit_for_bit, format_comparison(c)


def run(args: argparse.Namespace) -> int:
    """Record each scenario asked for; print counts, size and the replay check."""
    if not args.duration > 0:
        msg = f'--duration must be > 0 s, found {args.duration:g}'
        raise CliError(msg)
    if not 0 < args.pace <= 10:
        msg = f'--pace must be in (0, 10], found {args.pace:g}'
        raise CliError(msg)
    if args.attempts < 1:
        msg = f'--attempts must be >= 1, found {args.attempts}'
        raise CliError(msg)
    from joint_observer.live.recorder import stop_on_signal

    pairs = plan(args.name, args.out, force=args.force)
    failed = []
    with stop_on_signal() as stop:
        for name, out in pairs:
            for attempt in range(1, args.attempts + 1):
                print(f'{name}: recording {args.duration:g} s into {out} (attempt {attempt} of '
                      f'{args.attempts})', flush=True)
                rec = record_scenario(name, out, duration=args.duration,
                                      force=args.force or attempt > 1, timeout=args.timeout,
                                      stop=stop, pace=args.pace)
                _print_recording(rec)
                if stop.is_set():
                    print('interrupted', file=sys.stderr)
                    return 130
                if rec.reproduces:
                    break
            else:
                failed.append(name)
    if failed:
        print(f'warning: {", ".join(failed)}: no attempt gave a bag that replays to its '
              'recorded estimates; the regression tests will fail on it', file=sys.stderr)
        return 1
    return 0


def _print_recording(rec: Recording) -> None:
    size = sum(f.stat().st_size for f in rec.bag.iterdir() if f.is_file())
    print(f'{rec.name}: {rec.ticks} clock ticks from the first sample at {rec.first_stamp} ns '
          f'(after {rec.warmup} ticks of warm-up), in {rec.wall_s:.1f} s '
          f'(held {rec.held_s:.1f} s for the graph to catch up; holds timed out: '
          f'{dict(rec.forced) or "none"}), {size / 1024:.0f} KiB')
    for topic, count in rec.counts.items():
        print(f'  {topic:<24} {count:6d} messages')
    print(f'  {rec.check}', flush=True)
