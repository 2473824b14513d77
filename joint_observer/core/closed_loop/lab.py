"""The lesson's mini-lab (section 6.1) run through the package's own core.

A 1-DOF joint (A = [[0, 1], [0, -0.5]], B = [0, 1]', C = [1, 0]) regulated by
``u = -K x_hat`` with K = [3 2], its velocity estimated by the Luenberger observer
L = [5 6]', everything discretized by forward Euler at Ts = 1 ms, the encoder noise
sigma = 0.01 rad drawn from ``numpy.random.default_rng(0)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from joint_observer.core.estimators import NS_PER_S, FiniteDifference, Luenberger
from joint_observer.core.models.damped_joint import joint_model
from joint_observer.core.plant.control import StateFeedback
from joint_observer.core.plant.simulation import JointSimulator

Array = NDArray[np.float64]


@dataclass(frozen=True)
class LabRun:
    """Trajectories of the lab, sample k at t = k Ts (s)."""

    t: Array
    x: Array  # true state (T, 2)
    x_hat: Array  # observer estimate (T, 2)
    y: Array  # encoder (T,)
    u: Array  # torque (T,)
    fd_velocity: Array  # finite differences of y (T,)
    Ts: float
    sigma: float


def run_lab(*, Ts: float = 1e-3, steps: int = 5000, sigma: float = 0.01, seed: int = 0,
            damping: float = 0.5, gain: float = 1.0, K: tuple[float, float] = (3.0, 2.0),
            L: tuple[float, float] = (5.0, 6.0), x0: tuple[float, float] = (0.5, 0.0)) -> LabRun:
    """Run the closed loop for ``steps + 1`` samples; sample k holds x[k] and x_hat[k]."""
    model = joint_model(damping, gain)
    plant = JointSimulator([model], dt=Ts, encoder_noise=sigma, x0=[x0], seed=seed,
                           discretization='euler')
    observer = Luenberger([model], np.array(L).reshape(2, 1), discretization='euler')
    observer.reset(x0=np.zeros((1, 2)))
    differentiator = FiniteDifference([model])
    law = StateFeedback([K], effort_min=-np.inf, effort_max=np.inf, timeout=1.0)
    dt_ns = round(Ts * NS_PER_S)
    T = steps + 1
    x, x_hat = np.empty((T, 2)), np.empty((T, 2))
    y, u_log, fd = np.empty(T), np.empty(T), np.empty(T)
    u = np.zeros(1)
    for k in range(T):
        stamp = k * dt_ns
        x[k] = plant.x[0]
        y_k = plant.measure()  # y[k] = C x[k] + v[k]
        estimate = observer.update(stamp, y_k, u)  # x_hat[k] from y[k-1], u[k-1]
        fd[k] = differentiator.update(stamp, y_k).velocity[0]
        u = law.compute(stamp, stamp, estimate.state).effort  # u[k] = -K x_hat[k]
        plant.step(u)
        x_hat[k], y[k], u_log[k] = estimate.state[0], y_k[0], u[0]
    return LabRun(np.arange(T, dtype=np.float64) * Ts, x, x_hat, y, u_log, fd, Ts, sigma)


def lesson_lines(run: LabRun, every: int = 1000) -> list[str]:
    """The lines the lesson's script prints: at its step k it shows x[k+1] and x_hat[k+1]."""
    lines = []
    for k in range(0, len(run.t) - 1, every):
        t = k * run.Ts
        lines.append(f't={t:5.3f}  q={run.x[k + 1, 0]: .3f}  q_hat={run.x_hat[k + 1, 0]: .3f}')
    return lines
