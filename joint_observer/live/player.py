"""Play a rosbag2 bag live: every message republished at its recorded time, with /clock.

Like ``ros2 bag play --clock``, for the places where ros2cli is not installed (a venv with
the PyPI wheels). Messages go out in log-time order (the order the recorder received
them), each at ``wall_start + (log_time - bag_start) / rate`` on the monotonic clock: the
loop sleeps until each message's own deadline, so the timing error does not accumulate,
and a message that is late (a busy machine) goes out at once without shifting the ones
after it. The CDR bytes of the bag are published as they are (``Publisher.publish(bytes)``
publishes serialized data), so nothing is deserialized and nothing is lost in a round trip.

``/clock`` (``rosgraph_msgs/Clock``) carries bag time: one tick at the start of the bag and
then every ``1 / clock_rate`` s of bag time, each published before the messages logged at
or after it, so a node with ``use_sim_time`` sees a clock at most one tick behind the log
time of the message it is handling (as with ``ros2 bag play --clock``). With ``--delay``
the clock holds the bag's start time until playback begins. Each loop starts the clock
again at the bag's start (the time jumps back, as with ``ros2 bag play --loop``).

Before the first message the player waits (:meth:`Player.wait_for_subscribers`) until
every played topic has a matched subscription, counted through the graph
(``Publisher.get_subscription_count``), /clock holding the bag's start meanwhile: a node
up before ``play`` gets the bag's first message. A topic whose message type is not
installed here is skipped (:attr:`Player.skipped`, one line each), unless it was asked
for by name.

QoS: ``joint_states*`` topics are published best effort (sensor data, depth 100: a
subscriber with ``qos_profile_sensor_data`` matches), the others reliable (depth 100),
/clock best effort depth 1 (as rclpy's time source subscribes).
"""

from __future__ import annotations

import contextlib
import itertools
import os
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from joint_observer import qos
from joint_observer.bags import read_messages_tolerant
from joint_observer.bags.message_reader import open_reader, raw_messages
from joint_observer.bags.source import DamagedBagError, resolve
from joint_observer.bags.topics import select, topics_of
from joint_observer.core.errors import JointObserverError
from joint_observer.core.units import NS_PER_S
from joint_observer.live.rclpy_types import message_type, qos_profile

if TYPE_CHECKING:
    from pathlib import Path

    from rclpy.node import Node
    from rclpy.qos import QoSProfile
    from rosgraph_msgs.msg import Clock

CLOCK_TOPIC = '/clock'
DEPTH = 100
#: s that the end of playback waits for the reliable topics' last messages to be acknowledged
FLUSH_TIMEOUT = 5.0
#: how the player's publishers send: in publish() itself, not from Fast DDS's own thread, so
#: that the last messages are out before the node is destroyed (asynchronously, the last 6
#: to 16 of 300 joint states, and at times the last command, were lost at exit in 9 of 36
#: runs of test_play's test_play_waits_for_its_subscribers...; 0 of 20 since)
PUBLICATION_MODE = ('RMW_FASTRTPS_PUBLICATION_MODE', 'SYNCHRONOUS')


class PlayError(JointObserverError):
    """A bag cannot be played: a message type is not installed, or no subscriber came."""


@dataclass(frozen=True, slots=True)
class RawMessage:
    """One message as the bag holds it: topic, type, log time (ns) and CDR bytes."""

    topic: str
    msgtype: str
    log_time: int
    raw: bytes


@dataclass
class PlayStats:
    """What a playback did.

    Attributes:
        counts: messages published per topic, over every loop.
        clock_ticks: /clock messages published.
        loops: passes over the bag that were started.
        bag_ns: bag time played (ns), summed over the loops.
        wall_ns: wall time from the first deadline to the last publish (ns).
        max_late_ns: the latest a message went out after its deadline (ns).
        warning: why playback ended early ('' if it did not), e.g. a damaged bag.

    """

    counts: Counter[str] = field(default_factory=Counter)
    clock_ticks: int = 0
    loops: int = 0
    bag_ns: int = 0
    wall_ns: int = 0
    max_late_ns: int = 0
    warning: str = ''

    @property
    def achieved_rate(self) -> float | None:
        """Bag time per wall time (1.0 = recorded pace); None before anything was timed."""
        return self.bag_ns / self.wall_ns if self.wall_ns > 0 else None


