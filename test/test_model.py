"""joint_observer.core.linear.system against closed forms: observability, discretization.

Lesson Problem 1 (the encoder-only joint is observable, O = I), Problem 5 (the closed loop's
eigenvalues are those of A - B K and A - L C), the exact zero-order hold against expm and
forward Euler, and Van Loan's process-noise integral against quadrature.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg

from joint_observer.core.errors import ModelError
from joint_observer.core.linear.design import observer_gain, place
from joint_observer.core.linear.system import (
    LinearModel,
    as_matrix,
    closed_loop_matrix,
    controllability_matrix,
    discretize,
    discretize_process_noise,
    is_controllable,
    is_observable,
    observability_matrix,
    rank,
    require_observable,
    separation_error,
    spectral_radius,
    unobservable_directions,
)
from joint_observer.core.models.damped_joint import joint_model

LESSON_K = np.array([[3.0, 2.0]])
LESSON_L = np.array([[5.0], [6.0]])


# -- Problem 1: observability of the joint -------------------------------------------------------
@pytest.mark.parametrize('damping', [0.0, 0.5, 3.0, 100.0])
def test_encoder_only_joint_has_identity_observability_matrix(damping):
    model = joint_model(damping, 1.0)
    obs = observability_matrix(model.A, model.C)
    np.testing.assert_array_equal(obs, np.eye(2))  # O = [C; C A] = I (Problem 1)
    assert rank(obs) == 2
    assert is_observable(model.A, model.C)
    assert unobservable_directions(model.A, model.C).shape == (2, 0)
    require_observable(model.A, model.C)  # does not raise


@pytest.mark.parametrize('damping', [0.0, 0.5, 3.0])
def test_velocity_sensor_alone_cannot_see_the_position(damping):
    A = joint_model(damping, 1.0).A
    C = np.array([[0.0, 1.0]])
    np.testing.assert_array_equal(observability_matrix(A, C), [[0.0, 1.0], [0.0, -damping]])
    assert rank(observability_matrix(A, C)) == 1
    assert not is_observable(A, C)
    null = unobservable_directions(A, C)
    np.testing.assert_allclose(np.abs(null[:, 0]), [1.0, 0.0], atol=1e-12)
    with pytest.raises(ModelError,
                       match=r'sensor: .*rank\(O\) = 1 < n = 2.*direction \[1\.0, 0\.0\]'):
        require_observable(A, C, 'sensor')


@pytest.mark.parametrize(('damping', 'gain'), [(0.0, 1.0), (0.5, 1.0), (2.0, -3.0)])
def test_joint_controllability_matrix_closed_form(damping, gain):
    model = joint_model(damping, gain)
    # [B, A B] = [[0, b], [b, -d b]]
    np.testing.assert_allclose(controllability_matrix(model.A, model.B),
                               [[0.0, gain], [gain, -damping * gain]], rtol=0, atol=1e-15)
    assert is_controllable(model.A, model.B)


def test_torque_on_position_only_is_not_controllable():
    A = joint_model(0.5, 1.0).A
    assert not is_controllable(A, np.array([[1.0], [0.0]]))


def test_three_state_chain_observability_rank():
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    assert rank(observability_matrix(A, np.array([[1.0, 0.0, 0.0]]))) == 3
    assert rank(observability_matrix(A, np.array([[0.0, 0.0, 1.0]]))) == 1
    null = unobservable_directions(A, np.array([[0.0, 0.0, 1.0]]))
    assert null.shape == (3, 2)
    np.testing.assert_allclose(null.T @ null, np.eye(2), atol=1e-12)  # orthonormal basis


# -- model construction ---------------------------------------------------------------------------
@pytest.mark.parametrize(('damping', 'gain', 'match'), [
    (-0.1, 1.0, r'damping must be finite and >= 0 \(1/s\); found -0\.1'),
    (float('nan'), 1.0, 'damping must be finite.*found nan'),
    (float('inf'), 1.0, 'damping must be finite.*found inf'),
    (0.5, 0.0, r'gain must be finite and non-zero .*found 0\.0'),
    (0.5, float('nan'), 'gain must be finite.*found nan'),
])
def test_joint_model_refuses_bad_physical_parameters(damping, gain, match):
    with pytest.raises(ModelError, match=match):
        joint_model(damping, gain)


@pytest.mark.parametrize(('A', 'B', 'C', 'match'), [
    ([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], [[0.0], [1.0]], [[1.0, 0.0]],
     r'Incompatible dimensions of A; expected \(2, 2\) but found \(2, 3\)'),
    ([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0], [2.0]], [[1.0, 0.0]],
     r'Incompatible dimensions of B; expected \(2, .any.\) but found \(3, 1\)'),
    ([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]], [[1.0, 0.0, 0.0]],
     r'Incompatible dimensions of C; expected \(.any., 2\) but found \(1, 3\)'),
    ([[0.0, np.nan], [0.0, 0.0]], [[0.0], [1.0]], [[1.0, 0.0]], 'A must be finite'),
    ([[0.0, 1.0], [0.0, 0.0]], [['a'], [1.0]], [[1.0, 0.0]], 'B must be a numeric matrix'),
])
def test_linear_model_refuses_malformed_matrices(A, B, C, match):
    with pytest.raises(ModelError, match=match):
        LinearModel(A, B, C)


def test_a_scalar_or_a_row_is_a_matrix():
    np.testing.assert_array_equal(as_matrix(5.0, 'R', (1, 1)), [[5.0]])
    np.testing.assert_array_equal(as_matrix([1.0, 0.0], 'C', (None, 2)), [[1.0, 0.0]])
    model = LinearModel([[0.0, 1.0], [0.0, -0.5]], [[0.0], [1.0]], [1.0, 0.0])
    assert model.C.shape == (1, 2)


def test_linear_model_dimensions():
    model = LinearModel(np.zeros((3, 3)), np.zeros((3, 2)), np.zeros((1, 3)))
    assert (model.n_states, model.n_inputs, model.n_outputs) == (3, 2, 1)


# -- discretization ---------------------------------------------------------------------------
def _zoh_joint(damping, gain, dt):
    """Closed-form ZOH of x' = [[0, 1], [0, -d]] x + [0, b]' u."""
    if damping == 0:
        return np.array([[1.0, dt], [0.0, 1.0]]), gain * np.array([[dt ** 2 / 2], [dt]])
    x = damping * dt
    s = -np.expm1(-x) / damping  # int_0^dt exp(-d s) ds, without cancellation
    Ad = np.array([[1.0, s], [0.0, np.exp(-x)]])
    Bd = gain * np.array([[(x + np.expm1(-x)) / damping ** 2], [s]])  # (dt - s) / d
    return Ad, Bd


@pytest.mark.parametrize('dt', [1e-4, 1e-3, 0.05, 1.0])
@pytest.mark.parametrize(('damping', 'gain'), [(0.0, 1.0), (0.5, 1.0), (4.0, 2.5)])
def test_zoh_matches_closed_form_of_the_joint(damping, gain, dt):
    Ad, Bd = _zoh_joint(damping, gain, dt)
    d = discretize(joint_model(damping, gain), dt, 'zoh')
    np.testing.assert_allclose(d.Ad, Ad, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(d.Bd, Bd, rtol=1e-9, atol=1e-18)
    assert d.dt == dt
    np.testing.assert_array_equal(d.C, [[1.0, 0.0]])


def _random_model(rng, n=3, m=1):
    return LinearModel(rng.normal(size=(n, n)), rng.normal(size=(n, m)), rng.normal(size=(1, n)))


@pytest.mark.parametrize('seed', range(4))
def test_zoh_is_expm_and_the_input_integral(seed):
    rng = np.random.default_rng(seed)
    model = _random_model(rng, n=3, m=2)
    dt = 0.3
    d = discretize(model, dt, 'zoh')
    np.testing.assert_allclose(d.Ad, scipy.linalg.expm(model.A * dt), rtol=1e-12, atol=1e-14)
    # Bd = int_0^dt expm(A s) ds B
    integral, _ = scipy.integrate.quad_vec(lambda s: scipy.linalg.expm(model.A * s), 0.0, dt,
                                           epsabs=1e-14, epsrel=1e-13)
    np.testing.assert_allclose(d.Bd, integral @ model.B, rtol=1e-10, atol=1e-13)


@pytest.mark.parametrize('seed', range(4))
def test_zoh_composes_over_two_periods(seed):
    rng = np.random.default_rng(seed)
    model = _random_model(rng)
    one, two = discretize(model, 0.1), discretize(model, 0.2)
    # x[k+2] = Ad (Ad x + Bd u) + Bd u with u held over both periods
    np.testing.assert_allclose(two.Ad, one.Ad @ one.Ad, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(two.Bd, one.Ad @ one.Bd + one.Bd, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize('dt', [1e-3, 0.1])
def test_euler_is_first_order_taylor(dt):
    model = joint_model(0.5, 2.0)
    d = discretize(model, dt, 'euler')
    np.testing.assert_array_equal(d.Ad, np.eye(2) + dt * model.A)
    np.testing.assert_array_equal(d.Bd, dt * model.B)


def test_zoh_minus_euler_one_step_is_second_order_in_dt():
    model = joint_model(0.5, 1.0)
    for dt in (1e-2, 1e-3, 1e-4):
        zoh, euler = discretize(model, dt, 'zoh'), discretize(model, dt, 'euler')
        # expm(A dt) - (I + A dt) = A^2 dt^2 / 2 + O(dt^3)
        np.testing.assert_allclose((zoh.Ad - euler.Ad) / dt ** 2, model.A @ model.A / 2,
                                   rtol=0, atol=dt)
        np.testing.assert_allclose((zoh.Bd - euler.Bd) / dt ** 2, model.A @ model.B / 2,
                                   rtol=0, atol=dt)


def _final_state(model, dt, method, horizon=2.0):
    d = discretize(model, dt, method)
    x = np.array([0.5, -1.0])
    for k in range(round(horizon / dt)):
        u = np.sin(3.0 * k * dt)  # held over the period
        x = d.Ad @ x + d.Bd[:, 0] * u
    return x


def test_euler_global_error_against_zoh_shrinks_linearly_in_dt():
    model = joint_model(0.5, 1.0)
    errors = [np.linalg.norm(_final_state(model, dt, 'euler') - _final_state(model, dt, 'zoh'))
              for dt in (0.02, 0.01, 0.005, 0.0025)]
    ratios = np.array(errors[:-1]) / np.array(errors[1:])
    np.testing.assert_allclose(ratios, 2.0, rtol=0.05)  # O(dt): halving dt halves the error


@pytest.mark.parametrize('dt', [0.0, -1e-3, float('nan'), float('inf'), '0.001', None])
def test_discretize_refuses_bad_dt(dt):
    with pytest.raises(ModelError, match=r'dt must be a finite number > 0 \(s\); found'):
        discretize(joint_model(0.5, 1.0), dt)


def test_discretize_refuses_unknown_method():
    with pytest.raises(ModelError,
                       match=r"discretization must be one of \('zoh', 'euler'\); found 'tustin'"):
        discretize(joint_model(0.5, 1.0), 1e-3, 'tustin')  # type: ignore[arg-type]


# -- process noise ---------------------------------------------------------------------------
@pytest.mark.parametrize('dt', [1e-3, 0.1, 1.0])
@pytest.mark.parametrize('q', [1.0, 250.0])
def test_white_acceleration_noise_on_a_free_mass_closed_form(q, dt):
    A = joint_model(0.0, 1.0).A
    Qd = discretize_process_noise(A, np.diag([0.0, q]), dt)
    expected = q * np.array([[dt ** 3 / 3, dt ** 2 / 2], [dt ** 2 / 2, dt]])
    np.testing.assert_allclose(Qd, expected, rtol=1e-10, atol=0)


@pytest.mark.parametrize(('seed', 'dt'), [(0, 0.01), (1, 0.3), (2, 1.0)])
def test_van_loan_equals_the_numerical_integral(seed, dt):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(3, 3))
    G = rng.normal(size=(3, 2))
    Q = G @ G.T  # positive semi-definite, rank 2

    def integrand(s):
        Phi = scipy.linalg.expm(A * s)
        return Phi @ Q @ Phi.T

    integral, _ = scipy.integrate.quad_vec(integrand, 0.0, dt, epsabs=1e-15, epsrel=1e-12)
    Qd = discretize_process_noise(A, Q, dt)
    np.testing.assert_allclose(Qd, integral, rtol=1e-9, atol=1e-15)
    np.testing.assert_array_equal(Qd, Qd.T)
    assert np.all(np.linalg.eigvalsh(Qd) > -1e-15)


def _joint_process_noise(d, q, dt):
    """Closed-form Qd of white acceleration noise q on the joint x' = [[0, 1], [0, -d]] x."""
    e1, e2 = np.exp(-d * dt), np.exp(-2 * d * dt)
    vv = q * (1 - e2) / (2 * d)
    pv = q / d * ((1 - e1) / d - (1 - e2) / (2 * d))
    pp = q / d ** 2 * (dt - 2 * (1 - e1) / d + (1 - e2) / (2 * d))
    return np.array([[pp, pv], [pv, vv]])


