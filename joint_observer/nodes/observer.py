"""observer: joint position and velocity (and acceleration) estimates from encoder readings.

Subscribes ``joint_states`` (``sensor_msgs/JointState``, sensor-data QoS with a queue of 1 s
of samples at ``rate``: :func:`joint_observer.qos.encoder_qos`); every message goes through
``ObserverPipeline.process`` (joint_observer.core.stream.pipeline), the code the offline replay
runs,
which matches the ``joints`` by name and counts every sample it cannot use by reason. With
``input_source: effort_commands`` the prediction uses the latest ``effort_commands``
(``std_msgs/Float64MultiArray``, in this node's ``joints`` order, N m) instead of the
measured effort.

Publishes (reliable, depth 10):

- ``joint_states_estimated`` (``sensor_msgs/JointState``): the measurement's stamp,
  ``name`` in ``joints`` order, position q_hat (rad), velocity qdot_hat (rad/s), effort =
  the input used for the prediction (N m).
- ``joint_states_estimated/covariance`` (``std_msgs/Float64MultiArray``), right after each
  estimate of an estimator with a covariance (kalman), while the topic has a subscriber:
  per joint, in ``joints`` order, ``[P_qq (rad^2), P_qv (rad^2/s), P_vv (rad^2/s^2),
  innovation (rad)]``; layout dim 0 ``joints`` (N), dim 1 the four labels.
- ``joint_states_estimated/acceleration`` (``trajectory_msgs/JointTrajectory``), beside
  each estimate while the topic has a subscriber, only for a model with an acceleration
  state (white_jerk): the measurement's stamp, ``joint_names`` in ``joints`` order, one
  point of positions q_hat (rad), velocities qdot_hat (rad/s), accelerations qddot_hat
  (rad/s^2), no effort, ``time_from_start`` 0. The covariance rows then hold the 3-state
  upper triangle ``P_qq, P_qv, P_qa, P_vv, P_va, P_aa`` before the innovation.
- ``/diagnostics`` every ``diagnostics_period``: one status ``<node name>: estimator``,
  hardware_id = the joints; ERROR when no usable sample came for longer than ``timeout``
  (or ever) on the node's clock, whatever clock the stamps are in, WARN when samples were
  dropped in the period (outliers included), else OK. Besides the counts by reason,
  ``outliers <joint>``: the readings of each joint the outlier gate rejected. A sample
  with an outlier is still estimated (its joint predicted only) and published. With
  ``held_samples``, ``held <joint>``: the readings of each joint that repeated the last one
  exactly (predicted only).

More than one node publishing ``joint_states`` is logged once as an ERROR naming them and
reported on ``/diagnostics`` (:mod:`joint_observer.nodes.publishers`): harmless if the
others publish other joints only, else their samples are mixed with the driver's.

Service ``~/reset`` (``std_srvs/Trigger``) forgets the estimate; the next sample starts it.

The samples are taken as serialized bytes, the estimates published pre-serialized
(docs/BENCHMARKS.md, the live loop). With the Kalman filter (inputs from the JointState or
none) the common sample is one compiled call (:mod:`joint_observer.fused`: the bytes read,
checked and stepped, the estimate's bytes written); any other sample, and every sample of
the other estimators, is decoded by :mod:`joint_observer.cdr` (no rclpy message is built)
and goes through the pipeline, with the same floats and counts either way. A sample that
does not decode is a counted drop (``cdr_truncated``, ``cdr_encoding``, ``cdr_malformed``). The
``joint_states`` subscription takes ROS 2's QoS overrides
(``qos_overrides./joint_states.subscription.reliability: reliable`` for lockstep).
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from typing import cast

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from joint_observer import qos
from joint_observer.cdr import (
    CdrError,
    Float64MultiArrayEncoder,
    JointStateEncoder,
    JointTrajectoryPointEncoder,
    decode_float64_multi_array,
    decode_joint_state,
)
from joint_observer.core.config import ObserverConfig
from joint_observer.core.estimators import Estimate
from joint_observer.core.stream.messages import JointStateLike
from joint_observer.core.stream.pipeline import ObserverPipeline, covariance_rows
from joint_observer.core.units import NS_PER_S
from joint_observer.fused import OUTLIER, TAKEN, FusedStep, fused_step
from joint_observer.live.rclpy_types import qos_profile
from joint_observer.nodes import diagnostics
from joint_observer.nodes.parameters import OVERRIDABLE, declare, watch
from joint_observer.nodes.publishers import PublisherWatch
from joint_observer.nodes.runtime import Throttle, clock_reader, quiet_at_stop, retime, run


class ObserverNode(Node):
    """joint_states in, joint_states_estimated (+ covariance, acceleration, /diagnostics) out."""

    def __init__(self, **kwargs: object) -> None:
        """Declare the parameters, build the pipeline, wire topics, service and timer."""
        super().__init__('observer', **kwargs)  # type: ignore[arg-type]
        self.config = cast('ObserverConfig', declare(self, 'observer'))
        self.pipeline = ObserverPipeline(self.config)
        self.names = list(self.config.joints)
        self.command: np.ndarray | None = None
        self.throttle = Throttle()
        self._clock = self.get_clock()
        self._now = clock_reader(self._clock)  # the per-message read of the clock
        self.period = diagnostics.Period(self._clock.now().nanoseconds)
        self.estimates = self.create_publisher(JointState, 'joint_states_estimated', 10,
                                               qos_overriding_options=OVERRIDABLE)
        self.covariance = self.create_publisher(
            Float64MultiArray, 'joint_states_estimated/covariance', 10)
        # the model is read-only: whether it has an acceleration never changes at run time
        self.acceleration = (self.create_publisher(
            JointTrajectory, 'joint_states_estimated/acceleration', 10,
            qos_overriding_options=OVERRIDABLE) if self.pipeline.layout.has_acceleration
            else None)
        self._build_messages()
        self.diagnostics = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.samples = self.create_subscription(
            JointState, 'joint_states', quiet_at_stop(self, self._on_joint_state),
            qos_profile(qos.encoder_qos(self.config.rate)), raw=True,
            qos_overriding_options=OVERRIDABLE)
        #: called with each published estimate (the loop process's handoff to its controller)
        self.on_estimate: Callable[[Estimate], None] | None = None
        self.command_subscription = None
        self._subscribe_commands()
        self.sources = PublisherWatch(
            self, self.samples.topic_name, what='encoder readings',
            note='harmless if the others publish other joints only: a gripper, a base')
        self.create_service(Trigger, '~/reset', self._on_reset)
        self.diagnostics_timer = self.create_timer(
            self.config.diagnostics_period,
            quiet_at_stop(self, self._publish_diagnostics))
        watch(self, 'observer', lambda: self.config, self._apply)

    # -- input -----------------------------------------------------------------------------
    def _subscribe_commands(self) -> None:
        """Subscribe effort_commands only while input_source asks for them."""
        wanted = self.config.input_source == 'effort_commands'
        if wanted and self.command_subscription is None:
            self.command_subscription = self.create_subscription(
                Float64MultiArray, 'effort_commands', quiet_at_stop(self, self._on_command),
                10, raw=True)
        elif not wanted and self.command_subscription is not None:
            self.destroy_subscription(self.command_subscription)
            self.command_subscription, self.command = None, None

    def _on_command(self, data: bytes) -> None:
        try:
            self.command = decode_float64_multi_array(data)  # checked by the pipeline
        except CdrError as exc:
            self.command = None  # the prediction takes zero torque, as for a bad command
            if self.throttle('command'):
                self.get_logger().warn(f'effort command not decoded ({exc.reason}): {exc}')

    @property
    def fused(self) -> FusedStep | None:
        """The compiled call that takes the common sample (None: every one in Python)."""
        return self._fused

    def receive(self, data: bytes) -> None:
        """Take one sample's CDR bytes, as the subscription does (the loop's handoff)."""
        self._on_joint_state(data)

    def _on_joint_state(self, data: bytes) -> None:
        self.period.received += 1
        now = self._now()
        fused = self._fused
        if fused is not None:  # the common message: one compiled call (joint_observer.fused)
            code = fused(data, now)
            if code == TAKEN:
                self._publish_taken(fused)
                return
            if code == OUTLIER:  # committed; counted and logged as process() would
                estimate = fused.estimate()
                resets = self.pipeline.resets.total()
                self.pipeline._count_used(estimate)  # noqa: SLF001 - process()'s own count
                self._after(estimate, resets)
                return
        try:
            msg = decode_joint_state(data)
        except CdrError as exc:
            self.pipeline.count_drop(exc.reason)
            if self.throttle('drop'):
                self.get_logger().warn(f'sample dropped ({exc.reason}: {exc}); dropped so far: '
                                       f'{dict(self.pipeline.drops)}')
            return
        if self.take(msg, now) is not None and fused is not None:
            fused.learn(data)  # its names (and frame_id) are the next message's fast path

    def take(self, msg: JointStateLike, now: int | None = None) -> Estimate | None:
        """Estimate from one JointState-like sample and publish the estimate; return it.

        The subscription's path after decoding (``now``: its receive time, ns; None: the
        clock now); the loop process's simulator hands its samples here directly
        (:mod:`joint_observer.nodes.loop`).
        """
        resets = self.pipeline.resets.total()
        estimate = self.pipeline.process(msg, self._now() if now is None else now,
                                         self.command)
        self._after(estimate, resets)
        return estimate

    def _after(self, estimate: Estimate | None, resets: int) -> None:
        """Log what the sample did (``resets``: the count before it), publish its estimate."""
        if self.pipeline.resets.total() != resets and self.throttle('reset'):
            self.get_logger().warn(f'estimate {self.pipeline.last_event}; resets so far: '
                                   f'{dict(self.pipeline.resets)}')
        # an outlier (counted as dropped) still gives its estimate: logged here
        if estimate is not None and estimate.rejected is not None and self.throttle('drop'):
            self.get_logger().warn(f'sample {self.pipeline.last_event}; dropped so far: '
                                   f'{dict(self.pipeline.drops)}')
        if estimate is None:
            # another publisher's joints on the same topic (a gripper, a base) are no fault
            if self.pipeline.last_event != 'dropped (other_joints)' and self.throttle('drop'):
                self.get_logger().warn(f'sample {self.pipeline.last_event}; dropped so far: '
                                       f'{dict(self.pipeline.drops)}')
            return
        self._publish(estimate)
        if self.on_estimate is not None:
            self.on_estimate(estimate)

    def _publish_taken(self, fused: FusedStep) -> None:
        """Publish a step the compiled call took: its encoded estimate, the rest as usual."""
        if self.estimates.get_subscription_count():
            self.estimates.publish(fused.output)
        if (self.on_estimate is not None or self.covariance.get_subscription_count()
                or (self.acceleration is not None
                    and self.acceleration.get_subscription_count())):
            estimate = fused.estimate()
            self._publish(estimate, estimated=False)
            if self.on_estimate is not None:
                self.on_estimate(estimate)

    # -- output ----------------------------------------------------------------------------
    def _build_messages(self) -> None:
        """The encoders of the outputs (names and layout serialized once)."""
        n = len(self.names)
        self._estimate_codec = JointStateEncoder(self.names)
        self._acceleration_codec = JointTrajectoryPointEncoder(self.names)
        fields = self.pipeline.covariance_fields  # from the model's state layout
        self._covariance_fields = fields
        self._covariance_codec = Float64MultiArrayEncoder(
            len(fields) * n, dims=(('joints', n, len(fields) * n),
                                   (','.join(fields), len(fields), len(fields))))
        self._covariance_data = np.zeros((n, len(fields)))
        self._fused = fused_step(self.pipeline, self._estimate_codec.template())

    def _publish(self, estimate: Estimate, *, estimated: bool = True) -> None:
        """Publish the outputs of ``estimate`` that have subscribers (``estimated``: its own)."""
        # No finiteness check here: the pipeline drops every estimate whose state or
        # covariance is not finite, the effort it used is a reading or command it checked
        # (or zeros), and a finite posterior state implies a finite innovation.
        sec, nanosec = divmod(estimate.stamp, NS_PER_S)
        # none subscribed: nothing to encode (the loop's)
        if estimated and self.estimates.get_subscription_count():
            self.estimates.publish(self._estimate_codec.encode(
                sec, nanosec, position=estimate.position, velocity=estimate.velocity,
                effort=estimate.effort))
        acceleration = estimate.acceleration
        if (self.acceleration is not None and acceleration is not None
                and self.acceleration.get_subscription_count()):
            self.acceleration.publish(self._acceleration_codec.encode(
                sec, nanosec, estimate.position, estimate.velocity, acceleration))
        if estimate.covariance is not None and self.covariance.get_subscription_count():
            data = covariance_rows(estimate, self.pipeline.layout, out=self._covariance_data)
            self.covariance.publish(self._covariance_codec.encode(data.ravel()))

    def _on_reset(self, _request: Trigger.Request, response: Trigger.Response
                  ) -> Trigger.Response:
        self.pipeline.reset('request')
        self.get_logger().info('estimate reset on request')
        response.success = True
        response.message = 'estimate reset: the next sample initializes it'
        return response

    def _publish_diagnostics(self) -> None:
        _, mean, rms = self.pipeline.innovations.take()
        tail = {}
        for name, m, r, o in zip(self.names, mean, rms, self.pipeline.outliers, strict=True):
            tail[f'innovation mean {name} (rad)'] = f'{m:.6g}'
            tail[f'innovation rms {name} (rad)'] = f'{r:.6g}'
            tail[f'outliers {name}'] = str(o)
        held = getattr(self.pipeline.estimator, 'held', None)  # held_samples: repeats
        if getattr(self.pipeline.estimator, 'held_samples', False) and held is not None:
            tail.update({f'held {name}': str(h) for name, h in zip(self.names, held,
                                                                   strict=True)})
        diagnostics.report(self.diagnostics, self._clock, self.period, self.pipeline,
                           name=f'{self.get_name()}: estimator', hardware_id=','.join(self.names),
                           timeout=self.config.timeout,
                           head={'estimator': self.config.estimator}, tail=tail)

    # -- runtime changes -------------------------------------------------------------------
    def _apply(self, new: ObserverConfig) -> None:
        period = self.config.diagnostics_period
        self.config = new
        self.pipeline.configure(new)
        if self.pipeline.covariance_fields != self._covariance_fields:
            self._build_messages()
        self._fused = fused_step(self.pipeline, self._estimate_codec.template())
        self._subscribe_commands()
        self.diagnostics_timer = retime(self, self.diagnostics_timer, self._publish_diagnostics,
                                        new.diagnostics_period, was=period)
        self.get_logger().info(f'parameters changed: estimator {new.estimator}')


def main(argv: Sequence[str] | None = None) -> int:
    """Run the observer node; ``--help`` lists its parameters."""
    return run(ObserverNode, 'observer', __doc__.splitlines()[0], argv)


if __name__ == '__main__':
    sys.exit(main())
