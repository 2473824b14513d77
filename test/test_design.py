"""joint_observer.core.linear.design against each design's defining property and closed forms.

Pole placement puts eig(A - B K) and eig(A - L C) where asked (distinct, repeated through
Ackermann's formula, complex pairs); the steady-state Kalman design solves its DARE; the LQR
gain solves the CARE and stabilizes.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from joint_observer.core.errors import ModelError
from joint_observer.core.linear.design import (
    ackermann,
    continuous_poles,
    lqr,
    observer_gain,
    place,
    steady_state_kalman,
    white_acceleration_noise,
)
from joint_observer.core.linear.system import (
    DiscreteModel,
    LinearModel,
    discretize,
    discretize_process_noise,
    spectral_radius,
)
from joint_observer.core.models.damped_joint import joint_model

POLE_SETS = {
    'distinct': [-1.0, -2.0],
    'far_apart': [-0.5, -40.0],
    'repeated': [-3.0, -3.0],
    'complex_pair': [-2.0 + 1.5j, -2.0 - 1.5j],
    'lesson_observer': list(np.roots([1.0, 5.5, 8.5])),  # eig(A - L C), L = [5, 6]
}


def _sorted(values):
    return np.sort_complex(np.asarray(values, dtype=complex))


# -- state feedback ---------------------------------------------------------------------------
@pytest.mark.parametrize('poles', POLE_SETS.values(), ids=POLE_SETS.keys())
@pytest.mark.parametrize(('damping', 'gain'), [(0.5, 1.0), (0.0, 2.0), (3.0, -0.5)])
def test_place_joint_gain_matches_closed_form(damping, gain, poles):
    # det(sI - (A - B K)) = s^2 + (d + b k2) s + b k1 = (s - p1)(s - p2)
    p1, p2 = poles
    k1 = np.real(p1 * p2) / gain
    k2 = (np.real(-(p1 + p2)) - damping) / gain
    model = joint_model(damping, gain)
    K = place(model.A, model.B, poles)
    assert K.shape == (1, 2)
    np.testing.assert_allclose(K, [[k1, k2]], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(np.poly(model.A - model.B @ K), np.real(np.poly(poles)), atol=1e-9)


def test_lesson_gain_places_the_lesson_feedback_poles():
    model = joint_model(0.5, 1.0)
    K = place(model.A, model.B, np.roots([1.0, 2.5, 3.0]))  # eig(A - B K), K = [3 2]
    np.testing.assert_allclose(K, [[3.0, 2.0]], rtol=1e-12)


@pytest.mark.parametrize('poles', [[-1.0, -1.0, -1.0], [-2.0, -2.0, -5.0],
                                   [-1.0 + 1j, -1.0 - 1j, -1.0]])
def test_place_three_states_puts_the_characteristic_polynomial(poles):
    rng = np.random.default_rng(7)
    A, B = rng.normal(size=(3, 3)), rng.normal(size=(3, 1))
    K = place(A, B, poles)
    # repeated eigenvalues are ill-conditioned; their polynomial is not
    np.testing.assert_allclose(np.poly(A - B @ K), np.real(np.poly(poles)), atol=1e-9)


def test_ackermann_takes_polynomial_coefficients():
    A = joint_model(0.5, 1.0).A
    B = np.array([[0.0], [1.0]])
    K = ackermann(A, B, [1.0, 4.0, 4.0])  # (s + 2)^2
    np.testing.assert_allclose(K, [[4.0, 3.5]], rtol=1e-12)


def test_place_with_two_inputs_uses_both():
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, -2.0, 0.5]])
    B = np.array([[0.0, 1.0], [1.0, 0.0], [0.0, 1.0]])
    poles = [-1.0, -2.0, -3.0]
    K = place(A, B, poles)
    assert K.shape == (2, 3)
    np.testing.assert_allclose(_sorted(np.linalg.eigvals(A - B @ K)), _sorted(poles), atol=1e-9)


@pytest.mark.parametrize(('A', 'B', 'poles', 'match'), [
    ([[0.0, 1.0], [0.0, -0.5]], [[0.0], [1.0]], [-1.0, -2.0, -3.0],
     r'poles: expected 2 poles but found 3'),
    ([[0.0, 1.0], [0.0, -0.5]], [[0.0], [1.0]], [-1.0],
     r'poles: expected 2 poles but found 1'),
    ([[0.0, 1.0], [0.0, -0.5]], [[0.0], [1.0]], [-1.0, np.nan],
     r'poles: poles must be finite'),
    ([[0.0, 1.0], [0.0, -0.5]], [[0.0], [1.0]], [-1.0, -np.inf],
     r'poles: poles must be finite'),
    ([[0.0, 1.0], [0.0, -0.5]], [[0.0], [1.0]], [-1.0 + 1j, -2.0],
     r'poles: complex pole \(-1\+1j\) has no conjugate'),
    ([[0.0, 1.0], [0.0, -0.5]], [[1.0], [0.0]], [-1.0, -2.0],
     r'poles: cannot place poles, \(A, B\) is not controllable'),
    ([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, -2.0, 0.5]], np.eye(3)[:, :2], [-1.0] * 3,
     r'poles: pole placement failed .*repeated more than rank\(B\) times'),
])
def test_place_refuses_bad_poles(A, B, poles, match):
    with pytest.raises(ModelError, match=match):
        place(A, B, poles)


# -- observer gain ---------------------------------------------------------------------------
@pytest.mark.parametrize('poles', POLE_SETS.values(), ids=POLE_SETS.keys())
@pytest.mark.parametrize('damping', [0.0, 0.5, 3.0])
def test_observer_gain_joint_matches_closed_form(damping, poles):
    # det(sI - (A - L C)) = s^2 + (l1 + d) s + (l1 d + l2)
    p1, p2 = poles
    l1 = np.real(-(p1 + p2)) - damping
    l2 = np.real(p1 * p2) - l1 * damping
    model = joint_model(damping, 1.0)
    L = observer_gain(model.A, model.C, poles)
    assert L.shape == (2, 1)
    np.testing.assert_allclose(L, [[l1], [l2]], rtol=1e-9, atol=1e-12)
    eig = np.linalg.eigvals(model.A - L @ model.C)
    if len(set(np.round(poles, 9))) == 2:
        np.testing.assert_allclose(_sorted(eig), _sorted(poles), atol=1e-9)


def test_lesson_observer_poles_give_the_lesson_gain():
    model = joint_model(0.5, 1.0)
    L = observer_gain(model.A, model.C, POLE_SETS['lesson_observer'])
    np.testing.assert_allclose(L, [[5.0], [6.0]], rtol=1e-12)


def test_observer_gain_refuses_an_unobservable_sensor():
    model = joint_model(0.5, 1.0)
    with pytest.raises(ModelError,
                       match=r'observer_poles: \(A, C\) is not observable.*\[1\.0, 0\.0\]'):
        observer_gain(model.A, [[0.0, 1.0]], [-1.0, -2.0])


def test_observer_gain_refuses_a_bad_pole_count_by_name():
    model = joint_model(0.5, 1.0)
    with pytest.raises(ModelError, match='observer_poles: expected 2 poles but found 3'):
        observer_gain(model.A, model.C, [-1.0, -2.0, -3.0])


@pytest.mark.parametrize('dt', [1e-3, 0.02])
@pytest.mark.parametrize('poles', [[-5.0, -8.0], [-3.0 + 2.0j, -3.0 - 2.0j], [-4.0, -4.0]])
def test_continuous_poles_inverts_the_exponential_map(poles, dt):
    z = np.exp(np.asarray(poles, dtype=complex) * dt)
    np.testing.assert_allclose(_sorted(continuous_poles(z, dt)), _sorted(poles), rtol=1e-10)


@pytest.mark.parametrize('z', [[0.5, 1.0], [0.5, -1.2], [0.0, 0.5], [0.9j + 0.5, 0.5 - 0.9j]])
def test_continuous_poles_refuses_discrete_poles_outside_the_open_disc(z):
    with pytest.raises(ModelError, match=r'discrete observer poles must satisfy 0 < \|z\| < 1'):
        continuous_poles(z, 1e-3)


def test_continuous_poles_keeps_a_slow_oscillation_and_maps_a_negative_real_z():
    poles = np.array([-5.0 + 0.5j, -5.0 - 0.5j])  # an imaginary part below 1 rad/s stays
    np.testing.assert_allclose(continuous_poles(np.exp(poles * 1e-3), 1e-3), poles, rtol=1e-9)
    # z = -0.5 (a real list) is 0.5 exp(i pi): s = ln 0.5 + i pi at dt = 1 s
    np.testing.assert_allclose(continuous_poles([-0.5], 1.0), [np.log(0.5) + 1j * np.pi],
                               rtol=1e-15)


# -- process noise intensity ------------------------------------------------------------------
@pytest.mark.parametrize(('q', 'n'), [(0.0, 2), (2.5, 2), (7.0, 3)])
def test_white_acceleration_noise_drives_the_last_state(q, n):
    Q = white_acceleration_noise(q, n)
    expected = np.zeros((n, n))
    expected[-1, -1] = q
    np.testing.assert_array_equal(Q, expected)


@pytest.mark.parametrize('q', [-1.0, np.nan, np.inf])
def test_white_acceleration_noise_refuses_bad_intensity(q):
    with pytest.raises(ModelError, match=r'process noise q must be finite and >= 0'):
        white_acceleration_noise(q)


# -- steady-state Kalman ---------------------------------------------------------------------
KALMAN_CASES = [
    # (damping, q (rad/s^2)^2 s, sigma rad, dt s)
    (0.5, 1.0, 0.01, 1e-3),
    (0.0, 100.0, 0.001, 1e-3),
    (2.0, 1e4, 0.05, 1e-2),
    (0.5, 1e-2, 0.01, 1e-4),
]


def _kalman_problem(damping, q, sigma, dt):
    model = joint_model(damping, 1.0)
    d = discretize(model, dt)
    Qd = discretize_process_noise(model.A, white_acceleration_noise(q), dt)
    return d, Qd, np.array([[sigma ** 2]])


@pytest.mark.parametrize(('damping', 'q', 'sigma', 'dt'), KALMAN_CASES)
def test_steady_state_kalman_solves_its_dare(damping, q, sigma, dt):
    d, Qd, R = _kalman_problem(damping, q, sigma, dt)
    design = steady_state_kalman(d, Qd, R)
    P, Ad, C = design.P_pred, d.Ad, d.C
    # P- = Ad P- Ad' - Ad P- C' (C P- C' + R)^-1 C P- Ad' + Qd
    rhs = Ad @ P @ Ad.T - Ad @ P @ C.T @ np.linalg.inv(C @ P @ C.T + R) @ C @ P @ Ad.T + Qd
    assert np.max(np.abs(rhs - P)) <= 1e-12 * np.max(np.abs(P))
    np.testing.assert_allclose(P, P.T, rtol=1e-12)
    assert np.all(np.linalg.eigvalsh(P) > 0)


@pytest.mark.parametrize(('damping', 'q', 'sigma', 'dt'), KALMAN_CASES)
def test_steady_state_kalman_gain_and_filtered_covariance(damping, q, sigma, dt):
    d, Qd, R = _kalman_problem(damping, q, sigma, dt)
    design = steady_state_kalman(d, Qd, R)
    P_pred, C = design.P_pred, d.C
    S = C @ P_pred @ C.T + R
    G = P_pred @ C.T / S[0, 0]  # G = P- C' S^-1
    np.testing.assert_allclose(design.gain, G, rtol=1e-12)
    # P = (I - G C) P- = P- - G S G'
    np.testing.assert_allclose(design.P, (np.eye(2) - G @ C) @ P_pred, rtol=1e-8,
                               atol=1e-12 * np.max(np.abs(P_pred)))
    np.testing.assert_allclose(design.P, P_pred - G @ S @ G.T, rtol=1e-8,
                               atol=1e-12 * np.max(np.abs(P_pred)))
    # the filtered position variance is below the encoder's: the filter averages
    assert 0 < design.P[0, 0] < sigma ** 2
    # and the filter's error recursion e = (I - G C) Ad e + ... is stable
    assert spectral_radius((np.eye(2) - G @ C) @ d.Ad) < 1


def test_steady_state_kalman_is_a_fixed_point_of_the_covariance_recursion():
    d, Qd, R = _kalman_problem(0.5, 1.0, 0.01, 1e-3)
    design = steady_state_kalman(d, Qd, R)
    P_pred = d.Ad @ design.P @ d.Ad.T + Qd  # predict from the filtered steady state
    np.testing.assert_allclose(P_pred, design.P_pred, rtol=1e-9)


@pytest.mark.parametrize(('Qd', 'R', 'match'), [
    (np.zeros((3, 3)), [[1e-4]],
     r'Incompatible dimensions of Qd; expected \(2, 2\) but found \(3, 3\)'),
    (np.zeros((2, 2)), [[1e-4, 0.0]],
     r'Incompatible dimensions of R; expected \(1, 1\) but found \(1, 2\)'),
    (np.zeros((2, 2)), [[0.0]], r'R must be positive definite \(rad\^2\); found \[\[0\.0\]\]'),
    (np.zeros((2, 2)), [[-1e-4]], 'R must be positive definite'),
    (np.full((2, 2), np.nan), [[1e-4]], 'Qd must be finite'),
])
def test_steady_state_kalman_refuses_bad_noise(Qd, R, match):
    d = discretize(joint_model(0.5, 1.0), 1e-3)
    with pytest.raises(ModelError, match=match):
        steady_state_kalman(d, Qd, R)


@pytest.mark.parametrize(('damping', 'R', 'match'), [
    # a free mass without process noise: P = 0 solves the DARE, its error dynamics are Ad
    (0.0, 1e-4, r'at dt = 0\.001 s is not stabilizing \(error spectral radius 1\); the model'),
    (0.5, 1e-4, r'is not stabilizing \(error spectral radius 1\)'),  # Ad's eigenvalue 1
    (0.5, 3e-318, r'is not stabilizing \(error spectral radius nan\)'),  # a denormal R: NaN
])
def test_steady_state_kalman_refuses_a_riccati_solution_that_does_not_stabilize(damping, R,
                                                                                match):
    d = discretize(joint_model(damping, 1.0), 1e-3)
    with np.errstate(all='ignore'), pytest.raises(ModelError, match=match):
        steady_state_kalman(d, np.zeros((2, 2)), [[R]])


def test_steady_state_kalman_turns_a_riccati_failure_into_a_model_error():
    d = discretize(joint_model(0.5, 1.0), 1e-3)
    # an indefinite Qd: the doubling iteration (core/exact.py) does not settle
    with pytest.raises(ModelError, match='kalman: the Riccati equation has no stabilizing '
                       'solution: the doubling iteration did not converge'):
        steady_state_kalman(d, np.diag([0.0, -1.0]), [[1e-4]])


def test_steady_state_kalman_refuses_an_unobservable_model():
    d = DiscreteModel(np.eye(2), np.zeros((2, 1)), np.array([[0.0, 1.0]]), 1e-3)
    with pytest.raises(ModelError, match=r'kalman: \(A, C\) is not observable'):
        steady_state_kalman(d, np.eye(2), [[1e-4]])


# -- LQR ------------------------------------------------------------------------------------
@pytest.mark.parametrize(('q1', 'q2'), [(1.0, 0.0), (4.0, 3.0), (100.0, 1.0)])
def test_lqr_double_integrator_closed_form(q1, q2):
    # x'' = u, J = int q1 q^2 + q2 q'^2 + u^2:  K = [sqrt(q1), sqrt(q2 + 2 sqrt(q1))]
    K = lqr([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]], np.diag([q1, q2]), [[1.0]])
    np.testing.assert_allclose(K, [[np.sqrt(q1), np.sqrt(q2 + 2 * np.sqrt(q1))]], rtol=1e-10)


@pytest.mark.parametrize('seed', range(5))
def test_lqr_gain_stabilizes_and_solves_the_care(seed):
    rng = np.random.default_rng(seed)
    n, m = 3, 2
    A, B = rng.normal(size=(n, n)), rng.normal(size=(n, m))
    G = rng.normal(size=(n, n))
    Q, R = G @ G.T + 0.1 * np.eye(n), np.diag(rng.uniform(0.5, 2.0, size=m))
    K = lqr(A, B, Q, R)
    assert K.shape == (m, n)
    assert np.all(np.linalg.eigvals(A - B @ K).real < 0)
    # the cost of the loop with this K: (A - B K)' P + P (A - B K) + Q + K' R K = 0 ...
    F = A - B @ K
    P = scipy.linalg.solve_continuous_lyapunov(F.T, -(Q + K.T @ R @ K))
    # ... is the CARE's solution and K = R^-1 B' P is its optimal gain
    np.testing.assert_allclose(K, np.linalg.solve(R, B.T @ P), rtol=1e-8, atol=1e-10)
    residual = A.T @ P + P @ A - P @ B @ np.linalg.solve(R, B.T) @ P + Q
    assert np.max(np.abs(residual)) < 1e-9 * np.max(np.abs(P))
    assert np.all(np.linalg.eigvalsh(P) > 0)


def test_lqr_on_the_lesson_joint_stabilizes():
    model = joint_model(0.5, 1.0)
    K = lqr(model.A, model.B, np.diag([10.0, 1.0]), [[0.1]])
    assert np.all(np.linalg.eigvals(model.A - model.B @ K).real < 0)


def test_lqr_refuses_an_unstabilizable_pair():
    with pytest.raises(ModelError, match='lqr: the Riccati equation has no stabilizing solution'):
        lqr([[0.0, 1.0], [0.0, 0.0]], [[1.0], [0.0]], np.eye(2), [[1.0]])


def test_lqr_refuses_weights_of_the_wrong_shape():
    with pytest.raises(ModelError, match=r'Incompatible dimensions of lqr R; expected \(1, 1\)'):
        lqr([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]], np.eye(2), np.eye(2))


@pytest.mark.parametrize(('B', 'Q', 'match'), [
    ([[0.0], [1.0], [0.0]], np.eye(2), r'Incompatible dimensions of B; expected \(2, .any.\)'),
    ([[0.0], [1.0]], np.eye(3), r'Incompatible dimensions of lqr Q; expected \(2, 2\)'),
])
def test_lqr_refuses_an_input_matrix_or_weight_of_the_wrong_size_by_name(B, Q, match):
    with pytest.raises(ModelError, match=match):
        lqr([[0.0, 1.0], [0.0, 0.0]], B, Q, [[1.0]])


def test_design_accepts_a_linear_model_three_states():
    model = LinearModel(np.diag([1.0, -1.0, 2.0]) + np.diag([1.0, 1.0], 1), np.ones((3, 1)),
                        np.array([[1.0, 0.0, 0.0]]))
    L = observer_gain(model.A, model.C, [-1.0, -2.0, -3.0])
    np.testing.assert_allclose(np.poly(model.A - L @ model.C), np.poly([-1.0, -2.0, -3.0]),
                               atol=1e-9)
