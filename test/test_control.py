"""joint_observer.core.plant.control: the feedback law, its limits and watchdog, the reference.

``u = -K (x_hat - x_ref) + u_ff`` clipped to [effort_min, effort_max]; zero torque with a
status when the estimate is stale, from the future, missing or not finite. With the model
feedforward the nominal plant tracks a sine with an error that obeys e' = (A - B K) e.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg

from joint_observer.core.errors import ModelError
from joint_observer.core.linear.system import discretize
from joint_observer.core.models.damped_joint import joint_model
from joint_observer.core.plant.control import Reference, StateFeedback

MS = 1_000_000  # ns
K2 = np.array([[3.0, 2.0], [10.0, 1.0]])


def law(K=K2, lo=-np.inf, hi=np.inf, timeout=0.05):
    return StateFeedback(K, effort_min=lo, effort_max=hi, timeout=timeout)


# -- the law ----------------------------------------------------------------------------------
@pytest.mark.parametrize('seed', range(4))
def test_effort_is_minus_K_times_the_error_plus_feedforward(seed):
    rng = np.random.default_rng(seed)
    x_hat, x_ref, u_ff = rng.normal(size=(2, 2)), rng.normal(size=(2, 2)), rng.normal(size=2)
    command = law().compute(10 * MS, 10 * MS, x_hat, x_ref, u_ff)
    expected = [-K2[i] @ (x_hat[i] - x_ref[i]) + u_ff[i] for i in range(2)]
    np.testing.assert_allclose(command.effort, expected, rtol=1e-14)
    assert command.status == 'ok'
    assert command.age == 0.0


def test_regulation_without_reference_is_minus_K_x_hat():
    command = law().compute(0, 0, [[0.5, -1.0], [0.1, 0.2]])
    np.testing.assert_allclose(command.effort, [-(1.5 - 2.0), -(1.0 + 0.2)], rtol=1e-14)


@pytest.mark.parametrize(('x_hat', 'expected'), [
    ([[-10.0, 0.0], [0.0, 0.0]], [5.0, 0.0]),  # 30 N m wanted, 5 allowed
    ([[10.0, 0.0], [0.0, 0.0]], [-2.0, 0.0]),  # -30 wanted, -2 allowed
    ([[0.5, 0.0], [-1.0, 0.0]], [-1.5, 7.0]),  # inside on joint 0; 10 wanted, 7 allowed on joint 1
    ([[0.0, 0.0], [10.0, 0.0]], [0.0, -1.0]),
])
def test_effort_is_clipped_to_each_joints_limits(x_hat, expected):
    command = law(lo=[-2.0, -1.0], hi=[5.0, 7.0]).compute(0, 0, x_hat)
    np.testing.assert_array_equal(command.effort, expected)
    assert command.status == 'ok'


# -- the watchdog -----------------------------------------------------------------------------
@pytest.mark.parametrize(('now', 'stamp', 'status', 'age'), [
    (100 * MS, 100 * MS, 'ok', 0.0),
    (150 * MS, 100 * MS, 'ok', 0.05),  # exactly the timeout: still usable
    (150 * MS + 1, 100 * MS, 'stale', 0.050000001),  # 1 ns older than the timeout
    (400 * MS, 100 * MS, 'stale', 0.3),
    (100 * MS, 140 * MS, 'ok', -0.04),  # a little in the future (clock skew): usable
    (100 * MS, 150 * MS + 1, 'stale', -0.050000001),  # in the future beyond the timeout
    (0, 10 * 10 ** 9, 'stale', -10.0),
])
def test_watchdog_refuses_stale_and_future_estimates(now, stamp, status, age):
    command = law(timeout=0.05).compute(now, stamp, [[1.0, 1.0], [1.0, 1.0]])
    assert command.status == status
    assert command.age == pytest.approx(age, abs=1e-12)
    if status == 'ok':
        assert np.all(command.effort != 0.0)
    else:
        np.testing.assert_array_equal(command.effort, [0.0, 0.0])


@pytest.mark.parametrize(('x_hat', 'x_ref', 'u_ff'), [
    ([[np.nan, 0.0], [0.0, 0.0]], None, None),
    ([[0.0, np.inf], [0.0, 0.0]], None, None),
    ([[0.0, 0.0], [0.0, 0.0]], [[0.0, 0.0], [np.nan, 0.0]], None),
    ([[0.0, 0.0], [0.0, 0.0]], None, [0.0, -np.inf]),
    ([[1e308, 0.0], [0.0, 0.0]], [[-1e308, 0.0], [0.0, 0.0]], None),  # overflows to inf
])
def test_non_finite_estimate_reference_or_feedforward_gives_zero_torque(x_hat, x_ref, u_ff):
    with np.errstate(over='ignore', invalid='ignore'):
        command = law(lo=-10.0, hi=10.0).compute(0, 0, x_hat, x_ref, u_ff)
    assert command.status == 'non_finite'
    assert command.age == 0.0  # the estimate's age is reported with the reason
    np.testing.assert_array_equal(command.effort, [0.0, 0.0])


@pytest.mark.parametrize(('age_ns', 'status'), [(20 * 10 ** 9, 'ok'), (20 * 10 ** 9 + 1, 'stale'),
                                                (-20 * 10 ** 9 - 1, 'stale')])
def test_watchdog_is_exact_to_the_nanosecond_at_a_long_timeout(age_ns, status):
    now = 30 * 10 ** 9
    assert law(timeout=20.0).compute(now, now - age_ns, [[1.0, 0.0], [1.0, 0.0]]).status == status


@pytest.mark.parametrize(('stamp', 'x_hat'), [(None, [[0.0, 0.0], [0.0, 0.0]]), (0, None)])
def test_no_estimate_gives_zero_torque(stamp, x_hat):
    command = law().compute(0, stamp, x_hat)
    assert command.status == 'no_estimate'
    assert command.age is None
    np.testing.assert_array_equal(command.effort, [0.0, 0.0])


def test_zero_torque_is_a_fresh_array_each_time():
    feedback = law(timeout=0.01)
    first = feedback.compute(10 ** 9, 0, [[0.0, 0.0], [0.0, 0.0]]).effort
    first[0] = 99.0
    np.testing.assert_array_equal(feedback.compute(10 ** 9, 0, None).effort, [0.0, 0.0])


@pytest.mark.parametrize(('kwargs', 'match'), [
    ({'effort_min': [0.0, 5.0], 'effort_max': [1.0, 4.0]},
     r'effort_min must be <= effort_max for every joint; found \[0\.0, 5\.0\] and \[1\.0, 4\.0\]'),
    ({'effort_min': np.nan}, r'effort_min must be <= effort_max .*found \[nan, nan\]'),
    ({'effort_max': [1.0, np.nan]}, r'effort_min must be <= effort_max .*\[1\.0, nan\]'),
    ({'timeout': 0.0}, r'timeout must be finite and > 0 \(s\); found 0\.0'),
    ({'timeout': -1.0}, 'timeout must be finite and > 0'),
    ({'timeout': np.nan}, 'timeout must be finite and > 0'),
])
def test_state_feedback_refuses_bad_limits_and_timeouts(kwargs, match):
    options = {'effort_min': -1.0, 'effort_max': 1.0, 'timeout': 0.1} | kwargs
    with pytest.raises(ModelError, match=match):
        StateFeedback(K2, **options)


def test_equal_limits_hold_the_effort_there():
    command = law(lo=[0.5, -2.0], hi=[0.5, -2.0]).compute(0, 0, [[10.0, 0.0], [-10.0, 0.0]])
    assert command.status == 'ok'
    np.testing.assert_array_equal(command.effort, [0.5, -2.0])


def test_infinite_limits_mean_no_limit():
    command = law(lo=-np.inf, hi=np.inf).compute(0, 0, [[-1e6, 0.0], [1e6, 0.0]])
    np.testing.assert_allclose(command.effort, [3e6, -1e7])


def test_state_feedback_dimensions():
    assert law().n_joints == 2
    assert StateFeedback([3.0, 2.0], effort_min=-1, effort_max=1, timeout=0.1).n_joints == 1


# -- reference --------------------------------------------------------------------------------
@pytest.mark.parametrize(('t', 'expected'), [(0.0, [0.1, -1.0]), (0.999, [0.1, -1.0]),
                                             (1.0, [0.6, 1.0]), (5.0, [0.6, 1.0])])
def test_step_reference(t, expected):
    ref = Reference('step', np.array([0.1, -1.0]), np.array([0.5, 2.0]), step_time=1.0)
    x_ref, u_ff = ref.at(t)
    np.testing.assert_allclose(x_ref[:, 0], expected, rtol=1e-15)
    np.testing.assert_array_equal(x_ref[:, 1], [0.0, 0.0])
    np.testing.assert_array_equal(u_ff, [0.0, 0.0])


@pytest.mark.parametrize('t', [0.0, 0.3, 1.25, 7.0])
def test_sine_reference_and_its_derivative(t):
    offset, amplitude, f = np.array([0.2, 0.0]), np.array([0.5, -1.0]), 0.8
    ref = Reference('sine', offset, amplitude, frequency=f)
    x_ref, _ = ref.at(t)
    w = 2 * np.pi * f
    # the reference takes sin and cos of the phase within one period, 2 pi frac(f t): it
    # differs from np.sin(w t) by the rounding of w t, up to ulp(w t) / 2 (1.8e-15 at 7 s)
    atol = 1e-15 + 0.5 * np.spacing(w * t) * np.abs(amplitude).max() * max(w, 1.0)
    np.testing.assert_allclose(x_ref[:, 0], offset + amplitude * np.sin(w * t), rtol=1e-14,
                               atol=atol)
    np.testing.assert_allclose(x_ref[:, 1], amplitude * w * np.cos(w * t), rtol=1e-14, atol=atol)


def test_constant_reference():
    x_ref, u_ff = Reference('constant', np.array([0.3]), np.array([9.0])).at(4.0, np.array([0.5]),
                                                                             np.array([2.0]))
    np.testing.assert_array_equal(x_ref, [[0.3, 0.0]])
    np.testing.assert_array_equal(u_ff, [0.0])


@pytest.mark.parametrize('t', [0.0, 0.4, 2.1])
def test_feedforward_inverts_the_joint_model(t):
    damping, gain = np.array([0.5, 3.0]), np.array([1.0, 0.25])
    amplitude, f = np.array([0.5, 2.0]), 1.5
    ref = Reference('sine', np.zeros(2), amplitude, frequency=f)
    x_ref, u_ff = ref.at(t, damping, gain)
    w = 2 * np.pi * f
    acc = -amplitude * w ** 2 * np.sin(w * t)
    # q'' = -d q' + b u  =>  u_ff = (q_ref'' + d q_ref') / b
    np.testing.assert_allclose(u_ff, (acc + damping * x_ref[:, 1]) / gain, rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(-damping * x_ref[:, 1] + gain * u_ff, acc, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize(('damping', 'gain'), [(np.array([0.5]), None), (None, np.array([2.0]))])
def test_feedforward_needs_both_damping_and_gain(damping, gain):
    _, u_ff = Reference('sine', np.zeros(1), np.ones(1), frequency=1.0).at(0.1, damping, gain)
    np.testing.assert_array_equal(u_ff, [0.0])


def test_step_feedforward_is_zero_off_the_step():
    ref = Reference('step', np.zeros(1), np.ones(1), step_time=1.0)
    _, u_ff = ref.at(2.0, np.array([0.5]), np.array([1.0]))
    np.testing.assert_array_equal(u_ff, [0.0])


# -- tracking -------------------------------------------------------------------------------
DAMPING, GAIN = np.array([0.5, 2.0]), np.array([1.0, 0.5])
MODELS = [joint_model(d, b) for d, b in zip(DAMPING, GAIN, strict=True)]
SINE = Reference('sine', np.array([0.1, -0.2]), np.array([0.5, 0.3]), frequency=0.5)


def _closed_loop(t, z, feedback, feedforward):
    x = z.reshape(2, 2)
    x_ref, u_ff = SINE.at(t, DAMPING, GAIN) if feedforward else (SINE.at(t)[0], None)
    u = feedback.compute(0, 0, x, x_ref, u_ff).effort  # the state is measured (x_hat = x)
    return np.concatenate([m.A @ x[i] + m.B[:, 0] * u[i] for i, m in enumerate(MODELS)])


@pytest.mark.parametrize('start_error', [[[0.0, 0.0], [0.0, 0.0]], [[0.3, -1.0], [-0.2, 0.5]]])
def test_feedforward_makes_the_tracking_error_obey_the_feedback_dynamics(start_error):
    feedback = law(timeout=1.0)
    e0 = np.array(start_error)
    z0 = (SINE.at(0.0)[0] + e0).ravel()
    times = np.linspace(0.0, 8.0, 17)
    sol = scipy.integrate.solve_ivp(_closed_loop, (0.0, 8.0), z0, t_eval=times,
                                    args=(feedback, True), rtol=1e-11, atol=1e-12)
    assert sol.success
    for k, t in enumerate(times):
        error = sol.y[:, k].reshape(2, 2) - SINE.at(t)[0]
        for i, m in enumerate(MODELS):  # e(t) = expm((A - B K) t) e0
            expected = scipy.linalg.expm((m.A - m.B @ K2[i:i + 1]) * t) @ e0[i]
            np.testing.assert_allclose(error[i], expected, rtol=0, atol=1e-8)


def test_without_feedforward_the_sine_is_not_tracked():
    sol = scipy.integrate.solve_ivp(_closed_loop, (0.0, 8.0), SINE.at(0.0)[0].ravel(),
                                    t_eval=np.linspace(4.0, 8.0, 81),
                                    args=(law(timeout=1.0), False), rtol=1e-9, atol=1e-11)
    errors = [sol.y[:, k].reshape(2, 2)[:, 0] - SINE.at(t)[0][:, 0] for k, t in enumerate(sol.t)]
    assert np.max(np.abs(errors)) > 0.05


def _sampled_tracking_error(dt, horizon=6.0, settle=3.0):
    """Largest error after ``settle`` s of the zoh plant under the sampled law at period dt."""
    feedback = law(timeout=1.0)
    steps = [discretize(m, dt) for m in MODELS]
    x = SINE.at(0.0)[0].copy()
    worst = 0.0
    for k in range(round(horizon / dt)):
        x_ref, u_ff = SINE.at(k * dt, DAMPING, GAIN)
        if k * dt >= settle:
            worst = max(worst, float(np.max(np.abs(x - x_ref))))
        u = feedback.compute(0, 0, x, x_ref, u_ff).effort  # held over the period
        x = np.stack([d.Ad @ x[i] + d.Bd[:, 0] * u[i] for i, d in enumerate(steps)])
    return worst


def test_sampled_feedforward_tracking_error_vanishes_linearly_with_dt():
    errors = np.array([_sampled_tracking_error(dt) for dt in (4e-3, 2e-3, 1e-3)])
    assert errors[-1] < 5e-3
    np.testing.assert_allclose(errors[:-1] / errors[1:], 2.0, rtol=0.05)


@pytest.mark.parametrize('compiled', [True, False], ids=['compiled', 'interpreted'])
@pytest.mark.parametrize('seed', range(6))
def test_the_compiled_law_gives_numpys_floats_to_the_bit(seed, compiled, monkeypatch):
    """feedback_torque against the law in numpy's operations, clipping included.

    Compiled, and as the Python function numba compiles (what NUMBA_DISABLE_JIT runs).
    """
    from joint_observer.core import exact
    from joint_observer.core.plant import control

    if not compiled:
        monkeypatch.setattr(control, 'feedback_torque',
                            getattr(control.feedback_torque, 'py_func', control.feedback_torque))

    rng = np.random.default_rng(seed)
    N, n = 5, 2 + seed % 2
    K = rng.normal(0.0, 20.0, (N, n))
    x, x_ref = rng.normal(0.0, 1.0, (N, n)), rng.normal(0.0, 1.0, (N, n))
    u_ff = rng.normal(0.0, 5.0, N)
    lo, hi = -rng.uniform(0.0, 20.0, N), rng.uniform(0.0, 20.0, N)
    feedback = StateFeedback(K, effort_min=lo, effort_max=hi, timeout=1.0)
    for ref, ff in ((x_ref, u_ff), (x_ref, None), (None, u_ff), (None, None)):
        error = x if ref is None else x - ref
        u = -exact.rowdot(K, error)
        u = u if ff is None else u + ff
        got = feedback.compute(0, 0, x, ref, ff)
        assert got.status == 'ok'
        np.testing.assert_array_equal(got.effort, np.clip(u, lo, hi))
        assert np.signbit(got.effort).tolist() == np.signbit(np.clip(u, lo, hi)).tolist()


@pytest.mark.parametrize('shape', [(2,), (3, 2), (2, 1)])
def test_an_estimate_of_the_wrong_shape_is_refused_by_name(shape):
    with pytest.raises(ModelError, match=r'x_hat must be \(N, n\)'):
        law().compute(0, 0, np.zeros(shape))
