"""A /clock that the graph keeps up with: how ``record-scenario`` records a bag sample for sample.

The bags drive the regression tests, which replay them offline and demand the very
estimates the node published, bit for bit. That needs the observer and the bag to hold the
same samples from the first one on, so the graph runs on a clock published here
(:func:`record_on_clock`):

1. the nodes start with ``use_sim_time`` and no ``/clock`` (:func:`ros_args`);
   ``sim_joint`` takes no sample while its clock reads 0, so nothing is published before
   the graph is connected;
2. once every publisher and subscription of the graph is seen (and :data:`SETTLE` s more)
   ``/clock`` starts at the wall time rounded to the ms, T0, and ticks every
   :data:`CLOCK_PERIOD_NS` (1 ms), ``T0 + k * 1 ms`` exactly, at ``pace`` times real
   time. ``sim_joint`` has its clock remapped to :data:`SIM_CLOCK`, one tick behind, so the
   observer has a clock before the first sample reaches it (on one clock, a sample that
   beat the tick there was dropped as 'stamp_in_future', the observer's clock being 0);
3. warm-up: the clock runs until estimates and effort commands flow (at least
   :data:`WARMUP_TICKS` ticks), which proves every connection matched at both ends (a
   connection seen on the graph may still drop its first samples); then the clock waits
   for the graph to settle, the observer is reset (its ``~/reset`` service: the next
   sample initializes the estimate, as the first sample of a replay does) and recording
   starts with the next tick; the bag opens a few tens of ms into the scenario;
4. ``duration`` s of scenario time are recorded, then the clock stops, the graph falls
   silent (every timer runs on that clock), and the last messages are drained.

The clock is held back whenever the graph lags (:class:`FlowClock`), so that on a busy
machine the scenario runs slower instead of losing samples in the sensor-data queues.
The nodes see time only through the ticks, so the controller's reference time
``now - start`` is a whole number of ms: the regression test recovers it exactly. The
recorder (:class:`FlowRecorder`) runs on the same clock: log times are scenario time (1 ms
resolution, messages of one tick keep the order they came in).
"""

from __future__ import annotations

import struct
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable, Mapping
from typing import TYPE_CHECKING, Any

from rclpy.parameter import Parameter

from joint_observer import qos
from joint_observer.core.units import NS_PER_S
from joint_observer.live.launcher import GraphError
from joint_observer.live.rclpy_types import qos_profile
from joint_observer.live.recorder import Recorder

if TYPE_CHECKING:
    from rclpy.context import Context
    from rclpy.node import Node
    from rclpy.publisher import Publisher

    from joint_observer.bags import BagWriter
    from joint_observer.live.launcher import Graph
    from joint_observer.live.recorder import RosSession

#: who must be on the graph before the clock starts: topic -> (publishers, subscriptions),
#: the recorder's own subscription included
ENDPOINTS = {'/joint_states': (1, 2), '/joint_states_true': (1, 1),
             '/joint_states_estimated': (1, 2), '/effort_commands': (1, 2),
             '/diagnostics': (1, 1)}
CLOCK_PERIOD_NS = 1_000_000
LAG = 1  # samples the observer and controller may be behind before the clock waits
HOLD_TIMEOUT = 3.0  # s a hold may last
STAMPED = ('/joint_states', '/joint_states_estimated')
_STAMP = struct.Struct('<iI')
SIM_CLOCK = '/clock_sim_joint'
RESET_SERVICE = '/observer/reset'
WARMUP_TICKS = 20
SETTLE = 0.5  # s between seeing every endpoint and starting the clock
QUIET = 0.3  # s without a message after the clock stops: the graph is drained


