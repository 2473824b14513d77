"""joint_observer.core.plant.simulation: seeded, reproducible, quantized, independent noises."""

from __future__ import annotations

import numpy as np
import pytest

from joint_observer.core.errors import ModelError
from joint_observer.core.linear.design import white_acceleration_noise
from joint_observer.core.linear.system import discretize, discretize_process_noise
from joint_observer.core.models.damped_joint import joint_model
from joint_observer.core.plant.simulation import JointSimulator, quantize

LESSON = joint_model(0.5, 1.0)
MODELS = [LESSON, joint_model(0.0, 2.0), joint_model(3.0, 0.5)]


def _record(sim, steps, effort=None):
    """Readings (T, N) and true states (T, N, 2), effort (T, N) held over each period."""
    ys, xs = [], []
    for k in range(steps):
        xs.append(sim.x.copy())
        ys.append(sim.measure())
        sim.step(np.zeros(sim.n_joints) if effort is None else effort[k])
    return np.array(ys), np.array(xs)


def _noisy(seed, **kwargs):
    options = {'dt': 1e-3, 'encoder_noise': 0.01, 'process_noise': 5.0,
               'x0': [[0.1, 0.0], [0.2, 1.0], [-0.3, 0.5]]} | kwargs
    return JointSimulator(MODELS, seed=seed, **options)


# -- reproducibility -----------------------------------------------------------------------
@pytest.mark.parametrize('seed', [0, 1, 12345])
def test_same_seed_gives_identical_samples(seed):
    effort = np.random.default_rng(99).normal(size=(200, 3))
    y1, x1 = _record(_noisy(seed, counts_per_revolution=4096), 200, effort)
    y2, x2 = _record(_noisy(seed, counts_per_revolution=4096), 200, effort)
    np.testing.assert_array_equal(y1, y2)
    np.testing.assert_array_equal(x1, x2)


@pytest.mark.parametrize(('seed_a', 'seed_b'), [(0, 1), (1, 2), (7, 700)])
def test_different_seeds_give_different_samples(seed_a, seed_b):
    ya, xa = _record(_noisy(seed_a), 50)
    yb, xb = _record(_noisy(seed_b), 50)
    assert np.all(ya[1:] != yb[1:])  # every noisy reading differs
    assert np.all(xa[1:, :, 1] != xb[1:, :, 1])  # and every process-noise-driven velocity


@pytest.mark.parametrize('seed', [0, 3])
def test_encoder_noise_is_the_seeded_default_rng_stream(seed):
    sim = JointSimulator(MODELS, dt=1e-3, encoder_noise=[0.01, 0.02, 0.0], seed=seed,
                         x0=[[0.1, 0.0], [0.2, 0.0], [0.3, 0.0]])
    y, x = _record(sim, 100)
    z = np.random.default_rng(seed).standard_normal((100, 3))  # one draw of N per reading
    np.testing.assert_allclose(y - x[:, :, 0], z * [0.01, 0.02, 0.0], rtol=1e-12, atol=1e-15)


# -- noise streams ---------------------------------------------------------------------------
def test_zero_process_noise_draws_nothing_from_the_process_stream():
    sim = _noisy(5, process_noise=0.0)
    state = sim._process_rng.bit_generator.state
    _, x = _record(sim, 100, np.ones((100, 3)))
    assert sim._process_rng.bit_generator.state == state
    # and the plant is the deterministic discrete model
    steps = [discretize(m, 1e-3) for m in MODELS]
    x_expected = np.array([[0.1, 0.0], [0.2, 1.0], [-0.3, 0.5]])
    for k in range(100):
        np.testing.assert_allclose(x[k], x_expected, rtol=1e-12, atol=1e-15)
        x_expected = np.stack([d.Ad @ x_expected[i] + d.Bd[:, 0] for i, d in enumerate(steps)])


@pytest.mark.parametrize('q', [0.0, 1.0, 1e4])
def test_encoder_noise_does_not_depend_on_the_process_noise(q):
    reference_y, reference_x = _record(_noisy(21, process_noise=0.0), 300)
    y, x = _record(_noisy(21, process_noise=q), 300)
    np.testing.assert_allclose(y - x[:, :, 0], reference_y - reference_x[:, :, 0],
                               rtol=1e-12, atol=1e-15)


def test_process_noise_only_joints_with_q_get_it():
    sim = JointSimulator(MODELS, dt=1e-3, process_noise=[0.0, 3.0, 0.0], x0=np.zeros((3, 2)))
    _, x = _record(sim, 50)
    np.testing.assert_array_equal(x[:, [0, 2]], 0.0)
    assert np.all(x[1:, 1, 1] != 0.0)


def test_process_noise_covariance_is_the_van_loan_qd():
    q, dt, N, T = 40.0, 0.01, 16, 4000
    model = joint_model(0.5, 1.0)
    sim = JointSimulator([model] * N, dt=dt, process_noise=q, seed=8)
    Ad = discretize(model, dt).Ad
    w = np.empty((T, N, 2))
    for k in range(T):
        before = sim.x.copy()
        w[k] = sim.step(0.0) - before @ Ad.T  # w[k] = x[k+1] - Ad x[k]
    Qd = discretize_process_noise(model.A, white_acceleration_noise(q), dt)
    measured = np.einsum('tni,tnj->ij', w, w) / (T * N)
    n = T * N
    # iid Gaussian: Var(mean w_i w_j) = (Qd_ii Qd_jj + Qd_ij^2) / n
    standard_error = np.sqrt((np.outer(np.diag(Qd), np.diag(Qd)) + Qd ** 2) / n)
    assert np.all(np.abs(measured - Qd) < 4 * standard_error), (measured, Qd)


