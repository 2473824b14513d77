"""``joint-observer record OUT --topics T ...``: record live topics into a rosbag2 MCAP bag.

Each topic is subscribed raw with the type its publisher has on the graph (waited for up
to ``--wait`` s), the one given with ``--types``, or the contract type of a contract topic;
every CDR buffer goes into the bag at its receive time (``--log-time send``: at its
publisher's send time, the middleware's source timestamp). Ctrl-C or ``--duration`` ends the
recording cleanly: the bag is closed with its metadata and the counts are printed. Each
time the number of publishers a topic is recorded from changes (one discovered, one gone),
a line says so: ``/topic: 2 publishers matched``. Uses
the environment's ROS_DOMAIN_ID and discovery range, like ``ros2 bag record``.
"""

from __future__ import annotations

import argparse
import sys
import time

from joint_observer.cli import CliError
from joint_observer.live.teardown import bounded_teardown

HELP = ('record topics into a rosbag2 MCAP bag (raw CDR, receive or send time), until Ctrl-C '
        'or --duration')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """OUT, --topics, --types, --duration, --wait, --log-time, --force."""
    parser.add_argument('out', metavar='OUT', help='bag directory to create')
    parser.add_argument('--topics', nargs='+', required=True, metavar='TOPIC',
                        help='topics to record (relative names resolve to /name)')
    parser.add_argument('--types', nargs='+', default=[], metavar='TOPIC=TYPE',
                        help='message types, as TOPIC=pkg/msg/Type, or one TYPE per topic in '
                             'order; default: from the graph, or the contract type')
    parser.add_argument('--duration', type=float, default=None, metavar='S',
                        help='stop after S seconds (default: until Ctrl-C)')
    parser.add_argument('--wait', type=float, default=10.0, metavar='S',
                        help='how long to wait for the publisher of a topic of unknown type '
                             '(default 10)')
    parser.add_argument('--log-time', choices=('receive', 'send'), default='receive',
                        help="each message's log time: when this recorder received it (default, "
                             "as ros2 bag record) or when its publisher sent it (the "
                             "middleware's source timestamp: transport delays and a busy "
                             "recorder do not enter it)")
    parser.add_argument('--force', action='store_true',
                        help='replace an existing bag at OUT')


def parse_types(topics: list[str], types: list[str]) -> dict[str, str]:
    """``--types`` as topic -> type: TOPIC=TYPE pairs, or one TYPE per topic in order."""
    if not types:
        return {}
    if all('=' in t for t in types):
        pairs = dict(t.split('=', 1) for t in types)
        unknown = sorted(set(pairs) - set(topics))
        if unknown:
            msg = f'--types names topics that --topics does not list: {", ".join(unknown)}'
            raise CliError(msg)
        return pairs
    if any('=' in t for t in types) or len(types) != len(topics):
        msg = (f'--types: expected TOPIC=TYPE pairs, or exactly one TYPE per topic '
               f'({len(topics)}), found {types}')
        raise CliError(msg)
    return dict(zip(topics, types, strict=True))


def _print_match(topic: str, publishers: int) -> None:
    """A line each time the publishers a topic is recorded from change in number."""
    print(f'{topic}: {publishers} publisher{"" if publishers == 1 else "s"} matched', flush=True)


def run(args: argparse.Namespace) -> int:
    """Record until Ctrl-C or --duration; print the counts per topic."""
    if args.duration is not None and not args.duration > 0:
        msg = f'--duration must be > 0 s, found {args.duration:g}'
        raise CliError(msg)
    given = parse_types(args.topics, args.types)
    from joint_observer.bags import BagWriter

    bag = BagWriter(args.out, force=args.force)  # refuses an existing OUT before ROS starts
    from joint_observer.live.recorder import (
        Recorder,
        check_type,
        resolve_types,
        ros_session,
        stop_on_signal,
    )

    with stop_on_signal() as stop, ros_session() as session:
        recorder = Recorder(bag, context=session.context, log_time=args.log_time)
        session.executor.add_node(recorder)

        def spin() -> None:
            if stop.is_set():
                raise KeyboardInterrupt
            session.spin_once()

        types = resolve_types(recorder, args.topics, given, timeout=args.wait, spin=spin)
        for msgtype in types.values():
            check_type(msgtype)  # refused before the bag is created
        with bag:
            for topic, msgtype in types.items():
                recorder.record(topic, msgtype)
            print(f'recording {", ".join(f"{t} ({m})" for t, m in types.items())} to {args.out}'
                  f'{f" for {args.duration:g} s" if args.duration else "; Ctrl-C to stop"}',
                  flush=True)
            start = time.monotonic()
            end = None if args.duration is None else start + args.duration
            while not stop.is_set() and (end is None or time.monotonic() < end):
                left = 1.0 if end is None else end - time.monotonic()
                recorder.record_for(max(0.0, min(1.0, left)), stop, on_match=_print_match)
            counts = recorder.finish()
            elapsed = time.monotonic() - start
        sent = ''
        if args.log_time == 'send':
            sent = f' at send times ({recorder.unsent} messages had none: at receive time)'
        print(f'recorded {elapsed:.1f} s to {args.out}{sent}:')
        width = max(len(t) for t in counts)
        for topic, count in counts.items():
            print(f'  {topic:<{width}}  {count:8d} messages')
        sys.stdout.flush()
        with bounded_teardown():  # the bag is closed and the counts printed before
            recorder.destroy_node()
    return 0