def publisher_qos(topic: str) -> QoSProfile:
    """Best effort for ``joint_states*``, reliable otherwise; volatile, keep last DEPTH."""
    return qos_profile(qos.for_topic(topic, DEPTH))


class BagStream:
    """The raw messages of a bag, readable once per loop; a damaged MCAP is salvaged.

    Attributes:
        topics: the chosen topics and their types.
        start_ns: log time of the first message (ns), None for an empty selection.
        warning: '' for a sound bag, else what was salvaged of a damaged one.

    """

    def __init__(self, path: str | Path, topics: Iterable[str] | None = None,
                 *, exclude: Iterable[str] = ()) -> None:
        """Open ``path`` and choose ``topics`` (None: all but ``exclude``); BagError if bad."""
        self.source = resolve(path)
        #: whether the topics were asked for by name (not all of the bag's)
        self.named = topics is not None
        self.warning = ''
        self._salvaged: list[RawMessage] | None = None
        try:
            with open_reader(self.source) as reader:
                known = topics_of(self.source, reader.connections)
        except DamagedBagError:
            if self.source.storage_id != 'mcap':
                raise
            self._salvage(topics, set(exclude))
            return
        chosen = select(self.source, known, topics)
        if topics is None:
            chosen -= set(exclude)
        self.topics = {name: known[name].msgtype for name in sorted(chosen)}
        with contextlib.closing(iter(self)) as messages:
            first = next(messages, None)
        self.start_ns = None if first is None else first.log_time

    def _salvage(self, topics: Iterable[str] | None, exclude: set[str]) -> None:
        messages, report = read_messages_tolerant(self.source.path, topics)
        self._salvaged = [RawMessage(m.topic, m.msgtype, m.log_time, m.raw) for m in messages
                          if topics is not None or m.topic not in exclude]
        self.topics = {m.topic: m.msgtype for m in self._salvaged}
        self.warning = f'the bag is damaged, playing what was salvaged: {report}'
        self.start_ns = self._salvaged[0].log_time if self._salvaged else None

    def leave_out(self, topics: Iterable[str]) -> None:
        """Play none of ``topics`` (the first message's time is kept: the bag's own)."""
        for topic in topics:
            self.topics.pop(topic, None)

    def __iter__(self) -> Iterator[RawMessage]:
        """The chosen messages in log-time order; DamagedBagError where the bag breaks."""
        if self._salvaged is not None:
            yield from (m for m in self._salvaged if m.topic in self.topics)
            return
        with open_reader(self.source) as reader:
            connections = [c for c in reader.connections if c.topic in self.topics]
            for conn, log_time, raw in raw_messages(self.source, reader, connections):
                yield RawMessage(conn.topic, conn.msgtype, log_time, raw)


class Pacer:
    """Deadlines on the monotonic clock for bag times, and a stoppable wait until each."""

    def __init__(self, rate: float, stop: threading.Event) -> None:
        """Play ``rate`` times the recorded pace; ``stop`` cuts every wait short."""
        self.rate = rate
        self.stop = stop
        self.bag_origin = 0
        self.wall_origin = 0

    def anchor(self, bag_ns: int) -> None:
        """Bag time ``bag_ns`` is due now."""
        self.bag_origin, self.wall_origin = bag_ns, time.monotonic_ns()

    def deadline(self, bag_ns: int) -> int:
        """The monotonic time (ns) at which bag time ``bag_ns`` is due."""
        return self.wall_origin + round((bag_ns - self.bag_origin) / self.rate)

    def wait(self, bag_ns: int) -> int:
        """Sleep until ``bag_ns`` is due; returns how late (ns, >= 0) it is then, -1 if stopped."""
        target = self.deadline(bag_ns)
        while True:
            if self.stop.is_set():
                return -1
            left = target - time.monotonic_ns()
            if left <= 0:
                return -left
            self.stop.wait(left / NS_PER_S)


def _installed(msgtype: str) -> type | PlayError:
    """The rclpy class of ``msgtype``, or the PlayError saying it is not installed here."""
    try:
        return message_type(msgtype, PlayError, 'publish it',
                            ', or leave the topic out with --topics')
    except PlayError as err:
        return err


