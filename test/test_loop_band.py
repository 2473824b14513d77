"""The loop's verdict band: the nominal closed-loop response and the noise around it.

:func:`nominal_response` is checked against the lesson's lab (core.lab, itself checked
against the lesson's own script), :func:`loop_noise_std` against the noisy loop run
through the same classes: exactly, sample by sample, for the linear loop it solves
(``_loop``), and statistically, by a seeded Monte Carlo of many joints.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

from joint_observer.core import config
from joint_observer.core.closed_loop.band import (
    _loop,
    loop_noise_std,
    mean_square_spread,
    nominal_response,
    position_autocovariance,
    velocity_error_std,
)
from joint_observer.core.closed_loop.lab import run_lab
from joint_observer.core.errors import ModelError
from joint_observer.core.estimators import NS_PER_S
from joint_observer.core.linear.system import closed_loop_matrix

CONFIG = Path(__file__).resolve().parent.parent / 'config'
NODES = ('sim_joint', 'observer', 'controller')
#: |Monte Carlo std / Lyapunov std - 1| allowed; the Monte Carlo's own error is ~1.5 %
TOLERANCE = 0.10


def load(name):
    """The (sim_joint, observer, controller) configs of a params file in config/."""
    return tuple(config.load(CONFIG / name, node) for node in NODES)


def changed(configs, *, sim=None, observer=None, controller=None):
    """The configs with some parameters changed, validated as a whole (config.parse)."""
    return tuple(config.parse(node, {**c.values, **(changes or {})})
                 for node, c, changes in zip(NODES, configs, (sim, observer, controller),
                                             strict=True))


def coarse_noisy_zoh():
    """The lesson's loop at 250 Hz, zoh, with process noise and a 314-count encoder.

    sigma = half a count (0.01 rad of 0.0200): the quantization error is then uniform and
    white to within 2.5 % of its variance wherever q rests on the grid (at sigma = 0.35
    counts, at q = 0 it would be 0.74 times the uniform model's), and each noise matters:
    without the process noise the std would be 16 % lower, without the quantization 9 %,
    without the encoder noise 27 %.
    """
    rate = {'rate': 250.0}
    common = {**rate, 'discretization': 'zoh'}
    return changed(load('default.yaml'),
                   sim={**common, 'process_noise': [7e-7], 'counts_per_revolution': [314]},
                   observer=common, controller=rate)


def the_lesson():
    return load('default.yaml')


def the_kalman_filter():
    return load('kalman.yaml')


# -- nominal_response -------------------------------------------------------------------------
def test_nominal_response_is_the_labs_noise_free_run():
    sim, observer, controller = the_lesson()
    lab = run_lab(sigma=0.0)  # 5001 samples, euler, x0 = [0.5, 0], x_hat0 = 0
    nominal = nominal_response(sim, observer, controller, x0=sim.x0, x_hat0=np.zeros((1, 2)),
                               steps=len(lab.t))
    assert nominal.x.shape == nominal.x_hat.shape == (len(lab.t), 1, 2)
    # the lab has no effort limits, the config +-10 N m: they must not be reached here
    assert np.abs(nominal.u).max() < 0.5 * controller.effort_max[0]
    np.testing.assert_allclose(nominal.x[:, 0], lab.x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(nominal.x_hat[:, 0], lab.x_hat, rtol=0, atol=1e-12)
    np.testing.assert_allclose(nominal.u[:, 0], lab.u, rtol=0, atol=1e-12)
    np.testing.assert_allclose(nominal.t, lab.t, rtol=0, atol=1e-12)


def test_a_delay_shifts_the_command_and_changes_the_response_a_little_more_each_sample():
    sim, observer, controller = the_lesson()
    u0 = np.array([0.25])

    def run(delay):
        return nominal_response(sim, observer, controller, x0=sim.x0, x_hat0=np.zeros((1, 2)),
                                steps=2000, delay=delay, u0=u0)

    base = run(0)
    gaps = []
    for delay in (1, 2, 4):
        late = run(delay)
        np.testing.assert_array_equal(late.u[:delay], np.broadcast_to(u0, (delay, 1)))
        # the torque over [k, k+1] is the command of the estimate of sample k - delay
        command = np.clip(-np.einsum('na,tna->tn', controller.K, late.x_hat), -10.0, 10.0)
        np.testing.assert_allclose(late.u[delay:], command[:-delay], rtol=0, atol=1e-15)
        # the observer is told the torque applied over the interval before each sample
        replay = config.make_estimator(observer)
        replay.reset(x0=np.zeros((1, 2)))
        applied = np.concatenate([u0[None], late.u[:-1]])
        stamps = np.arange(len(late.t)) * round(sim.dt * NS_PER_S)
        np.testing.assert_allclose(replay.batch(stamps, late.x[:, :, 0], applied).state,
                                   late.x_hat, rtol=0, atol=1e-12)
        gaps.append(float(np.abs(late.x - base.x).max()))
    assert 0.0 < gaps[0] < 0.005 * abs(sim.x0[0, 0])  # one sample of 1 ms: a small change
    assert gaps[0] < gaps[1] < gaps[2], gaps


def test_the_response_follows_a_reference():
    sim, observer, controller = the_lesson()
    steps = 8000
    x_ref = np.zeros((steps, 1, 2))
    x_ref[:, 0, 0] = -0.2
    nominal = nominal_response(sim, observer, controller, x0=sim.x0, x_hat0=sim.x0,
                               steps=steps, x_ref=x_ref, u_ff=np.zeros((steps, 1)))
    assert nominal.u[0, 0] == pytest.approx(-3.0 * (0.5 + 0.2))  # -K (x_hat[0] - x_ref)
    assert abs(nominal.x[-1, 0, 0] + 0.2) < 1e-3  # q -> q_ref: no integrator is needed


@pytest.mark.parametrize(('kwargs', 'match'), [
    ({'x0': np.zeros((2, 2))}, r'Incompatible dimensions of x0'),
    ({'x_ref': np.zeros((9, 1, 2))}, r'x_ref must be finite with shape \(10, 1, 2\)'),
    ({'u_ff': np.full((10, 1), np.nan)}, r'u_ff must be finite'),
    ({'u0': [1.0, 2.0]}, r'u0 must be finite with shape \(1,\)'),
    ({'delay': -1}, r'delay must be an integer >= 0'),
    ({'steps': 0}, r'steps must be an integer >= 1'),
])
def test_nominal_response_refuses_bad_arguments(kwargs, match):
    sim, observer, controller = the_lesson()
    args = {'x0': sim.x0, 'x_hat0': np.zeros((1, 2)), 'steps': 10, **kwargs}
    with pytest.raises(ModelError, match=match):
        nominal_response(sim, observer, controller, **args)


# -- the linear loop, exactly -------------------------------------------------------------------
def two_joints(estimator, discretization, **sim):
    """Two different joints (models, gains, noise) under one estimator kind."""
    common = {'rate': 500.0, 'joints': ['shoulder', 'wrist'], 'damping': [0.5, 2.0],
              'gain': [1.0, 0.5]}
    model = {**common, 'discretization': discretization}
    return changed(load('default.yaml'),
                   sim={**model, 'encoder_noise': [0.01, 0.003], 'initial_position': [0.0],
                        'seed': 7, **sim},
                   observer={**model, 'estimator': estimator, 'observer_gain': [5, 6, 8, 20],
                             'process_noise': [1.0, 3.0], 'encoder_noise': [0.01, 0.003]},
                   controller={**common, 'feedback_gain': [3.0, 2.0, 4.0, 3.0],
                               'effort_min': [-1e3], 'effort_max': [1e3]})


@pytest.mark.parametrize('estimator', ['luenberger', 'kalman', 'finite_difference'])
@pytest.mark.parametrize('discretization', ['euler', 'zoh'])
def test_the_linear_loop_is_the_classes_loop_sample_by_sample(estimator, discretization):
    sim, observer, controller = two_joints(estimator, discretization, process_noise=[0.1, 0.4],
                                           counts_per_revolution=[0, 4096])
    plant = config.make_simulator(sim)
    est = config.make_estimator(observer)
    law = config.make_feedback(controller)
    T, dt_ns = 1500, round(sim.dt * NS_PER_S)
    # the linear loop is the steady state's: a Kalman filter starts at its steady-state P
    P0 = est.steady_state_design(sim.dt)[1] if estimator == 'kalman' else None
    est.reset(x0=np.zeros((2, 2)), P0=P0)
    x, x_hat = np.empty((T, 2, 2)), np.empty((T, 2, 2))
    v, w = np.empty((T, 2)), np.empty((T, 2, 2))
    u = np.zeros(2)
    for k in range(T):
        x[k] = plant.x
        y = plant.measure()
        v[k] = y - plant.x[:, 0]  # encoder noise and quantization error
        x_hat[k] = est.update(k * dt_ns, y, u).state
        u = law.compute(k * dt_ns, k * dt_ns, x_hat[k]).effort
        plant.step(u)
        w[k] = (plant.x - np.einsum('nab,nb->na', plant.Ad, x[k])
                - plant.Bd[:, :, 0] * u[:, None])  # the process noise drawn
    assert np.abs(u).max() < 100.0  # far from the limits: the loop is linear
    loop = _loop(sim, observer, controller)
    z = np.zeros((T, 2, 4))
    # from sample 1 on: finite differences reset to x_hat0 = 0 still difference from y[0]
    z[1] = np.concatenate([x[1], x_hat[1]], axis=1)
    shift = 1 if loop.current else 0  # a filter's x_hat[k+1] has used y[k+1]
    for k in range(1, T - 1):
        z[k + 1] = (np.einsum('nab,nb->na', loop.Phi, z[k])
                    + np.einsum('nab,nb->na', loop.Gw, w[k])
                    + loop.Gv[:, :, 0] * v[k + shift, :, None])
    scale = np.abs(x).max()
    np.testing.assert_allclose(z[:, :, :2], x, rtol=0, atol=1e-9 * scale)
    np.testing.assert_allclose(z[:, :, 2:], x_hat, rtol=0, atol=1e-9 * scale)


def test_the_loop_knows_the_estimators_form():
    assert not _loop(*the_lesson()).current  # the Luenberger predictor: x_hat[k] from y[k-1]
    assert _loop(*the_kalman_filter()).current  # the Kalman filter's posterior: from y[k]


# -- loop_noise_std against a Monte Carlo -------------------------------------------------------
def monte_carlo_std(configs, *, joints, settle, window):
    """Std (rad) of q around the noise-free response: ``joints`` seeded copies of the joint.

    The loop of core.lab through the configs' classes with the sim's noise on, x_hat0 = 0;
    the first ``settle`` seconds (5 time constants of the slowest mode) are left out, the
    next ``window`` seconds of every copy are pooled.
    """
    return monte_carlo(configs, joints=joints, settle=settle, window=window)[0]


def monte_carlo(configs, *, joints, settle, window):
    """(std of q around the noise-free response (rad), RMS of qdot_hat - qdot (rad/s))."""
    deviation, e_v = monte_carlo_series(configs, joints=joints, settle=settle, window=window)
    return float(np.sqrt(np.mean(deviation ** 2))), float(np.sqrt(np.mean(e_v ** 2)))


def monte_carlo_series(configs, *, joints, settle, window):
    """(q - the noise-free response, qdot_hat - qdot), each (window samples, joints)."""
    sim, observer, controller = configs
    names = {'joints': [f'copy{i}' for i in range(joints)]}
    wide_sim, wide_observer, wide_controller = changed(configs, sim=names, observer=names,
                                                       controller=names)
    plant = config.make_simulator(wide_sim)
    est = config.make_estimator(wide_observer)
    law = config.make_feedback(wide_controller)
    est.reset(x0=np.zeros((joints, 2)))
    skip, keep = round(settle / sim.dt), round(window / sim.dt)
    dt_ns = round(sim.dt * NS_PER_S)
    q, e_v = np.empty((keep, joints)), np.empty((keep, joints))
    u = np.zeros(joints)
    for k in range(skip + keep):
        estimate = est.update(k * dt_ns, plant.measure(), u)
        if k >= skip:
            q[k - skip] = plant.x[:, 0]
            e_v[k - skip] = estimate.state[:, 1] - plant.x[:, 1]
        u = law.compute(k * dt_ns, k * dt_ns, estimate.state).effort
        plant.step(u)
    assert np.abs(u).max() < 0.5 * controller.effort_max[0]  # the loop stayed linear
    nominal = nominal_response(sim, observer, controller, x0=sim.x0, x_hat0=np.zeros((1, 2)),
                               steps=skip + keep)
    return q - nominal.x[skip:, :, 0], e_v


def without(configs, **sim):
    """The Lyapunov std of the configs with a noise of the sim taken out (a wrong formula)."""
    return float(loop_noise_std(*changed(configs, sim=sim))[0])


def twice_the_variance(configs):
    return np.sqrt(2.0) * float(loop_noise_std(*configs)[0])


@pytest.mark.parametrize(('configs', 'window', 'tolerance', 'wrong'), [
    (the_lesson, 2.0, TOLERANCE, {'twice the variance': twice_the_variance}),
    (the_kalman_filter, 2.0, TOLERANCE, {'twice the variance': twice_the_variance}),
    # 4x the samples (Monte Carlo error 0.4 %), so that a missing quantization term shows
    (coarse_noisy_zoh, 16.0, TOLERANCE / 2, {
        'no process noise': lambda c: without(c, process_noise=[0.0]),
        'no quantization': lambda c: without(c, counts_per_revolution=[0]),
        'no encoder noise': lambda c: without(c, encoder_noise=[0.0]),
        'twice the variance': twice_the_variance,
    }),
], ids=['default.yaml', 'kalman.yaml', 'zoh-250Hz-process-noise-quantized'])
def test_loop_noise_std_is_the_monte_carlo_std(configs, window, tolerance, wrong):
    configs = configs()
    lyapunov = float(loop_noise_std(*configs)[0])
    empirical = monte_carlo_std(configs, joints=400, settle=3.0, window=window)
    assert abs(empirical / lyapunov - 1.0) < tolerance, (empirical, lyapunov)
    for what, formula in wrong.items():  # the check is sharp enough to see a wrong formula
        assert abs(empirical / formula(configs) - 1.0) > tolerance, what


def test_the_lessons_figure_is_the_lessons_closed_loop_matrix_stepped_by_euler():
    """Lesson section 5's loop in (x, x_hat), stepped as its mini-lab does: z += Ts M z."""
    sim, observer, controller = the_lesson()
    model, Ts, sigma = sim.models[0], sim.dt, sim.encoder_noise[0]
    L = observer.L[0].reshape(2, 1)
    M = closed_loop_matrix(model, controller.K[:1], L)
    noise = np.concatenate([np.zeros(2), Ts * L[:, 0]])  # x_hat += Ts L v
    S = scipy.linalg.solve_discrete_lyapunov(np.eye(4) + Ts * M,
                                             sigma ** 2 * np.outer(noise, noise))
    assert loop_noise_std(sim, observer, controller)[0] == pytest.approx(np.sqrt(S[0, 0]),
                                                                         rel=1e-9)


# -- refusals ----------------------------------------------------------------------------------
def test_an_unstable_loop_is_refused_naming_the_joint():
    sim, observer, controller = two_joints('luenberger', 'euler')
    loop_noise_std(sim, observer, controller)  # both joints are stable
    wrong_sign = changed((sim, observer, controller),
                         controller={'feedback_gain': [3.0, 2.0, -4.0, -3.0]})
    with pytest.raises(ModelError, match=r'wrist .*spectral radius 1\.\d+ >= 1') as info:
        loop_noise_std(*wrong_sign)
    assert 'shoulder' not in str(info.value)


def test_configs_of_different_joints_are_refused():
    sim, observer, controller = the_lesson()
    other = changed((sim, observer, controller), observer={'joints': ['elbow']})[1]
    with pytest.raises(ModelError, match=r"same joints .*\['joint1'\].*\['elbow'\]"):
        loop_noise_std(sim, other, controller)
    with pytest.raises(ModelError, match=r'same joints'):
        nominal_response(sim, other, controller, x0=sim.x0, x_hat0=sim.x0, steps=1)


@pytest.mark.parametrize('configs', [the_lesson, the_kalman_filter, coarse_noisy_zoh],
                         ids=['default.yaml', 'kalman.yaml', 'zoh-250Hz-process-noise-quantized'])
def test_velocity_error_std_is_the_monte_carlo_rms(configs):
    """The velocity estimate's error on this plant, not the error its filter assumes."""
    configs = configs()
    lyapunov = float(velocity_error_std(*configs)[0])
    _, empirical = monte_carlo(configs, joints=200, settle=3.0, window=2.0)
    assert abs(empirical / lyapunov - 1.0) < TOLERANCE, (empirical, lyapunov)
    assert abs(empirical / (np.sqrt(2.0) * lyapunov) - 1.0) > TOLERANCE  # a sharp check


def test_the_mean_square_over_a_window_spreads_as_the_autocovariance_says():
    """The tracking bound's spread: per copy, the mean of (a + dq)^2 over a 2 s window."""
    configs = changed(the_kalman_filter(), sim={'process_noise': [1.0]})
    # settled: with process noise the variance of q takes ~10 s to reach its steady state
    deviation, _ = monte_carlo_series(configs, joints=1000, settle=10.0, window=2.0)
    n = deviation.shape[0]
    r = position_autocovariance(*configs, n)[0]
    # the autocovariance itself, at lags of 0, 0.5 and 1 s (pooled over the copies)
    for m in (0, 500, 1000):
        empirical = float(np.mean(deviation[m:] * deviation[:n - m]))
        assert abs(empirical - r[m]) < 0.1 * r[0], (m, empirical, r[m])
    assert r[1000] < 0.5 * r[0]  # the lags are far enough apart to tell a wrong decay
    offset = 2.0 * np.sqrt(r[0]) * np.sin(np.linspace(0.0, 3.0, n))  # a known signal a
    for a in (np.zeros(n), offset):
        squares = np.mean((a[:, None] + deviation) ** 2, axis=0)  # one per copy
        spread = mean_square_spread(r, a)
        assert abs(np.std(squares) / spread - 1.0) < 0.15, (np.std(squares), spread)
        # a window's samples are not independent: the white-noise spread is far too small
        assert spread > 3.0 * np.sqrt(2.0 * r[0] ** 2 / n)


def test_skipped_samples_hold_the_torque_and_the_estimate_and_the_loop_resumes():
    """A simulator behind its clock steps through samples unpublished: the nominal loop too."""
    sim, observer, controller = the_lesson()
    x0, x_hat0 = sim.x0, np.zeros((1, 2))
    skipped = np.zeros(3000, dtype=bool)
    skipped[200:260] = True  # 60 ms unpublished
    plain = nominal_response(sim, observer, controller, x0=x0, x_hat0=x_hat0, steps=3000)
    gap = nominal_response(sim, observer, controller, x0=x0, x_hat0=x_hat0, steps=3000,
                           skipped=skipped)
    np.testing.assert_array_equal(gap.x[:201], plain.x[:201])  # the same loop up to the gap
    assert np.all(gap.u[200:260] == gap.u[199])  # the torque held through it
    assert np.all(gap.x_hat[200:260] == gap.x_hat[199])  # no estimate while unpublished
    assert np.abs(gap.x[260:, 0, 0] - plain.x[260:, 0, 0]).max() > 1e-4  # a different loop
    assert abs(gap.x[-1, 0, 0]) < abs(x0[0, 0]) / 5  # that still converges
    with pytest.raises(ModelError, match='skipped must have shape'):
        nominal_response(sim, observer, controller, x0=x0, x_hat0=x_hat0, steps=600,
                         skipped=skipped[:10])
