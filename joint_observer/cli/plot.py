"""``joint-observer plot BAG -o FILE.png``: the estimate against truth and finite differences."""

from __future__ import annotations

import argparse

HELP = 'plot a recorded run: q and q_hat, true/estimated/finite-difference velocity, torque'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """BAG, -o, --config, --force."""
    parser.add_argument('bag', help='rosbag2 bag with joint_states_estimated (and joint_states, '
                        'joint_states_true, effort_commands when recorded)')
    parser.add_argument('-o', '--output', required=True, help='PNG file to write')
    parser.add_argument('--config', help='params YAML of the run, for the figures in the title '
                        '(sigma, Ts, reference)')
    parser.add_argument('--force', action='store_true', help='overwrite the output')


def run(args: argparse.Namespace) -> int:
    """Write the PNG and print its path."""
    from pathlib import Path

    from joint_observer.bags import refuse_existing
    from joint_observer.offline.figures import evaluate_config, load_run
    from joint_observer.offline.plotting import plot_run

    out = Path(args.output)
    refuse_existing(out, force=args.force)
    data = load_run(args.bag)
    evaluation = evaluate_config(data, args.config) if args.config else None
    plot_run(data, out, evaluation=evaluation)
    print(f'plot {out}')
    return 0
