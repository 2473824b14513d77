"""Record ROS 2 topics into a rosbag2 MCAP bag: raw CDR in, ``BagWriter.write_raw`` out.

:class:`Recorder` is an rclpy node with one ``raw=True`` subscription per topic: each
received CDR buffer is written untouched, so a bag holds exactly the bytes the publishers
sent. Its log time (ns) is when the middleware received it: the message info's
``received_timestamp``, so a recorder that falls behind on a busy machine still logs each
message when it arrived, not when its callback ran. With ``use_sim_time`` the log time is
the callback's ``/clock`` time (a wall-clock queueing delay does not convert to a clock
that can be held or run at another rate).

``log_time='send'`` logs each message at its publisher's send time instead: the message
info's ``source_timestamp``, taken by the publisher's middleware when it wrote the message
(the system clock of the publishing machine, also under ``use_sim_time``). That is what a
run is judged on when the question is what a publisher did and when (e.g. which estimate a
torque command was computed from, as the package's fault tests ask): the transport delay
to the recorder, and a recorder starved on a busy machine, no longer enter the log times.
The bag's readers sort by log time, so the bag reads in send order. ``ros2 bag record``
logs receive times, the default here too.

A topic enters the bag with its first message, carrying the QoS its publisher offered
(as ``ros2 bag record`` does), so ``ros2 bag play`` republishes with the same
reliability; a topic that never received a message is added on :meth:`Recorder.finish`
with the recorder's own profile.

Subscription QoS: sensor data (best effort) for ``joint_states*``, reliable for the rest,
both with a deep history (:data:`DEPTH`) so a busy machine queues rather than loses.

:meth:`Recorder.record_for` takes the messages in batches: every :data:`BATCH_PERIOD` s it
drains each subscription's queue (``take_message`` until empty) instead of waking an
executor per message, which leaves the nodes it records the CPU they need
(docs/BENCHMARKS.md, "Measurements behind the code's choices"). Log times are unaffected:
they are the receive (or send) times the middleware took.
"""

from __future__ import annotations

import contextlib
import signal
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.signals import SignalHandlerOptions

from joint_observer import qos
from joint_observer.bags import BagWriter, msg_class
from joint_observer.bags.bag_writer import rosbag_qos
from joint_observer.core.errors import JointObserverError
from joint_observer.live.rclpy_types import message_type, qos_profile

if TYPE_CHECKING:
    from types import FrameType

    from rosbags.interfaces import Qos

RCLError = _rclpy.RCLError

#: the contract topics (DESIGN.md) and their types
CONTRACT_TYPES: dict[str, str] = {
    'joint_states': 'sensor_msgs/msg/JointState',
    'joint_states_true': 'sensor_msgs/msg/JointState',
    'joint_states_estimated': 'sensor_msgs/msg/JointState',
    'effort_commands': 'std_msgs/msg/Float64MultiArray',
    '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
}
DEPTH = 1000


def send_time(info: Mapping[str, Any] | None) -> int:
    """A message's send time (ns): its message info's ``source_timestamp``; 0 if it has none.

    The publisher's middleware takes it, on the publishing machine's system clock, when the
    message is written; with ``use_sim_time`` too.
    """
    return int((info or {}).get('source_timestamp') or 0)


class RecordError(JointObserverError):
    """A topic cannot be recorded: unknown type, no publisher in time, type not installed."""


def subscription_qos(topic: str, *, reliable: bool = False) -> QoSProfile:
    """Best-effort sensor-data QoS for ``joint_states*``, reliable otherwise; history DEPTH.

    ``reliable``: reliable for every topic with a history of ``qos.LOCKSTEP_DEPTH`` (a
    lockstep graph, whose publishers are reliable and keep as much to resend what a busy
    recorder missed: a queue of DEPTH overflowed at several kHz on a loaded machine).
    """
    depth = qos.LOCKSTEP_DEPTH if reliable else DEPTH
    return qos_profile(qos.for_topic(topic, depth, reliable=reliable))


def check_type(msgtype: str) -> type:
    """The rclpy class of ``msgtype``, refusing a type the bag cannot store or rclpy lacks."""
    try:
        msg_class(msgtype)  # a ROS 2 Jazzy type, which the bag's typestore knows
    except JointObserverError as exc:
        raise RecordError(str(exc)) from None
    return message_type(msgtype, RecordError, 'subscribe')