@pytest.mark.parametrize(('damping', 'dt'), [(566.0, 0.67), (50.0, 0.1), (566.0, 0.01)])
def test_process_noise_of_a_stiff_joint_at_a_long_dt_is_the_closed_form(damping, dt):
    # |A| dt up to 380: Van Loan's block holds exp(+380), so it is taken over dt / 2^9 and
    # doubled back (taken at once, Qd would be off by 1e148)
    Qd = discretize_process_noise(joint_model(damping, 1.0).A, np.diag([0.0, 2.0]), dt)
    np.testing.assert_allclose(Qd, _joint_process_noise(damping, 2.0, dt), rtol=1e-9, atol=0)


def test_process_noise_of_a_model_unstable_over_dt_is_refused():
    unstable = np.array([[0.0, 1.0], [0.0, 800.0]])
    with (np.errstate(over='ignore', invalid='ignore'),
          pytest.raises(ModelError, match=r'^the process noise of the model does not '
                        r'discretize at dt = 1 s: Qd is not finite \(a model unstable over '
                        r'this dt\)$')):
        discretize_process_noise(unstable, np.diag([0.0, 1.0]), 1.0)


def test_process_noise_refuses_bad_dt():
    with pytest.raises(ModelError, match='dt must be a finite number > 0'):
        discretize_process_noise(np.zeros((2, 2)), np.eye(2), 0.0)


