"""The fixed-order arithmetic (joint_observer.core.exact) against scipy and python-control.

The package computes the estimate path's floats without BLAS, LAPACK or libm
(:mod:`joint_observer.core.exact`), so that a bag replays bit for bit on any machine; scipy
(and python-control, where installed) stay the reference: the DARE, the matrix exponential,
Van Loan's Qd and the pole placement agree with theirs to 1e-12, normwise relative
(``max |ours - theirs| <= 1e-12 max |theirs|``), on random systems.

The random systems (hypothesis, derandomized: the same draws every run) are sane ones, as a
joint's are: n = 1 to 3 states, A with eigenvalues of real part in [-20, 0.5] 1/s at dt of
0.2 to 20 ms (so |A dt| is at most a few tenths, and e^(A dt) is well conditioned), built
as ``V diag V^-1`` with V of condition number below 10; the measurement C a random row
with (A, C) observable (the observability matrix's condition number below 1e4); Q positive
semi-definite and R > 0 within four decades of each other. Poles to place are real or
conjugate pairs, distinct by at least 0.5 1/s, in [-30, -1] 1/s.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import scipy.linalg
import scipy.signal
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from joint_observer.core import exact
from joint_observer.core.errors import ModelError
from joint_observer.core.linear.design import place, steady_state_kalman
from joint_observer.core.linear.system import DiscreteModel, discretize, discretize_process_noise
from joint_observer.core.models.damped_joint import joint_model

RTOL = 1e-12
SETTINGS = settings(max_examples=150, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow])


def close(ours: np.ndarray, theirs: np.ndarray, rtol: float = RTOL) -> bool:
    ours, theirs = np.asarray(ours), np.asarray(theirs)
    return bool(np.max(np.abs(ours - theirs)) <= rtol * np.max(np.abs(theirs)))


@st.composite
def systems(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """(A, B, C, dt): a stable or mildly unstable, observable, controllable system."""
    n = draw(st.integers(1, 3))
    seed = draw(st.integers(0, 2 ** 32 - 1))
    rng = np.random.default_rng(seed)
    dt = draw(st.sampled_from([2e-4, 1e-3, 2e-3, 5e-3, 2e-2]))
    while True:
        V = rng.standard_normal((n, n))
        if np.linalg.cond(V) < 10:
            break
    eig = rng.uniform(-20.0, 0.5, n)
    A = V @ np.diag(eig) @ np.linalg.inv(V)
    B = rng.standard_normal((n, 1))
    C = rng.standard_normal((1, n))
    obs = np.vstack([C @ np.linalg.matrix_power(A, k) for k in range(n)])
    Ctrb = np.hstack([np.linalg.matrix_power(A, k) @ B for k in range(n)])
    if np.linalg.cond(obs) > 1e4 or np.linalg.cond(Ctrb) > 1e4:
        C = np.eye(1, n)
        B = np.eye(n, 1, -(n - 1))
        A = np.diag(eig) + np.diag(np.ones(n - 1), 1)  # a chain: observable, controllable
    return A, B, C, dt


@st.composite
def noises(draw: st.DrawFn, n: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(draw(st.integers(0, 2 ** 32 - 1)))
    M = rng.standard_normal((n, n))
    Q = M @ M.T * 10.0 ** draw(st.floats(-2, 2))
    return Q, np.array([[10.0 ** draw(st.floats(-2, 2))]])


# -- elementary -----------------------------------------------------------------------------
def test_matmul_sums_in_the_written_order():
    a, b = [[1.0, 1e-16, -1.0]], [[1.0], [1.0], [1.0]]
    # ((1 + 1e-16) - 1) = 0 in that order; numpy's order is not specified
    assert exact.matmul(a, b) == [[0.0]]
    assert exact.matmul([[1.0, -1.0, 1e-16]], b) == [[1e-16]]


def test_solve_gives_the_inverse_and_refuses_a_singular_matrix():
    rng = np.random.default_rng(1)
    for n in range(1, 6):
        a = rng.standard_normal((n, n)) + n * np.eye(n)
        b = rng.standard_normal((n, 2))
        assert close(exact.array(exact.solve(exact.mat(a), exact.mat(b))), np.linalg.solve(a, b))
    with pytest.raises(ModelError, match='singular'):
        exact.solve([[1.0, 2.0], [2.0, 4.0]], [[1.0], [1.0]])


# -- expm, zoh, Van Loan ----------------------------------------------------------------------
@SETTINGS
@given(systems())
def test_zoh_agrees_with_scipy_expm(system):
    A, B, _, dt = system
    n = A.shape[0]
    block = np.zeros((n + 1, n + 1))
    block[:n, :n], block[:n, n:] = A, B
    E = scipy.linalg.expm(block * dt)
    Ad, Bd = exact.zoh(exact.mat(A), exact.mat(B), dt)
    assert close(exact.array(Ad), E[:n, :n])
    assert close(exact.array(Bd), E[:n, n:])


@SETTINGS
@given(st.integers(1, 6), st.integers(0, 2 ** 32 - 1), st.floats(-3.0, 3.0))
def test_expm_agrees_with_scipy_on_matrices_of_any_norm(n, seed, log_norm):
    """Scaling and squaring over norms of 1e-3 to 1e3 (|eigenvalues| within the norm)."""
    rng = np.random.default_rng(seed)
    M = rng.standard_normal((n, n))
    M = M / np.linalg.norm(M, 1) * 10.0 ** log_norm
    M = M - np.max(np.linalg.eigvals(M).real) * np.eye(n)  # stable: e^M does not overflow
    assert close(exact.array(exact.expm(exact.mat(M))), scipy.linalg.expm(M), 1e-11
                 if 10.0 ** log_norm > 100 else RTOL)


@SETTINGS
@given(systems(), st.data())
def test_van_loan_agrees_with_scipy(system, data):
    A, _, _, dt = system
    n = A.shape[0]
    Q, _ = data.draw(noises(n))
    block = np.zeros((2 * n, 2 * n))
    block[:n, :n], block[:n, n:], block[n:, n:] = -A, Q, A.T
    E = scipy.linalg.expm(block * dt)
    Phi = E[n:, n:].T
    Qd = discretize_process_noise(A, Q, dt)
    assert close(Qd, Phi @ E[:n, n:])


def test_van_loan_of_a_stiff_joint_at_a_long_dt_is_finite():
    """The halvings: damping 566 1/s at 0.67 s, where the plain block overflows."""
    A = joint_model(566.0, 1.0).A
    Qd = discretize_process_noise(A, np.diag([0.0, 1.0]), 0.67)
    # the velocity's stationary variance q / (2 d) is reached
    assert Qd[1, 1] == pytest.approx(1.0 / (2 * 566.0), rel=1e-12)


# -- the DARE ---------------------------------------------------------------------------------
def residual(Ad: np.ndarray, C: np.ndarray, Qd: np.ndarray, R: np.ndarray,
             X: np.ndarray) -> float:
    """The DARE's residual relative to max |X|."""
    gain = Ad @ X @ C.T @ np.linalg.inv(C @ X @ C.T + R)
    return float(np.abs(Ad @ X @ Ad.T - gain @ C @ X @ Ad.T + Qd - X).max() / np.abs(X).max())


