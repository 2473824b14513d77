"""The steady-state Kalman filter starts from P0, at the start and after every reset.

A joint that already moves when the filter starts (or restarts after a gap) must be
followed within a few samples whatever q: the filter propagates P from its initial
covariance P0 = diag(R, initial_velocity_std^2) and takes the DARE's gain only once P has
converged to it. With the steady-state gain from the first sample, q = 1e-20 gives a gain
of about 0: the velocity would stay at 0 while the joint turns at 1.3 rad/s.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from joint_observer.core import config as cfg
from joint_observer.core.stream.arrays import message_arrays
from joint_observer.core.stream.pipeline import ObserverPipeline
from joint_observer.core.units import NS_PER_S

T0 = 1_767_225_600 * NS_PER_S
PERIOD = 1_000_000_000 // 30  # ns: 30 Hz, as a differential-drive robot's wheels
SPEED = 1.3  # rad/s
SIGMA = 2e-4  # rad
#: samples after the (re)start from which the velocity error is within TOLERANCE
FOLLOWED_AFTER = 5
TOLERANCE = 0.05  # rad/s: 4 % of the speed (FD's noise sqrt(2) sigma / T is 0.0085 rad/s)


def _message(stamp: int, position: float) -> SimpleNamespace:
    sec, nanosec = divmod(stamp, NS_PER_S)
    return SimpleNamespace(header=SimpleNamespace(stamp=SimpleNamespace(sec=sec, nanosec=nanosec)),
                           name=['wheel'], position=[position], velocity=[], effort=[])


def _stream(samples: int, gap_at: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stamps, readings and true velocity: +1.3 rad/s, a 2 s gap, then -1.3 rad/s."""
    rng = np.random.default_rng(63)
    k = np.arange(samples)
    stamps = T0 + k * PERIOD + np.where(k >= gap_at, 2 * NS_PER_S, 0)
    velocity = np.where(k >= gap_at, -SPEED, SPEED)
    t = (stamps - T0) / NS_PER_S
    position = np.where(k >= gap_at, SPEED * t[gap_at - 1] - SPEED * (t - t[gap_at - 1]),
                        SPEED * t)
    return stamps, position + SIGMA * rng.standard_normal(samples), velocity


@pytest.mark.parametrize('q', [1e-20, 1.0])
def test_a_joint_moving_at_the_start_and_after_a_reset_is_followed_within_a_few_samples(q):
    samples, gap_at = 600, 300
    stamps, y, velocity = _stream(samples, gap_at)
    config = cfg.parse_observer({'joints': ['wheel'], 'model': 'white_acceleration',
                                 'estimator': 'kalman', 'input_source': 'none', 'rate': 30.0,
                                 'timeout': 0.5, 'encoder_noise': [SIGMA], 'process_noise': [q]})
    messages = [_message(int(s), float(p)) for s, p in zip(stamps, y, strict=True)]
    node = ObserverPipeline(config)  # the node's path: message by message
    states = np.array([node.process(m, now=int(s)).state[0] for m, s in
                       zip(messages, stamps, strict=True)])
    assert node.resets['gap'] == 1
    error = np.abs(states[:, 1] - velocity)
    for start in (0, gap_at):  # the first sample, and the one after the reset
        late = error[start + FOLLOWED_AFTER:start + 300]
        assert late.max() < TOLERANCE, (start, error[start:start + 2 * FOLLOWED_AFTER])
    # replay's path (the kernel over the whole stream) gives the node's floats to the bit
    replayed = ObserverPipeline(config).process_arrays(message_arrays(messages, list(stamps)))
    np.testing.assert_array_equal(replayed.rows, np.arange(len(messages)))
    np.testing.assert_array_equal(replayed.state[:, 0], states)