def resolve_name(node: Node, topic: str) -> str:
    """``topic`` resolved for ``node`` ('chatter' -> '/chatter'); RecordError if invalid."""
    try:
        return node.resolve_topic_name(topic)
    except RCLError as exc:
        reason = str(exc).split(', at ')[0].removeprefix('failed to resolve name: ')
        msg = f'topic name {topic!r} is invalid: {reason}'
        raise RecordError(msg) from None


def bag_qos(profile: QoSProfile) -> Qos:
    """An rclpy QoS profile (e.g. a publisher's offered one) as a rosbags Qos for the bag."""
    return rosbag_qos(
        int(profile.history), int(profile.depth), int(profile.reliability),
        int(profile.durability), deadline_ns=int(profile.deadline.nanoseconds),
        lifespan_ns=int(profile.lifespan.nanoseconds), liveliness=int(profile.liveliness),
        lease_ns=int(profile.liveliness_lease_duration.nanoseconds),
        avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions))


#: how long the recorder lets messages queue before it takes them all (s); DEPTH holds 1 s
BATCH_PERIOD = 0.005
#: a queueing delay beyond this is not believed (a system clock step): the callback time is kept
MAX_QUEUE_NS = 10_000_000_000
#: how often (s) record_for looks whether the publishers its subscriptions match changed
MATCH_PERIOD = 0.1
#: what a message's log time is: when the recorder's middleware received it, or when its
#: publisher's middleware sent it
LOG_TIMES = ('receive', 'send')


class Recorder(Node):
    """Subscribe topics raw and write every message into an open :class:`BagWriter`."""

    def __init__(self, bag: BagWriter, *, context: Context | None = None,
                 node_name: str = 'joint_observer_recorder', log_time: str = 'receive',
                 reliable: bool = False) -> None:
        """A recorder node writing to ``bag`` (opened by the caller, closed by the caller).

        ``log_time``: 'receive' (the default, as ``ros2 bag record``) or 'send' (the
        publisher's source timestamp; see the module's notes).
        """
        if log_time not in LOG_TIMES:
            msg = f'log_time {log_time!r} is not one of {", ".join(LOG_TIMES)}'
            raise RecordError(msg)
        super().__init__(node_name, context=context, start_parameter_services=False)
        self.bag = bag
        self.log_time = log_time
        self.reliable = reliable  # every subscription reliable (subscription_qos)
        #: messages that came without a send time in 'send' mode (logged at receive time)
        self.unsent = 0
        #: topic -> publishers its subscription matched when record_for last looked
        self.matched: dict[str, int] = {}
        self.types: dict[str, str] = {}
        self.counts: dict[str, int] = {}
        self._in_bag: set[str] = set()
        # topic -> its subscription; not `_subscriptions`, the list rclpy's Node keeps itself
        # (shadowing it put every subscription in twice, and destroy_node then failed)
        self._by_topic: dict[str, Any] = {}

    def graph_types(self) -> dict[str, list[str]]:
        """Topic -> types, as the graph has them now."""
        return dict(self.get_topic_names_and_types())

    def record(self, topic: str, msgtype: str) -> str:
        """Subscribe ``topic`` (relative names resolve in the root namespace); returns its name."""
        name = resolve_name(self, topic)
        if name in self.types:
            msg = f'topic {name} is recorded already as {self.types[name]}; expected it once'
            raise RecordError(msg)
        cls = check_type(msgtype)
        self.types[name] = msgtype
        self.counts[name] = 0
        subscription = self.create_subscription(  # two parameters: with its message info
            cls, name, lambda data, info, n=name: self._on_message(n, data, info),
            subscription_qos(name, reliable=self.reliable), raw=True)
        self._by_topic[name] = subscription
        return name

    def drain(self) -> int:
        """Take every message queued now on every subscription; returns how many."""
        taken = 0
        for name, subscription in self._by_topic.items():
            with subscription.handle:
                while (item := subscription.handle.take_message(subscription.msg_type,
                                                                True)) is not None:
                    self._on_message(name, item[0], item[1])
                    taken += 1
        return taken

    def record_for(self, seconds: float, stop: threading.Event,
                   on_match: Callable[[str, int], None] | None = None) -> None:
        """Record in batches for up to ``seconds`` s, or until ``stop`` is set.

        ``on_match(topic, n)``: called whenever the number of publishers a topic's
        subscription has matched changes (looked at every :data:`MATCH_PERIOD` s).
        """
        end = time.monotonic() + seconds
        next_look = 0.0
        while not stop.is_set() and (now := time.monotonic()) < end:
            self.drain()
            if on_match is not None and now >= next_look:
                next_look = now + MATCH_PERIOD
                self._report_matches(on_match)
            stop.wait(max(0.0, min(BATCH_PERIOD, end - time.monotonic())))
        self.drain()

    def _report_matches(self, on_match: Callable[[str, int], None]) -> None:
        for name, subscription in self._by_topic.items():
            count = subscription.get_publisher_count()
            if count != self.matched.get(name, 0):
                self.matched[name] = count
                on_match(name, count)

    def _on_message(self, name: str, data: bytes, info: Mapping[str, Any] | None = None) -> None:
        if name not in self._in_bag:
            self._add_to_bag(name, offered=True)
        self.bag.write_raw(name, self._log_time(info or {}), data)
        self.counts[name] += 1

    def _log_time(self, info: Mapping[str, Any]) -> int:
        """The log time (ns) of a message with message info ``info``."""
        if self.log_time == 'send':
            sent = send_time(info)
            if sent > 0:
                return sent
            self.unsent += 1
        clock = self.get_clock()
        received = int(info.get('received_timestamp') or 0)
        system_clock = not getattr(clock, 'ros_time_is_active', False)
        if received > 0 and system_clock and 0 <= time.time_ns() - received < MAX_QUEUE_NS:
            return received
        return int(clock.now().nanoseconds)

    def _add_to_bag(self, name: str, *, offered: bool) -> None:
        offers: str | Qos = 'sensor_data' if qos.is_sensor_topic(name) else 'reliable'
        publishers = self.get_publishers_info_by_topic(name) if offered else []
        if publishers:
            offers = bag_qos(publishers[0].qos_profile)
        self.bag.add_topic(name, self.types[name], qos=offers)
        self._in_bag.add(name)

    def finish(self) -> dict[str, int]:
        """Stop receiving, add the topics that got no message; returns the counts per topic."""
        for sub in self._by_topic.values():
            self.destroy_subscription(sub)
        self._by_topic.clear()
        for name in self.types:
            if name not in self._in_bag:
                self._add_to_bag(name, offered=False)
        return dict(self.counts)


