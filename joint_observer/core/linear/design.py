"""Gain design: observer gain L, steady-state Kalman gain, state-feedback gain K.

Duality: placing the eigenvalues of ``A - L C`` is placing those of ``A' - C' L'``, so one
pole-placement routine serves the observer and the state feedback.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike

from joint_observer.core import exact
from joint_observer.core.errors import ModelError
from joint_observer.core.linear.system import (
    DiscreteModel,
    LinearModel,
    Matrix,
    as_matrix,
    controllability_matrix,
    require_observable,
)
from joint_observer.core.state import POSITION_VELOCITY


def _as_poles(poles: ArrayLike, n: int, name: str) -> np.ndarray:
    p = np.atleast_1d(np.asarray(poles, dtype=np.complex128))
    if p.shape != (n,):
        msg = f'{name}: expected {n} poles but found {p.size}: {np.round(p, 6).tolist()}'
        raise ModelError(msg)
    if not np.all(np.isfinite(p)):
        msg = f'{name}: poles must be finite; found {p.tolist()}'
        raise ModelError(msg)
    for value in p[np.abs(p.imag) > 0]:
        if not np.any(np.isclose(p, np.conj(value))):
            msg = f'{name}: complex pole {value} has no conjugate in {p.tolist()}'
            raise ModelError(msg)
    return p


def ackermann(A: Matrix, B: Matrix, coeffs: ArrayLike) -> Matrix:
    """Return K for one input with ``det(s I - (A - B K)) = s^n + c1 s^(n-1) + ... + cn``.

    Ackermann's formula ``K = e_n' Ctrb^-1 phi(A)``, ``coeffs = [1, c1, ..., cn]``, in the
    fixed-order arithmetic of :mod:`~joint_observer.core.exact`: exact for repeated poles,
    which eigenvalue-based placement refuses, and the same bits on every machine.
    """
    c = [float(v) for v in np.real(np.asarray(coeffs, dtype=np.complex128))]
    try:
        return exact.array(exact.ackermann(exact.mat(A), exact.mat(B), c))
    except ModelError:  # a singular controllability matrix
        msg = 'cannot place poles, (A, B) is not controllable'
        raise ModelError(msg) from None


def place(A: ArrayLike, B: ArrayLike, poles: ArrayLike, *, name: str = 'poles') -> Matrix:
    """Return K such that the eigenvalues of ``A - B K`` are ``poles``.

    One input: Ackermann's formula on the poles' polynomial (:func:`ackermann`,
    :func:`~joint_observer.core.exact.poly_from_roots`), fixed-order arithmetic, the same
    bits on every machine. Several inputs: scipy's ``place_poles`` (no configuration of
    the package places with more than one input per joint).
    """
    A = as_matrix(A, 'A', (None, None))
    B = as_matrix(B, 'B', (A.shape[0], None))
    p = _as_poles(poles, A.shape[0], name)
    if np.linalg.matrix_rank(controllability_matrix(A, B)) < A.shape[0]:
        msg = f'{name}: cannot place poles, (A, B) is not controllable'
        raise ModelError(msg)
    if B.shape[1] == 1:
        try:
            return ackermann(A, B, exact.poly_from_roots(p.tolist()))
        except ModelError as exc:
            msg = f'{name}: {exc}'
            raise ModelError(msg) from None
    try:
        import scipy.signal  # here: importing scipy.signal costs 0.7 s of every start-up

        result = scipy.signal.place_poles(A, B, p)
    except ValueError as exc:
        msg = f'{name}: pole placement failed for {np.round(p, 6).tolist()}: {exc}'
        raise ModelError(msg) from None
    return np.asarray(result.gain_matrix, dtype=np.float64)


def observer_gain(A: ArrayLike, C: ArrayLike, poles: ArrayLike) -> Matrix:
    """Return L such that the eigenvalues of ``A - L C`` are ``poles`` (by duality)."""
    A = as_matrix(A, 'A', (None, None))
    C = as_matrix(C, 'C', (None, A.shape[0]))
    require_observable(A, C, 'observer_poles')
    return np.asarray(place(A.T, C.T, poles, name='observer_poles').T)


def continuous_poles(discrete_poles: ArrayLike, dt: float) -> np.ndarray:
    """Map discrete poles z at period dt (s) to continuous poles s = ln(z) / dt."""
    z = np.atleast_1d(np.asarray(discrete_poles, dtype=np.complex128))
    if np.any(np.abs(z) >= 1) or np.any(np.abs(z) == 0):
        msg = f'discrete observer poles must satisfy 0 < |z| < 1; found {z.tolist()}'
        raise ModelError(msg)
    s = np.log(z) / dt
    return np.where(np.abs(s.imag) < 1e-12, s.real, s)


def white_acceleration_noise(q: float, n_states: int = POSITION_VELOCITY.n) -> Matrix:
    """Continuous process-noise intensity Q for white noise of intensity q on the last state.

    ``Q = diag(0, ..., 0, q)``: for the joint's [q, qdot] the noise drives the velocity,
    white acceleration in (rad/s^2)^2 s. A real joint's unmodeled friction and load torque
    enter here.
    """
    if not np.isfinite(q) or q < 0:
        msg = f'process noise q must be finite and >= 0 ((rad/s^2)^2 s); found {q!r}'
        raise ModelError(msg)
    Q = np.zeros((n_states, n_states))
    Q[-1, -1] = q
    return Q


@dataclass(frozen=True)
class KalmanDesign:
    """Steady-state Kalman filter of a discrete model.

    Attributes:
        gain: filter gain G in ``x = x_pred + G (y - C x_pred)``, (n, p).
        P_pred: steady-state predicted covariance P- (the DARE solution), (n, n).
        P: steady-state filtered covariance ``(I - G C) P-``, (n, n), in rad^2, (rad/s)^2.

    """

    gain: Matrix
    P_pred: Matrix
    P: Matrix


#: the designs solved, by their (Ad, C, Qd, R) bit for bit: at most this many kept
DESIGNS_KEPT = 256
_designs: dict[bytes, KalmanDesign] = {}


def steady_state_kalman(dmodel: DiscreteModel, Qd: ArrayLike, R: ArrayLike) -> KalmanDesign:
    """Solve the DARE for the predicted covariance and return the steady-state filter.

    ``P- = Ad P- Ad' - Ad P- C' (C P- C' + R)^-1 C P- Ad' + Qd``, ``G = P- C' (C P- C' + R)^-1``.

    A design is a function of the floats of Ad, C, Qd and R alone: one solved already (the
    last DESIGNS_KEPT of them, in this process) is returned again, as copies, without its
    DARE (the identification's predicted std, the replay's filter and the fleet's analysis
    of one bag solve the same one; a fleet with one config, every bag's). One that fails
    is solved, and refused, each time.
    """
    n, p = dmodel.Ad.shape[0], dmodel.C.shape[0]
    Qd = as_matrix(Qd, 'Qd', (n, n))
    R = as_matrix(R, 'R', (p, p))
    Ad, C = np.asarray(dmodel.Ad, dtype=np.float64), np.asarray(dmodel.C, dtype=np.float64)
    key = b''.join((np.array([n, p], dtype=np.int64).tobytes(), Ad.tobytes(), C.tobytes(),
                    np.asarray(Qd, dtype=np.float64).tobytes(),
                    np.asarray(R, dtype=np.float64).tobytes()))
    known = _designs.get(key)
    if known is None:
        known = _solve_design(dmodel, Qd, R)
        if len(_designs) >= DESIGNS_KEPT:
            _designs.pop(next(iter(_designs)), None)  # the oldest
        _designs[key] = known
    return KalmanDesign(gain=known.gain.copy(), P_pred=known.P_pred.copy(), P=known.P.copy())


def _solve_design(dmodel: DiscreteModel, Qd: Matrix, R: Matrix) -> KalmanDesign:
    """:func:`steady_state_kalman`'s solution (Qd and R checked matrices)."""
    n = dmodel.Ad.shape[0]
    if np.any(np.linalg.eigvalsh(R) <= 0):
        msg = f'R must be positive definite (rad^2); found {R.tolist()}'
        raise ModelError(msg)
    require_observable(dmodel.Ad, dmodel.C, 'kalman')
    Ad, C = exact.mat(dmodel.Ad), exact.mat(dmodel.C)
    Ct = exact.transpose(C)
    try:  # scipy's control form: a = Ad', b = C'
        P_pred = exact.dare(exact.transpose(Ad), Ct, exact.mat(Qd), exact.mat(R))
        S = exact.add(exact.matmul(C, exact.matmul(P_pred, Ct)), exact.mat(R))  # C P- C' + R
        # G = P- C' S^-1, as G' = S'^-1 (P- C')'
        G = exact.transpose(exact.solve(exact.transpose(S),
                                        exact.transpose(exact.matmul(P_pred, Ct))))
    except ModelError as exc:
        msg = f'kalman: the Riccati equation has no stabilizing solution: {exc}'
        raise ModelError(msg) from None
    I_GC = exact.sub(exact.eye(n), exact.matmul(G, C))
    F = exact.matmul(I_GC, Ad)  # decides only: its spectral radius (numpy's)
    finite = exact.finite(F) and exact.finite(P_pred)
    radius = float(np.max(np.abs(np.linalg.eigvals(exact.array(F))))) if finite else math.nan
    if not (finite and radius < 1.0):
        msg = (f'kalman: the Riccati solution at dt = {dmodel.dt:g} s is not stabilizing '
               f'(error spectral radius {radius:.6g}); the model is too stiff for this dt')
        raise ModelError(msg)
    P = exact.add(exact.matmul(exact.matmul(I_GC, P_pred), exact.transpose(I_GC)),
                  exact.matmul(exact.matmul(G, exact.mat(R)), exact.transpose(G)))  # Joseph
    return KalmanDesign(gain=exact.array(G), P_pred=exact.array(P_pred),
                        P=exact.array(exact.symmetric(P)))


def lqr(A: ArrayLike, B: ArrayLike, Q: ArrayLike, R: ArrayLike) -> Matrix:
    """Continuous LQR gain ``K = R^-1 B' P`` with P from the continuous ARE."""
    A = as_matrix(A, 'A', (None, None))
    n = A.shape[0]
    B = as_matrix(B, 'B', (n, None))
    Q = as_matrix(Q, 'lqr Q', (n, n))
    R = as_matrix(R, 'lqr R', (B.shape[1], B.shape[1]))
    try:
        P = scipy.linalg.solve_continuous_are(A, B, Q, R)
    except (ValueError, np.linalg.LinAlgError) as exc:
        msg = f'lqr: the Riccati equation has no stabilizing solution: {exc}'
        raise ModelError(msg) from None
    return np.asarray(np.linalg.solve(R, B.T @ P))


def place_each(models: Sequence[LinearModel], poles: Sequence[float], *, observer: bool
               ) -> Matrix:
    """Gains (N, n) placing the same real ``poles`` (1/s, < 0) for each joint's model.

    ``observer=True``: L with eig(A - L C) = poles, one column per joint as a row;
    otherwise K with eig(A - B K) = poles.

    Raises:
        ModelError: not one pole per state, a pole >= 0, or a placement that fails.

    """
    n = models[0].n_states
    if len(poles) != n:
        msg = f'give the {n} poles of the joint'
        raise ModelError(msg)
    if any(p >= 0 for p in poles):
        msg = 'poles must be < 0 for a stable loop'
        raise ModelError(msg)
    if observer:
        return np.stack([observer_gain(m.A, m.C, poles)[:, 0] for m in models])
    return np.stack([place(m.A, m.B, poles)[0] for m in models])
