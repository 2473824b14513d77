"""``joint-observer smooth BAG``: forward Kalman + Rauch-Tung-Striebel over a recorded stream."""

from __future__ import annotations

import argparse
import sys
from functools import partial
from pathlib import Path

HELP = ('smooth a bag offline (forward Kalman filter + Rauch-Tung-Striebel backward pass): '
        'position, velocity (and acceleration) with their std as MCAP or CSV, and a PNG')

EXAMPLES = """examples:
  joint-observer smooth bags/arm_6dof_500hz -o out/arm_smoothed
      model-free (the noise tune identifies), writes out/arm_smoothed (MCAP: topics
      /joint_states_smoothed and /joint_states_smoothed_std) and out/arm_smoothed.png
  joint-observer smooth my_bag --config my_robot.yaml -o smoothed.csv --force
  joint-observer smooth bags/arm_6dof_500hz --model white_jerk -o out/arm_jerk
  joint-observer smooth bags/ -o out/smoothed --jobs 2     # every bag under bags/
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """BAG, --config, --model, --topic, -o, --png, --force, a fleet's --jobs, --scheduler."""
    from joint_observer.cli.fleet_args import BAG_HELP, add_fleet_arguments
    from joint_observer.cli.tune import add_model_argument

    parser.add_argument('bag', metavar='BAG', help=BAG_HELP)
    parser.add_argument('--config', help='params YAML with an observer section (default: none, '
                        'model-free: the noise identified from the bag, as joint-observer '
                        'tune finds it)')
    add_model_argument(parser)
    parser.add_argument('--topic', help='the JointState topic (default: the one with the most '
                        'messages, not *_true, *_estimated or *_filled)')
    parser.add_argument('-o', '--output', help="output bag directory, or a .csv file; for a "
                        "fleet, a folder (each bag's smoothed states as the MCAP bag NAME)")
    parser.add_argument('--png', help='the PNG (default: next to -o, else BAGNAME_smoothed.png '
                        'in the current directory; one bag only)')
    parser.add_argument('--force', action='store_true', help='overwrite the outputs')
    add_fleet_arguments(parser, examples=EXAMPLES)


def run(args: argparse.Namespace) -> int:
    """Smooth, write, draw, print what was done (every bag of a fleet folder)."""
    from joint_observer.cli import CliError
    from joint_observer.cli.fleet_args import maybe_fleet
    from joint_observer.cli.tune import DEFAULT_MODEL

    if args.config and args.model != DEFAULT_MODEL:
        msg = '--model is for the model-free tuning; with --config the params file names it'
        raise CliError(msg)
    code = maybe_fleet('smooth', args, {'config': args.config, 'topic': args.topic,
                                        'model': args.model}, single_only=('png',))
    if code is not None:
        return code
    from joint_observer.bags import refuse_existing
    from joint_observer.core import config as config_module
    from joint_observer.offline.bag_commands import smooth_bag
    from joint_observer.offline.progress import end_progress, print_progress

    out = Path(args.output) if args.output else None
    png = Path(args.png) if args.png else (out.with_suffix('.png') if out is not None else
                                           Path(f'{Path(args.bag).name or "bag"}_smoothed.png'))
    for path in (out, png):
        refuse_existing(path, force=args.force)
    cfg = config_module.load(args.config, 'observer') if args.config else None
    smooth_bag(args.bag, cfg, topic=args.topic, output=out, force=args.force, png=png,  # type: ignore[arg-type]
               model=args.model, emit=print, warn=lambda line: print(line, file=sys.stderr),
               progress=partial(print_progress, label='smooth', unit='joints'),
               smoothed=end_progress)
    return 0

