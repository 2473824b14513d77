"""``joint-observer replay BAG``: the observer's own pipeline over a recorded JointState stream."""

from __future__ import annotations

import argparse
import sys

from joint_observer.cli.tune import DEFAULT_MODEL, add_model_argument

HELP = ('replay a rosbag2 bag (MCAP or sqlite3) through the observer, '
        'write estimates as MCAP or CSV')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """BAG, --config, --topic, -o, --force, --model, a fleet's --jobs and --scheduler."""
    from joint_observer.cli.fleet_args import BAG_HELP, add_fleet_arguments

    parser.add_argument('bag', metavar='BAG', help=BAG_HELP)
    parser.add_argument('--config', help='params YAML with an observer section (default: none, '
                        'model-free: the kinematic model with the noise identified from the '
                        'bag, as joint-observer tune finds it)')
    parser.add_argument('--topic', help='the JointState topic (default: with --config the one '
                        'named joint_states; without, the JointState topic with the most '
                        'messages, not *_true, *_estimated or *_filled)')
    parser.add_argument('-o', '--output', help='output bag directory, or a .csv file; for a '
                        "fleet, a folder (each bag's estimates as the MCAP bag NAME)")
    parser.add_argument('--force', action='store_true', help='overwrite the output')
    add_model_argument(parser)
    add_fleet_arguments(parser, examples=EXAMPLES)


EXAMPLES = """examples:
  joint-observer replay bags/arm_6dof_500hz               # model-free, the figures printed
  joint-observer replay bags/step --config config/scenarios/step.yaml -o step.csv
  joint-observer replay bags/ -o out/replays --jobs 2     # every bag under bags/
  joint-observer replay /shared/bags -o /shared/out --scheduler tcp://10.0.0.5:8786
"""


def run(args: argparse.Namespace) -> int:
    """Replay, write, and print the figures; a fleet folder runs every bag under it."""
    from pathlib import Path

    from joint_observer.cli.fleet_args import maybe_fleet
    from joint_observer.core import config
    from joint_observer.core.config import ObserverConfig
    from joint_observer.offline.bag_commands import replay_bag
    from joint_observer.offline.fleet import is_fleet
    from joint_observer.offline.progress import end_progress, print_progress

    if args.config and is_fleet(args.bag):
        config.load(args.config, 'observer')  # a bad config refused once, not once per bag
    code = maybe_fleet('replay', args, {'config': args.config, 'topic': args.topic,
                                        'model': args.model})
    if code is not None:
        return code
    from joint_observer.bags import refuse_existing

    out = Path(args.output) if args.output else None
    refuse_existing(out, force=args.force)
    cfg: ObserverConfig | None = None
    if args.config:
        if args.model != DEFAULT_MODEL:
            print('joint-observer replay: error: --model is for a replay without --config; '
                  "the config's observer section names its model", file=sys.stderr)
            return 2
        cfg = config.load(args.config, 'observer')  # type: ignore[assignment]
    replay_bag(args.bag, cfg, topic=args.topic, output=out, force=args.force, emit=print,
               model=args.model,
               warn=lambda line: print(line, file=sys.stderr), progress=print_progress,
               replayed=end_progress)
    return 0

