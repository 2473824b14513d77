"""lti_scan and lti_scan_joints against the plain loop ``x[k] = M x[k-1] + N z[k]``."""

from __future__ import annotations

import numpy as np
import pytest

from joint_observer.core.estimators import lti_scan, lti_scan_joints

SYSTEMS = {
    'kalman-like': np.array([[0.9995, 0.001], [-0.02, 0.998]]),
    'double pole at 1': np.array([[1.0, 1e-3], [0.0, 1.0]]),
    'three states': np.array([[0.5, 0.2, 0.0], [-0.1, 0.7, 0.1], [0.0, 0.3, 0.2]]),
}


def _loop(M, N, Z, x0):
    x, out = np.array(x0, dtype=float), []
    for z in Z:
        x = M @ x + N @ z
        out.append(x)
    return np.array(out).reshape(len(Z), len(x0))


@pytest.mark.parametrize('M', SYSTEMS.values(), ids=SYSTEMS.keys())
# 9000 samples: 282 blocks of 32, more than two of the lane transposes' 128-block chunks
@pytest.mark.parametrize('T', [1, 5, 31, 32, 33, 129, 1000, 4097, 5000, 9000])
def test_lti_scan_equals_the_loop_at_every_length_around_the_blocks(M, T):
    rng = np.random.default_rng(T)
    n = M.shape[0]
    N, Z, x0 = rng.standard_normal((n, 2)), rng.standard_normal((T, 2)), rng.standard_normal(n)
    expected = _loop(M, N, Z, x0)
    scale = max(1.0, float(np.max(np.abs(expected))))
    np.testing.assert_allclose(lti_scan(M, N, Z, x0), expected, rtol=0, atol=1e-13 * scale)


def test_lti_scan_of_nothing_is_empty():
    M = SYSTEMS['kalman-like']
    assert lti_scan(M, np.eye(2), np.zeros((0, 2)), np.zeros(2)).shape == (0, 2)


def test_lti_scan_joints_equals_each_system_alone():
    rng = np.random.default_rng(1)
    T, J = 3000, 4
    M = np.stack([SYSTEMS['kalman-like'] * (1 - 0.01 * j) for j in range(J)])
    N = rng.standard_normal((J, 2, 3))
    inputs = [rng.standard_normal((T, J)) for _ in range(3)]
    x0 = rng.standard_normal((J, 2))
    X = lti_scan_joints(M, N, inputs, x0)
    assert X.shape == (T, J, 2)
    for j in range(J):
        Z = np.column_stack([c[:, j] for c in inputs])
        np.testing.assert_allclose(X[:, j], _loop(M[j], N[j], Z, x0[j]), rtol=0, atol=1e-12)


def test_lti_scan_joints_without_N_adds_the_inputs_as_they_are():
    rng = np.random.default_rng(2)
    M = SYSTEMS['kalman-like'][None]
    inputs = [rng.standard_normal((700, 1)) for _ in range(2)]
    Z = np.column_stack([c[:, 0] for c in inputs])
    np.testing.assert_allclose(lti_scan_joints(M, None, inputs, np.zeros((1, 2)))[:, 0],
                               _loop(M[0], np.eye(2), Z, np.zeros(2)), rtol=0, atol=1e-12)


def test_time_varying_kalman_batch_scans_once_P_settles_and_equals_the_update_loop():
    from joint_observer.core.estimators import Kalman
    from joint_observer.core.linear.design import white_acceleration_noise
    from joint_observer.core.models.damped_joint import joint_model

    models = [joint_model(0.5, 1.0), joint_model(2.0, 3.0)]
    rng = np.random.default_rng(4)
    T = 6000  # P of these joints settles to the bit after ~500 and ~2700 steps
    stamps = np.arange(T, dtype=np.int64) * 1_000_000
    Y = np.cumsum(rng.standard_normal((T, 2)) * 1e-3, axis=0) + 0.01 * rng.standard_normal((T, 2))
    U = np.sin(np.arange(T) * 1e-3)[:, None] * np.ones(2)

    def make():
        return Kalman(models, white_acceleration_noise(1.0), [1e-4, 1e-2], steady_state=False)

    batched, stepped = make(), make()
    out = batched.batch(stamps, Y, U)
    states = np.array([stepped.update(int(t), y, u).state for t, y, u in zip(stamps, Y, U,
                                                                              strict=True)])
    np.testing.assert_allclose(out.state, states, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(batched.P, stepped.P)
    assert batched.stamp == stepped.stamp
