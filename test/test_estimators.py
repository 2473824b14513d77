"""joint_observer.core.estimators: the interface, exact recursions, statistics on long runs.

The statistical tests run N identical, independent joints side by side (the estimators and
the simulator are vectorized over joints) and compare a measured variance with its theory
within 4 standard errors of the estimate, the standard error computed from the error's own
autocorrelation (finite differences: MA(1); Kalman: the AR(1) of its error recursion).
"""

from __future__ import annotations

import numpy as np
import pytest

from joint_observer.core.errors import ModelError
from joint_observer.core.estimators import (
    NS_PER_S,
    SETTLE_STEPS,
    Estimator,
    EstimatorError,
    FiniteDifference,
    Kalman,
    Luenberger,
    dt_key,
)
from joint_observer.core.linear.design import (
    observer_gain,
    steady_state_kalman,
    white_acceleration_noise,
)
from joint_observer.core.linear.system import LinearModel, discretize, discretize_process_noise
from joint_observer.core.models.damped_joint import joint_model
from joint_observer.core.plant.simulation import JointSimulator

MS = 1_000_000  # ns
LESSON = joint_model(0.5, 1.0)
LESSON_L = np.array([[5.0], [6.0]])
KINDS = ('finite_difference', 'luenberger', 'kalman')


def make(kind, models=(LESSON,), *, discretization='zoh', steady_state=True, L=LESSON_L,
         q=1.0, R=1e-4):
    """One estimator of ``kind`` for ``models``."""
    models = list(models)
    if kind == 'finite_difference':
        return FiniteDifference(models, discretization=discretization)
    if kind == 'luenberger':
        return Luenberger(models, L, discretization=discretization)
    return Kalman(models, white_acceleration_noise(q) if np.isscalar(q) else q, R,
                  steady_state=steady_state, discretization=discretization)


ALL_VARIANTS = {
    'finite_difference': {'kind': 'finite_difference'},
    'luenberger_zoh': {'kind': 'luenberger'},
    'luenberger_euler': {'kind': 'luenberger', 'discretization': 'euler'},
    'kalman_steady_zoh': {'kind': 'kalman'},
    'kalman_steady_euler': {'kind': 'kalman', 'discretization': 'euler'},
    'kalman_propagated': {'kind': 'kalman', 'steady_state': False},
}


def _stream(T, N, seed, dt_ns=MS):
    """Seeded stamps (T,), positions (T, N) and efforts (T, N) of a noisy moving joint."""
    rng = np.random.default_rng(seed)
    stamps = 5 * NS_PER_S + dt_ns * np.arange(T, dtype=np.int64)
    t = (stamps - stamps[0]) / NS_PER_S
    positions = np.sin(2.0 * t)[:, None] + 0.3 * np.arange(N) + 0.01 * rng.standard_normal((T, N))
    efforts = rng.normal(size=(T, N))
    return stamps, positions, efforts


def _run(est, stamps, positions, efforts):
    return np.stack([est.update(int(s), p, u).state
                     for s, p, u in zip(stamps, positions, efforts, strict=True)])


# -- the interface ----------------------------------------------------------------------------
@pytest.mark.parametrize('variant', ALL_VARIANTS.values(), ids=ALL_VARIANTS.keys())
def test_first_sample_initializes_position_with_zero_velocity(variant):
    models = [LESSON, joint_model(2.0, 3.0)]
    kwargs = dict(variant)
    est = make(kwargs.pop('kind'), models, **kwargs)
    assert not est.initialized
    estimate = est.update(7 * MS, [0.25, -1.5], [1.0, 2.0])
    assert est.initialized
    np.testing.assert_array_equal(estimate.state, [[0.25, 0.0], [-1.5, 0.0]])
    np.testing.assert_array_equal(estimate.position, [0.25, -1.5])
    np.testing.assert_array_equal(estimate.velocity, [0.0, 0.0])
    np.testing.assert_array_equal(estimate.effort, [1.0, 2.0])
    assert estimate.stamp == 7 * MS == est.stamp


@pytest.mark.parametrize('kind', KINDS)
def test_reset_with_x0_starts_from_it_and_forgets_it_at_the_next_reset(kind):
    est = make(kind)
    est.update(0, [3.0])
    est.update(MS, [3.1])
    est.reset(x0=[[1.0, -2.0]])
    assert not est.initialized
    np.testing.assert_array_equal(est.update(5 * MS, [0.5]).state, [[1.0, -2.0]])
    est.reset()
    np.testing.assert_array_equal(est.update(6 * MS, [0.5]).state, [[0.5, 0.0]])


def test_kalman_reset_with_P0_starts_from_it_and_default_is_R_and_velocity_std():
    est = Kalman([LESSON, LESSON], white_acceleration_noise(1.0), [1e-4, 4e-4],
                 steady_state=False, initial_velocity_std=3.0)
    np.testing.assert_array_equal(est.update(0, [0.0, 0.0]).covariance,
                                  [np.diag([1e-4, 9.0]), np.diag([4e-4, 9.0])])
    P0 = np.array([[2e-4, 1e-5], [1e-5, 0.5]])
    est.reset(x0=[[0.1, 0.2], [0.3, 0.4]], P0=P0)
    estimate = est.update(10 * MS, [9.0, 9.0])
    np.testing.assert_array_equal(estimate.state, [[0.1, 0.2], [0.3, 0.4]])
    np.testing.assert_array_equal(estimate.covariance, [P0, P0])


@pytest.mark.parametrize(('x0', 'P0', 'error', 'match'), [
    ([[1.0, 2.0, 3.0]], None, ModelError, r'Incompatible dimensions of x0; expected \(1, 2\)'),
    ([[np.nan, 0.0]], None, ModelError, 'x0 must be finite'),
    (None, np.eye(3), EstimatorError,
     r'P0 must be finite with shape \(2, 2\) or \(1, 2, 2\); found \(3, 3\)'),
    (None, np.full((2, 2), np.inf), EstimatorError, 'P0 must be finite'),
])
def test_reset_refuses_a_bad_x0_or_P0(x0, P0, error, match):
    est = make('kalman')
    with pytest.raises(error, match=match):
        est.reset(x0=x0, P0=P0)


@pytest.mark.parametrize('kind', KINDS)
@pytest.mark.parametrize('stamp', [10 * MS, 10 * MS - 1, 0])
def test_stamp_not_increasing_raises_and_keeps_the_state(kind, stamp):
    est = make(kind)
    est.update(9 * MS, [0.0])
    before = est.update(10 * MS, [0.01]).state
    with pytest.raises(EstimatorError,
                       match=rf'stamp must increase: last {10 * MS} ns, found {stamp} ns'):
        est.update(stamp, [0.02])
    np.testing.assert_array_equal(est.x, before)
    assert est.stamp == 10 * MS
    est.update(11 * MS, [0.02])  # a later stamp goes on


