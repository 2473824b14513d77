"""The figures of docs/TUNING.md's "What the data cannot identify": the q floor and a wheel.

Part 1: the steady-state Kalman filter of a white-acceleration joint (T = 1, sigma = 1, so
q is rho = q T^3 / sigma^2) at a few rho, the floor FOLLOW_SAMPLES^-4 among them: samples
until a step of the velocity is followed within 1/e and within 5 %, and the velocity noise
std over finite differences' sqrt(2) sigma / T. Part 2: a wheel at a constant 1.3045 rad/s
(29 Hz, sigma 1e-4 rad, 1800 samples, seed 21, as test/test_degenerate_tuning.py) tuned by
identify_joint, then turned to -1.3045 rad/s: samples until the velocity is within 5 % of
the change with the estimate's q and with the q the filter takes (q_used).

    python bench/identification_rule.py
"""

from __future__ import annotations

import math

import numpy as np

from joint_observer.core.identification import noise as ident
from joint_observer.core.linear.design import steady_state_kalman
from joint_observer.core.linear.system import DiscreteModel

SPEED, RATE, SIGMA = 1.3045, 29.0, 1e-4


def _followed(errors: np.ndarray, within: float) -> int:
    """The first sample from which every error is within ``within``."""
    outside = np.flatnonzero(np.abs(errors) >= within)
    return int(outside[-1]) + 1 if len(outside) else 0


def step_and_noise(rho: float, samples: int = 100_000) -> tuple[int, int, float]:
    """(1/e samples, 5 % samples, velocity noise / finite differences') at rho."""
    Ad = np.array([[1.0, 1.0], [0.0, 1.0]])
    Qd = rho * np.array([[1 / 3, 1 / 2], [1 / 2, 1.0]])
    G = steady_state_kalman(DiscreteModel(Ad, np.zeros((2, 1)), np.array([[1.0, 0.0]]), 1.0),
                            Qd, [[1.0]]).gain[:, 0]
    x, errors = np.zeros(2), np.empty(samples)
    for k in range(samples):  # converged at rest, then the joint moves at 1 (a ramp)
        x = Ad @ x
        x = x + G * (k - x[0])
        errors[k] = 1.0 - x[1]
    F = (np.eye(2) - np.outer(G, [1.0, 0.0])) @ Ad
    h, total = G.copy(), 0.0
    for _ in range(samples):  # the velocity's response to white reading noise
        total += h[1] ** 2
        h = F @ h
    return _followed(errors, math.exp(-1)), _followed(errors, 0.05), math.sqrt(total / 2)


def wheel() -> None:
    rng = np.random.default_rng(21)
    stamps = (np.arange(1800) * (1e9 / RATE)).astype(np.int64)
    y = SPEED * stamps / 1e9 + SIGMA * rng.standard_normal(1800)
    t = ident.identify_joint(stamps, y, name='wheel')
    turn = np.concatenate([y, y[-1] - (y[1:601] - y[0])])
    dt = np.full(len(turn) - 1, 1.0 / RATE)
    print(f'wheel: estimate q {t.q:.3g}, sigma {t.sigma:.3g} ({t.note})')
    print(f'wheel: the filter takes q {t.q_used:.3g}, sigma {t.sigma_used:.3g} ({t.used_note})')
    for label, q, sigma in (('estimate', t.q, t.sigma), ('q_used', t.q_used, t.sigma_used)):
        v = ident.filter_pass(dt, turn, q, sigma ** 2)[2]
        before, after = v[100:len(y) - 2], v[len(y) - 2:]
        fd = np.diff(y[100:]) * RATE
        print(f'wheel, {label}: velocity RMSE at constant speed '
              f'{np.sqrt(np.mean((before - SPEED) ** 2)):.3g} rad/s (finite differences '
              f'{np.sqrt(np.mean((fd - SPEED) ** 2)):.3g}); after the turn within 5 % of '
              f'the change from sample {_followed(after + SPEED, 0.05 * 2 * SPEED)}')


def main() -> None:
    print('rho | samples to 1/e | samples to 5 % | velocity noise / finite differences')
    for rho in (1e-8, 1e-6, ident.FOLLOW_SAMPLES ** -4, 1e-2, 1.0):
        e, five, noise = step_and_noise(rho)
        print(f'{rho:.0e} | {e} | {five} | {noise:.3g}')
    wheel()


if __name__ == '__main__':
    main()