def clock_message(ns: int) -> Clock:
    """A rosgraph_msgs/Clock of ``ns`` nanoseconds."""
    from rosgraph_msgs.msg import Clock

    msg = Clock()
    msg.clock.sec, msg.clock.nanosec = divmod(ns, NS_PER_S)
    return msg


class Player:
    """Publish a :class:`BagStream` on a node: paced, optionally looping, with /clock."""

    def __init__(self, node: Node, stream: BagStream, *, rate: float = 1.0, loop: bool = False,
                 clock: bool = True, clock_rate: float = 100.0,
                 stop: threading.Event | None = None) -> None:
        """Create a publisher per topic (and /clock); see the module docstring for QoS."""
        if not rate > 0:
            msg = f'rate must be > 0 (1 = recorded pace), found {rate:g}'
            raise PlayError(msg)
        if clock and not clock_rate > 0:
            msg = f'clock rate must be > 0 Hz, found {clock_rate:g}'
            raise PlayError(msg)
        self.node, self.stream, self.loop = node, stream, loop
        self.stop = stop or threading.Event()
        self.pacer = Pacer(rate, self.stop)
        self.clock_period = round(NS_PER_S / clock_rate) if clock else 0
        found = {topic: _installed(msgtype) for topic, msgtype in stream.topics.items()}
        types = {topic: cls for topic, cls in found.items() if isinstance(cls, type)}
        errors = {topic: err for topic, err in found.items() if isinstance(err, PlayError)}
        if errors and stream.named:  # asked for by name: refused, not skipped
            raise next(iter(errors.values()))
        #: the topics left out, each with why: a message type not installed here
        self.skipped = {topic: str(err) for topic, err in errors.items()}
        stream.leave_out(self.skipped)
        self.publishers = {topic: node.create_publisher(cls, topic, publisher_qos(topic))
                           for topic, cls in types.items()}
        self.clock = None
        if clock:
            from rosgraph_msgs.msg import Clock

            self.clock = node.create_publisher(Clock, CLOCK_TOPIC, qos_profile(qos.CLOCK))
        self.stats = PlayStats()

    def unmatched(self) -> list[str]:
        """The played topics no subscription has matched yet."""
        return [t for t, p in self.publishers.items() if p.get_subscription_count() == 0]

    def wait_for_subscribers(self, timeout: float, *, strict: bool = False) -> list[str]:
        """Wait until every played topic has a matched subscription, at most ``timeout`` s.

        /clock holds the bag's start meanwhile (a node on sim time has a clock before the
        first sample). Returns the topics still without a subscriber (none if stopped); with
        ``strict``, PlayError names them instead.
        """
        deadline = time.monotonic_ns() + round(timeout * NS_PER_S)
        while (missing := self.unmatched()) and not self.stop.is_set():
            if time.monotonic_ns() >= deadline:
                if strict:
                    msg = (f'no subscriber matched {", ".join(missing)} within {timeout:g} s; '
                           'start the subscribers first, or play without '
                           '--wait-for-subscribers')
                    raise PlayError(msg)
                return missing
            self.hold_clock(0.01)
        return []

    def flush(self, timeout: float = FLUSH_TIMEOUT) -> list[str]:
        """Wait until the reliable topics' messages are acknowledged; the topics still not."""
        from rclpy.duration import Duration

        end = time.monotonic() + timeout
        return [t for t, p in self.publishers.items()
                if not p.wait_for_all_acked(Duration(seconds=max(0.0, end - time.monotonic())))]

    def _tick(self, ns: int) -> None:
        if self.clock is not None:
            self.clock.publish(clock_message(ns))
            self.stats.clock_ticks += 1

    def hold_clock(self, seconds: float) -> None:
        """Publish the bag's start time on /clock for ``seconds`` of wall time (``--delay``)."""
        start = self.stream.start_ns
        if start is None or seconds <= 0:
            self.stop.wait(max(seconds, 0))
            return
        period = self.clock_period or NS_PER_S // 100
        end = time.monotonic_ns() + round(seconds * NS_PER_S)
        while not self.stop.is_set() and time.monotonic_ns() < end:
            self._tick(start)
            self.stop.wait(min(period, max(0, end - time.monotonic_ns())) / NS_PER_S)

    def run(self, on_loop: Callable[[int], None] | None = None) -> PlayStats:
        """Play until the bag ends (or forever with ``loop``) or ``stop`` is set."""
        start = self.stream.start_ns
        first_deadline = None
        while start is not None and not self.stop.is_set():
            self.stats.loops += 1
            if on_loop is not None:
                on_loop(self.stats.loops)
            with contextlib.closing(iter(self.stream)) as messages:
                first = next(messages, None)  # the bag is opened before the clock starts
                self.pacer.anchor(start)
                first_deadline = first_deadline or self.pacer.wall_origin
                last = self._pass(start, itertools.chain([first] if first else [], messages))
            self.stats.bag_ns += last - start
            self.stats.wall_ns = time.monotonic_ns() - first_deadline
            if not self.loop or self.stats.warning:
                break
        if not self.stop.is_set():  # stopped (Ctrl-C): stop now, not after the acknowledgements
            self.flush()
        return self.stats

    def _pass(self, start: int, messages: Iterator[RawMessage]) -> int:
        """One pass over the bag; returns the log time of the last message published."""
        next_tick = start
        last = start
        try:
            for message in messages:
                while self.clock_period and next_tick <= message.log_time:
                    if self.pacer.wait(next_tick) < 0:
                        return last
                    self._tick(next_tick)
                    next_tick += self.clock_period
                late = self.pacer.wait(message.log_time)
                if late < 0:
                    return last
                self.publishers[message.topic].publish(message.raw)
                self.stats.counts[message.topic] += 1
                self.stats.max_late_ns = max(self.stats.max_late_ns, late)
                last = message.log_time
        except DamagedBagError as err:
            self.stats.warning = f'playback stopped where the bag is damaged: {err}'
        return last


