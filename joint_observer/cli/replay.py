"""``joint-observer replay BAG``: the observer's own pipeline over a recorded JointState stream."""

from __future__ import annotations

import argparse
import sys

from joint_observer.cli.tune import add_model_argument

HELP = ('replay a rosbag2 bag (MCAP or sqlite3) through the observer, '
        'write estimates as MCAP or CSV')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """BAG, --config, --topic, -o, --force, --model (without --config)."""
    parser.add_argument('bag', help='rosbag2 bag directory or .mcap/.db3 file')
    parser.add_argument('--config', help='params YAML with an observer section (default: none, '
                        'model-free: the kinematic model with the noise identified from the '
                        'bag, as joint-observer tune finds it)')
    parser.add_argument('--topic', help='the JointState topic (default: with --config the one '
                        'named joint_states; without, the JointState topic with the most '
                        'messages, not *_true, *_estimated or *_filled)')
    parser.add_argument('-o', '--output', help='output bag directory, or a .csv file')
    parser.add_argument('--force', action='store_true', help='overwrite the output')
    add_model_argument(parser)


def run(args: argparse.Namespace) -> int:
    """Replay, write, and print the figures."""
    from pathlib import Path

    from joint_observer.core import config
    from joint_observer.core.config import ObserverConfig
    from joint_observer.offline.replay import (
        compare_recorded,
        format_comparison,
        print_progress,
        replay,
        write_bag,
        write_csv,
    )

    out = Path(args.output) if args.output else None
    if out is not None and out.exists() and not args.force:
        print(f'joint-observer replay: error: {out} exists already, not overwriting (use --force)',
              file=sys.stderr)
        return 2
    topic, read = args.topic, None
    cfg: ObserverConfig
    if args.config:
        if args.model != 'white_acceleration':
            print('joint-observer replay: error: --model is for a replay without --config; '
                  "the config's observer section names its model", file=sys.stderr)
            return 2
        cfg = config.load(args.config, 'observer')  # type: ignore[assignment]
    else:
        from joint_observer.offline.streams import joint_stream, read_joint_states
        from joint_observer.offline.tuning import model_free_config, summary

        topic, messages, report = read_joint_states(args.bag, topic)
        read = (messages, report)  # read once: the tuning and the replay take the same
        stream = joint_stream(topic, messages, report)
        cfg, tunings = model_free_config(stream, args.model)
        print(summary(stream, tunings, cfg))
    result = replay(args.bag, cfg, topic=topic, progress=print_progress, read=read)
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