@settings(SETTINGS, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(systems(), st.data())
def test_dare_agrees_with_scipy_solve_discrete_are(system, data):
    """To 1e-12 where the DARE is well conditioned; a residual no worse than scipy's anywhere.

    Well conditioned: the filter's error dynamics have a spectral radius <= 0.995 and the
    discrete observability matrix a condition number <= 1e4. Nearer the unit circle the
    solution's sensitivity grows as 1 / (1 - radius^2): there the two differ by scipy's
    error (its residual is 10 to 300 times the doubling's on such systems).
    """
    A, _, C, dt = system
    n = A.shape[0]
    Q, R = data.draw(noises(n))
    Ad = scipy.linalg.expm(A * dt)
    Qd = Q * dt + 1e-12 * np.eye(n)  # positive definite: the DARE has a stabilizing solution
    theirs = scipy.linalg.solve_discrete_are(Ad.T, C.T, Qd, R)
    design = steady_state_kalman(DiscreteModel(Ad, np.zeros((n, 1)), C, dt), Qd, R)
    S = C @ theirs @ C.T + R
    F = Ad - Ad @ theirs @ C.T / S @ C
    radius = float(np.max(np.abs(np.linalg.eigvals(F))))
    # the floor: the residual's own rounding (a dozen products and sums of magnitude |X|),
    # grown by the solution's sensitivity 1 / (1 - radius^2) near the unit circle (fast
    # filters at a short dt: radius 0.9997 at dt 0.2 ms, where the doubling's residual is
    # 1.3e-13 of |X| and scipy's 3e-14 or 8e-15, as its LAPACK takes it)
    floor = 64 * np.finfo(np.float64).eps / max(1.0 - radius ** 2, 1e-3)
    assert residual(Ad, C, Qd, R, design.P_pred) <= max(2 * residual(Ad, C, Qd, R, theirs),
                                                        floor)
    obs = np.vstack([C @ np.linalg.matrix_power(Ad, k) for k in range(n)])
    assume(radius <= 0.995 and np.linalg.cond(obs) <= 1e4)
    assert close(design.P_pred, theirs)
    # G = P- C' / S: normwise, relative to |P-| |C| / S (the product may cancel)
    gain = theirs @ C.T / S
    assert np.max(np.abs(design.gain - gain)) <= RTOL * (
        np.abs(theirs).max() * np.abs(C).max() * n / S[0, 0])


def test_dare_near_the_unit_circle_has_the_residual_of_its_sensitivity():
    """CI's example: a fast filter at 0.2 ms (error radius 0.9997): within the floor above.

    The doubling's residual is 1.3e-13 of |X| there, scipy's 0.8 to 3e-14 as its LAPACK
    takes it: the floor grows with the sensitivity 1 / (1 - radius^2), 1517 here.
    """
    A = np.array([[-1.56356912, -0.34639198], [-1.40104471, -3.05290165]])
    C, dt = np.array([[-0.70373524, -1.26542147]]), 2e-4
    Q = np.array([[79.44848075, -95.65037953], [-95.65037953, 180.74074316]])
    R = np.array([[0.01]])
    Ad = scipy.linalg.expm(A * dt)
    Qd = Q * dt + 1e-12 * np.eye(2)
    theirs = scipy.linalg.solve_discrete_are(Ad.T, C.T, Qd, R)
    ours = steady_state_kalman(DiscreteModel(Ad, np.zeros((2, 1)), C, dt), Qd, R).P_pred
    F = Ad - Ad @ theirs @ C.T / (C @ theirs @ C.T + R) @ C
    radius = float(np.max(np.abs(np.linalg.eigvals(F))))
    assert 0.999 < radius < 1.0
    floor = 64 * np.finfo(np.float64).eps / (1.0 - radius ** 2)
    assert residual(Ad, C, Qd, R, ours) <= floor
    assert close(ours, theirs, rtol=1e-8)  # the two agree to their sensitivity


def test_dare_agrees_with_python_control():
    control = pytest.importorskip('control')
    rng = np.random.default_rng(7)
    for _ in range(20):
        joint = joint_model(rng.uniform(0.0, 20.0), 1.0)
        d = discretize(joint, float(rng.choice([1e-3, 2e-3, 1e-2])))
        Qd = discretize_process_noise(joint.A, np.diag([0.0, 10.0 ** rng.uniform(-2, 3)]), d.dt)
        R = np.array([[10.0 ** rng.uniform(-8, -2)]])
        X, _, _ = control.dare(d.Ad.T, d.C.T, Qd, R)
        assert close(steady_state_kalman(d, Qd, R).P_pred, X)


def test_dare_of_the_lesson_joint_is_the_fixed_point():
    joint = joint_model(0.5, 1.0)
    d = discretize(joint, 1e-3)
    Qd = discretize_process_noise(joint.A, np.diag([0.0, 1.0]), 1e-3)
    R = np.array([[1e-4]])
    P = steady_state_kalman(d, Qd, R).P_pred
    Ad, C = d.Ad, d.C
    right = Ad @ P @ Ad.T - Ad @ P @ C.T @ np.linalg.inv(C @ P @ C.T + R) @ C @ P @ Ad.T + Qd
    assert close(P, right, 1e-11)


# -- pole placement ---------------------------------------------------------------------------
@st.composite
def poles(draw: st.DrawFn, n: int) -> list[complex]:
    out: list[complex] = []
    while len(out) < n:
        re = draw(st.floats(-30.0, -1.0))
        if n - len(out) >= 2 and draw(st.booleans()):
            im = draw(st.floats(0.5, 20.0))
            out += [complex(re, im), complex(re, -im)]
        else:
            out.append(complex(re, 0.0))
    reals = sorted(p.real for p in out if p.imag == 0)
    if any(b - a < 0.5 for a, b in itertools.pairwise(reals)):
        out = [complex(-1.0 - 1.5 * k, 0.0) for k in range(n)]
    return out


@SETTINGS
@given(systems(), st.data())
def test_placement_agrees_with_scipy_place_poles(system, data):
    A, B, _, _ = system
    n = A.shape[0]
    p = data.draw(poles(n))
    theirs = scipy.signal.place_poles(A, B, p).gain_matrix
    ours = place(A, B, p)
    assert close(ours, theirs, 1e-10 if np.linalg.cond(np.hstack(
        [np.linalg.matrix_power(A, k) @ B for k in range(n)])) > 100 else RTOL)
    # the closed loop's characteristic polynomial is the poles'
    assert close(np.poly(A - B @ ours), np.real(np.poly(p)), 1e-9)


def test_placement_agrees_with_python_control_acker():
    control = pytest.importorskip('control')
    A, B = joint_model(0.5, 1.0).A, joint_model(0.5, 1.0).B
    for p in ([-6.0, -8.0], [-10.0, -12.0], [-3.0, -3.0], [-2 + 1j, -2 - 1j]):
        assert close(place(A, B, p), np.asarray(control.acker(A, B, p)))


def test_charpoly_and_poly_from_roots_agree_with_numpy_poly():
    rng = np.random.default_rng(3)
    for n in (1, 2, 3, 4):
        M = rng.standard_normal((n, n))
        assert close(np.array(exact.charpoly(exact.mat(M))), np.poly(M), 1e-13)
    roots = [-1.0 + 0j, -2.0 + 3.0j, -2.0 - 3.0j, -0.5 + 0j]
    assert close(np.array(exact.poly_from_roots(roots)), np.real(np.poly(roots)), 1e-15)


# -- sine and cosine --------------------------------------------------------------------------
@settings(max_examples=3000, deadline=None, derandomize=True)
@given(st.floats(-1e5, 1e5))
def test_sin_and_cos_are_within_two_ulp_of_libm(x):
    """|error| <= 2 ulp(1) = 4.4e-16 absolute against glibc's (itself within 1 ulp)."""
    assert abs(exact.sin(x) - math.sin(x)) <= 2 * math.ulp(1.0)
    assert abs(exact.cos(x) - math.cos(x)) <= 2 * math.ulp(1.0)
    assert exact.sincos(x) == (exact.sin(x), exact.cos(x))


def test_sin_is_relative_accurate_near_zero_and_refuses_a_huge_angle():
    for x in (1e-300, 1e-10, 1e-5, 0.1, 0.7):
        assert abs(exact.sin(x) - math.sin(x)) <= 2 * math.ulp(math.sin(x))
    assert exact.sin(0.0) == 0.0
    assert exact.cos(0.0) == 1.0
    with pytest.raises(ModelError, match=r'sin/cos: \|x\| must be <'):
        exact.sin(1e7)
