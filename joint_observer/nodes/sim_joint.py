"""sim_joint: N simulated joints read by noisy, quantized encoders, stepped at ``rate``.

Per joint ``x[k+1] = Ad x[k] + Bd u[k] + w[k]``, ``y[k] = quantize(q[k] + v[k])``
(:class:`~joint_observer.core.plant.simulation.JointSimulator`), with the latest
``effort_commands`` (``std_msgs/Float64MultiArray`` in ``joints`` order, N m) held over each
period (zero-order hold) and zero torque once the newest command is older than
``command_timeout`` (s). A command of the wrong length or with a non-finite value is
dropped and counted.

Publishes ``joint_states`` (``sensor_msgs/JointState``: position = the encoder reading,
rad; effort = the torque applied during the interval that ended at this sample, N m) and,
with ``publish_truth``, ``joint_states_true`` (true position, rad, and velocity, rad/s) with
the same stamp. ``faults`` (``KIND@T[+ARG]``, :mod:`joint_observer.core.plant.faults`) corrupt the
``joint_states`` stream (drop-outs, NaN/inf readings, duplicated or reordered samples, jumps
in the stamps, position spikes and steps) t seconds after the first sample;
``joint_states_true`` is never corrupted.

Stamps: sample k carries ``t0 + round(k * 1e9 / rate)`` ns, t0 being the node clock when
the first sample is taken (with ``use_sim_time``, the first ``/clock`` received). The
stamps therefore step by exactly the simulator's period whatever the timer's jitter: each
timer tick takes every sample that is due by the node clock, up to :data:`MAX_LAG` of them.
A simulator further behind its clock than that (a machine with no CPU to spare, the slow
first ticks while DDS discovers the graph) does not deliver the samples it missed late:
the joint is stepped through them under the held torque, their readings are not published
(a gap in ``joint_states``, logged and counted as ``skipped``), and the stream resumes on the
clock. A real joint does not wait for its driver, and an encoder sample delivered late is
one the controller's watchdog must refuse (its stamp is older than ``estimate_timeout``):
catching up a lag that never shrinks would keep every estimate stale for the whole run,
while skipping costs the observer one longer dt, which it takes from the stamps.

More than one node publishing its commands (``effort_commands``, lockstep:
``effort_commands_stamped``) is logged once as an ERROR naming them and reported on
``/diagnostics`` (:mod:`joint_observer.nodes.publishers`).

``start_subscribers``: the first sample waits until ``joint_states_true`` has that many
subscribers (the demo's recorder, so that its bag holds the run from the start).

``lockstep``: no timer. Sample k+1 is taken once the command answering sample k has come on
``effort_commands_stamped`` (its stamp is sample k's), and ``/clock`` is published at each
sample's stamp before the sample, from :data:`LOCKSTEP_START` s. Until the graph is
connected (``lockstep_subscribers`` subscribers on ``joint_states``, all but the observer
also on ``joint_states_true`` with ``publish_truth``; a publisher of
``effort_commands_stamped``) the first ``/clock`` is repeated every :data:`LOCKSTEP_POLL`
s, and then sample 0 (the same bytes) until a command answers it: a subscriber the
middleware had matched on this side only gets it, one that had it drops the repeat. The
loop then runs as fast as the machine allows and never loses a sample; the observer and
controller must run with ``use_sim_time`` and reliable QoS (one lost message would stop
it, which is logged after :data:`LOCKSTEP_STALL` s).

A runtime change of ``rate`` restarts the count from the last stamp; a change of the model
or noise keeps the joints' state (the noise streams restart from ``seed``).
"""

from __future__ import annotations

import sys
import time
from collections import Counter
from collections.abc import Callable, Sequence
from typing import cast

import numpy as np
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from joint_observer.cdr import (
    CdrError,
    Header,
    JointStateEncoder,
    JointStateView,
    Time,
    decode_float64_multi_array,
    decode_joint_state,
    encode_clock,
)
from joint_observer.core.config import SimJointConfig, make_simulator
from joint_observer.core.plant.faults import FaultInjector, parse_faults
from joint_observer.core.stream.messages import split_ns, stamp_ns
from joint_observer.core.units import NS_PER_S
from joint_observer.nodes.controller import STAMPED_COMMANDS
from joint_observer.nodes.parameters import OVERRIDABLE, declare, watch
from joint_observer.nodes.publishers import PublisherWatch
from joint_observer.nodes.runtime import Throttle, quiet_at_stop, run