def resolve_types(node: Node, topics: list[str], given: Mapping[str, str], *, timeout: float,
                  spin: Callable[[], object]) -> dict[str, str]:
    """The type of each topic: given, from the graph, or the contract type of a contract topic.

    A topic that is neither given nor a contract topic is waited for up to ``timeout`` s,
    calling ``spin`` meanwhile.

    Raises:
        RecordError: a topic has no publisher within ``timeout`` and no known type.

    """
    wanted = {resolve_name(node, t): t for t in topics}
    known = {resolve_name(node, t): v for t, v in given.items()}
    defaults = {resolve_name(node, t): v for t, v in CONTRACT_TYPES.items()}
    deadline = time.monotonic() + timeout
    while True:
        graph = dict(node.get_topic_names_and_types())
        for name in wanted:
            if name not in known and graph.get(name):
                known[name] = graph[name][0]
        missing = [n for n in wanted if n not in known and n not in defaults]
        if not missing or time.monotonic() > deadline:
            break
        spin()
    if missing:
        msg = (f'no publisher of {", ".join(missing)} appeared within {timeout:g} s, so the '
               'type is unknown; pass it with --types TOPIC=pkg/msg/Type')
        raise RecordError(msg)
    return {name: known.get(name) or defaults[name] for name in wanted}


@dataclass
class RosSession:
    """An rclpy context of its own and a single-threaded executor on it."""

    context: Context
    executor: SingleThreadedExecutor

    def spin_once(self, timeout: float = 0.05) -> None:
        """Run the ready callbacks, waiting up to ``timeout`` s for one."""
        self.executor.spin_once(timeout_sec=timeout)


@contextlib.contextmanager
def ros_session(domain_id: int | None = None) -> Iterator[RosSession]:
    """A fresh rclpy context (on ``domain_id``) and executor, without rclpy's signal handlers."""
    context = Context()
    rclpy.init(context=context, domain_id=domain_id,
               signal_handler_options=SignalHandlerOptions.NO)
    executor = SingleThreadedExecutor(context=context)
    try:
        yield RosSession(context, executor)
    finally:
        executor.shutdown()
        context.try_shutdown()


@contextlib.contextmanager
def stop_on_signal() -> Iterator[threading.Event]:
    """An event set by SIGINT or SIGTERM; a second SIGINT raises KeyboardInterrupt."""
    stop = threading.Event()

    def handler(signum: int, frame: FrameType | None) -> None:  # noqa: ARG001 - signal API
        if stop.is_set() and signum == signal.SIGINT:
            raise KeyboardInterrupt
        stop.set()

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)