class FlowRecorder(Recorder):
    """The recorder, writing only once told to, and noting everything that comes through."""

    def __init__(self, bag: BagWriter, *, context: Context) -> None:
        """A recorder on ``context`` writing to ``bag``, on the /clock of the graph."""
        super().__init__(bag, context=context)
        self.set_parameters([Parameter('use_sim_time', Parameter.Type.BOOL, True)])
        self.writing = False
        self.seen: Counter[str] = Counter()  # messages received, written or not
        self.newest: dict[str, int] = {}  # header stamp (ns) of the newest JointState
        self.first_written: int | None = None  # stamp of the first sample in the bag

    def _on_message(self, name: str, data: bytes, info: Mapping[str, Any] | None = None) -> None:
        self.seen[name] += 1
        if name in STAMPED:  # JointState CDR: 4-byte encapsulation, then header.stamp
            sec, nanosec = _STAMP.unpack_from(data, 4)
            self.newest[name] = sec * NS_PER_S + nanosec
        if self.writing:
            if self.first_written is None and name == '/joint_states':
                self.first_written = self.newest[name]
            super()._on_message(name, data, info)

    def reset_observer(self, session: RosSession, timeout: float) -> None:
        """Call the observer's ~/reset service and wait for its answer."""
        from std_srvs.srv import Trigger

        client = self.create_client(Trigger, RESET_SERVICE)
        try:
            deadline = time.monotonic() + timeout
            while not client.service_is_ready() and time.monotonic() < deadline:
                session.spin_once(0.01)
            future = client.call_async(Trigger.Request())
            while not future.done() and time.monotonic() < deadline:
                session.spin_once(0.01)
            if not future.done() or not future.result().success:
                msg = f'the observer did not answer {RESET_SERVICE} within {timeout:g} s'
                raise GraphError(msg)
        finally:
            self.destroy_client(client)


class FlowClock:
    """/clock for the graph, ``T0 + k * period``, paced and held back while the graph lags.

    Tick k goes out at its deadline (``pace`` ticks of scenario time per wall second),
    but only once the graph has caught up: the observer's newest estimate at most
    :data:`LAG` samples behind the newest encoder sample, the truth (one per sample) at
    most LAG behind the clock, and the controller at most LAG commands behind the
    estimates. So no subscription queue (sensor data: depth 5) ever holds more than
    three samples, whatever the machine's load. A hold that lasts :data:`HOLD_TIMEOUT` s
    (a message lost anyway) is let go and counted in ``forced``; the messages missing then
    are written off, so the hold does not come back for them.
    """

    def __init__(self, node: Node, recorder: FlowRecorder, *, pace: float,
                 period_ns: int = CLOCK_PERIOD_NS) -> None:
        """A best-effort /clock publisher (depth 1, as rclpy's time source subscribes)."""
        from rosgraph_msgs.msg import Clock

        self.recorder = recorder
        self.pace = pace
        self.period_ns = period_ns
        profile = qos_profile(qos.CLOCK)
        self.publisher: Publisher = node.create_publisher(Clock, '/clock', profile)
        self.sim_publisher: Publisher = node.create_publisher(Clock, SIM_CLOCK, profile)
        self.t0 = 0
        self.ticks = 0
        self.held_ns = 0
        self.forced = 0
        self.forced_by: Counter[str] = Counter()
        self._written_off = {'sim_joint': 0, 'controller': 0}  # messages lost for good
        self._origin = 0  # monotonic ns at which tick 0 was due
        self._hold_start: int | None = None

    def _deficits(self) -> dict[str, int]:
        """Samples the sim is behind its clock, and estimates the controller has not answered."""
        seen = self.recorder.seen
        return {'sim_joint': self.ticks - 1 - seen['/joint_states_true'],
                'controller': seen['/joint_states_estimated'] - seen['/effort_commands']}

    def lagging(self, lag: int = LAG) -> list[str]:
        """Which part of the graph is more than ``lag`` samples behind."""
        behind = [name for name, deficit in self._deficits().items()
                  if deficit > self._written_off[name] + lag]
        encoder = self.recorder.newest.get('/joint_states')
        estimate = self.recorder.newest.get('/joint_states_estimated', 0)
        if encoder is not None and estimate < encoder - lag * self.period_ns:
            behind.append('observer')
        return behind

    def start(self) -> None:
        """Tick 0 is the wall time rounded down to a period, due now."""
        self.t0 = time.time_ns() // self.period_ns * self.period_ns
        self._origin = time.monotonic_ns()

    def step(self) -> float:
        """Publish the next tick if it is due and the graph has caught up; returns s to wait."""
        from joint_observer.live.player import clock_message

        now = time.monotonic_ns()
        if self.ticks and self.lagging():
            if self._hold_start is None:
                self._hold_start = now
            if now - self._hold_start < HOLD_TIMEOUT * NS_PER_S:
                return 0.002
            self.forced += 1  # a message that will never come: go on from here
            self.forced_by.update(self.lagging())
            for name, deficit in self._deficits().items():
                self._written_off[name] = max(self._written_off[name], deficit - LAG)
        if self._hold_start is not None:  # the ticks after a hold keep the pace from here
            self.held_ns += now - self._hold_start
            self._origin += now - self._hold_start
            self._hold_start = None
        due = self._origin + round(self.ticks * self.period_ns / self.pace)
        if now < due:
            return (due - now) / NS_PER_S
        t = self.t0 + self.ticks * self.period_ns
        self.publisher.publish(clock_message(t))
        if self.ticks:
            self.sim_publisher.publish(clock_message(t - self.period_ns))
        self.ticks += 1
        return 0.0


