"""Structural and noise analysis of a configuration: what ``joint-observer analyze`` prints.

For each joint: observability and controllability (lesson section 4), the eigenvalues of
A - B K, A - L C and of the whole observer-based loop with the separation principle's
prediction (section 5), the discrete observer's spectral radius at the configured rate,
the steady-state Kalman filter, and the predicted velocity noise of finite differences
(sqrt(2) sigma / Ts, section 2) against the observers'.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from joint_observer.core.config import ControllerConfig, ObserverConfig
from joint_observer.core.estimators import Kalman, Luenberger
from joint_observer.core.linear.design import KalmanDesign, steady_state_kalman
from joint_observer.core.linear.system import (
    LinearModel,
    closed_loop_matrix,
    controllability_matrix,
    discretize_process_noise,
    observability_matrix,
    rank,
    separation_error,
    spectral_radius,
)
from joint_observer.core.state import VELOCITY

Array = NDArray[np.float64]
Eigenvalues = NDArray[np.inexact[Any]]  # np.linalg.eigvals: real if every one is, else complex


@dataclass(frozen=True)
class JointAnalysis:
    """The figures for one joint; velocities in rad/s, covariances in rad^2, (rad/s)^2."""

    name: str
    model: LinearModel
    O: Array  # noqa: E741 - the observability matrix, named as in the lesson (STYLE 7)
    observability_rank: int
    controllability_rank: int
    K: Array
    L: Array
    eig_feedback: Eigenvalues
    eig_observer: Eigenvalues
    eig_closed_loop: Eigenvalues
    separation_error: float
    observer_radius: float
    kalman_gain: Array
    kalman_P: Array
    fd_velocity_std: float
    luenberger_velocity_std: float
    kalman_velocity_std: float


def analyze(observer: ObserverConfig, controller: ControllerConfig | None = None
            ) -> list[JointAnalysis]:
    """Analyze every joint of ``observer`` (with the gains K of ``controller`` if given)."""
    dt = 1.0 / observer.rate
    n = observer.layout.n
    luenberger = Luenberger.from_config(observer)
    F, _, Gy = luenberger._discretize(dt)  # noqa: SLF001 - the discrete observer itself
    Q, R = observer.noise.Q, observer.noise.R
    designs = kalman_designs(observer)
    out = []
    for i, (name, model) in enumerate(zip(observer.joints, observer.models, strict=True)):
        K = np.zeros((1, n)) if controller is None else controller.K[i:i + 1]
        L = observer.L[i].reshape(n, 1)
        Qd = discretize_process_noise(model.A, Q[i], dt)
        design = designs[i]
        # e[k] = F e[k-1] - Gy v[k-1] + w[k]  =>  Sigma = F Sigma F' + Gy R Gy' + Qd
        sigma_l = scipy.linalg.solve_discrete_lyapunov(F[i], Gy[i] * R[i] @ Gy[i].T + Qd)
        out.append(JointAnalysis(
            name=name, model=model,
            O=observability_matrix(model.A, model.C),
            observability_rank=rank(observability_matrix(model.A, model.C)),
            controllability_rank=rank(controllability_matrix(model.A, model.B)),
            K=K, L=L,
            eig_feedback=np.linalg.eigvals(model.A - model.B @ K),
            eig_observer=np.linalg.eigvals(model.A - L @ model.C),
            eig_closed_loop=np.linalg.eigvals(closed_loop_matrix(model, K, L)),
            separation_error=separation_error(model, K, L),
            observer_radius=spectral_radius(F[i]),
            kalman_gain=design.gain, kalman_P=design.P,
            fd_velocity_std=float(np.sqrt(2.0 * R[i]) / dt),
            luenberger_velocity_std=float(np.sqrt(sigma_l[VELOCITY, VELOCITY])),
            kalman_velocity_std=float(np.sqrt(design.P[VELOCITY, VELOCITY])),
        ))
    return out


def kalman_designs(observer: ObserverConfig) -> list[KalmanDesign]:
    """Each joint's steady-state Kalman filter at the configured rate (:func:`analyze`'s)."""
    dt = 1.0 / observer.rate
    Q, R = observer.noise.Q, observer.noise.R
    dmodels = Kalman(observer.models, Q, R,
                     discretization=observer.discretization).discrete_models(dt)
    return [steady_state_kalman(dmodels[i], discretize_process_noise(model.A, Q[i], dt),
                                [[R[i]]]) for i, model in enumerate(observer.models)]


def kalman_velocity_std(observer: ObserverConfig) -> list[float]:
    """Each joint's ``kalman_velocity_std`` of :func:`analyze`, without the rest of it."""
    return [float(np.sqrt(d.P[VELOCITY, VELOCITY])) for d in kalman_designs(observer)]