def format_stats(stats: PlayStats, stream: BagStream) -> str:
    """The summary ``joint-observer play`` prints: counts per topic, durations, pace."""
    width = max((len(t) for t in [*stream.topics, CLOCK_TOPIC]), default=8)
    lines = [f'  {t:<{width}}  {stats.counts[t]:8d} messages' for t in stream.topics]
    if stats.clock_ticks:
        lines.append(f'  {CLOCK_TOPIC:<{width}}  {stats.clock_ticks:8d} ticks')
    rate = stats.achieved_rate
    pace = f'{rate:.3f}x the recorded pace' if rate is not None else 'no pace measured'
    lines.append(f'played {stats.bag_ns / NS_PER_S:.3f} s of bag time in '
                 f'{stats.wall_ns / NS_PER_S:.3f} s ({stats.loops} loop'
                 f'{"s" if stats.loops != 1 else ""}): {pace}, latest message '
                 f'{stats.max_late_ns / 1e6:.3f} ms behind its deadline')
    return '\n'.join(lines)


def remap_args(remaps: Iterable[str]) -> list[str]:
    """``FROM:=TO`` remaps as ROS arguments; PlayError names a malformed one."""
    args: list[str] = []
    for rule in remaps:
        source, sep, target = rule.partition(':=')
        if not sep or not source or not target:
            msg = (f'remap {rule!r} is malformed; expected FROM:=TO, '
                   'e.g. /joint_states:=/robot/joint_states')
            raise PlayError(msg)
        args += ['-r', rule]
    return ['--ros-args', *args] if args else []


@contextlib.contextmanager
def player_node(name: str = 'joint_observer_player', remaps: Iterable[str] = ()) -> Iterator[Node]:
    """A node on a fresh rclpy context (environment's domain), without rclpy's signal handlers.

    ``remaps`` (``FROM:=TO``) apply to every topic the node publishes, /clock included.
    """
    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node
    from rclpy.signals import SignalHandlerOptions

    args = remap_args(remaps)
    context = Context()
    rclpy.init(args=args, context=context, signal_handler_options=SignalHandlerOptions.NO)
    try:
        with _environment(*PUBLICATION_MODE):  # read as the node's participant is made
            node = Node(name, context=context, start_parameter_services=False)
        try:
            yield node
        finally:
            node.destroy_node()
    finally:
        context.try_shutdown()


@contextlib.contextmanager
def _environment(variable: str, value: str) -> Iterator[None]:
    """``variable`` set to ``value`` in the block, as it was after."""
    before = os.environ.get(variable)
    os.environ[variable] = value
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(variable, None)
        else:
            os.environ[variable] = before
