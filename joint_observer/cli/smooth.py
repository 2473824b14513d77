"""``joint-observer smooth BAG``: forward Kalman + Rauch-Tung-Striebel over a recorded stream."""

from __future__ import annotations

import argparse
import sys
from functools import partial
from pathlib import Path

HELP = ('smooth a bag offline (forward Kalman filter + Rauch-Tung-Striebel backward pass): '
        'position, velocity (and acceleration) with their std as MCAP or CSV, and a PNG')

EXAMPLE = """example:
  joint-observer smooth bags/arm_6dof_500hz -o out/arm_smoothed
      model-free (the noise tune identifies), writes out/arm_smoothed (MCAP: topics
      /joint_states_smoothed and /joint_states_smoothed_std) and out/arm_smoothed.png
  joint-observer smooth my_bag --config my_robot.yaml -o smoothed.csv --force

"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """BAG, --config, --model, --topic, -o, --png, --force."""
    from joint_observer.core.registry import MODELS

    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = EXAMPLE
    parser.add_argument('bag', help='rosbag2 bag directory or .mcap/.db3 file')
    parser.add_argument('--config', help='params YAML with an observer section (default: none, '
                        'model-free: the noise identified from the bag, as joint-observer '
                        'tune finds it)')
    parser.add_argument('--model', choices=sorted(MODELS), help='the model of the model-free '
                        'tuning (default: its own, white_acceleration); not with --config')
    parser.add_argument('--topic', help='the JointState topic (default: the one with the most '
                        'messages, not *_true, *_estimated or *_filled)')
    parser.add_argument('-o', '--output', help='output bag directory, or a .csv file')
    parser.add_argument('--png', help='the PNG (default: next to -o, else BAGNAME_smoothed.png '
                        'in the current directory)')
    parser.add_argument('--force', action='store_true', help='overwrite the outputs')


def run(args: argparse.Namespace) -> int:
    """Smooth, write, draw, print what was done."""
    from joint_observer.cli import CliError
    from joint_observer.core import config as config_module
    from joint_observer.offline.replay import print_progress
    from joint_observer.offline.smoothing import (
        model_free,
        plot_smoothed,
        smooth_stream,
        truth_figures,
        write_bag,
        write_csv,
    )
    from joint_observer.offline.streams import read_joint_stream
    from joint_observer.offline.tuning import summary

    out = Path(args.output) if args.output else None
    png = Path(args.png) if args.png else (out.with_suffix('.png') if out is not None else
                                           Path(f'{Path(args.bag).name or "bag"}_smoothed.png'))
    for path in (out, png):
        if path is not None and path.exists() and not args.force:
            msg = f'{path} exists already, not overwriting (use --force)'
            raise CliError(msg)
    if args.config and args.model:
        msg = '--model is for the model-free tuning; with --config the params file names it'
        raise CliError(msg)
    stream = read_joint_stream(args.bag, args.topic)
    if args.config:
        cfg = config_module.load(args.config, 'observer')
    else:
        cfg, tunings = model_free(stream, args.model)
        print(summary(stream, tunings, cfg))
    result = smooth_stream(stream, cfg,  # type: ignore[arg-type]
                           progress=partial(print_progress, label='smooth', unit='joints'))
    if sys.stderr.isatty():
        print(file=sys.stderr)
    s = result.smoothed
    if not stream.report.complete:
        print(f'warning: {stream.report}', file=sys.stderr)
    print(f'{result.topic}: {result.read} messages read, {len(s.stamps)} smoothed '
          f'({", ".join(result.states)} and their std), dropped {dict(s.drops) or 0}')
    print(result.segments())
    if out is not None:
        (write_csv if out.suffix == '.csv' else write_bag)(result, out, force=args.force)
        print(f'smoothed states written to {out}')
    plot_smoothed(result, png)
    print(f'plot {png}')
    figures = truth_figures(args.bag, result, by_index=stream.by_index)
    if figures:
        print(figures)
    return 0