def missing_endpoints(recorder: FlowRecorder, clock: FlowClock) -> list[str]:
    """What is still missing on the graph before the clock may start."""
    missing = [f'{topic} ({pubs} publisher(s), {subs} subscription(s))'
               for topic, (pubs, subs) in ENDPOINTS.items()
               if recorder.count_publishers(topic) < pubs
               or recorder.count_subscribers(topic) < subs]
    if clock.publisher.get_subscription_count() < 3:
        missing.append('/clock (3 subscriptions: observer, controller, recorder)')
    if clock.sim_publisher.get_subscription_count() < 1:
        missing.append(f'{SIM_CLOCK} (the subscription of sim_joint)')
    return missing


def spin_for(graph: Graph, session: RosSession, seconds: float,
             stop: threading.Event) -> None:
    """Spin for ``seconds`` s (or until ``stop``), raising GraphError if a node exits."""
    end = time.monotonic() + seconds
    while time.monotonic() < end and not stop.is_set():
        graph.check()
        session.spin_once(min(0.05, max(0.0, end - time.monotonic())))


def drain(graph: Graph, session: RosSession, recorder: FlowRecorder) -> None:
    """Spin until no message has come for QUIET s (at most 10 s)."""
    deadline = time.monotonic() + 10.0
    last_total, quiet_since = -1, time.monotonic()
    while time.monotonic() < deadline:
        graph.check()
        session.spin_once(0.02)
        total = recorder.seen.total()
        if total != last_total:
            last_total, quiet_since = total, time.monotonic()
        elif time.monotonic() - quiet_since > QUIET:
            return


def run_clock(graph: Graph, session: RosSession, clock: FlowClock,
              done: Callable[[], bool], stop: threading.Event) -> None:
    """Tick the clock until ``done()``, spinning the recorder in between."""
    checked = time.monotonic()
    while not done() and not stop.is_set():
        wait = clock.step()
        if wait > 0:
            session.spin_once(min(wait, 0.002))
        if time.monotonic() - checked > 0.1:
            graph.check()
            checked = time.monotonic()


def settle(graph: Graph, session: RosSession, clock: FlowClock, timeout: float) -> None:
    """With the clock held, spin until every sample published so far has gone through."""
    deadline = time.monotonic() + timeout
    while clock.lagging(0) and time.monotonic() < deadline:
        graph.check()
        session.spin_once(0.005)


def ros_args(nodes: Iterable[str]) -> dict[str, list[str]]:
    """Each node's ROS arguments: ``use_sim_time``; sim_joint's clock on :data:`SIM_CLOCK`."""
    args = {node: ['-p', 'use_sim_time:=true'] for node in nodes}
    args['sim_joint'] += ['-r', f'/clock:={SIM_CLOCK}']
    return args


def record_on_clock(graph: Graph, session: RosSession, recorder: FlowRecorder, clock: FlowClock,
                    *, duration: float, timeout: float, stop: threading.Event) -> tuple[int, int]:
    """Steps 2 to 4 of the module docstring, with the graph started and the bag open.

    Returns the clock ticks of the warm-up and those recorded.
    """
    try:
        graph.wait_for(lambda: not missing_endpoints(recorder, clock) or stop.is_set(),
                       timeout=timeout, what='every node connected', step=session.spin_once)
    except GraphError as exc:
        msg = f'{exc}\n(still missing: {"; ".join(missing_endpoints(recorder, clock))})'
        raise GraphError(msg) from None
    spin_for(graph, session, SETTLE, stop)
    clock.start()
    seen = recorder.seen
    run_clock(graph, session, clock, lambda: clock.ticks >= WARMUP_TICKS and bool(
        seen['/joint_states_estimated'] and seen['/effort_commands']), stop)
    settle(graph, session, clock, HOLD_TIMEOUT)
    recorder.reset_observer(session, timeout)
    recorder.writing = True
    warmup = clock.ticks
    ticks = round(duration * NS_PER_S) // clock.period_ns + 1
    end = clock.ticks + ticks
    run_clock(graph, session, clock, lambda: clock.ticks >= end, stop)
    drain(graph, session, recorder)
    return warmup, ticks
