"""/diagnostics in the stamps' time: OK while sim-time stamps are used, ERROR when they stop.

The observer and the velocity filler, each fed joint states stamped in sim time from 8 s (a
Gazebo bag's), on the system clock (no ``use_sim_time``: the stamps are 1.8e9 s behind the
node's clock) and on ``/clock`` (``use_sim_time``, a /clock publisher here in step with the
stamps). The time since the last usable sample is the node's clock from that sample's
arrival, so the status is OK while samples are used and ERROR only after they stop; the
stamps' own figure is ``stamp lag (s)``. One sample (and one /clock tick) per poll of
:func:`wait_for`: the test waits only on conditions.
"""

from __future__ import annotations

import pytest
from ros_fixtures import wait_for

pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.qos import QoSProfile
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from joint_observer.core.units import NS_PER_S
from joint_observer.nodes.observer import ObserverNode
from joint_observer.nodes.velocity_filler import VelocityFillerNode

pytestmark = pytest.mark.ros

RATE = 100.0  # Hz
DT = round(NS_PER_S / RATE)
SIM_START = 8 * NS_PER_S  # sim time at the first sample, as in a Gazebo bag
NODE_TIMEOUT = 2.0  # s without a usable sample before ERROR (the nodes' ``timeout``)
COMMON = {'rate': RATE, 'encoder_noise': [0.001], 'diagnostics_period': 0.1,
          'timeout': NODE_TIMEOUT}
NODES = {
    'observer': (ObserverNode, {**COMMON, 'joints': ['joint1'], 'estimator': 'kalman'},
                 'observer: estimator'),
    'velocity_filler': (VelocityFillerNode, COMMON, 'velocity_filler: velocity filler'),
}
TIMEOUT = 30.0  # s for anything to happen on a loaded machine
FED = 100  # samples used with an OK status


def _stamp(msg: object, ns: int) -> None:
    msg.sec, msg.nanosec = divmod(ns, NS_PER_S)  # type: ignore[attr-defined]


@pytest.mark.parametrize('use_sim_time', [False, True], ids=['system_clock', 'sim_time'])
@pytest.mark.parametrize('node', list(NODES))
def test_diagnostics_are_ok_while_sim_stamped_samples_are_used_and_error_after(
        ros, node, use_sim_time):
    cls, params, status_name = NODES[node]
    probe = ros.probe()
    statuses: list[DiagnosticStatus] = []
    probe.create_subscription(
        DiagnosticArray, '/diagnostics',
        lambda m: statuses.extend(s for s in m.status if s.name == status_name),
        QoSProfile(depth=1000))
    samples = probe.create_publisher(JointState, 'joint_states', 100)
    clock = probe.create_publisher(Clock, '/clock', 10)
    estimator = ros.start(cls, {**params, 'use_sim_time': use_sim_time})
    sent = published = 0

    def tick(*, sample: bool) -> None:
        """Advance sim time by one period (/clock first); publish the sample of that time."""
        nonlocal sent, published
        now = SIM_START + sent * DT
        if use_sim_time:
            tick_msg = Clock()
            _stamp(tick_msg.clock, now)
            clock.publish(tick_msg)
        if sample:
            msg = JointState(name=['joint1'], position=[1e-3 * sent])
            _stamp(msg.header.stamp, now)
            samples.publish(msg)
            published += 1
        sent += 1

    def used() -> int:
        source = estimator.pipeline if node == 'observer' else estimator.filler
        return source.used

    def values(status: DiagnosticStatus) -> dict[str, str]:
        return {kv.key: kv.value for kv in status.values}

    def ready() -> bool:
        """The sample subscription matched, and under use_sim_time the node's clock started."""
        return (samples.get_subscription_count() > 0
                and estimator.get_clock().now().nanoseconds >= SIM_START * use_sim_time)

    def fed() -> bool:
        tick(sample=ready())  # not ready: no sample sent, none lost
        return used() >= FED and any(s.level == DiagnosticStatus.OK for s in statuses[-1:])

    wait_for(fed, TIMEOUT, f'{FED} samples used and an OK status')
    first_use = next(i for i, s in enumerate(statuses) if int(values(s)['used']) > 0)
    while_fed = statuses[first_use:]
    errors = [s.message for s in while_fed if s.level == DiagnosticStatus.ERROR]
    assert not errors, f'ERROR while samples were used: {errors[:3]}'
    ok = values(while_fed[-1])
    assert float(ok['time since last sample (s)']) < NODE_TIMEOUT
    lag = float(ok['stamp lag (s)'])
    if use_sim_time:  # one clock: the lag is the delivery's, well under a second
        assert abs(lag) < NODE_TIMEOUT
    else:  # the stamps' figure keeps what they say: 1.8e9 s behind the system clock
        assert lag > 1e9

    stopped = len(statuses)
    used_at_stop = used()

    def error_after_stop() -> bool:
        tick(sample=False)  # sim time goes on (the clock of a simulator still running)
        return any(s.level == DiagnosticStatus.ERROR for s in statuses[stopped:])

    wait_for(error_after_stop, TIMEOUT, 'an ERROR status once the samples stopped')
    error = next(s for s in statuses[stopped:] if s.level == DiagnosticStatus.ERROR)
    assert error.message.startswith('no usable sample for ')
    assert float(error.message.split()[4]) > NODE_TIMEOUT
    assert float(error.message.split()[4]) < 100 * NODE_TIMEOUT  # not the 1.8e9 s of the stamps
    # the samples on the way when they stopped, and no other
    assert used_at_stop <= int(values(error)['used']) <= published
