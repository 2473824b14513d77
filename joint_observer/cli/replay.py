"""``joint-observer replay BAG``: the observer's own pipeline over a recorded JointState stream."""

from __future__ import annotations

import argparse
import sys

HELP = ('replay a rosbag2 bag (MCAP or sqlite3) through the observer, '
        'write estimates as MCAP or CSV')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """BAG, --config, --topic, -o, --force."""
    parser.add_argument('bag', help='rosbag2 bag directory or .mcap/.db3 file')
    parser.add_argument('--config', help="params YAML with an observer section (default: the "
                        "package's config/default.yaml)")
    parser.add_argument('--topic', help='the JointState topic (default: joint_states)')
    parser.add_argument('-o', '--output', help='output bag directory, or a .csv file')
    parser.add_argument('--force', action='store_true', help='overwrite the output')


def run(args: argparse.Namespace) -> int:
    """Replay, write, and print the figures."""
    from pathlib import Path

    from joint_observer.core import config
    from joint_observer.offline.replay import (
        compare_recorded,
        format_comparison,
        print_progress,
        replay,
        write_bag,
        write_csv,
    )
    from joint_observer.resources import default_config

    out = Path(args.output) if args.output else None
    if out is not None and out.exists() and not args.force:
        print(f'joint-observer replay: error: {out} exists already, not overwriting (use --force)',
              file=sys.stderr)
        return 2
    cfg = config.load(args.config or default_config(), 'observer')
    result = replay(args.bag, cfg, topic=args.topic, progress=print_progress)  # type: ignore[arg-type]
    if sys.stderr.isatty():
        print(file=sys.stderr)
    if not result.report.complete:
        print(f'warning: {result.report}', file=sys.stderr)
    print(f'{result.topic}: {result.read} samples read, {len(result.stamps)} estimates, '
          f'dropped {dict(result.drops) or 0}, resets {dict(result.resets) or 0}')
    if out is not None:
        (write_csv if out.suffix == '.csv' else write_bag)(result, out, force=args.force)
        print(f'estimates written to {out}')
    _print_truth(args.bag, result, cfg)
    comparison = compare_recorded(args.bag, result)
    if comparison is not None:
        print(format_comparison(comparison))
    return 0


def _print_truth(bag: str, result: object, cfg: object) -> None:
    """Velocity RMSE of the estimates and of finite differences, if the bag has ground truth."""
    from joint_observer.offline.replay import truth_figures

    text = truth_figures(bag, result, cfg)  # type: ignore[arg-type]
    if text:
        print(text)