@pytest.mark.parametrize('kind', KINDS)
@pytest.mark.parametrize('bad', [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize('initialized', [False, True])
def test_non_finite_position_or_effort_raises_and_keeps_the_state(kind, bad, initialized):
    est = make(kind, [LESSON, LESSON])
    if initialized:
        est.update(0, [0.0, 0.0])
    before = None if est.x is None else est.x.copy()
    with pytest.raises(EstimatorError, match=r'position must be finite; found \[0\.0, '):
        est.update(MS, [0.0, bad])
    with pytest.raises(EstimatorError, match=r'effort must be finite; found \['):
        est.update(MS, [0.0, 0.0], [bad, 0.0])
    assert est.initialized is initialized
    if before is not None:
        np.testing.assert_array_equal(est.x, before)


@pytest.mark.parametrize('kind', KINDS)
def test_wrong_number_of_values_raises(kind):
    est = make(kind, [LESSON, LESSON])
    with pytest.raises(EstimatorError, match=r'position: expected 2 values; found shape \(3,\)'):
        est.update(0, [0.0, 0.0, 0.0])
    with pytest.raises(EstimatorError, match=r'effort: expected 2 values; found shape \(1,\)'):
        est.update(0, [0.0, 0.0], [1.0])


@pytest.mark.parametrize('kind', KINDS)
def test_first_sample_without_position_raises(kind):
    est = make(kind)
    with pytest.raises(EstimatorError, match='the first sample after a reset needs a position'):
        est.update(0, None)


def test_luenberger_predict_only_holds_the_last_measurement():
    est = make('luenberger')
    est.update(0, [0.2])
    x1 = est.update(MS, [0.3], [0.5]).state[0]
    F, Gu, Gy = (m[0] for m in est._discretize(1e-3))
    estimate = est.update(2 * MS, None, [1.0])
    # x_hat[k] = F x_hat[k-1] + Gu u + Gy y_held, y_held = 0.3
    np.testing.assert_allclose(estimate.state[0], F @ x1 + Gu[:, 0] * 1.0 + Gy[:, 0] * 0.3,
                               rtol=1e-14)
    assert estimate.innovation is None


@pytest.mark.parametrize('steady_state', [True, False])
def test_kalman_predict_only_is_the_model_prediction(steady_state):
    est = make('kalman', steady_state=steady_state)
    est.update(0, [0.2])
    previous = est.update(MS, [0.3], [0.5])
    x1, P1 = previous.state[0], previous.covariance[0]
    d = discretize(LESSON, 2e-3)
    Qd = discretize_process_noise(LESSON.A, white_acceleration_noise(1.0), 2e-3)
    estimate = est.update(3 * MS, None, [1.0])
    np.testing.assert_allclose(estimate.state[0], d.Ad @ x1 + d.Bd[:, 0], rtol=1e-13)
    assert estimate.innovation is None
    if not steady_state:  # P- = Ad P Ad' + Qd
        np.testing.assert_allclose(estimate.covariance[0], d.Ad @ P1 @ d.Ad.T + Qd, rtol=1e-12)
        np.testing.assert_allclose(est.P[0], d.Ad @ P1 @ d.Ad.T + Qd, rtol=1e-12)


def test_finite_difference_predict_only_extrapolates_then_differences_over_the_real_interval():
    est = make('finite_difference')
    est.update(0, [0.0])
    np.testing.assert_allclose(est.update(MS, [0.001]).state, [[0.001, 1.0]])
    np.testing.assert_allclose(est.update(2 * MS, None).state, [[0.002, 1.0]])
    np.testing.assert_allclose(est.update(4 * MS, None).state, [[0.004, 1.0]])
    # the next reading is differenced against the last one, 4 ms before: (0.005 - 0.001) / 4 ms
    np.testing.assert_allclose(est.update(5 * MS, [0.005]).state, [[0.005, 1.0]], rtol=1e-12)


@pytest.mark.parametrize('dt_ns', [MS, 250_000, 20 * MS])
def test_finite_difference_is_the_difference_quotient(dt_ns):
    stamps, positions, _ = _stream(50, 2, seed=4, dt_ns=dt_ns)
    out = make('finite_difference', [LESSON, LESSON]).batch(stamps, positions)
    np.testing.assert_array_equal(out.position, positions)
    np.testing.assert_array_equal(out.velocity[0], [0.0, 0.0])
    np.testing.assert_allclose(out.velocity[1:], np.diff(positions, axis=0) / (dt_ns / NS_PER_S),
                               rtol=1e-12)


# -- vectorized over joints, batch ----------------------------------------------------------
VECTOR_MODELS = [joint_model(0.5, 1.0), joint_model(0.0, 2.0), joint_model(4.0, 0.5)]
VECTOR_L = np.array([[[5.0], [6.0]], [[20.0], [100.0]], [[3.0], [1.0]]])
VECTOR_Q = np.stack([white_acceleration_noise(q) for q in (1.0, 50.0, 0.1)])
VECTOR_R = np.array([1e-4, 1e-6, 4e-4])


def _vector_and_single(kind, discretization, steady_state):
    if kind == 'luenberger':
        vector = Luenberger(VECTOR_MODELS, VECTOR_L, discretization=discretization)
        singles = [Luenberger([m], VECTOR_L[i], discretization=discretization)
                   for i, m in enumerate(VECTOR_MODELS)]
    elif kind == 'kalman':
        vector = Kalman(VECTOR_MODELS, VECTOR_Q, VECTOR_R, steady_state=steady_state,
                        discretization=discretization)
        singles = [Kalman([m], VECTOR_Q[i], VECTOR_R[i], steady_state=steady_state,
                          discretization=discretization) for i, m in enumerate(VECTOR_MODELS)]
    else:
        vector = FiniteDifference(VECTOR_MODELS)
        singles = [FiniteDifference([m]) for m in VECTOR_MODELS]
    return vector, singles


@pytest.mark.parametrize(('kind', 'discretization', 'steady_state'), [
    ('finite_difference', 'zoh', True),
    ('luenberger', 'zoh', True),
    ('luenberger', 'euler', True),
    ('kalman', 'zoh', True),
    ('kalman', 'euler', True),
    ('kalman', 'zoh', False),
])
def test_vector_of_joints_equals_each_joint_alone(kind, discretization, steady_state):
    stamps, positions, efforts = _stream(300, 3, seed=11)
    stamps = stamps + np.cumsum(np.random.default_rng(12).integers(0, 3, size=300) * MS)
    vector, singles = _vector_and_single(kind, discretization, steady_state)
    together = _run(vector, stamps, positions, efforts)
    for i, single in enumerate(singles):
        alone = _run(single, stamps, positions[:, i:i + 1], efforts[:, i:i + 1])
        np.testing.assert_allclose(together[:, i], alone[:, 0], rtol=1e-12, atol=1e-12)


def _batch_case(variant, constant_dt, n, seed):
    """(kind, kwargs, two joint models, a stream of n samples, jittered unless constant_dt)."""
    stamps, positions, efforts = _stream(n, 2, seed=seed)
    if not constant_dt:
        jitter = np.random.default_rng(seed + 1).integers(0, 3, size=n) * MS // 2
        stamps = stamps + np.cumsum(jitter)
    kwargs = dict(variant)
    kind = kwargs.pop('kind')
    return kind, kwargs, [LESSON, joint_model(1.0, 2.0)], (stamps, positions, efforts)


@pytest.mark.parametrize('variant', ALL_VARIANTS.values(), ids=ALL_VARIANTS.keys())
@pytest.mark.parametrize('constant_dt', [True, False])
def test_batch_equals_step_by_step(variant, constant_dt):
    kind, kwargs, models, (stamps, positions, efforts) = _batch_case(variant, constant_dt,
                                                                     400, seed=5)
    stepped = _run(make(kind, models, **kwargs), stamps, positions, efforts)
    batched = make(kind, models, **kwargs)
    out = batched.batch(stamps, positions, efforts)
    np.testing.assert_allclose(out.state, stepped, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(out.stamps, stamps)
    np.testing.assert_array_equal(out.position, out.state[:, :, 0])
    np.testing.assert_array_equal(out.velocity, out.state[:, :, 1])
    # batch continues from the current state
    _, more_positions, _ = _stream(10, 2, seed=7)
    more_stamps = stamps[-1] + 20 * MS + MS * np.arange(10)  # euler is stable at 20 ms
    expected = _run(make(kind, models, **kwargs), np.concatenate([stamps, more_stamps]),
                    np.concatenate([positions, more_positions]),
                    np.concatenate([efforts, np.zeros((10, 2))]))[-10:]
    np.testing.assert_allclose(batched.batch(more_stamps, more_positions).state, expected,
                               rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize('variant', ALL_VARIANTS.values(), ids=ALL_VARIANTS.keys())
def test_batch_after_predict_only_steps_equals_step_by_step(variant):
    stamps, positions, efforts = _stream(60, 2, seed=15)
    kwargs = dict(variant)
    kind = kwargs.pop('kind')
    stepped, batched = make(kind, [LESSON] * 2, **kwargs), make(kind, [LESSON] * 2, **kwargs)
    for est in (stepped, batched):
        est.update(int(stamps[0]), positions[0])
        est.update(int(stamps[1]), None, efforts[1])
        est.update(int(stamps[2]), None, efforts[2])
    expected = _run(stepped, stamps[3:], positions[3:], efforts[3:])
    np.testing.assert_allclose(batched.batch(stamps[3:], positions[3:], efforts[3:]).state,
                               expected, rtol=1e-12, atol=1e-12)
    assert batched.stamp == stepped.stamp == stamps[-1]


# -- variable dt ------------------------------------------------------------------------------
def _manual_luenberger(discretization, dt):
    """(Ad, Bd, Ld) built by hand: eig(Ad - Ld C) = exp(eig(A - L C) dt) under zoh."""
    if discretization == 'euler':
        return np.eye(2) + dt * LESSON.A, dt * LESSON.B, dt * LESSON_L
    d = discretize(LESSON, dt)
    z = np.exp(np.linalg.eigvals(LESSON.A - LESSON_L @ LESSON.C) * dt)
    return d.Ad, d.Bd, observer_gain(d.Ad, LESSON.C, z)


@pytest.mark.parametrize('discretization', ['zoh', 'euler'])
def test_luenberger_alternating_dt_equals_manual_steps_with_two_models(discretization):
    dts_ns = [MS, 3 * MS]
    stamps = np.cumsum([0] + [dts_ns[k % 2] for k in range(199)])
    _, positions, efforts = _stream(200, 1, seed=8)
    out = make('luenberger', discretization=discretization).batch(stamps, positions, efforts)
    mats = {dt_ns: _manual_luenberger(discretization, dt_ns / NS_PER_S) for dt_ns in dts_ns}
    x, y_last = np.array([positions[0, 0], 0.0]), positions[0, 0]
    for k in range(1, 200):
        Ad, Bd, Ld = mats[stamps[k] - stamps[k - 1]]
        # x_hat[k] = Ad x_hat + Bd u + Ld (y[k-1] - C x_hat)
        x = Ad @ x + Bd[:, 0] * efforts[k, 0] + Ld[:, 0] * (y_last - x[0])
        y_last = positions[k, 0]
        np.testing.assert_allclose(out.state[k, 0], x, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize('steady_state', [True, False])
def test_kalman_alternating_dt_equals_manual_steps_with_two_models(steady_state):
    q, R = 2.0, 1e-4
    dts_ns = [MS, 4 * MS]
    stamps = np.cumsum([0] + [dts_ns[k % 2] for k in range(149)])
    _, positions, efforts = _stream(150, 1, seed=9)
    out = make('kalman', q=q, R=R, steady_state=steady_state).batch(stamps, positions, efforts)
    C = LESSON.C
    x = np.array([positions[0, 0], 0.0])
    P = np.diag([R, 1.0])
    models = {}
    for dt_ns in dts_ns:  # the two discrete models, built by hand
        d = discretize(LESSON, dt_ns / NS_PER_S)
        Qd = discretize_process_noise(LESSON.A, white_acceleration_noise(q), dt_ns / NS_PER_S)
        models[dt_ns] = d, Qd
    for k in range(1, 150):
        d, Qd = models[stamps[k] - stamps[k - 1]]
        x_pred = d.Ad @ x + d.Bd[:, 0] * efforts[k, 0]  # x- = Ad x + Bd u
        # from P0, and the dt changes every step: the steady-state filter never settles
        P_pred = d.Ad @ P @ d.Ad.T + Qd  # P- = Ad P Ad' + Qd
        G = P_pred @ C.T / (C @ P_pred @ C.T + R)  # G = P- C' S^-1
        P = (np.eye(2) - G @ C) @ P_pred
        x = x_pred + G[:, 0] * (positions[k, 0] - x_pred[0])
        np.testing.assert_allclose(out.state[k, 0], x, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize(('dt_ns', 'key'), [
    (1_000_000, 1_000_000), (1_000_499, 1_000_000), (1_000_500, 1_001_000),
    (999_501, 1_000_000), (2_500_000, 2_500_000), (64_000, 64_000), (63_999, 63_999), (1, 1)])
def test_dt_key_rounds_to_whole_microseconds_from_64_us(dt_ns, key):
    assert dt_key(dt_ns) == key


def test_jittered_stamps_make_a_few_dozen_discretizations_not_one_per_message():
    rng = np.random.default_rng(3)
    stamps = 5 * NS_PER_S + np.cumsum(MS + rng.integers(-20_000, 20_001, size=3000))
    est = make('luenberger')
    for s in stamps:
        est.update(int(s), [0.0])
    assert len(est._cache._items) <= 41  # 0.98 .. 1.02 ms in whole microseconds
    grid = make('luenberger')  # and a whole-microsecond grid is stepped at its exact dt
    for k in range(5):
        grid.update(5 * NS_PER_S + k * 1_250_000, [0.0])
    assert list(grid._cache._items) == [1_250_000]


def test_steady_state_kalman_propagates_p_across_an_irregular_step_and_settles_again():
    stamps, positions, efforts = _stream(1300, 1, seed=4)
    stamps[300:] += 4 * MS  # one 5 ms step between 1 ms ones
    est = make('kalman', q=2.0, R=1e-4)
    _run(est, stamps[:300], positions[:300], efforts[:300])
    _, P1 = est.steady_state_design(MS / NS_PER_S)
    np.testing.assert_array_equal(est.P, P1)  # a regular stream: at the DARE's steady state
    x_before = est.x[0].copy()
    gap = est.update(int(stamps[300]), positions[300], efforts[300])
    d = discretize(LESSON, 5 * MS / NS_PER_S)  # the gap step, by hand: P from P_ss, propagated
    Qd = discretize_process_noise(LESSON.A, white_acceleration_noise(2.0), 5 * MS / NS_PER_S)
    P_pred = d.Ad @ P1[0] @ d.Ad.T + Qd
    G = P_pred[:, :1] / (P_pred[0, 0] + 1e-4)
    x_pred = d.Ad @ x_before + d.Bd[:, 0] * efforts[300, 0]
    np.testing.assert_allclose(gap.state[0], x_pred + G[:, 0] * (positions[300, 0] - x_pred[0]),
                               rtol=1e-12)
    assert not np.allclose(gap.covariance, P1, rtol=1e-3)
    settled_at = None
    for k in range(301, 1300):
        est.update(int(stamps[k]), positions[k], efforts[k])
        if settled_at is None and np.array_equal(est.P, P1):
            settled_at = k
    assert settled_at is not None, 'never back at the steady state'
    assert settled_at - 300 >= SETTLE_STEPS
    np.testing.assert_array_equal(est.P, P1)  # and it stays there


def test_steady_state_kalman_on_jittered_stamps_solves_one_dare_and_matches_propagated_p():
    rng = np.random.default_rng(12)
    dts = MS + rng.integers(-100_000, 100_000, size=1999)  # +-10 % jitter, every dt new
    stamps = 5 * NS_PER_S + np.concatenate([[0], np.cumsum(dts)])
    _, positions, efforts = _stream(2000, 1, seed=5)
    steady, varying = make('kalman', q=2.0), make('kalman', q=2.0, steady_state=False)
    xs, xv = _run(steady, stamps, positions, efforts), _run(varying, stamps, positions, efforts)
    # no DARE per new dt: never SETTLE_STEPS steps at one dt, so none is solved at all
    assert len(steady._designs._items) == 0
    assert np.all(np.isfinite(xs))
    # both propagate P from P0 at every step: the very same floats
    np.testing.assert_array_equal(xs, xv)


@pytest.mark.parametrize('pattern', [(1, 50), (1, 1, 7), (3, 1)])
def test_steady_state_kalman_under_switching_dts_matches_the_time_varying_filter(pattern):
    steps = [pattern[k % len(pattern)] * MS for k in range(1499)]
    stamps = 5 * NS_PER_S + np.concatenate([[0], np.cumsum(steps)])
    _, positions, efforts = _stream(1500, 2, seed=6)
    models = [LESSON, joint_model(3.0, 2.0)]
    steady = Kalman(models, white_acceleration_noise(5.0), 1e-4)
    varying = Kalman(models, white_acceleration_noise(5.0), 1e-4, steady_state=False)
    xs, xv = _run(steady, stamps, positions, efforts), _run(varying, stamps, positions, efforts)
    assert np.all(np.abs(xs) < 10.0)
    np.testing.assert_allclose(xs[-100:], xv[-100:], rtol=1e-9, atol=1e-12)


def test_finite_difference_alternating_dt():
    stamps = np.cumsum([0] + [(MS, 5 * MS)[k % 2] for k in range(99)])
    _, positions, _ = _stream(100, 1, seed=10)
    out = make('finite_difference').batch(stamps, positions)
    np.testing.assert_allclose(out.velocity[1:, 0],
                               np.diff(positions[:, 0]) / (np.diff(stamps) / NS_PER_S), rtol=1e-12)


def _count_discretizations(monkeypatch, cls):
    calls = []
    original = cls._discretize

    def counting(self, dt):
        calls.append(dt)
        return original(self, dt)

    monkeypatch.setattr(cls, '_discretize', counting)
    return calls


@pytest.mark.parametrize('variant', [v for k, v in ALL_VARIANTS.items() if 'finite' not in k],
                         ids=[k for k in ALL_VARIANTS if 'finite' not in k])
def test_discretization_is_computed_once_per_dt(monkeypatch, variant):
    kwargs = dict(variant)
    kind = kwargs.pop('kind')
    calls = _count_discretizations(monkeypatch, Luenberger if kind == 'luenberger' else Kalman)
    est = make(kind, **kwargs)
    stamps = np.cumsum([0] + [(MS, 2 * MS)[k % 2] for k in range(299)])
    est.batch(stamps, np.zeros((300, 1)))
    if kind == 'kalman' and kwargs.get('discretization', 'zoh') == 'zoh':
        # the kernel builds a new dt's slot itself (core/linear/compiled_zoh.py), once
        assert calls == []
        assert sorted(est.tables.dts[:est.tables.n_slots]) == [MS, 2 * MS]
        return
    assert sorted(calls) == [1e-3, 2e-3]
    assert est._cache.get(MS) is est._cache.get(MS)  # the very same matrices
    assert len(calls) == 2


def test_dt_cache_evicts_the_least_recently_used(monkeypatch):
    calls = _count_discretizations(monkeypatch, Luenberger)
    est = Luenberger([LESSON], LESSON_L, cache_size=2)
    stamps = np.cumsum([0] + [(MS, 2 * MS, 3 * MS)[k % 3] for k in range(30)])
    est.batch(stamps, np.zeros((31, 1)))
    assert len(calls) == 30  # three dts cycling through a cache of two: every step rebuilds
    assert list(est._cache._items) == [2 * MS, 3 * MS]  # 3 ms last used
    est.reset()
    calls.clear()
    est.batch(np.cumsum([0] + [3 * MS, MS] * 10), np.zeros((21, 1)))
    assert calls == [1e-3]  # 3 ms is a hit; 1 ms evicts 2 ms, the least recently used
    assert list(est._cache._items) == [3 * MS, MS]


# -- Luenberger error dynamics ----------------------------------------------------------------
@pytest.mark.parametrize('discretization', ['zoh', 'euler'])
@pytest.mark.parametrize('dt', [1e-3, 0.02])
def test_luenberger_error_decays_as_powers_of_F_on_a_forced_plant(discretization, dt):
    dt_ns = round(dt * NS_PER_S)
    plant = JointSimulator([LESSON], dt=dt, x0=[[0.5, 1.0]], discretization=discretization)
    est = make('luenberger', discretization=discretization)
    est.reset(x0=[[0.0, 0.0]])
    F = est.error_matrix(dt)[0]
    rng = np.random.default_rng(3)
    e0 = plant.x[0] - 0.0  # x_hat starts at 0
    e = e0.copy()
    u = np.zeros(1)
    for k in range(400):
        estimate = est.update(k * dt_ns, plant.measure(), u)  # noiseless encoder
        np.testing.assert_allclose(plant.x[0] - estimate.state[0], e, rtol=1e-8, atol=1e-12)
        e = F @ e  # e[k+1] = F e[k]
        u = rng.normal(size=1)
        plant.step(u)
    assert np.linalg.norm(e) < np.linalg.norm(e0)  # and it does decay


@pytest.mark.parametrize('dt', [1e-4, 1e-3, 0.05])
@pytest.mark.parametrize('L', [LESSON_L, np.array([[40.0], [400.0]]), np.array([[1.0], [0.2]])])
def test_zoh_error_matrix_eigenvalues_are_the_exponential_of_the_continuous_ones(L, dt):
    est = Luenberger([LESSON], L)
    continuous = np.linalg.eigvals(LESSON.A - L @ LESSON.C)
    eig = np.linalg.eigvals(est.error_matrix(dt)[0])
    np.testing.assert_allclose(np.sort_complex(eig), np.sort_complex(np.exp(continuous * dt)),
                               rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize('dt', [1e-3, 0.05])
def test_euler_error_matrix_is_one_plus_dt_times_the_continuous_one(dt):
    est = Luenberger([LESSON], LESSON_L, discretization='euler')
    np.testing.assert_allclose(est.error_matrix(dt)[0],
                               np.eye(2) + dt * (LESSON.A - LESSON_L @ LESSON.C), rtol=1e-15)


def test_luenberger_innovation_is_the_measurement_minus_the_prediction():
    est = make('luenberger')
    est.update(0, [0.1])
    estimate = est.update(MS, [0.4])
    np.testing.assert_allclose(estimate.innovation, 0.4 - estimate.state[:, 0], rtol=1e-15)


# -- Kalman -----------------------------------------------------------------------------------
@pytest.mark.parametrize(('q', 'R', 'dt'),
                         [(1.0, 1e-4, 1e-3), (1e3, 1e-6, 1e-3), (10.0, 1e-4, 0.01)])
def test_time_varying_kalman_covariance_converges_to_the_steady_state(q, R, dt):
    dt_ns = round(dt * NS_PER_S)
    propagated = make('kalman', q=q, R=R, steady_state=False)
    _, P_ss = propagated.steady_state_design(dt)
    propagated.update(0, [0.0])
    first = propagated.update(dt_ns, [0.0]).covariance[0]
    assert np.max(np.abs(first - P_ss[0])) > 1e-3 * np.max(np.abs(P_ss[0]))  # starts away
    for k in range(2, 3000):
        last = propagated.update(k * dt_ns, [0.0]).covariance[0]
    np.testing.assert_allclose(last, P_ss[0], rtol=1e-8)


def test_steady_state_kalman_reports_the_dare_gain_and_covariance():
    est = make('kalman', q=5.0, R=1e-4)
    d = discretize(LESSON, 1e-3)
    Qd = discretize_process_noise(LESSON.A, white_acceleration_noise(5.0), 1e-3)
    design = steady_state_kalman(d, Qd, [[1e-4]])
    G, P = est.steady_state_design(1e-3)
    np.testing.assert_allclose(G[0], design.gain, rtol=1e-12)
    np.testing.assert_allclose(P[0], design.P, rtol=1e-12)
    stamp = 0
    est.update(stamp, [0.0])
    while est._settled is None and stamp < 5000 * MS:  # from P0 until P is at the DARE's
        stamp += MS
        est.update(stamp, [0.0])
    assert est._settled == MS
    estimate = est.update(stamp + MS, [0.01])
    np.testing.assert_array_equal(estimate.covariance[0], P[0])
    # x = x- + G (y - C x-), x- = Ad x = [0, 0] (every reading was 0)
    np.testing.assert_allclose(estimate.state[0], design.gain[:, 0] * 0.01, rtol=1e-12,
                               atol=1e-300)
    np.testing.assert_allclose(estimate.innovation, [0.01])


def test_kalman_covariance_steps_follow_the_textbook_equations():
    est = make('kalman', q=3.0, R=2e-4, steady_state=False)
    d = discretize(LESSON, 1e-3)
    Qd = discretize_process_noise(LESSON.A, white_acceleration_noise(3.0), 1e-3)
    C = LESSON.C
    P = est.update(0, [0.0]).covariance[0]
    for k in range(1, 6):
        P_pred = d.Ad @ P @ d.Ad.T + Qd
        G = P_pred @ C.T / (C @ P_pred @ C.T + 2e-4)
        P = (np.eye(2) - G @ C) @ P_pred
        np.testing.assert_allclose(est.update(k * MS, [0.0]).covariance[0], P, rtol=1e-9)


@pytest.mark.parametrize(('Q', 'R', 'std', 'match'), [
    (np.eye(3), 1e-4, 1.0,
     r'Incompatible dimensions of Q; expected \(2, 2\) or \(1, 2, 2\) but found \(3, 3\)'),
    (np.diag([0.0, -1.0]), 1e-4, 1.0, 'Q must be positive semi-definite'),
    (np.diag([0.0, np.nan]), 1e-4, 1.0, 'Incompatible dimensions of Q'),
    (np.diag([0.0, 1.0]), 0.0, 1.0,
     r'R \(encoder noise variance, rad\^2\) must be finite and > 0; found \[0\.0\]'),
    (np.diag([0.0, 1.0]), np.nan, 1.0, 'R .* must be finite and > 0'),
    (np.diag([0.0, 1.0]), 1e-4, 0.0,
     r'initial_velocity_std must be finite and > 0 \(rad/s\); found 0\.0'),
])
def test_kalman_refuses_bad_noise(Q, R, std, match):
    with pytest.raises(ModelError, match=match):
        Kalman([LESSON], Q, R, initial_velocity_std=std)


# -- construction ----------------------------------------------------------------------------
@pytest.mark.parametrize(('models', 'match'), [
    ([], 'an estimator needs at least one joint model; found none'),
    ([LinearModel(np.zeros((2, 2)), np.zeros((2, 1)), [[0.0, 1.0]])],
     (r'joint 0: the encoder measures position, so C must be \[\[1\.0, 0\.0\]\]; '
      r'found \[\[0\.0, 1\.0\]\]')),
    ([LESSON, LinearModel(np.zeros((2, 2)), np.zeros((2, 2)), [[1.0, 0.0]])],
     'joint 1: expected a model with 2 states, 1 input and 1 output; found 2, 2, 1'),
    ([LinearModel([[0.0]], [[1.0]], [[1.0]])],
     r'a joint model needs states \[position, velocity, \.\.\.\]; found n = 1'),
])
@pytest.mark.parametrize('kind', KINDS)
def test_estimators_refuse_models_they_cannot_run(kind, models, match):
    with pytest.raises(ModelError, match=match):
        make(kind, models)


def test_luenberger_refuses_a_gain_of_the_wrong_shape_and_an_unobservable_joint():
    with pytest.raises(ModelError,
                       match=r'gain L; expected \(2, 1\) or \(1, 2, 1\) but found \(3,\)'):
        Luenberger([LESSON], [1.0, 2.0, 3.0])
    blind = LinearModel([[0.0, 0.0], [0.0, -1.0]], [[0.0], [1.0]], [[1.0, 0.0]])  # q' = 0 always
    with pytest.raises(ModelError,
                       match=r'joint 0: \(A, C\) is not observable.*direction \[0\.0, 1\.0\]'):
        Luenberger([blind], LESSON_L)


@pytest.mark.parametrize('kind', KINDS)
def test_estimators_refuse_an_unknown_discretization(kind):
    with pytest.raises(ModelError,
                       match=r"discretization must be one of \('zoh', 'euler'\); found 'rk4'"):
        make(kind, discretization='rk4')


def test_discrete_models_are_the_estimators_own():
    est = Estimator([LESSON, joint_model(2.0, 3.0)])
    for m, d in zip((LESSON, joint_model(2.0, 3.0)), est.discrete_models(0.01), strict=True):
        ref = discretize(m, 0.01)
        np.testing.assert_allclose(d.Ad, ref.Ad, rtol=1e-13)
        np.testing.assert_allclose(d.Bd, ref.Bd, rtol=1e-12)


# -- statistics on long runs ----------------------------------------------------------------
@pytest.mark.parametrize(('sigma', 'Ts', 'x0', 'damping', 'seed'), [
    (0.01, 1e-3, [0.3, 0.0], 0.5, 2024),  # the lesson's joint, at rest
    (0.01, 1e-3, [0.0, 2.0], 0.0, 2025),  # a free joint turning at 2 rad/s
    (0.002, 1e-2, [1.0, -0.5], 0.0, 2026),  # slower sampling, finer encoder
])
def test_finite_difference_velocity_noise_is_two_sigma_squared_over_ts_squared(
        sigma, Ts, x0, damping, seed):
    N, T = 32, 6250  # 200 000 noise samples
    plant = JointSimulator([joint_model(damping, 1.0)] * N, dt=Ts, encoder_noise=sigma,
                           x0=[x0] * N, seed=seed)
    fd = FiniteDifference([joint_model(damping, 1.0)] * N)
    dt_ns = round(Ts * NS_PER_S)
    errors = np.empty((T, N))
    for k in range(T + 1):
        v = fd.update(k * dt_ns, plant.measure()).velocity - plant.velocity
        if k:
            errors[k - 1] = v
        plant.step(0.0)
    theory = 2 * sigma ** 2 / Ts ** 2  # Var((n_k - n_(k-1)) / Ts), Problem 3
    measured = np.mean(errors ** 2)
    # e_k is MA(1): gamma0 = 2 s^2/Ts^2, gamma1 = -s^2/Ts^2, so
    # Var(mean e^2) = (2 / n) (gamma0^2 + 2 gamma1^2) = 3 gamma0^2 / n
    n = errors.size
    standard_error = theory * np.sqrt(3.0 / n)
    assert abs(measured - theory) < 4 * standard_error, (measured, theory, standard_error)
    # the errors telescope: their mean per joint is (n_T - n_0) / (T Ts)
    assert abs(np.mean(errors)) < 4 * np.sqrt(2.0 / N) * sigma / (T * Ts)
    # consecutive errors share n_(k-1): lag-1 correlation -1/2, Bartlett variance 0.5 / n
    lag1 = np.mean(errors[1:] * errors[:-1]) / measured
    assert abs(lag1 + 0.5) < 4 * np.sqrt(0.5 / n)


def _kalman_error_theory(q, sigma, dt, n_samples, index):
    """P_ii and the standard error of mean(e_i^2), from the error's AR(1) recursion.

    e[k] = (I - G C) Ad e[k-1] + (I - G C) w - G v, so Gamma(j) = M^j P with M = (I - G C) Ad,
    and for a Gaussian error Var(mean e_i^2) = (2 / n) (gamma(0)^2 + 2 sum_j>0 gamma(j)^2).
    """
    d = discretize(LESSON, dt)
    Qd = discretize_process_noise(LESSON.A, white_acceleration_noise(q), dt)
    design = steady_state_kalman(d, Qd, [[sigma ** 2]])
    M = (np.eye(2) - design.gain @ LESSON.C) @ d.Ad
    gammas, Mj = [], np.eye(2)
    for _ in range(5000):
        gammas.append((Mj @ design.P)[index, index])
        Mj = Mj @ M
    g = np.array(gammas)
    return design.P[index, index], np.sqrt(2.0 * (g[0] ** 2 + 2 * np.sum(g[1:] ** 2)) / n_samples)


@pytest.mark.parametrize('steady_state', [True, False])
def test_kalman_error_variance_on_a_matched_simulation_is_the_steady_state_P(steady_state):
    q, sigma, dt = 1e3, 0.01, 1e-3
    N, T, burn = 32, 5000, 300
    models = [LESSON] * N
    plant = JointSimulator(models, dt=dt, encoder_noise=sigma, process_noise=q,
                           x0=[[0.2, 0.0]] * N, seed=77)
    est = Kalman(models, white_acceleration_noise(q), sigma ** 2, steady_state=steady_state)
    dt_ns = round(dt * NS_PER_S)
    errors = np.empty((T, N, 2))
    u = np.zeros(N)
    for k in range(burn + T):
        estimate = est.update(k * dt_ns, plant.measure(), u)
        if k >= burn:
            errors[k - burn] = estimate.state - plant.x
        u = 0.1 * np.sin(0.01 * k) * np.ones(N)  # a known input the filter is told about
        plant.step(u)
    for index in (0, 1):  # position, velocity
        theory, standard_error = _kalman_error_theory(q, sigma, dt, N * T, index)
        measured = np.mean(errors[:, :, index] ** 2)
        assert abs(measured - theory) < 4 * standard_error, (index, measured, theory)
    # the filter is far better than differencing: P_vv << 2 sigma^2 / dt^2
    assert _kalman_error_theory(q, sigma, dt, 1, 1)[0] < 0.05 * 2 * sigma ** 2 / dt ** 2


#: the README's promise: back at the fixed gain once P is within 1e-6 of the steady state
PROMISED_RTOL = 1e-6


def test_steady_state_kalman_switches_back_at_the_first_step_within_1e_6():
    """Back at the fixed gain at the first step within 1e-6 of the DARE's P, and not before.

    After an irregular step the filter is the time-varying one, to 1e-9, until P is back
    within 1e-6 of the DARE's (relative to its largest entry) after a run of SETTLE_STEPS;
    then it switches, at that very step: neither a looser tolerance (an early switch) nor a
    tighter one (a late switch) passes.
    """
    stamps, positions, efforts = _stream(3000, 1, seed=5)
    stamps[300:] += 4 * MS  # one 5 ms step between 1 ms ones
    est = make('kalman', q=2.0, R=1e-4)
    _run(est, stamps[:300], positions[:300], efforts[:300])
    _, P_ss = est.steady_state_design(MS / NS_PER_S)
    exact = make('kalman', q=2.0, R=1e-4, steady_state=False)  # the time-varying filter
    exact.reset(x0=est.x.copy(), P0=P_ss)
    exact.update(int(stamps[299]), positions[299], efforts[299])
    scale = np.abs(P_ss[0]).max()
    switched = None
    for k in range(300, 3000):
        got = est.update(int(stamps[k]), positions[k], efforts[k])
        want = exact.update(int(stamps[k]), positions[k], efforts[k])
        distance = np.abs(want.covariance[0] - P_ss[0]).max() / scale
        if est._settled is None:  # still time-varying: the time-varying filter's estimate
            np.testing.assert_allclose(got.state, want.state, rtol=0, atol=1e-9)
            np.testing.assert_allclose(got.covariance, want.covariance, rtol=0, atol=1e-12)
            assert k - 300 < SETTLE_STEPS or distance > PROMISED_RTOL, (k, distance)
        else:
            switched = k
            assert distance <= PROMISED_RTOL * (1 + 1e-6), (k, distance)
            break
    assert switched is not None, 'never back at the steady state'
    assert switched - 300 >= SETTLE_STEPS - 1


# -- what mutation testing found unpinned (scripts/mutate.sh) ---------------------------------
def _fast_observer(poles):
    """A Luenberger observer of the lesson joint with repeated fast poles."""
    return Luenberger([LESSON], observer_gain(LESSON.A, LESSON.C, poles))


def _innovations(est, stamps, positions, efforts):
    """Step by step: the innovation of every sample, NaN where the estimator gives none."""
    out = []
    for s, p, u in zip(stamps, positions, efforts, strict=True):
        innovation = est.update(int(s), p, u).innovation
        out.append(np.full(est.n_joints, np.nan) if innovation is None else innovation)
    return np.array(out)


@pytest.mark.parametrize('variant', ALL_VARIANTS.values(), ids=ALL_VARIANTS.keys())
def test_every_estimate_carries_its_stamp_and_effort_and_the_innovation_y_minus_c_x_pred(
        variant):
    kwargs = dict(variant)
    kind = kwargs.pop('kind')
    est = make(kind, [LESSON, joint_model(1.0, 2.0)], **kwargs)
    est.update(5 * MS, [0.1, 0.2])
    for k, (position, effort) in enumerate([([0.11, 0.19], [1.0, -1.0]), (None, [0.5, 0.25]),
                                            ([0.13, 0.18], [-2.0, 3.0])]):
        stamp = (6 + k) * MS
        x_before = est.x.copy()
        estimate = est.update(stamp, position, effort)
        assert estimate.stamp == stamp
        np.testing.assert_array_equal(estimate.effort, effort)
        if kind == 'kalman' and position is not None:  # y - C x-, x- = Ad x + Bd u
            Ad, Bd = est._cache.get(MS)[:2]
            predicted = np.einsum('nc,nc->n', Ad[:, 0], x_before) + Bd[:, 0, 0] * effort
            np.testing.assert_allclose(estimate.innovation, np.subtract(position, predicted),
                                       rtol=1e-12)
        if position is None or kind == 'finite_difference':
            assert estimate.innovation is None


@pytest.mark.parametrize('variant', ALL_VARIANTS.values(), ids=ALL_VARIANTS.keys())
@pytest.mark.parametrize('constant_dt', [True, False])
def test_batch_innovations_equal_step_by_step(variant, constant_dt):
    kind, kwargs, models, (stamps, positions, efforts) = _batch_case(variant, constant_dt,
                                                                     300, seed=21)
    expected = _innovations(make(kind, models, **kwargs), stamps, positions, efforts)
    out = make(kind, models, **kwargs).batch(stamps, positions, efforts)
    if kind == 'finite_difference':
        assert out.innovation is None
    else:
        np.testing.assert_allclose(out.innovation, expected, rtol=1e-9, atol=1e-12)
        assert np.isfinite(out.innovation[1:]).all()


@pytest.mark.parametrize('variant', ALL_VARIANTS.values(), ids=ALL_VARIANTS.keys())
def test_batch_of_one_or_no_sample_and_of_one_dimensional_arrays(variant):
    kwargs = dict(variant)
    kind = kwargs.pop('kind')
    stamps, positions, efforts = _stream(40, 1, seed=23)
    expected = _run(make(kind, **kwargs), stamps, positions, efforts)
    est = make(kind, **kwargs)
    empty = est.batch(np.zeros(0, dtype=np.int64), np.zeros((0, 1)))
    assert empty.state.shape == (0, 1, 2)
    assert not est.initialized
    first = est.batch(stamps[:1], positions[:1], efforts[:1])  # initializes, nothing else
    np.testing.assert_array_equal(first.state, expected[:1])
    second = est.batch(stamps[1:2], positions[1:2], efforts[1:2])  # a single step
    np.testing.assert_allclose(second.state, expected[1:2], rtol=1e-12, atol=1e-12)
    # one joint: positions and efforts of shape (T,) are (T, 1)
    rest = est.batch(stamps[2:], positions[2:, 0], efforts[2:, 0])
    np.testing.assert_allclose(rest.state, expected[2:], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize('kind', KINDS)
def test_batch_refuses_a_repeated_stamp_as_update_does(kind):
    est = make(kind)
    est.update(5 * MS, [0.0])
    with pytest.raises(EstimatorError, match='stamp must increase'):
        est.batch([5 * MS, 5 * MS, 5 * MS], np.zeros((3, 1)))


def test_finite_difference_predict_only_after_a_batch_extrapolates_its_last_velocity():
    stamps, positions, _ = _stream(50, 2, seed=24)
    stepped, batched = make('finite_difference', [LESSON] * 2), make('finite_difference',
                                                                     [LESSON] * 2)
    _run(stepped, stamps, positions, np.zeros((50, 2)))
    batched.batch(stamps, positions)
    after = [est.update(int(stamps[-1]) + 2 * MS, None).state for est in (stepped, batched)]
    np.testing.assert_allclose(after[1], after[0], rtol=1e-12)
    np.testing.assert_allclose(after[0][:, 0], positions[-1] + 2e-3 * after[0][:, 1], rtol=1e-12)


@pytest.mark.parametrize(('kind', 'steady_state', 'most_steps'), [
    ('luenberger', True, 0), ('kalman', True, 0), ('finite_difference', True, 0),
    ('kalman', False, 1000),  # stepped until P settles to the bit (~500 steps), then scanned
])
def test_constant_dt_batch_is_not_stepped_sample_by_sample(monkeypatch, kind, steady_state,
                                                          most_steps):
    # the vectorized path the batch docstring promises (bench/batch.py: 20-100x faster)
    est = make(kind, steady_state=steady_state)
    steps = []
    original = est._step
    monkeypatch.setattr(est, '_step', lambda *args: steps.append(1) or original(*args))
    stamps, positions, efforts = _stream(3000, 1, seed=25)
    est.batch(stamps, positions, efforts)
    assert len(steps) <= most_steps


def test_kalman_is_the_steady_state_filter_by_default():
    assert Kalman([LESSON], white_acceleration_noise(1.0), 1e-4).steady_state
    assert not make('kalman', steady_state=False).steady_state


@pytest.mark.parametrize('steady_state', [True, False])
def test_euler_kalman_steps_with_one_plus_dt_a(steady_state):
    dt = 0.02
    est = make('kalman', [LESSON, joint_model(2.0, 3.0)], discretization='euler',
               steady_state=steady_state)
    for i, (model, discrete) in enumerate(zip([LESSON, joint_model(2.0, 3.0)],
                                              est.discrete_models(dt), strict=True)):
        np.testing.assert_allclose(discrete.Ad, np.eye(2) + dt * model.A, rtol=1e-15)
        np.testing.assert_allclose(discrete.Bd, dt * model.B, rtol=1e-15)
        np.testing.assert_array_equal(discrete.C, est.C[i])
        assert discrete.dt == dt
    est.update(0, [0.0, 0.0])
    x = est.update(round(dt * NS_PER_S), None, [1.0, 1.0]).state  # predict only: Ad x + Bd u
    np.testing.assert_allclose(x, [[0.0, dt * 1.0], [0.0, dt * 3.0]], rtol=1e-15)


def test_euler_kalman_refuses_a_dt_beyond_two_over_the_damping_and_only_then():
    stiff = joint_model(50.0, 1.0)  # -50 maps to 1 - 50 dt: |.| > 1 beyond dt = 40 ms
    ok = Kalman([stiff], white_acceleration_noise(1.0), 1e-4, discretization='euler')
    ok.update(0, [0.0])
    ok.update(39 * MS, [0.0])
    refused = Kalman([stiff], white_acceleration_noise(1.0), 1e-4, discretization='euler')
    refused.update(0, [0.0])
    with pytest.raises(EstimatorError, match=r'unstable at dt = 0\.041 s: .* map to \|1 \+ '
                       r'lambda dt\| = 1\.05 > 1 \(dt must be < 2 / \|lambda\| = 0\.04 s\)'):
        refused.update(41 * MS, [0.0])
    # an unstable joint's own eigenvalue is not the discretization's fault
    unstable = LinearModel(A=[[0.0, 1.0], [0.0, 0.5]], B=[[0.0], [1.0]], C=[[1.0, 0.0]])
    est = Kalman([unstable], white_acceleration_noise(1.0), 1e-4, discretization='euler')
    est.update(0, [0.0])
    assert np.isfinite(est.update(30 * MS, [0.0]).state).all()


def test_euler_luenberger_refuses_a_dt_with_spectral_radius_just_above_one():
    # eig(A - L C) = -50, -60: euler maps -60 to 1 - 60 dt, outside the disc beyond 33.3 ms
    gain = observer_gain(LESSON.A, LESSON.C, [-50.0, -60.0])
    ok = Luenberger([LESSON], gain, discretization='euler')
    ok.update(0, [0.0])
    ok.update(33 * MS, [0.0])
    refused = Luenberger([LESSON], gain, discretization='euler')
    refused.update(0, [0.0])
    with pytest.raises(EstimatorError, match=r'euler observer is unstable at dt = 0\.034 s: '
                       r'spectral radius 1\.040000 >= 1'):
        refused.update(34 * MS, [0.0])


def test_luenberger_refuses_a_gain_that_leaves_an_eigenvalue_at_zero():
    # A - L C = [[-1, 1], [0.5, -0.5]]: eigenvalues -1.5 and exactly 0, a marginal observer
    with pytest.raises(ModelError, match=r'is unstable: eig\(A - L C\) = \[-1\.5, 0\.0\]'):
        Luenberger([LESSON], [[1.0], [-0.5]])


def test_luenberger_guard_refuses_the_first_step_that_would_pass_growth_limit():
    # repeated poles at -200: at 1 ms the bound |F^k| rises to 73 and falls back to 1 at
    # k = 37, where it restarts (M = I); then dts alternating 1 ms / 50 ms grow it 33x, 44x,
    # 29x, 57x, 37x, 73x, 48x, 93x, 61x, and the next step, 119x, is refused
    est = _fast_observer([-200.0, -200.0])
    stamp = 5 * NS_PER_S
    est.update(stamp, [0.0])
    for k in range(1, 38):
        stamp += MS
        est.update(stamp, [0.0])
        assert np.array_equal(est._growth[0], np.eye(2)) == (k == 37), k
    for k in range(9):
        stamp += (MS, 50 * MS)[k % 2]
        est.update(stamp, [0.0])
    with pytest.raises(EstimatorError, match=r'amplified its error (\d+)x .*\(now 0\.05 s\); '
                       r'more than 100x is refused') as refusal:
        est.update(stamp + 50 * MS, [0.0])
    amplified = float(refusal.value.args[0].split('amplified its error ')[1].split('x')[0])
    assert 100 < amplified < 130


def test_luenberger_refuses_a_regular_stream_whose_one_step_amplifies_more_than_the_limit():
    # poles at -2000 at 1 kHz: |F| = 747, so the guard trips at once, batch or update
    stamps, positions, _ = _stream(50, 1, seed=26)
    stepped = _fast_observer([-2000.0, -2000.0])
    stepped.update(int(stamps[0]), positions[0])
    with pytest.raises(EstimatorError, match='amplified its error 747x'):
        stepped.update(int(stamps[1]), positions[1])
    with pytest.raises(EstimatorError, match='amplified its error 747x'):
        _fast_observer([-2000.0, -2000.0]).batch(stamps, positions)


def test_luenberger_batch_at_a_rate_where_f_powers_decay_slowly_equals_step_by_step():
    # at 100 kHz |F^k| (Frobenius, sqrt(2) at F = I) stays above 1 for more than 10 000
    # powers: the peak is taken as infinite, and the batch is stepped with the guard
    stamps, positions, efforts = _stream(200, 1, seed=27, dt_ns=10_000)
    expected = _run(make('luenberger'), stamps, positions, efforts)
    np.testing.assert_allclose(make('luenberger').batch(stamps, positions, efforts).state,
                               expected, rtol=1e-12, atol=1e-12)


def test_steady_state_kalman_takes_the_fixed_gain_again_after_exactly_settle_steps():
    # at 50 us (stamps exact), one step 1 ns longer: P is within 1e-6 of the DARE's again
    # at once, so it is the run of SETTLE_STEPS steps at one dt that decides
    est = make('kalman', q=2.0, R=1e-4)
    stamp = 5 * NS_PER_S
    est.update(stamp, [0.0])
    while est._settled is None and stamp < 5 * NS_PER_S + 10**9:  # P from P0 to the DARE's
        stamp += 50_000
        est.update(stamp, [0.0])
    assert est._settled == 50_000
    stamp += 50_001
    est.update(stamp, [0.0])
    assert est._settled is None
    for k in range(1, SETTLE_STEPS + 1):
        stamp += 50_000
        est.update(stamp, [0.0])
        assert (est._settled is not None) == (k == SETTLE_STEPS), k


def test_steady_state_kalman_covariance_is_the_dare_one_at_every_regular_step():
    est = make('kalman', q=2.0)
    _, P_ss = est.steady_state_design(MS / NS_PER_S)
    stamps, positions, efforts = _stream(2000, 1, seed=29)
    est.update(int(stamps[0]), positions[0])
    k = 1
    while est._settled is None:  # from P0 until P has converged to the DARE's
        est.update(int(stamps[k]), positions[k], efforts[k])
        k += 1
    assert SETTLE_STEPS <= k < 1960
    for j in range(k, k + 40):
        np.testing.assert_array_equal(
            est.update(int(stamps[j]), positions[j], efforts[j]).covariance, P_ss)


def test_kalman_after_a_batch_and_a_predict_only_step_settles_when_the_update_loop_does():
    # the batch counts its samples as steps at its dt: back at the fixed gain at the first
    # step within 1e-6 of the DARE's P (80 steps after the predict-only one), as stepping
    stamps, positions, efforts = _stream(1500, 1, seed=30)
    stepped, batched = make('kalman', q=2.0), make('kalman', q=2.0)
    _run(stepped, stamps[:1000], positions[:1000], efforts[:1000])
    batched.batch(stamps[:1000], positions[:1000], efforts[:1000])
    settled_at = []
    for est in (stepped, batched):
        est.update(int(stamps[1000]), None, efforts[1000])
        k = 1001
        while est._settled is None and k < 1500:
            est.update(int(stamps[k]), positions[k], efforts[k])
            k += 1
        settled_at.append(k)
    assert settled_at[0] == settled_at[1] < 1200


def test_steady_state_kalman_of_two_joints_settles_when_the_slower_one_alone_would():
    # each joint within 1e-6 of its own steady state, relative to its own P: a joint with a
    # small P (q = 0.01, R = 1e-6, P ~ 2e-4) that settles slowly neither is hidden by nor
    # waits for one with a P 3e5 times larger (q = 1e4, R = 1e-2) that settles fast
    def settled_after(q, R):
        est = Kalman([LESSON] * len(q), np.stack([white_acceleration_noise(v) for v in q]), R)
        stamp = 5 * NS_PER_S
        est.update(stamp, np.zeros(len(q)))
        for _ in range(300):
            stamp += MS
            est.update(stamp, np.zeros(len(q)))
        stamp += 5 * MS  # one irregular step
        est.update(stamp, np.zeros(len(q)))
        for k in range(1, 1000):
            stamp += MS
            est.update(stamp, np.zeros(len(q)))
            if est._settled is not None:
                return k
        return None

    slow, fast = settled_after([1e-2], [1e-6]), settled_after([1e4], [1e-2])
    assert fast < slow
    assert settled_after([1e-2, 1e4], [1e-6, 1e-2]) == slow


def test_steady_state_kalman_batch_that_settles_midway_equals_step_by_step():
    # a predict-only step leaves the steady state; the batch steps until P is back within
    # 1e-6 of the DARE's, then scans the rest with the fixed gain
    stamps, positions, efforts = _stream(3000, 2, seed=28)
    models = [LESSON, joint_model(1.0, 2.0)]
    stepped, batched = make('kalman', models, q=2.0), make('kalman', models, q=2.0)
    for est in (stepped, batched):
        est.update(int(stamps[0]), positions[0])
        est.update(int(stamps[1]), None, efforts[1])
    expected = _run(stepped, stamps[2:], positions[2:], efforts[2:])
    out = batched.batch(stamps[2:], positions[2:], efforts[2:])
    assert batched._settled == MS  # it did settle within the batch
    np.testing.assert_allclose(out.state, expected, rtol=1e-9, atol=1e-12)


def test_dt_key_is_an_integer_number_of_nanoseconds():
    assert type(dt_key(1_000_137)) is int
    assert type(dt_key(50_001)) is int


@pytest.mark.parametrize('kind', KINDS)
def test_a_step_of_one_nanosecond_is_a_step(kind):
    est = make(kind)
    est.update(5 * MS, [0.0])
    assert est.update(5 * MS + 1, [0.0]).stamp == 5 * MS + 1


@pytest.mark.parametrize('steady_state', [True, False])
def test_kalman_from_a_config_takes_its_steady_state_and_initial_velocity_std(steady_state):
    from joint_observer.core import config

    observer = config.parse_observer({'estimator': 'kalman', 'encoder_noise': [0.01],
                                      'kalman_steady_state': steady_state,
                                      'initial_velocity_std': 3.0})
    est = config.make_estimator(observer)
    assert isinstance(est, Kalman)
    assert est.steady_state is steady_state
    assert est.initial_velocity_std == 3.0


def test_luenberger_config_is_checked_at_its_own_rate():
    # euler, eig(A - L C) = -50, -60: stable at 40 Hz (|1 - 60 / 40| = 0.5), not at 20 Hz
    from joint_observer.core import config
    from joint_observer.core.errors import ConfigError

    values = {'estimator': 'luenberger', 'discretization': 'euler',
              'observer_poles': [-50.0, -60.0], 'timeout': 0.2}
    assert config.parse_observer(values | {'rate': 40.0}).rate == 40.0
    with pytest.raises(ConfigError, match=r'unstable at 20 Hz: spectral radius 2\.000000 >= 1'):
        config.parse_observer(values | {'rate': 20.0})


# -- the bank of Kalman filters (kalman_bank) -----------------------------------------------
def _bank_case(seed=11, samples=600):
    from joint_observer.core.models.base import continuous_process_noise
    from joint_observer.core.models.white_jerk import WhiteJerk

    rng = np.random.default_rng(seed)
    steps = rng.integers(9 * MS, 11 * MS, samples - 1)  # jittered 100 Hz
    stamps = 3 * NS_PER_S + np.concatenate([[0], np.cumsum(steps)])
    t = (stamps - stamps[0]) / NS_PER_S
    # still, a 1 s minimum-jerk move of 0.5 rad from 2 s, still again
    s = np.clip(t - 2.0, 0.0, 1.0)
    truth = 0.5 * (10 * s**3 - 15 * s**4 + 6 * s**5)
    velocity = 0.5 * (30 * s**2 - 60 * s**3 + 30 * s**4) * ((t > 2.0) & (t < 3.0))
    y = truth + 1e-3 * rng.standard_normal(samples)
    models = [WhiteJerk(), WhiteJerk()]
    Q = np.stack([continuous_process_noise(m, 100.0) for m in models])
    return models, Q, stamps, np.column_stack([y, y[::-1]]), velocity


def test_a_bank_of_one_member_is_the_time_varying_kalman_filter():
    from joint_observer.core.estimators.kalman_bank import KalmanBank

    models, Q, stamps, Y, _ = _bank_case()
    bank = KalmanBank(models, Q, 1e-6, factors=(1.0,))
    kalman = Kalman(models, Q, 1e-6, steady_state=False)
    xb, xk = _run(bank, stamps, Y, np.zeros_like(Y)), _run(kalman, stamps, Y, np.zeros_like(Y))
    np.testing.assert_allclose(xb, xk, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(bank.P, kalman.P, rtol=1e-6, atol=1e-15)


def test_the_bank_follows_the_still_joint_and_the_move():
    """Still, the bank is near its smallest q's filter; in the move, near its largest's."""
    from joint_observer.core.estimators.kalman_bank import KalmanBank

    models, Q, stamps, Y, velocity = _bank_case()
    t = (stamps - stamps[0]) / NS_PER_S
    still, moving = (t > 1.0) & (t < 2.0), (t > 2.1) & (t < 3.0)

    def rmse(factors, where):
        x = _run(KalmanBank(models, Q, 1e-6, factors=factors), stamps, Y, np.zeros_like(Y))
        return np.sqrt(np.mean((x[where, 0, 1] - velocity[where]) ** 2))

    bank = (10.0, 0.1, 0.001)
    assert rmse(bank, still) < 0.5 * rmse((10.0,), still)
    assert rmse(bank, moving) < 0.5 * rmse((0.001,), moving)


def test_a_held_sample_is_predicted_only_in_every_member_and_counted():
    from joint_observer.core.estimators.kalman_bank import KalmanBank

    models, Q, stamps, Y, _ = _bank_case(samples=40)
    held, plain = (KalmanBank(models, Q, 1e-6, held_samples=h) for h in (True, False))
    for k in range(30):
        held.update(int(stamps[k]), Y[k])
        plain.update(int(stamps[k]), Y[k])
    repeat = Y[29].copy()
    a, b = held.update(int(stamps[30]), repeat), plain.update(int(stamps[30]), None)
    np.testing.assert_array_equal(a.state, b.state)
    np.testing.assert_array_equal(held.held, [1, 1])
    np.testing.assert_array_equal(plain.held, [0, 0])
