"""``joint-observer lab``: the lesson's mini-lab through the core, and its point in figures."""

from __future__ import annotations

import argparse

import numpy as np

HELP = "run the lesson's mini-lab (Ts = 1 ms, K = [3 2], L = [5 6]) and print its figures"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """No options: the lab is the lesson's, fixed."""
    parser.add_argument('--settle', type=float, default=1.0,
                        help='seconds left out before the velocity errors are measured '
                             '(default 1)')


def run(args: argparse.Namespace) -> int:
    """Print the lesson's five lines, then the finite-difference and observer figures."""
    from joint_observer.core.closed_loop.lab import lesson_lines, run_lab

    lab = run_lab()
    for line in lesson_lines(lab):
        print(line)
    settled = lab.t >= args.settle
    true_v = lab.x[settled, 1]
    fd_err = lab.fd_velocity[settled] - true_v
    obs_err = lab.x_hat[settled, 1] - true_v
    theory = np.sqrt(2.0) * lab.sigma / lab.Ts
    print()
    print(f'velocity error after t = {args.settle:g} s '
          f'({settled.sum()} samples at {1 / lab.Ts:g} Hz):')
    print(f'  finite differences   std {np.std(fd_err):8.3f} rad/s   '
          f'(theory sqrt(2) sigma / Ts = {theory:.3f} rad/s, ratio {np.std(fd_err) / theory:.3f})')
    print(f'  Luenberger L = [5 6] rms {np.sqrt(np.mean(obs_err ** 2)):8.3f} rad/s   '
          f'({np.std(fd_err) / np.sqrt(np.mean(obs_err ** 2)):.0f}x less than finite differences)')
    return 0
