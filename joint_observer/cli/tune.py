"""``joint-observer tune BAG``: the observer's noise identified from a robot's own bag."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

HELP = ("identify each joint's encoder noise, quantization, process noise (and d, b with "
        'effort) from a bag; print a report, draw a PNG, write an observer params file')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """BAG, --topic, -o, --png, --force, --model."""
    parser.add_argument('bag', help='rosbag2 bag directory or .mcap/.db3 file')
    parser.add_argument('--topic', help='the JointState topic (default: the one with the most '
                        'messages, not *_true, *_estimated or *_filled)')
    parser.add_argument('-o', '--output', help='write the observer params YAML here '
                        '(observer --ros-args --params-file PATH)')
    parser.add_argument('--png', help='the report PNG (default: next to -o, else '
                        'BAGNAME_tune.png in the current directory)')
    parser.add_argument('--force', action='store_true', help='overwrite the params file')
    add_model_argument(parser)


#: joint_observer.offline.tuning.KINEMATIC_MODELS, spelled out: the parser imports no numpy
#: (test_cli checks the two agree)
MODELS = ('white_acceleration', 'white_jerk')


def add_model_argument(parser: argparse.ArgumentParser) -> None:
    """--model: the kinematic model the noise is identified for (tune, no-config replay)."""
    parser.add_argument('--model', choices=MODELS,
                        default='white_acceleration',
                        help='the kinematic model: white_acceleration ([q, qdot], q the '
                        'acceleration noise) or white_jerk ([q, qdot, qddot], q the jerk noise; '
                        'also estimates the acceleration)')


def run(args: argparse.Namespace) -> int:
    """Identify, print the report, draw it, write the params."""
    from joint_observer.core.config import parse_observer
    from joint_observer.core.identification import innovations
    from joint_observer.offline.streams import read_joint_stream
    from joint_observer.offline.tune_report import format_report, params_yaml, plot_report
    from joint_observer.offline.tuning import observer_parameters, tune_stream

    out = Path(args.output) if args.output else None
    if out is not None and out.exists() and not args.force:
        print(f'joint-observer tune: error: {out} exists already, not overwriting (use --force)',
              file=sys.stderr)
        return 2
    stream = read_joint_stream(args.bag, args.topic)
    tunings = tune_stream(stream, args.model)
    params = observer_parameters(stream, tunings)
    config = parse_observer(params)  # what the observer would refuse, refused here
    print(format_report(stream.topic, tunings))
    if not any(t.moves for t in tunings):
        print(f'{stream.topic}: no joint moves in the bag: sigma is the spread of still '
              'positions and q is not identified (the params file uses the default q)')
    png = Path(args.png) if args.png else (out.with_suffix('.png') if out is not None else
                                           Path(f'{Path(args.bag).name or "bag"}_tune.png'))
    model = config.model
    nus = [innovations(stream.stamps, stream.position[:, j], t.q, t.sigma, model=model)
           for j, t in enumerate(tunings)]
    plot_report(tunings, nus, png)
    print(f'report drawn in {png}')
    if out is not None:
        out.write_text(params_yaml(params, source=str(args.bag)), encoding='utf-8')
        print(f'observer parameters written to {out} (rate {config.rate:.4g} Hz, '
              f'{len(config.joints)} joints)')
    return 0