#: s of samples a tick takes at most; a simulator further behind skips the samples it missed
MAX_LAG = 0.02
#: s, the lockstep /clock and stamp of sample 0 (a clock that starts above 0)
LOCKSTEP_START = 1.0
#: s (wall) between two checks of the lockstep graph, before the start and while waiting
LOCKSTEP_POLL = 0.05
#: s (wall) without the command answering the newest sample before lockstep says so
LOCKSTEP_STALL = 2.0
#: s the lockstep graph must have been seen connected before sample 0: a match this side
#: sees may not be complete on the reader's side yet, and a reader matched late misses
#: sample 0 (a volatile topic resends nothing)
LOCKSTEP_SETTLE = 0.25
EMPTY = np.zeros(0)


class SimJointNode(Node):
    """Simulated joints: effort_commands in, joint_states (+ joint_states_true) out."""

    def __init__(self, **kwargs: object) -> None:
        """Declare the parameters, build the simulator and start the sample timer."""
        super().__init__('sim_joint', **kwargs)  # type: ignore[arg-type]
        self.config = cast('SimJointConfig', declare(self, 'sim_joint'))
        self.sim = make_simulator(self.config)
        n = self.config.n_joints
        self.names = list(self.config.joints)
        self._names = tuple(self.names)
        self.command = np.zeros(n)
        self.command_time: int | None = None  # ns, node clock at the newest command
        self.commanded = False  # is the newest command fresh?
        self.rejected: Counter[str] = Counter()
        self.skipped = 0  # samples stepped through but not published (behind the clock)
        self.throttle = Throttle()
        self.t0: int | None = None
        self.first: int | None = None  # ns, stamp of the first sample (faults count from it)
        self.k = 0  # index of the next sample
        self.faults = FaultInjector(parse_faults(self.config.faults))
        self._state_codec = JointStateEncoder(self.names, fields=('position', 'effort'))
        self._truth_codec = JointStateEncoder(self.names)
        self._effort = np.zeros(n)  # the torque applied during the interval that ended now
        #: called with each published reading (the loop process's handoff to its observer)
        self.on_sample: Callable[[JointStateView], None] | None = None
        #: or called with each published reading's CDR bytes (an observer's fused step)
        self.on_sample_data: Callable[[bytes], None] | None = None
        self.states = self.create_publisher(JointState, 'joint_states', 10,
                                            qos_overriding_options=OVERRIDABLE)
        self.truth = self.create_publisher(JointState, 'joint_states_true', 10,
                                           qos_overriding_options=OVERRIDABLE)
        self.lockstep = bool(self.config.lockstep)
        self.answered = False  # lockstep: has any command answered a sample yet?
        self._connected_since: float | None = None  # lockstep: the graph seen connected
        self._last_sent: list[tuple[object, bytes]] = []
        if self.lockstep:
            self.clock = self.create_publisher(Clock, '/clock', 10,
                                               qos_overriding_options=OVERRIDABLE)
            self.answers = self.create_subscription(
                JointState, STAMPED_COMMANDS, quiet_at_stop(self, self._on_answer), 10,
                raw=True)
            self.waiting_since = time.monotonic()
            self.timer = self.create_timer(LOCKSTEP_POLL, quiet_at_stop(self, self._on_poll))
        else:
            self.commands = self.create_subscription(
                Float64MultiArray, 'effort_commands', quiet_at_stop(self, self._on_command), 10,
                raw=True)
            self.timer = self.create_timer(self.config.dt, quiet_at_stop(self, self._on_timer))
        self.sources = PublisherWatch(
            self, (self.answers if self.lockstep else self.commands).topic_name,
            what='effort commands')
        watch(self, 'sim_joint', lambda: self.config, self._apply)

    def _refuse_command(self, reason: str, found: object) -> None:
        self.rejected[reason] += 1
        if self.throttle('command'):
            self.get_logger().warn(
                f'effort command dropped ({reason}): expected {self.command.size} finite '
                f'values in the order {self.names}, found {found}; '
                f'dropped so far: {dict(self.rejected)}')

    def _checked(self, u: np.ndarray) -> bool:
        """Whether ``u`` is a command of this node's size with only finite values."""
        if u.shape != self.command.shape:
            self._refuse_command('length', list(u))
            return False
        if not np.isfinite(u).all():
            self._refuse_command('non_finite', list(u))
            return False
        return True

    def _on_command(self, data: bytes) -> None:
        try:
            u = decode_float64_multi_array(data)
        except CdrError as exc:
            self._refuse_command(exc.reason, f'{len(data)} bytes ({exc})')
            return
        self.take_command(u)

    def take_command(self, u: np.ndarray) -> None:
        """Hold the torque ``u`` (N,) N m, in ``joints`` order, from now on (if it is usable).

        The subscription's path after decoding; the loop process's controller hands its
        commands here directly (:mod:`joint_observer.nodes.loop`).
        """
        if self._checked(u):
            self.command = u.copy()
            self.command_time = self.get_clock().now().nanoseconds

    def stamp(self, k: int) -> int:
        """Stamp of sample k (ns)."""
        assert self.t0 is not None  # noqa: S101 - set by the first tick
        return self.t0 + round(k * NS_PER_S / self.config.rate)

    def _on_timer(self) -> None:
        now = self.get_clock().now().nanoseconds
        if now == 0:  # use_sim_time and no /clock yet
            return
        if self.t0 is None:
            if self.truth.get_subscription_count() < self.config.start_subscribers:
                return  # a recorder must see the start: the joint waits at rest
            self.t0 = now
        rate = self.config.rate
        due = int((now - self.t0) * rate / NS_PER_S)  # index of the newest due sample
        behind = due + 1 - self.k  # samples due and not yet taken
        if behind <= 0:
            return
        effort = self._held_effort(now)
        burst = max(2, round(MAX_LAG * rate))
        if behind > burst:  # too late to be of use: step through, publish the newest only
            missed = behind - 1
            for _ in range(missed):
                self._advance(effort)
                self.sim.measure()  # the reading is drawn (and lost): the noise stream holds
            self.skipped += missed
            if self.throttle('behind'):
                self.get_logger().warn(
                    f'{behind} samples ({behind / rate * 1e3:.0f} ms) behind the clock: '
                    f'stepped the joint through {missed} of them without publishing them (a '
                    f'gap in joint_states); skipped so far: {self.skipped}')
            behind = 1
        for _ in range(behind):
            self._sample(effort)

    def _held_effort(self, now: int) -> np.ndarray:
        timeout_ns = self.config.command_timeout * NS_PER_S
        fresh = self.command_time is not None and now - self.command_time <= timeout_ns
        if fresh != self.commanded:
            self.commanded = fresh
            if fresh:
                self.get_logger().info('effort commands received: applying them')
            else:
                self.get_logger().warn(
                    f'no effort command for {self.config.command_timeout:g} s: '
                    'applying zero torque')
        return self.command if fresh else np.zeros_like(self.command)

    def _advance(self, effort: np.ndarray) -> None:
        """x[k] = Ad x[k-1] + Bd u[k-1] + w[k-1]: the state of the next sample, k counted."""
        if self.k > 0:
            self.sim.step(effort)
            self._effort[:] = effort
        else:
            self._effort[:] = 0.0
        self.k += 1

    def _sample(self, effort: np.ndarray) -> None:
        self._advance(effort)
        self._publish(self.stamp(self.k - 1))

    def _publish(self, t: int) -> None:
        """Publish the reading of the current state, and its truth, stamped ``t`` ns."""
        self.first = t if self.first is None else self.first
        sent: list[tuple[object, bytes]] = []
        if self.lockstep:
            sent.append((self.clock, encode_clock(*split_ns(t))))
        readings = self.faults.apply((t - self.first) / NS_PER_S, t, self.sim.measure())
        for stamp, position in readings:
            sec, nanosec = split_ns(stamp)
            sent.append((self.states, self._state_codec.encode(
                sec, nanosec, position=position, effort=self._effort)))
        if self.config.publish_truth:
            sec, nanosec = split_ns(t)
            sent.append((self.truth, self._truth_codec.encode(
                sec, nanosec, position=self.sim.position, velocity=self.sim.velocity,
                effort=self._effort)))
        for publisher, data in sent:
            publisher.publish(data)  # type: ignore[attr-defined]
        if self.lockstep:
            self._last_sent = sent  # repeated while sample 0 waits for its answer
        else:  # after the publishing: the handoff sends a command
            self._hand_over(sent, readings)

    def _hand_over(self, sent: list[tuple[object, bytes]],
                   readings: list[tuple[int, np.ndarray]]) -> None:
        """The loop's handoff of the readings just published: their bytes, or decoded."""
        if self.on_sample_data is not None:
            for publisher, data in sent:
                if publisher is self.states:
                    self.on_sample_data(data)
        elif self.on_sample is not None:
            for stamp, position in readings:
                self.on_sample(JointStateView(Header(Time(*split_ns(stamp)), ''), self._names,
                                              position.copy(), EMPTY, self._effort.copy()))

    # -- lockstep --------------------------------------------------------------------------
    def _connected(self) -> bool:
        """Whether the lockstep graph is up: the readers of the samples, a commander."""
        wanted = self.config.lockstep_subscribers
        truth = (not self.config.publish_truth or wanted < 2
                 or self.truth.get_subscription_count() >= wanted - 1)
        return bool(self.states.get_subscription_count() >= wanted and truth
                    and self.answers.get_publisher_count())

    def _on_poll(self) -> None:
        if self.t0 is None:
            self.t0 = round(LOCKSTEP_START * NS_PER_S)
            self.get_logger().info(f'lockstep: waiting for the graph, /clock at '
                                   f'{LOCKSTEP_START:g} s')
        if self.k == 0:
            self.clock.publish(encode_clock(*split_ns(self.t0)))
            if not self._connected():
                self._connected_since = None
            elif self._connected_since is None:
                self._connected_since = time.monotonic()
            elif time.monotonic() - self._connected_since >= LOCKSTEP_SETTLE:
                self.get_logger().info('lockstep: graph connected, sample 0 taken')
                self.waiting_since = time.monotonic()
                self._sample(self.command)
            return
        if self.k == 1 and not self.answered:
            # a subscriber the middleware had matched on this side only got nothing yet;
            # one that has it drops the repeat (stamp_not_increasing)
            for publisher, data in self._last_sent:
                publisher.publish(data)  # type: ignore[attr-defined]
            return
        waited = time.monotonic() - self.waiting_since
        if waited > LOCKSTEP_STALL and self.throttle('stall'):
            self.get_logger().warn(
                f'lockstep: no command answering sample {self.k - 1} (stamp '
                f'{self.stamp(self.k - 1)} ns) for {waited:.1f} s; a lost message stops the '
                'loop: are the observer and controller on use_sim_time with reliable QoS?')

    def _on_answer(self, data: bytes) -> None:
        try:
            msg = decode_joint_state(data)
        except CdrError as exc:
            self._refuse_command(exc.reason, f'{len(data)} bytes ({exc})')
            return
        if self.k == 0 or stamp_ns(msg.header.stamp) != self.stamp(self.k - 1):
            return  # a watchdog's command, or one answering an earlier sample
        self.answered = True
        u = np.asarray(msg.effort, dtype=np.float64)
        if not self._checked(u):
            u = np.zeros_like(self.command)  # the loop must go on: zero torque, counted
        self.command = u.copy()
        self.waiting_since = time.monotonic()
        self._sample(self.command)

    def _apply(self, new: SimJointConfig) -> None:
        x = self.sim.x.copy()
        if new.rate != self.config.rate and self.t0 is not None:
            self.t0, self.k = self.stamp(self.k - 1), 1  # restart the count at the last stamp
            if not self.lockstep:  # lockstep's timer only polls: it runs at its own period
                self.timer.cancel()
                self.destroy_timer(self.timer)
                self.timer = self.create_timer(new.dt, quiet_at_stop(self, self._on_timer))
        if new.faults != self.config.faults:
            self.faults = FaultInjector(parse_faults(new.faults))
        self.config = new
        self.sim = make_simulator(new)
        self.sim.x = x
        self.get_logger().info('parameters changed: simulator rebuilt, state kept')


def main(argv: Sequence[str] | None = None) -> int:
    """Run the sim_joint node; ``--help`` lists its parameters."""
    return run(SimJointNode, 'sim_joint', __doc__.splitlines()[0], argv)


if __name__ == '__main__':
    sys.exit(main())
