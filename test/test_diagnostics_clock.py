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


def _values(status: DiagnosticStatus) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


class Feed:
    """A probe feeding one node sim-time samples (and /clock), keeping its statuses."""

    def __init__(self, ros: object, node: str, use_sim_time: bool) -> None:
        cls, params, status_name = NODES[node]
        probe = ros.probe()  # type: ignore[attr-defined]
        self.statuses: list[DiagnosticStatus] = []
        probe.create_subscription(
            DiagnosticArray, '/diagnostics',
            lambda m: self.statuses.extend(s for s in m.status if s.name == status_name),
            QoSProfile(depth=1000))
        self.samples = probe.create_publisher(JointState, 'joint_states', 100)
        self.clock = probe.create_publisher(Clock, '/clock', 10) if use_sim_time else None
        self.node = ros.start(cls, {**params, 'use_sim_time': use_sim_time})  # type: ignore[attr-defined]
        self.source = self.node.pipeline if node == 'observer' else self.node.filler
        self.use_sim_time = use_sim_time
        self.ticks = self.published = 0

    def ready(self) -> bool:
        """The sample subscription matched, and under use_sim_time the node's clock started."""
        return (self.samples.get_subscription_count() > 0
                and self.node.get_clock().now().nanoseconds >= SIM_START * self.use_sim_time)

    def tick(self, *, sample: bool) -> None:
        """Advance sim time by one period (/clock first); publish the sample of that time."""
        now = SIM_START + self.ticks * DT
        if self.clock is not None:
            tick = Clock()
            _stamp(tick.clock, now)
            self.clock.publish(tick)
        if sample:
            msg = JointState(name=['joint1'], position=[1e-3 * self.ticks])
            _stamp(msg.header.stamp, now)
            self.samples.publish(msg)
            self.published += 1
        self.ticks += 1

    def fed(self) -> bool:
        """One tick (a sample once ready: none is lost); whether FED are used and OK."""
        self.tick(sample=self.ready())
        return self.source.used >= FED and any(
            s.level == DiagnosticStatus.OK for s in self.statuses[-1:])


@pytest.mark.parametrize('use_sim_time', [False, True], ids=['system_clock', 'sim_time'])
@pytest.mark.parametrize('node', list(NODES))
def test_diagnostics_are_ok_while_sim_stamped_samples_are_used_and_error_after(
        ros, node, use_sim_time):
    feed = Feed(ros, node, use_sim_time)
    wait_for(feed.fed, TIMEOUT, f'{FED} samples used and an OK status')
    first_use = next(i for i, s in enumerate(feed.statuses) if int(_values(s)['used']) > 0)
    while_fed = feed.statuses[first_use:]
    errors = [s.message for s in while_fed if s.level == DiagnosticStatus.ERROR]
    assert not errors, f'ERROR while samples were used: {errors[:3]}'
    ok = _values(while_fed[-1])
    assert float(ok['time since last sample (s)']) < NODE_TIMEOUT
    lag = float(ok['stamp lag (s)'])
    if use_sim_time:  # one clock: the lag is the delivery's, well under a second
        assert abs(lag) < NODE_TIMEOUT
    else:  # the stamps' figure keeps what they say: 1.8e9 s behind the system clock
        assert lag > 1e9

    stopped, used_at_stop = len(feed.statuses), feed.source.used

    def error_after_stop() -> bool:
        feed.tick(sample=False)  # sim time goes on (the clock of a simulator still running)
        return any(s.level == DiagnosticStatus.ERROR for s in feed.statuses[stopped:])

    wait_for(error_after_stop, TIMEOUT, 'an ERROR status once the samples stopped')
    error = next(s for s in feed.statuses[stopped:] if s.level == DiagnosticStatus.ERROR)
    assert error.message.startswith('no usable sample for ')
    age = float(error.message.split()[4])
    assert NODE_TIMEOUT < age < 100 * NODE_TIMEOUT  # the node's clock, not the stamps' 1.8e9 s
    # the samples on the way when they stopped, and no other
    assert used_at_stop <= int(_values(error)['used']) <= feed.published