# -- Problem 5: separation principle ------------------------------------------------------------
def test_lesson_closed_loop_characteristic_polynomial_factorizes():
    model = joint_model(0.5, 1.0)
    M = closed_loop_matrix(model, LESSON_K, LESSON_L)
    # det(sI - (A - B K)) = s^2 + 2.5 s + 3, det(sI - (A - L C)) = s^2 + 5.5 s + 8.5
    np.testing.assert_allclose(np.poly(model.A - model.B @ LESSON_K), [1.0, 2.5, 3.0], atol=1e-12)
    np.testing.assert_allclose(np.poly(model.A - LESSON_L @ model.C), [1.0, 5.5, 8.5], atol=1e-12)
    np.testing.assert_allclose(np.poly(M), np.polymul([1.0, 2.5, 3.0], [1.0, 5.5, 8.5]),
                               atol=1e-10)
    np.testing.assert_allclose(np.poly(M), [1.0, 8.0, 25.25, 37.75, 25.5], atol=1e-10)
    assert separation_error(model, LESSON_K, LESSON_L) < 1e-12


def test_closed_loop_in_state_and_error_coordinates_is_block_triangular():
    model = joint_model(0.5, 1.0)
    A, B, C, K, L = model.A, model.B, model.C, LESSON_K, LESSON_L
    M = closed_loop_matrix(model, K, L)
    T = np.block([[np.eye(2), np.zeros((2, 2))], [np.eye(2), -np.eye(2)]])  # (x, x_hat) -> (x, e)
    np.testing.assert_allclose(T @ M @ np.linalg.inv(T),
                               np.block([[A - B @ K, B @ K], [np.zeros((2, 2)), A - L @ C]]),
                               atol=1e-13)


