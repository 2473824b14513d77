"""velocity_filler: any robot's joint_states republished with velocity from the estimate.

Subscribes ``joint_states`` (``sensor_msgs/JointState``, the observer's sensor-data QoS with a
queue of 1 s at ``rate``) and publishes ``joint_states_filled`` (reliable, depth 10): the
same message with ``velocity`` = the estimate qdot_hat (rad/s) of every joint, one entry per
``name``, in its order. Every other field (header, names, position, effort) is the input's,
bit for bit: the bytes are decoded by :mod:`joint_observer.cdr` and re-encoded from the
velocity on (:func:`~joint_observer.cdr.replace_velocity`); a message of the name set filled
last is one compiled call (:mod:`joint_observer.fused`) that writes the same bytes. The
joints are learned from the messages, a Kalman filter per set of names
(:mod:`joint_observer.core.stream.filler`); a message without names is estimated by index. With
``keep_reported_velocity`` the finite velocities the robot reports are kept and only the
missing or non-finite ones filled.

A message the filler cannot estimate (NaN or out-of-range position, wrong lengths, repeated
names, a stamp not after the last one, bytes that do not decode) is dropped, not passed on:
a velocity it did not estimate would be NaN or stale, and no NaN goes on a topic this node
publishes; a consumer that needs every message subscribes ``joint_states`` too. Drops are
counted by reason in ``/diagnostics`` (every ``diagnostics_period``, status
``<node name>: velocity filler``, as the observer's) and logged at most once a second.

It refuses to start (one line on stderr, exit code 2) when ``joint_states_filled`` resolves to
the same topic as ``joint_states``: it would republish its own output. Service ``~/reset``
(``std_srvs/Trigger``) forgets every estimate.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from typing import cast

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from joint_observer import qos
from joint_observer.cdr import CdrError, decode_joint_state_at, replace_velocity
from joint_observer.core.config import VelocityFillerConfig
from joint_observer.core.errors import ConfigError
from joint_observer.core.stream.filler import SetKey, VelocityFiller
from joint_observer.fused import OUTLIER, FusedStep, fused_step, warm_fused
from joint_observer.live.rclpy_types import qos_profile
from joint_observer.nodes import diagnostics
from joint_observer.nodes.parameters import OVERRIDABLE, declare, watch
from joint_observer.nodes.runtime import Throttle, clock_reader, quiet_at_stop, retime, run

INPUT, OUTPUT = 'joint_states', 'joint_states_filled'


class VelocityFillerNode(Node):
    """joint_states in, joint_states_filled (+ /diagnostics) out."""

    def __init__(self, **kwargs: object) -> None:
        """Declare the parameters, refuse a loop, wire topics, service and timer."""
        super().__init__('velocity_filler', **kwargs)  # type: ignore[arg-type]
        self.config = cast('VelocityFillerConfig', declare(self, 'velocity_filler'))
        source, target = self.resolve_topic_name(INPUT), self.resolve_topic_name(OUTPUT)
        if source == target:
            msg = (f'{OUTPUT} and {INPUT} both resolve to {source}: the filler would '
                   f'republish its own output; remap one (-r {OUTPUT}:=...)')
            raise ConfigError(msg)
        self.filler = VelocityFiller(self.config)
        #: the last name set filled and its compiled call (joint_observer.fused)
        self._fast: tuple[SetKey, FusedStep] | None = None
        warm_fused()  # loaded now, not in the first message's callback
        self.throttle = Throttle()
        self._clock = self.get_clock()
        self._now = clock_reader(self._clock)  # the per-message read of the clock
        self.period = diagnostics.Period(self._clock.now().nanoseconds)
        self.filled = self.create_publisher(JointState, OUTPUT, 10,
                                            qos_overriding_options=OVERRIDABLE)
        self.diagnostics = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.samples = self.create_subscription(
            JointState, INPUT, quiet_at_stop(self, self._on_joint_state),
            qos_profile(qos.encoder_qos(self.config.rate)), raw=True,
            qos_overriding_options=OVERRIDABLE)
        self.create_service(Trigger, '~/reset', self._on_reset)
        self.diagnostics_timer = self.create_timer(
            self.config.diagnostics_period, quiet_at_stop(self, self._publish_diagnostics))
        watch(self, 'velocity_filler', lambda: self.config, self._apply)

    def _on_joint_state(self, data: bytes) -> None:
        self.period.received += 1
        now = self._now()
        fast = self._fast
        if fast is not None:  # the common message: one compiled call (joint_observer.fused)
            key, fused = fast
            pipelines = self.filler.pipelines
            if pipelines.get(key) is fused.pipeline:
                code = fused(data, now)
                if code >= 0:
                    pipelines.move_to_end(key)  # as fill() does
                    if code == OUTLIER:  # committed; counted as process() would
                        fused.pipeline._count_used(fused.estimate())  # noqa: SLF001
                    self.filler.last_event = fused.pipeline.last_event
                    self.filled.publish(fused.output)
                    return
        try:
            data, msg, velocity_at = decode_joint_state_at(data)
        except CdrError as exc:
            self.filler.count_drop(exc.reason)
            self._log_drop(f'{exc.reason}: {exc}')
            return
        velocity = self.filler.fill(msg, now)
        if velocity is None:
            self._log_drop(str(self.filler.last_event))
            return
        self.filled.publish(replace_velocity(data, velocity_at, velocity, msg.effort))
        self._learn(data)

    def _learn(self, data: bytes) -> None:
        """The compiled call for the pipeline that just filled ``data``, its names learned."""
        pipelines = self.filler.pipelines
        key = next(reversed(pipelines))  # fill() moved (or put) the set it used last
        fast = self._fast
        if fast is None or fast[0] != key or fast[1].pipeline is not pipelines[key]:
            fused = fused_step(pipelines[key], keep_velocity=self.config.keep_reported_velocity)
            if fused is None:
                return
            self._fast = fast = (key, fused)
        fast[1].learn(data)

    def _log_drop(self, event: str) -> None:
        if self.throttle('drop'):
            self.get_logger().warn(f'message {event}; dropped so far: '
                                   f'{dict(self.filler.drops)}')

    def _on_reset(self, _request: Trigger.Request, response: Trigger.Response
                  ) -> Trigger.Response:
        self.filler.reset()
        response.success = True
        response.message = 'estimates reset: the next message of each joint set starts them'
        return response

    def _publish_diagnostics(self) -> None:
        joints = sorted({j for p in self.filler.pipelines.values() for j in p.joints})
        diagnostics.report(self.diagnostics, self._clock, self.period, self.filler,
                           name=f'{self.get_name()}: velocity filler',
                           hardware_id=','.join(joints), timeout=self.config.timeout,
                           head={'name sets': str(len(self.filler.pipelines))})

    def _apply(self, new: VelocityFillerConfig) -> None:
        period = self.config.diagnostics_period
        self.config = new
        self.filler.configure(new)
        self._fast = None  # keep_reported_velocity may have changed: learned again
        self.diagnostics_timer = retime(self, self.diagnostics_timer, self._publish_diagnostics,
                                        new.diagnostics_period, was=period)
        self.get_logger().info('parameters changed')


def main(argv: Sequence[str] | None = None) -> int:
    """Run the velocity filler node; ``--help`` lists its parameters."""
    return run(VelocityFillerNode, 'velocity_filler', __doc__.splitlines()[0], argv)


if __name__ == '__main__':
    sys.exit(main())
