"""Batch: samples per second per joint of Estimator.batch on arrays at a fixed dt.

Estimator.batch takes the fast path at a fixed dt (Kalman steady state and Luenberger:
lti_scan, a blocked linear scan; finite differences: np.diff). Figures per estimator and
number of joints N: joint-samples per second (T N / time, best of a few runs; T samples
of N joints), its ratio to the step-by-step ``update`` loop timed in the same process,
and the largest difference of the batch result from the step-by-step one (must stay
below 1e-12 rad, rad/s). Also lti_scan alone on a 2-state system.
"""

from __future__ import annotations

import time

import numpy as np
from _common import best_time, figure, header, parser

from joint_observer.core.estimators import (
    Estimator,
    FiniteDifference,
    Kalman,
    Luenberger,
    lti_scan,
)
from joint_observer.core.linear.design import white_acceleration_noise
from joint_observer.core.models.damped_joint import joint_model

DT_NS = 1_000_000


def make(name: str, n_joints: int) -> Estimator:
    """A fresh estimator of the lesson's joint (mildly varied per joint)."""
    models = [joint_model(0.5 + 0.01 * i, 1.0) for i in range(n_joints)]
    if name == 'kalman':
        return Kalman(models, white_acceleration_noise(1.0), 1e-4)
    if name == 'luenberger':
        return Luenberger(models, [5.0, 6.0])
    return FiniteDifference(models)


def stream(T: int, n_joints: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stamps (T,) ns, positions and efforts (T, N): a noisy random walk."""
    rng = np.random.default_rng(seed)
    Y = np.cumsum(rng.standard_normal((T, n_joints)) * 1e-3, axis=0)
    Y += 0.01 * rng.standard_normal((T, n_joints))
    U = np.sin(np.arange(T) * 1e-3)[:, None] * np.ones(n_joints)
    return np.arange(1, T + 1, dtype=np.int64) * DT_NS, Y, U


def batch_rate(name: str, n_joints: int, T: int, repeats: int) -> float:
    """Joint-samples per second of batch on T samples, from an initialized estimator.

    Each run gets a fresh estimator that has seen two samples (the first initializes, the
    second fills the dt cache), so only the fast path is timed.
    """
    t, Y, U = stream(T + 2, n_joints)
    best = float('inf')
    for _ in range(repeats):
        est = make(name, n_joints)
        est.batch(t[:2], Y[:2], U[:2])
        t0 = time.perf_counter()
        est.batch(t[2:], Y[2:], U[2:])
        best = min(best, time.perf_counter() - t0)
    return T * n_joints / best


def step_rate_and_error(name: str, n_joints: int, T: int) -> tuple[float, float]:
    """Joint-samples per second of the update loop, and max |batch - step| on the same T."""
    t, Y, U = stream(T, n_joints, seed=1)
    step = make(name, n_joints)
    X = np.empty((T, n_joints, 2))

    def run() -> None:
        step.reset()
        for k in range(T):
            X[k] = step.update(int(t[k]), Y[k], U[k]).state

    rate = T * n_joints / best_time(run, 2)
    fast = make(name, n_joints).batch(t, Y, U).state
    return rate, float(np.max(np.abs(fast - X)))


def main() -> None:
    """Batch figures for each estimator at 1, 7 and 32 joints."""
    args = parser(__doc__.splitlines()[0]).parse_args()
    T = 20_000 if args.quick else 1_000_000
    T_step = 1_000 if args.quick else 20_000
    repeats = 2 if args.quick else 5
    header('batch: Estimator.batch on arrays at a fixed dt')
    print(f'T = {T} samples per run (step loop and agreement on {T_step}), best of {repeats}')
    for name in ('kalman', 'luenberger', 'finite_difference'):
        for n_joints in (1, 7, 32):
            rate = batch_rate(name, n_joints, T, repeats)
            step, error = step_rate_and_error(name, n_joints, T_step)
            figure(f'{name} N={n_joints} batch', rate, 'joint-samples/s',
                   f'{rate / step:.0f}x the update loop ({step:.3g}/s); '
                   f'max |batch - step| {error:.2g}')
    M = np.array([[0.9995, 0.001], [-0.02, 0.998]])
    N = np.array([[0.0, 0.5], [0.001, 8.0]])
    Z = np.random.default_rng(2).standard_normal((T, 2))
    figure('lti_scan alone (n = 2, 2 inputs)',
           T / best_time(lambda: lti_scan(M, N, Z, np.zeros(2)), repeats), 'samples/s')


if __name__ == '__main__':
    main()