def test_encoder_noise_variance_is_sigma_squared():
    sigma, N, T = 0.02, 16, 4000
    sim = JointSimulator([LESSON] * N, dt=1e-3, encoder_noise=sigma, seed=9)
    y, x = _record(sim, T)
    v = y - x[:, :, 0]
    n = v.size
    assert abs(np.mean(v ** 2) - sigma ** 2) < 4 * sigma ** 2 * np.sqrt(2.0 / n)
    assert abs(np.mean(v)) < 4 * sigma / np.sqrt(n)


# -- quantization ---------------------------------------------------------------------------
@pytest.mark.parametrize('counts', [360, 4096, 2 ** 20])
@pytest.mark.parametrize('sigma', [0.0, 0.01])
def test_readings_are_multiples_of_the_encoder_step(counts, sigma):
    sim = JointSimulator([LESSON] * 4, dt=1e-3, encoder_noise=sigma, counts_per_revolution=counts,
                         x0=[[0.123456, 2.0], [-1.0, -3.0], [3.3, 0.1], [100.0, 0.0]], seed=4)
    y, x = _record(sim, 200)
    step = 2 * np.pi / counts
    ticks = y / step
    np.testing.assert_allclose(ticks, np.round(ticks), rtol=0, atol=1e-6)
    if sigma == 0:
        assert np.all(np.abs(y - x[:, :, 0]) <= step / 2 * (1 + 1e-12))


def test_quantize_per_joint_counts_and_zero_passes_through():
    position = np.array([0.1234, 0.1234, -2.5])
    out = quantize(position, np.array([0.0, 8.0, 4.0]))
    np.testing.assert_array_equal(out[0], 0.1234)
    assert out[1] == pytest.approx(0.0)  # 0.1234 < pi / 8, rounds to 0 ticks
    assert out[2] == pytest.approx(-np.pi / 2 * 2)  # -2.5 rad is -1.59 quarter turns -> -2


@pytest.mark.parametrize(('position', 'counts', 'expected_ticks'), [
    (0.0, 4, 0), (np.pi / 2, 4, 1), (np.pi / 4 + 1e-9, 4, 1), (np.pi / 4 - 1e-9, 4, 0),
    (-np.pi, 4, -2), (2 * np.pi * 10.5 / 1000 + 1e-9, 1000, 11),
])
def test_quantize_rounds_to_the_nearest_tick(position, counts, expected_ticks):
    out = quantize(np.array([position]), np.array([counts]))
    assert out[0] == pytest.approx(expected_ticks * 2 * np.pi / counts, abs=1e-12)


# -- plant ----------------------------------------------------------------------------------
@pytest.mark.parametrize('discretization', ['zoh', 'euler'])
def test_noiseless_plant_steps_the_discrete_model(discretization):
    sim = JointSimulator(MODELS, dt=0.01, x0=[[0.5, 0.0], [0.0, 1.0], [1.0, -1.0]],
                         discretization=discretization)
    u = np.array([1.0, -2.0, 0.5])
    x = sim.x.copy()
    steps = [discretize(m, 0.01, discretization) for m in MODELS]
    for _ in range(20):
        x = np.stack([d.Ad @ x[i] + d.Bd[:, 0] * u[i] for i, d in enumerate(steps)])
        np.testing.assert_allclose(sim.step(u), x, rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(sim.position, sim.x[:, 0])
    np.testing.assert_array_equal(sim.velocity, sim.x[:, 1])


def test_free_joint_turns_at_constant_velocity():
    sim = JointSimulator([joint_model(0.0, 1.0)], dt=1e-3, x0=[[0.0, 2.0]])
    for _ in range(1000):
        sim.step(0.0)
    np.testing.assert_allclose(sim.x, [[2.0, 2.0]], rtol=1e-12)


def test_scalar_effort_is_applied_to_every_joint():
    a = JointSimulator(MODELS, dt=1e-3)
    b = JointSimulator(MODELS, dt=1e-3)
    np.testing.assert_array_equal(a.step(1.5), b.step([1.5, 1.5, 1.5]))


@pytest.mark.parametrize(('kwargs', 'error', 'match'), [
    ({'encoder_noise': -0.01}, ModelError,
     r'encoder_noise must be finite and >= 0\.0 for each of 3 joints'),
    ({'encoder_noise': [0.0, np.nan, 0.0]}, ModelError, r'encoder_noise must be finite.*nan'),
    ({'process_noise': np.inf}, ModelError, r'process_noise must be finite and >= 0\.0'),
    ({'counts_per_revolution': -1}, ModelError, 'counts_per_revolution must be finite and >= 0'),
    ({'encoder_noise': [0.1, 0.2]}, ModelError,
     r'encoder_noise needs 1 value or 1 for each of 3 joints; found \[0\.1, 0\.2\]'),
    ({'x0': [[0.0, 0.0]]}, ModelError,
     r'Incompatible dimensions of x0; expected \(3, 2\) but found \(1, 2\)'),
    ({'dt': 0.0}, ModelError, r'dt must be a finite number > 0'),
    ({'discretization': 'rk4'}, ModelError, 'discretization must be one of'),
])
def test_simulator_refuses_bad_settings(kwargs, error, match):
    with pytest.raises(error, match=match):
        JointSimulator(MODELS, **({'dt': 1e-3} | kwargs))
