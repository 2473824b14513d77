"""``joint-observer analyze CONFIG``: observability, eigenvalues, Kalman gain, predicted noise."""

from __future__ import annotations

import argparse

import numpy as np

HELP = 'analyze a params file: observability, closed-loop eigenvalues, Kalman gain, noise'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """CONFIG: a ROS 2 params YAML with an observer section (and a controller one for K)."""
    parser.add_argument('config', help='ROS 2 params YAML (observer and controller sections)')


def _eig(values: np.ndarray) -> str:
    return '  '.join(f'{z.real:+.4f}{z.imag:+.4f}j' if abs(z.imag) > 1e-12 else f'{z.real:+.4f}'
                     for z in np.sort_complex(values))


def run(args: argparse.Namespace) -> int:
    """Print the analysis of every joint."""
    from joint_observer.core import config
    from joint_observer.core.closed_loop.analysis import analyze

    observer = config.load(args.config, 'observer')
    sections = config.read_params_file(args.config)
    controller = None
    if any(k == 'controller' or k.endswith('/controller') for k in sections):
        controller = config.load(args.config, 'controller')
    print(f'{args.config}: {len(observer.joints)} joint(s), estimator {observer.estimator}, '
          f'{observer.rate:g} Hz, {observer.discretization} discretization')
    for j in analyze(observer, controller):  # type: ignore[arg-type]
        print(f'\njoint {j.name}: A = {j.model.A.tolist()}, B = {j.model.B.ravel().tolist()}, '
              f'C = {j.model.C.ravel().tolist()}')
        print(f'  observability matrix O = {j.O.tolist()}, rank {j.observability_rank} of '
              f'{j.model.n_states}')
        print(f'  controllability rank {j.controllability_rank} of {j.model.n_states}')
        print(f'  K = {j.K.ravel().tolist()}, L = {j.L.ravel().tolist()}')
        print(f'  eig(A - B K)            {_eig(j.eig_feedback)}')
        print(f'  eig(A - L C)            {_eig(j.eig_observer)}')
        size = 2 * j.model.n_states
        print(f'  eig(closed loop, {size}x{size})   {_eig(j.eig_closed_loop)}')
        print(f'  separation principle: largest difference {j.separation_error:.2e}')
        print(f'  discrete observer spectral radius at {observer.rate:g} Hz: '
              f'{j.observer_radius:.6f} ({"stable" if j.observer_radius < 1 else "UNSTABLE"})')
        kalman_P = np.array2string(j.kalman_P, precision=4, separator=', ').replace(chr(10), '')
        print(f'  steady-state Kalman gain {np.round(j.kalman_gain.ravel(), 6).tolist()}, '
              f'P = {kalman_P}')
        print(f'  predicted velocity noise (std, rad/s), sigma = '
              f'{observer.encoder_noise.tolist()}, process noise q = '
              f'{observer.process_noise.tolist()}:')
        print(f'    finite differences sqrt(2) sigma / Ts  {j.fd_velocity_std:10.4f}')
        print(f'    Luenberger L                          {j.luenberger_velocity_std:10.4f}')
        print(f'    Kalman sqrt(P_vv)                     {j.kalman_velocity_std:10.4f}')
    return 0
