"""``joint-observer tune BAG``: the observer's noise identified from a robot's own bag."""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = ("identify each joint's encoder noise, quantization, process noise (and d, b with "
        'effort) from a bag; print a report, draw a PNG, write an observer params file')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """BAG, --topic, -o, --png, --force, --model, and a fleet's --jobs, --scheduler."""
    from joint_observer.cli.fleet_args import BAG_HELP, add_fleet_arguments

    parser.add_argument('bag', metavar='BAG', help=BAG_HELP)
    parser.add_argument('--topic', help='the JointState topic (default: the one with the most '
                        'messages, not *_true, *_estimated or *_filled)')
    parser.add_argument('-o', '--output', help='write the observer params YAML here '
                        '(observer --ros-args --params-file PATH); for a fleet, a folder (each '
                        "bag's NAME.yaml and NAME.png)")
    parser.add_argument('--png', help='the report PNG (default: next to -o, else '
                        'BAGNAME_tune.png in the current directory; one bag only)')
    parser.add_argument('--force', action='store_true', help='overwrite the params file')
    add_model_argument(parser)
    add_fleet_arguments(parser, examples=EXAMPLES)


EXAMPLES = """examples:
  joint-observer tune bags/arm_6dof_500hz -o arm.yaml     # arm.yaml and arm.png
  joint-observer tune bags/ -o out/tuned                  # every bag under bags/
  joint-observer tune /shared/bags -o /shared/tuned --scheduler tcp://10.0.0.5:8786
"""


#: joint_observer.offline.tuning.KINEMATIC_MODELS, spelled out: the parser imports no numpy
#: (test_cli checks the two agree)
MODELS = ('white_acceleration', 'white_jerk')
#: joint_observer.offline.tuning.AUTO_MODEL: the likeliest of MODELS, the default
DEFAULT_MODEL = 'auto'


def add_model_argument(parser: argparse.ArgumentParser) -> None:
    """--model: the kinematic model the noise is identified for, without --config."""
    parser.add_argument('--model', choices=(DEFAULT_MODEL, *MODELS),
                        default=DEFAULT_MODEL,
                        help='the kinematic model: white_acceleration ([q, qdot], q the '
                        'acceleration noise), white_jerk ([q, qdot, qddot], q the jerk noise; '
                        'also estimates the acceleration) or auto (the default): both '
                        'identified, the one of higher summed log-likelihood kept')


def run(args: argparse.Namespace) -> int:
    """Identify, print the report, draw it, write the params; a fleet folder: every bag."""
    from joint_observer.cli.fleet_args import maybe_fleet
    from joint_observer.offline.bag_commands import tune_bag

    code = maybe_fleet('tune', args, {'topic': args.topic, 'model': args.model},
                       single_only=('png',))
    if code is not None:
        return code
    from joint_observer.bags import refuse_existing

    out = Path(args.output) if args.output else None
    refuse_existing(out, force=args.force)
    png = Path(args.png) if args.png else (out.with_suffix('.png') if out is not None else
                                           Path(f'{Path(args.bag).name or "bag"}_tune.png'))
    tune_bag(args.bag, topic=args.topic, output=out, png=png, emit=print, model=args.model)
    return 0
