"""The RTS smoother (core/smoothing/rts.py): against filterpy, against the truth, segments."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import rts_smoother

from joint_observer.core.estimators.kalman import Kalman
from joint_observer.core.linear.system import LinearModel
from joint_observer.core.models.white_acceleration import WhiteAcceleration
from joint_observer.core.plant.simulation import (
    jittered_stamps,
    white_acceleration_path,
    white_jerk_path,
)
from joint_observer.core.smoothing.rts import (
    backward_pass,
    discrete_tables,
    forward_pass,
    smooth,
    split_segments,
    steady_state_smoothed,
)

MS = 1_000_000  # ns


def triple_integrator() -> LinearModel:
    """The joint q''' = w: the 3-state white-jerk joint, built here (x = [q, qdot, qddot])."""
    return LinearModel(A=np.diag([1.0, 1.0], 1), B=np.zeros((3, 1)), C=np.eye(1, 3))


def _kalman(model: LinearModel, q: float, sigma: float, joints: int = 1) -> Kalman:
    Q = np.zeros((model.n_states, model.n_states))
    Q[-1, -1] = q
    return Kalman([model] * joints, Q, sigma ** 2, steady_state=False)


@pytest.mark.parametrize(('model', 'q', 'sigma'), [
    (WhiteAcceleration(), 10.0, 1e-3), (triple_integrator(), 1e3, 1e-4)],
    ids=['2 states', '3 states'])
def test_rts_pass_agrees_with_filterpy_on_the_same_forward_pass_at_irregular_dts(
        model, q, sigma):
    rng = np.random.default_rng(7)
    stamps = jittered_stamps(500.0, 2.0, rng, jitter=0.5)
    y = np.cumsum(rng.standard_normal(len(stamps))) * 1e-3
    kalman = _kalman(model, q, sigma)
    starts = np.zeros(len(stamps), dtype=bool)
    starts[0] = True
    step, Ad, Bd, Qd = discrete_tables(kalman, stamps, starts)
    assert len(Ad) > 50  # the dts really are irregular
    u = np.zeros(len(y))
    X, P = forward_pass(y, u, step, Ad[:, 0].copy(), Bd[:, 0].copy(), Qd[:, 0].copy(),
                        sigma ** 2, kalman.reset_covariance[0])
    Xs, std = backward_pass(X, P, u, step, Ad[:, 0].copy(), Bd[:, 0].copy(), Qd[:, 0].copy())
    # filterpy.kalman.rts_smoother takes Fs[k], Qs[k] as the step from k to k + 1
    after = np.append(step[1:], step[-1])
    Fs, Qs = Ad[after, 0], Qd[after, 0]
    x_fp, P_fp, _, _ = rts_smoother(X, P, Fs, Qs)
    scale = np.abs(x_fp).max(axis=0)
    assert np.all(np.abs(Xs - x_fp) <= 1e-9 * scale)
    std_fp = np.sqrt(np.einsum('kii->ki', P_fp))
    assert np.all(np.abs(std - std_fp) <= 1e-9 * std_fp.max(axis=0))
    assert np.all(std <= np.sqrt(np.einsum('kii->ki', P)) * (1 + 1e-12))  # never less sure


def test_forward_pass_is_the_estimators_time_varying_kalman_filter():
    rng = np.random.default_rng(3)
    stamps = jittered_stamps(1000.0, 0.5, rng)
    y = np.sin(stamps / 1e8) + 1e-3 * rng.standard_normal(len(stamps))
    kalman = _kalman(WhiteAcceleration(), 10.0, 1e-3)
    starts = np.arange(len(stamps)) == 0
    step, Ad, Bd, Qd = discrete_tables(kalman, stamps, starts)
    X, P = forward_pass(y, np.zeros(len(y)), step, Ad[:, 0].copy(), Bd[:, 0].copy(),
                        Qd[:, 0].copy(), 1e-6, kalman.reset_covariance[0])
    step_by_step = _kalman(WhiteAcceleration(), 10.0, 1e-3)
    expected = [step_by_step.update(int(t), [v]) for t, v in zip(stamps, y, strict=True)]
    np.testing.assert_allclose(X, [e.state[0] for e in expected], rtol=0, atol=1e-12)
    np.testing.assert_allclose(P[1:], [e.covariance[0] for e in expected[1:]], rtol=1e-9,
                               atol=0)
    result = smooth(kalman, stamps, y[:, None], timeout_ns=10 * MS)
    np.testing.assert_array_equal(result.filtered_velocity[:, 0], X[:, 1])


def _velocity_rmse(model, q, sigma, truth_of, seconds=20.0, rate=1000.0):
    rng = np.random.default_rng([11, model.n_states])
    stamps = jittered_stamps(rate, seconds, rng) // 1000 * 1000  # dt_key leaves them be
    velocity, position = truth_of(stamps, q, rng)
    y = position + sigma * rng.standard_normal(len(position))
    result = smooth(_kalman(model, q, sigma), stamps, y[:, None], timeout_ns=10**9)
    keep = slice(len(y) // 20, -len(y) // 20)  # the ends have one side of the data only

    def rmse(v):
        return float(np.sqrt(np.mean((v[keep, 0] - velocity[keep]) ** 2)))

    return rmse(result.velocity), rmse(result.filtered_velocity)


def test_smoothed_velocity_rmse_is_at_most_three_quarters_of_the_filters_with_2_states():
    def truth(stamps, q, rng):
        p, v = white_acceleration_path(stamps, q, rng)
        return v, p

    smoothed, filtered = _velocity_rmse(WhiteAcceleration(), 10.0, 1e-3, truth)
    assert smoothed <= 0.75 * filtered, (smoothed, filtered)


def test_smoothed_velocity_rmse_is_at_most_half_the_filters_with_3_states():
    def truth(stamps, q, rng):
        x = white_jerk_path(stamps, q, rng)
        return x[:, 1], x[:, 0]

    smoothed, filtered = _velocity_rmse(triple_integrator(), 1e3, 1e-4, truth, seconds=10.0)
    assert smoothed <= 0.5 * filtered, (smoothed, filtered)


def test_steady_state_theory_is_half_to_one_over_root_two_for_2_states():
    kalman = _kalman(WhiteAcceleration(), 10.0, 1e-3)
    Ad, _, Qd = kalman.matrices_at(MS)
    P, Ps = steady_state_smoothed(Ad[0], Qd[0], 1e-6)
    ratio = np.sqrt(Ps[1, 1] / P[1, 1])
    assert 0.5 < ratio < 0.71


def test_a_gap_and_a_confirmed_backward_jump_split_the_stream_and_a_lone_stale_stamp_drops():
    stamps = np.array([0, 1, 2, 50, 51, 52, 53, 10, 11, 12, 13, 5], dtype=np.int64) * MS
    dropped, start = split_segments(stamps, 10 * MS)
    # 50: a gap; 10: far back, dropped; 11 confirms the jump: a segment; 5 dropped alone
    assert dropped.tolist() == [0, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 1]
    assert start.tolist() == [0, -1, -1, 1, -1, -1, -1, -1, 2, -1, -1, -1]


def test_each_segment_is_filtered_from_its_own_start_and_smoothed_alone():
    rng = np.random.default_rng(5)
    a = jittered_stamps(1000.0, 0.3, rng)
    b = a[-1] + 2 * 10**9 + jittered_stamps(1000.0, 0.3, rng)  # after a 2 s gap
    y = np.concatenate([a / 1e9, 5 - 2 * (b - b[0]) / 1e9])  # 1 rad/s, then -2 rad/s
    y += 1e-4 * rng.standard_normal(len(y))
    kalman = _kalman(WhiteAcceleration(), 10.0, 1e-4)
    whole = smooth(kalman, np.concatenate([a, b]), y[:, None], timeout_ns=100 * MS)
    assert whole.reasons == ('start', 'gap')
    assert whole.starts.tolist() == [0, len(a)]
    alone = smooth(kalman, b, y[len(a):, None], timeout_ns=100 * MS)
    np.testing.assert_array_equal(whole.state[len(a):], alone.state)
    np.testing.assert_array_equal(whole.std[len(a):], alone.std)
    middle = len(a) + len(b) // 2  # the slope of its own segment, not pulled by the first
    assert abs(whole.velocity[middle, 0] + 2) < 0.05


def test_non_finite_positions_are_counted_drops_never_nan():
    stamps = np.arange(100, dtype=np.int64) * MS
    y = np.linspace(0, 1, 100)
    y[[10, 40]] = np.nan
    result = smooth(_kalman(WhiteAcceleration(), 1.0, 1e-3), stamps, y[:, None],
                    timeout_ns=10 * MS)
    assert result.drops == {'non_finite': 2}
    assert len(result.stamps) == 98
    assert np.all(np.isfinite(result.state))
    assert np.all(np.isfinite(result.std))


def test_the_tables_are_the_filters_own_discretization_for_joints_of_different_noise():
    kalman = Kalman([WhiteAcceleration()] * 3, [[[0, 0], [0, q]] for q in (0.1, 10.0, 1e4)],
                    [1e-6, 1e-4, 1e-2], steady_state=False)
    stamps = np.array([0, 1_000_000, 2_000_437, 2_500_000], dtype=np.int64)
    starts = np.array([True, False, False, False])
    step, Ad, Bd, Qd = discrete_tables(kalman, stamps, starts)
    assert step[0] == -1
    for k in (1, 2, 3):
        A_k, B_k, Q_k = kalman.matrices_at(int(stamps[k] - stamps[k - 1]))
        np.testing.assert_array_equal(Ad[step[k]], A_k)
        np.testing.assert_array_equal(Bd[step[k]], B_k[:, :, 0])
        np.testing.assert_allclose(Qd[step[k]], Q_k, rtol=1e-13, atol=0)


def test_white_jerk_path_has_the_exact_noise_of_the_triple_integrator():
    stamps = np.arange(20001, dtype=np.int64) * MS
    x = white_jerk_path(stamps, 50.0, np.random.default_rng(2))
    da = np.diff(x[:, 2])
    assert abs(np.var(da) / (50.0 * 1e-3) - 1) < 0.05  # Var(a[k+1] - a[k]) = q h
    predicted_v = x[:-1, 1] + 1e-3 * x[:-1, 2]
    assert abs(np.var(x[1:, 1] - predicted_v) / (50.0 * 1e-9 / 3) - 1) < 0.05  # q h^3 / 3