def test_closed_loop_is_the_plant_with_observer_based_feedback():
    model = joint_model(0.5, 1.0)
    M = closed_loop_matrix(model, LESSON_K, LESSON_L)
    rng = np.random.default_rng(3)
    x, x_hat = rng.normal(size=2), rng.normal(size=2)
    u = -LESSON_K @ x_hat
    x_dot = model.A @ x + model.B @ u
    x_hat_dot = model.A @ x_hat + model.B @ u + LESSON_L @ (model.C @ x - model.C @ x_hat)
    np.testing.assert_allclose(M @ np.concatenate([x, x_hat]), np.concatenate([x_dot, x_hat_dot]),
                               atol=1e-13)


@pytest.mark.parametrize('seed', range(8))
def test_random_stable_designs_obey_separation(seed):
    rng = np.random.default_rng(seed)
    model = joint_model(rng.uniform(0.0, 5.0), rng.uniform(0.2, 5.0))
    feedback_poles = -np.sort(rng.uniform(0.5, 20.0, size=2))
    observer_poles = -np.sort(rng.uniform(0.5, 50.0, size=2))
    K = place(model.A, model.B, feedback_poles)
    L = observer_gain(model.A, model.C, observer_poles)
    eig = np.linalg.eigvals(closed_loop_matrix(model, K, L))
    predicted = np.concatenate([feedback_poles, observer_poles])
    np.testing.assert_allclose(np.sort(eig.real), np.sort(predicted), rtol=1e-8)
    assert separation_error(model, K, L) < 1e-8 * np.max(np.abs(eig))
    assert np.all(eig.real < 0)


