"""The observer node with its outlier gate on: a spike is published as a prediction, counted.

One node on a private context (test/ros_fixtures.py), fed through ``ObserverNode.take`` (the
subscription's path after decoding) so no graph is needed; a probe records its estimates
and its /diagnostics.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from ros_fixtures import wait_for

pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import JointState

from joint_observer.core.stream.messages import split_ns
from joint_observer.nodes.observer import ObserverNode

pytestmark = pytest.mark.ros

TIMEOUT = 30.0  # s, on a loaded machine
MS = 1_000_000  # ns


def test_a_spike_is_published_as_the_prediction_and_counted_in_diagnostics(ros):
    probe = ros.probe()
    estimates, diagnostics = [], []
    probe.create_subscription(JointState, 'joint_states_estimated', estimates.append, 1000)
    probe.create_subscription(DiagnosticArray, '/diagnostics', diagnostics.append, 100)
    observer = ros.start(ObserverNode, {'joints': ['joint1'], 'estimator': 'kalman',
                                        'outlier_threshold': 5.0, 'diagnostics_period': 0.1})
    wait_for(lambda: observer.estimates.get_subscription_count() > 0, TIMEOUT, 'the probe')
    rng = np.random.default_rng(5)
    start = observer.get_clock().now().nanoseconds - 200 * MS
    for k in range(200):
        q = 0.5 + 0.01 * rng.standard_normal() + (1.0 if k == 150 else 0.0)
        sec, nanosec = split_ns(start + k * MS)
        observer.take(SimpleNamespace(
            header=SimpleNamespace(stamp=SimpleNamespace(sec=sec, nanosec=nanosec)),
            name=['joint1'], position=[q], velocity=[], effort=[]))

    def counted():
        for array in diagnostics:
            values = {kv.key: kv.value for s in array.status for kv in s.values}
            if values.get('used') == '199':  # every sample taken: 199 used, 1 outlier
                return values
        return None

    wait_for(lambda: len(estimates) == 200 and counted(), TIMEOUT, 'the estimates, an outlier')
    values = counted()
    assert values['dropped outlier'] == '1'
    assert values['outliers joint1'] == '1'
    assert values['resets outlier_run'] == '0'
    positions = [m.position[0] for m in estimates]
    assert all(math.isfinite(p) for p in positions)
    assert abs(positions[150] - 0.5) < 0.05  # the prediction, not 1 rad off
