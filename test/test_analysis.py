"""joint_observer.core.closed_loop.analysis: the figures ``joint-observer analyze`` prints.

Ranks and eigenvalues against the designs they come from, the discrete observer at the
configured discretization, and the predicted velocity noise of the Luenberger observer
against a seeded simulation of the observer on the simulated joints.
"""

from __future__ import annotations

import numpy as np
import pytest

from joint_observer.core import config
from joint_observer.core.closed_loop.analysis import analyze
from joint_observer.core.estimators import NS_PER_S, Kalman, Luenberger
from joint_observer.core.plant.simulation import JointSimulator

JOINTS = {'joints': ['shoulder', 'elbow'], 'damping': [0.5, 2.0], 'gain': [1.0, 3.0],
          'rate': 500.0}
OBSERVER_POLES = [-40.0, -50.0]
FEEDBACK_POLES = [-3.0, -4.0]


def observer(**values):
    return config.parse_observer(JOINTS | {'model': 'damped_joint', 'estimator': 'luenberger',
                                           'observer_poles': OBSERVER_POLES,
                                           'encoder_noise': [0.006, 0.004],
                                           'process_noise': [0.05, 0.02]} | values)


def controller():
    return config.parse_controller(JOINTS | {'feedback_poles': FEEDBACK_POLES})


def _sorted(values):
    return np.sort_complex(np.asarray(values, dtype=complex))


def test_every_joint_has_its_name_ranks_gains_and_the_eigenvalues_it_was_designed_for():
    obs, ctl = observer(), controller()
    result = analyze(obs, ctl)
    assert [j.name for j in result] == ['shoulder', 'elbow']
    for i, j in enumerate(result):
        assert (j.observability_rank, j.controllability_rank) == (2, 2)
        np.testing.assert_array_equal(j.O, np.eye(2))  # C = [1, 0]: O = [C; C A] = I
        np.testing.assert_array_equal(j.K, ctl.K[i:i + 1])
        np.testing.assert_array_equal(j.L, obs.L[i].reshape(2, 1))
        np.testing.assert_allclose(_sorted(j.eig_feedback), _sorted(FEEDBACK_POLES), rtol=1e-9)
        np.testing.assert_allclose(_sorted(j.eig_observer), _sorted(OBSERVER_POLES), rtol=1e-9)
        np.testing.assert_allclose(_sorted(j.eig_closed_loop),
                                   _sorted(FEEDBACK_POLES + OBSERVER_POLES), rtol=1e-9)
        assert j.separation_error < 1e-9


def test_without_a_controller_k_is_zero_and_the_feedback_eigenvalues_are_the_joints():
    for j, damping in zip(analyze(observer()), JOINTS['damping'], strict=True):
        np.testing.assert_array_equal(j.K, np.zeros((1, 2)))
        np.testing.assert_allclose(_sorted(j.eig_feedback), _sorted([-damping, 0.0]), atol=1e-15)


@pytest.mark.parametrize('discretization', ['zoh', 'euler'])
def test_the_discrete_observer_is_the_configured_discretization(discretization):
    dt = 1.0 / JOINTS['rate']
    for j in analyze(observer(discretization=discretization)):
        if discretization == 'euler':  # F = I + dt (A - L C): eigenvalues 1 + dt p
            expected = max(abs(1.0 + dt * p) for p in OBSERVER_POLES)
        else:  # zoh: exp(dt p)
            expected = max(np.exp(dt * p) for p in OBSERVER_POLES)
        assert j.observer_radius == pytest.approx(expected, rel=1e-9)


@pytest.mark.parametrize('discretization', ['zoh', 'euler'])
def test_kalman_figures_are_the_filters_steady_state(discretization):
    obs = observer(discretization=discretization)
    Q, R = obs.noise.Q, obs.noise.R
    gain, P = Kalman(obs.models, Q, R, discretization=discretization).steady_state_design(
        1.0 / JOINTS['rate'])
    for i, j in enumerate(analyze(obs)):
        np.testing.assert_allclose(j.kalman_gain, gain[i], rtol=1e-12)
        np.testing.assert_allclose(j.kalman_P, P[i], rtol=1e-12)
        assert j.kalman_velocity_std == pytest.approx(np.sqrt(P[i, 1, 1]), rel=1e-12)


def test_predicted_velocity_noise_is_what_a_simulated_observer_shows():
    # encoder noise and process noise contribute about equally to the Luenberger figure:
    # e[k] = F e[k-1] - Gy v[k-1] + w[k], so Sigma = F Sigma F' + Gy R Gy' + Qd
    obs = observer()
    result = analyze(obs)
    dt = 1.0 / JOINTS['rate']
    dt_ns = round(dt * NS_PER_S)
    for i, j in enumerate(result):
        sigma, q = obs.encoder_noise[i], obs.process_noise[i]
        assert j.fd_velocity_std == pytest.approx(np.sqrt(2.0) * sigma / dt, rel=1e-12)
        N, T, burn = 64, 4000, 300
        models = [obs.models[i]] * N
        plant = JointSimulator(models, dt=dt, encoder_noise=sigma, process_noise=q, seed=10 + i)
        estimator = Luenberger(models, obs.L[i].reshape(2, 1))
        errors = np.empty((T, N))
        for k in range(burn + T):
            velocity = estimator.update(k * dt_ns, plant.measure()).velocity
            if k >= burn:
                errors[k - burn] = velocity - plant.velocity
            plant.step(0.0)
        # 256 000 samples correlated over ~12 (poles at -40, -50 at 500 Hz): about 1 %
        measured = float(np.sqrt(np.mean(errors ** 2)))
        assert measured == pytest.approx(j.luenberger_velocity_std, rel=0.04), (i, measured)