@pytest.mark.parametrize('seed', range(4))
def test_random_three_state_designs_obey_separation(seed):
    rng = np.random.default_rng(100 + seed)
    model = _random_model(rng)
    K = place(model.A, model.B, [-1.0, -2.0 + 1.5j, -2.0 - 1.5j])
    L = observer_gain(model.A, model.C, [-4.0, -5.0, -6.0])
    assert separation_error(model, K, L) < 1e-7


def test_separation_error_sees_a_loop_that_breaks_separation(monkeypatch):
    model = joint_model(0.5, 1.0)
    assert separation_error(model, LESSON_K, LESSON_L) < 1e-12

    def sign_error(model, K, L):  # x' = A x + B K x_hat: positive feedback in the plant row
        A, B, C = model.A, model.B, model.C
        return np.block([[A, B @ K], [L @ C, A - B @ K - L @ C]])

    monkeypatch.setattr('joint_observer.core.linear.system.closed_loop_matrix', sign_error)
    assert separation_error(model, LESSON_K, LESSON_L) > 0.1


@pytest.mark.parametrize(('K', 'L', 'match'), [
    ([[3.0, 2.0, 1.0]], LESSON_L,
     r'Incompatible dimensions of K; expected \(1, 2\) but found \(1, 3\)'),
    (LESSON_K, [[5.0, 6.0]],
     r'Incompatible dimensions of L; expected \(2, 1\) but found \(1, 2\)'),
])
def test_closed_loop_refuses_gains_of_the_wrong_shape(K, L, match):
    with pytest.raises(ModelError, match=match):
        closed_loop_matrix(joint_model(0.5, 1.0), K, L)


@pytest.mark.parametrize(('M', 'radius'), [
    (np.diag([0.5, -0.9]), 0.9),
    (np.array([[0.0, -1.0], [1.0, 0.0]]), 1.0),
    (np.array([[0.6, 0.8], [-0.8, 0.6]]) * 0.5, 0.5),
])
def test_spectral_radius(M, radius):
    assert spectral_radius(M) == pytest.approx(radius, abs=1e-14)
