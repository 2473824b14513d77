"""``joint-observer play BAG``: publish a bag's topics live at their recorded pace, with /clock.

What ``ros2 bag play --clock`` does, for a plain venv: see :mod:`joint_observer.live.player`.
Uses the environment's ROS_DOMAIN_ID and discovery range. Waits (``--wait``, 10 s) until
every played topic has a subscriber, so nodes started before it get the bag's first
message; skips, with one line each, the topics whose message type is not installed.
Ctrl-C stops at once and prints what was played.
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from joint_observer.cli import CliError

if TYPE_CHECKING:
    from joint_observer.live.player import Player

HELP = 'publish a rosbag2 bag live at its recorded pace (scaled by --rate), with /clock'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """BAG, --rate, --loop, --topics, --clock/--no-clock, --clock-rate, --delay, --wait...."""
    parser.add_argument('bag', help='rosbag2 bag directory or .mcap/.db3 file')
    parser.add_argument('--rate', type=float, default=1.0, metavar='R',
                        help='playback speed, 1 = the recorded pace (default 1)')
    parser.add_argument('--loop', action='store_true', help='play again from the start, '
                        'until Ctrl-C (the clock jumps back to the start of the bag)')
    parser.add_argument('--topics', nargs='+', metavar='TOPIC',
                        help="topics to play ('joint_states' matches '/joint_states'); "
                             'default: all (but a recorded /clock when --clock)')
    parser.add_argument('--clock', action=argparse.BooleanOptionalAction, default=True,
                        help='publish /clock in bag time for nodes with use_sim_time '
                             '(default: --clock)')
    parser.add_argument('--clock-rate', type=float, default=100.0, metavar='HZ',
                        help='/clock ticks per second of bag time (default 100)')
    parser.add_argument('--delay', type=float, default=0.0, metavar='S',
                        help='wait S seconds before playing, /clock holding the start of the '
                             'bag (default 0)')
    parser.add_argument('--remap', nargs='+', default=[], metavar='FROM:=TO',
                        help='remap topics, as ros2 bag play --remap (e.g. '
                             '/joint_states:=/robot/joint_states; /clock too)')
    parser.add_argument('--wait', type=float, default=10.0, metavar='S',
                        help='before playing, wait up to S s until every played topic has a '
                             'subscriber (counted through the graph), then play anyway, '
                             'naming those with none; 0: play at once (default 10)')
    parser.add_argument('--wait-for-subscribers', action='store_true',
                        help='refuse to play (exit 2) if a played topic still has no '
                             'subscriber after --wait')


def _wait(player: Player, seconds: float, *, strict: bool) -> None:
    """Wait up to ``seconds`` for the played topics' subscribers, saying so; warn of those none."""
    import sys

    if seconds > 0 and player.unmatched():
        print(f'waiting up to {seconds:g} s for subscribers of {", ".join(player.unmatched())} '
              '(--wait)', flush=True)
    missing = player.wait_for_subscribers(seconds, strict=strict)
    if missing and seconds > 0:  # --wait 0: the user's choice, no warning
        print(f'warning: no subscriber for {", ".join(missing)} after {seconds:g} s; '
              'playing anyway', file=sys.stderr)


def run(args: argparse.Namespace) -> int:
    """Play the bag; print the counts per topic, the durations and the pace achieved."""
    import sys

    from joint_observer.live.player import (
        CLOCK_TOPIC,
        BagStream,
        Player,
        format_stats,
        player_node,
        remap_args,
    )
    from joint_observer.live.recorder import stop_on_signal

    for name in ('rate', 'clock_rate'):
        if not getattr(args, name) > 0:
            msg = f'--{name.replace("_", "-")} must be > 0, found {getattr(args, name):g}'
            raise CliError(msg)
    for name in ('delay', 'wait'):
        if not getattr(args, name) >= 0:
            msg = f'--{name} must be >= 0 s, found {getattr(args, name):g}'
            raise CliError(msg)
    remap_args(args.remap)  # a malformed one is refused before the bag is read
    stream = BagStream(args.bag, args.topics, exclude=[CLOCK_TOPIC] if args.clock else [])
    if stream.warning:
        print(f'warning: {stream.warning}', file=sys.stderr)
    if args.clock and CLOCK_TOPIC in stream.topics:
        msg = (f'{args.bag}: the bag has {CLOCK_TOPIC} and --topics asks for it, but --clock '
               'publishes /clock too; leave one out (--no-clock)')
        raise CliError(msg)
    with stop_on_signal() as stop, player_node(remaps=args.remap) as node:
        player = Player(node, stream, rate=args.rate, loop=args.loop, clock=args.clock,
                        clock_rate=args.clock_rate, stop=stop)
        for topic, why in player.skipped.items():
            print(f'skipped {topic}: {why}', file=sys.stderr)
        _wait(player, args.wait, strict=args.wait_for_subscribers)
        print(f'playing {args.bag}: {", ".join(stream.topics) or "no topics"} at {args.rate:g}x'
              f'{" with " + CLOCK_TOPIC if args.clock else ""}'
              f'{", looping until Ctrl-C" if args.loop else ""}', flush=True)
        player.hold_clock(args.delay)
        stats = player.run()
    print(format_stats(stats, stream))
    if stats.warning:
        print(f'warning: {stats.warning}', file=sys.stderr)
    if stop.is_set():
        print('stopped (Ctrl-C)')
    return 0
