"""controller: observer-based state feedback ``u = -K (x_hat - x_ref) + u_ff``.

Subscribes ``joint_states_estimated`` (``sensor_msgs/JointState``, sensor-data QoS; joints
matched by name) and, on every estimate, publishes ``effort_commands``
(``std_msgs/Float64MultiArray``, N m, in ``joints`` order: the ros2_control
forward-command convention, so remapping to ``/effort_controller/commands`` drives a real
robot). x_ref (rad, rad/s) and u_ff (N m, with ``feedforward``) come from the reference at
t = seconds since the first estimate the controller took (0 before it: a graph that waits for
its subscribers, or a robot whose driver starts late, still sees the whole reference).

ros2_control's forward controller holds the last command, so stopping is not enough: a
watchdog timer (period min(estimate_timeout / 2, 10 ms)) publishes zero torque whenever the
newest estimate is older than ``estimate_timeout`` (by its stamp), or there is none yet.
The switch to zero torque is logged as a warning, the return of estimates as info. No
non-finite value is ever published.

Every command also goes, while the topic has a subscriber, on ``effort_commands_stamped``
(``sensor_msgs/JointState``): header.stamp = the stamp of the estimate the torque was
computed from (0 for a watchdog command, which answers no estimate), header.frame_id = its
source (``ok``: the control law; else why the torque is zero: ``stale``, ``no_estimate``,
``non_finite``, ``multiple_estimators``), ``name`` = ``joints``, ``position`` and
``velocity`` = the reference x_ref the law used (rad, rad/s), ``effort`` = the torque
(N m). It tells which sample a command answers (lockstep) and lets a bag judge tracking and
the watchdog's share.

More than one node publishing ``joint_states_estimated`` (a second observer launched by
mistake) is logged once as an ERROR naming them and reported on ``/diagnostics``
(:mod:`joint_observer.nodes.publishers`); while it lasts every estimate is answered with
zero torque (``multiple_estimators``), unless ``allow_multiple_estimators``.

The estimates are taken as serialized bytes and decoded by :mod:`joint_observer.cdr`, the
commands published pre-serialized, without rclpy's message conversion. A message that does
not decode is ignored and logged (reason ``cdr_*``).
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from typing import cast

import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from joint_observer import qos
from joint_observer.cdr import (
    CdrError,
    Float64MultiArrayEncoder,
    JointStateEncoder,
    decode_joint_state,
)
from joint_observer.core.config import ControllerConfig, make_feedback, make_reference
from joint_observer.core.plant.control import Command
from joint_observer.core.state import POSITION, VELOCITY
from joint_observer.core.stream.messages import JointIndex, split_ns, stamp_ns
from joint_observer.core.units import NS_PER_S
from joint_observer.live.rclpy_types import qos_profile
from joint_observer.nodes.parameters import OVERRIDABLE, declare, watch
from joint_observer.nodes.publishers import PublisherWatch
from joint_observer.nodes.runtime import Throttle, quiet_at_stop, run

STAMPED_COMMANDS = 'effort_commands_stamped'
#: the estimates' QoS: sensor data, the newest few (the law acts on the newest only)
ESTIMATE_QOS = qos_profile(qos.SENSOR_DATA)


class ControllerNode(Node):
    """joint_states_estimated in, effort_commands out, zero torque on stale estimates."""

    def __init__(self, **kwargs: object) -> None:
        """Declare the parameters, build the law and reference, wire topics and watchdog."""
        super().__init__('controller', **kwargs)  # type: ignore[arg-type]
        self.config = cast('ControllerConfig', declare(self, 'controller'))
        self.index = JointIndex(self.config.joints)
        self.feedback = make_feedback(self.config)
        self.reference = make_reference(self.config)
        self.start: int | None = None  # ns, node clock at the first estimate (non-zero)
        self.stamp: int | None = None  # ns, stamp of the newest estimate
        self.x_hat: np.ndarray | None = None  # (N, 2) rad, rad/s
        self.x_ref = np.zeros((self.config.n_joints, 2))  # the reference of the last command
        self.status = 'no_estimate'
        self.throttle = Throttle()
        self._clock = self.get_clock()
        n = len(self.config.joints)
        self._effort_codec = Float64MultiArrayEncoder(n)
        # one encoder per source: the frame_id is serialized once, as the names are
        self._stamped_codecs: dict[str, JointStateEncoder] = {}
        self.efforts = self.create_publisher(Float64MultiArray, 'effort_commands', 10,
                                             qos_overriding_options=OVERRIDABLE)
        self.stamped = self.create_publisher(JointState, STAMPED_COMMANDS, 10,
                                             qos_overriding_options=OVERRIDABLE)
        #: called with each torque sent (N,) N m (the loop process's handoff to its simulator)
        self.on_command: Callable[[np.ndarray], None] | None = None
        self.estimates = self.create_subscription(
            JointState, 'joint_states_estimated', quiet_at_stop(self, self._on_estimate),
            ESTIMATE_QOS, raw=True,
            qos_overriding_options=OVERRIDABLE)
        self.watchdog = self.create_timer(self._watchdog_period(),
                                          quiet_at_stop(self, self._on_watchdog))
        self.sources = PublisherWatch(
            self, self.estimates.topic_name, what='estimates',
            note='zero torque while they are, unless allow_multiple_estimators')
        watch(self, 'controller', lambda: self.config, self._apply)

    def _watchdog_period(self) -> float:
        return min(self.config.estimate_timeout / 2.0, 0.01)

    def _now(self) -> int:
        return self._clock.now().nanoseconds

    def _ignore(self, reason: str, names: object) -> None:
        if self.throttle('ignored'):
            self.get_logger().warn(f'estimate ignored ({reason}): expected position and '
                                   f'velocity of {list(self.config.joints)}, found names '
                                   f'{names}')

    def _on_estimate(self, data: bytes) -> None:
        try:
            msg = decode_joint_state(data)
        except CdrError as exc:
            self._ignore(exc.reason, f'none ({len(data)} bytes: {exc})')
            return
        names = msg.name
        idx = self.index.lookup(names)
        if isinstance(idx, str) or not len(msg.position) == len(msg.velocity) == len(names):
            self._ignore(idx if isinstance(idx, str) else 'length_mismatch', list(names))
            return
        x_hat = np.empty((len(idx), 2))  # the JointState's two: position, velocity
        x_hat[:, POSITION] = msg.position[idx]
        x_hat[:, VELOCITY] = msg.velocity[idx]
        self.take(stamp_ns(msg.header.stamp), x_hat)

    def take(self, stamp: int, x_hat: np.ndarray) -> None:
        """Send the torque for the estimate ``x_hat`` (N, 2) in ``joints`` order, stamped ns.

        The subscription's path after decoding; the loop process's observer hands its
        estimates here directly (:mod:`joint_observer.nodes.loop`).
        """
        self.stamp, self.x_hat = stamp, x_hat
        now = self._now()
        if self.start is None and now:  # the reference's t = 0
            self.start = now
        self._send(self._compute(now), stamp)

    def _compute(self, now: int) -> Command:
        t = 0.0 if self.start is None else (now - self.start) / NS_PER_S
        if self.config.feedforward:
            x_ref, u_ff = self.reference.at(t, self.config.damping, self.config.gain)
            self.x_ref = x_ref
            return self._sourced(self.feedback.compute(now, self.stamp, self.x_hat, x_ref,
                                                       u_ff))
        x_ref, _ = self.reference.at(t)
        self.x_ref = x_ref
        return self._sourced(self.feedback.compute(now, self.stamp, self.x_hat, x_ref))

    def _sourced(self, command: Command) -> Command:
        """``command``, or zero torque while the estimates come from more than one node."""
        if (command.status != 'ok' or not self.sources.multiple
                or self.config.allow_multiple_estimators):
            return command
        return Command(np.zeros_like(command.effort), 'multiple_estimators', command.age)

    def _on_watchdog(self) -> None:
        command = self._compute(self._now())
        if command.status not in ('ok', 'multiple_estimators'):  # those answer estimates
            self._send(command, 0)

    def _send(self, command: Command, answers: int) -> None:
        """Publish ``command``, computed from the estimate stamped ``answers`` ns (0: none)."""
        if command.status != self.status:
            if command.status == 'ok':
                self.get_logger().info('estimates received: state feedback active')
            elif self.status == 'ok':
                age = '' if command.age is None else f' (age {command.age:.3f} s)'
                self.get_logger().warn(f'estimate {command.status}{age}: zero torque')
            self.status = command.status
        # finite: the law returns zeros for a non-finite torque and clips the others
        self.efforts.publish(self._effort_codec.encode(command.effort))
        if self.on_command is not None:
            self.on_command(command.effort)
        if self.stamped.get_subscription_count():
            sec, nanosec = split_ns(answers)
            codec = self._stamped_codecs.get(command.status)
            if codec is None:
                codec = JointStateEncoder(self.config.joints, frame_id=command.status)
                self._stamped_codecs[command.status] = codec
            self.stamped.publish(codec.encode(
                sec, nanosec, position=self.x_ref[:, POSITION], velocity=self.x_ref[:, VELOCITY],
                effort=command.effort))

    def _apply(self, new: ControllerConfig) -> None:
        timeout = self.config.estimate_timeout
        self.config = new
        self.feedback = make_feedback(new)
        self.reference = make_reference(new)
        if new.estimate_timeout != timeout:
            self.destroy_timer(self.watchdog)
            self.watchdog = self.create_timer(self._watchdog_period(),
                                              quiet_at_stop(self, self._on_watchdog))
        self.get_logger().info('parameters changed: control law rebuilt')


def main(argv: Sequence[str] | None = None) -> int:
    """Run the controller node; ``--help`` lists its parameters."""
    return run(ControllerNode, 'controller', __doc__.splitlines()[0], argv)


if __name__ == '__main__':
    sys.exit(main())
