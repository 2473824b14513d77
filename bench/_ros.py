"""The ROS side of the online and memory benchmarks: processes under test, publisher, receiver.

Every participant is a process of its own:

- the system under test: the observer node (``python -m joint_observer.nodes.observer``)
  or :func:`relay_main`, a bare rclpy node that republishes each JointState unchanged
  (the observer's QoS: its encoder QoS in, reliable out; spun by the nodes' own
  ``joint_observer.nodes.runtime.spin`` like it, on the same executor: ``single``, rclpy's
  SingleThreadedExecutor as ``rclpy.spin``, or ``events``, rclpy's EventsExecutor);
- :func:`publisher_main`: publishes JointState bursts at a given rate, busy-waiting to the
  schedule, header.stamp either on the sequence grid (``t0 + k period``: constant dt, as
  sim_joint stamps) or the publisher's clock read right before publish;
- :func:`receiver_main`: subscribes the outputs (reliable, a deep queue so that it is
  never the one that loses a message; rclpy's events executor, so that it takes little
  CPU from the node under test) and keeps (stamp, receive time) per message.

The publisher and the receiver are driven over a multiprocessing pipe by the benchmark.
Run as a script, this file is the relay:
``python bench/_ros.py relay --ns /bench_relay [--executor events]``.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing.connection import Connection
from pathlib import Path
from typing import TYPE_CHECKING, Any

from _common import REPO_ROOT, private_ros_graph

from joint_observer.core.units import NS_PER_S

if TYPE_CHECKING:
    from rclpy.publisher import Publisher
    from sensor_msgs.msg import JointState

RELAY_NS = '/bench_relay'
OBSERVER_NS = '/bench_observer'
INPUT = 'joint_states'
RELAY_OUTPUT = 'joint_states_relayed'
OBSERVER_OUTPUT = 'joint_states_estimated'
EXECUTOR_ENV = 'JOINT_OBSERVER_EXECUTOR'  # as joint_observer.nodes.runtime reads it


def is_relay(namespace: str) -> bool:
    """Whether ``namespace`` is a relay's (RELAY_NS, or RELAY_NS + a suffix)."""
    return namespace.startswith(RELAY_NS)


def output_topic(namespace: str) -> str:
    """The topic the system in ``namespace`` publishes, relative to its namespace."""
    return RELAY_OUTPUT if is_relay(namespace) else OBSERVER_OUTPUT


#: what a relay does with each message (the floors of bench/beside.py): ``deserialize``
#: (rclpy's message in and out: the relay the nodes are measured against), ``raw`` (the
#: serialized bytes in and out unchanged on joint_states_raw_relayed: the least a node that
#: takes and publishes bytes costs), ``bare`` (the bytes in, a callback that does nothing)
RELAY_MODES = ('deserialize', 'raw', 'bare')
RAW_RELAY_OUTPUT = 'joint_states_raw_relayed'


def relay_main(namespace: str, executor: str | None = None, mode: str = 'deserialize') -> None:
    """Spin the bare relay: joint_states in, the same message out on joint_states_relayed.

    The observer's QoS on both sides: its encoder QoS in (sensor data with the queue the
    observer has at its default rate, taken from the observer module so that the two never
    differ), reliable keep last 10 out; spun by the nodes' ``spin`` on ``executor`` (None:
    as the nodes choose). ``mode``: one of :data:`RELAY_MODES`.
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from joint_observer import qos
    from joint_observer.core.config import parse_observer
    from joint_observer.live.rclpy_types import qos_profile
    from joint_observer.nodes.runtime import spin

    rclpy.init()
    node = Node('relay', namespace=namespace)
    topic = RAW_RELAY_OUTPUT if mode == 'raw' else RELAY_OUTPUT
    out = node.create_publisher(JointState, topic, 10)  # reliable, as the observer's
    callback = out.publish if mode != 'bare' else (lambda _data: None)
    node.create_subscription(JointState, INPUT, callback,
                             qos_profile(qos.encoder_qos(parse_observer({}).rate)),
                             raw=mode != 'deserialize')
    try:
        spin(node, executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:  # a SIGINT while rclpy's C++ converted a message (nodes.runtime)
        if rclpy.ok():
            raise
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def start_system(namespace: str, estimator: str = 'kalman', blas_threads: int | None = None,
                 executor: str | None = None, params: tuple[str, ...] = ()
                 ) -> subprocess.Popen[bytes]:
    """Start the relay or the observer node (by namespace) in a process of its own.

    ``blas_threads`` sets OPENBLAS_NUM_THREADS for it (None: as this process has it, else
    the node's own default of 1); ``executor`` sets JOINT_OBSERVER_EXECUTOR (None: as this
    process has it); ``params`` (``NAME:=VALUE``) are more parameters of the observer.
    """
    env = dict(os.environ)
    if blas_threads is not None:
        env['OPENBLAS_NUM_THREADS'] = str(blas_threads)
    if executor is not None:
        env[EXECUTOR_ENV] = executor
    if is_relay(namespace):
        cmd = [sys.executable, str(Path(__file__).resolve()), 'relay', '--ns', namespace]
    else:
        cmd = [sys.executable, '-m', 'joint_observer.nodes.observer', '--ros-args',
               '-r', f'__ns:={namespace}', '-p', 'joints:=[joint1]',
               '-p', f'estimator:={estimator}',
               *(arg for p in params for arg in ('-p', p)), '--log-level', 'error']
    return subprocess.Popen(cmd, cwd=REPO_ROOT, env=env, stdout=subprocess.DEVNULL)  # noqa: S603


def stop_system(process: subprocess.Popen[bytes]) -> None:
    """Stop a started process: SIGINT, then SIGKILL if it lingers."""
    if process.poll() is None:
        process.send_signal(2)
        try:
            process.wait(5)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(5)


# -- publisher ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Burst:
    """What a burst sent: the stamps (ns) of the counted messages, and how fast."""

    stamps: list[int]
    send_times: list[int]
    elapsed: float  # s from the first to the last counted publish

    @property
    def rate(self) -> float:
        """Achieved publish rate of the counted messages (Hz)."""
        return (len(self.stamps) - 1) / self.elapsed if self.elapsed > 0 else float('nan')


def _publish_burst(publisher: Publisher, msg: JointState, rate: float, count: int,
                   stamping: str) -> Burst:
    """Publish ``count`` messages at ``rate``: positions ``0.5 sin(k 1e-3 + i)``, joint i."""
    import math

    joints = range(len(msg.name))

    period = round(NS_PER_S / rate)
    start = time.time_ns() + 2_000_000
    stamps, sends = [0] * count, [0] * count
    for k in range(count):
        due = start + k * period
        now = time.time_ns()
        if due - now > 300_000:  # far ahead: sleep most of the way, then spin
            time.sleep((due - now - 150_000) / NS_PER_S)
            now = time.time_ns()
        while now < due:
            now = time.time_ns()
        t = now if stamping == 'clock' else due
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t, NS_PER_S)
        msg.position = [0.5 * math.sin(k * 1e-3 + i) for i in joints]
        publisher.publish(msg)
        stamps[k], sends[k] = t, now
    return Burst(stamps, sends, (sends[-1] - sends[0]) / NS_PER_S)


def publisher_main(conn: Connection, namespaces: list[str]) -> None:
    """Serve burst requests: ('burst', namespace, rate, count, stamping[, joints]) -> Burst.

    ``joints`` (default 1): the messages name joint1 ... joint<joints>, with a position and
    an effort (0) each.
    """
    private_ros_graph()
    import rclpy
    from rclpy.node import Node
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import JointState

    rclpy.init()
    node = Node('bench_publisher')
    pubs = {ns: node.create_publisher(JointState, f'{ns}/{INPUT}', qos_profile_sensor_data)
            for ns in namespaces}
    conn.send('ready')
    try:
        while True:
            request = conn.recv()
            if request[0] == 'stop':
                break
            if request[0] == 'matched':
                conn.send(pubs[request[1]].get_subscription_count())
            elif request[0] == 'burst':
                _, ns, rate, count, stamping, *more = request
                n = more[0] if more else 1
                msg = JointState(name=[f'joint{i + 1}' for i in range(n)], position=[0.0] * n,
                                 effort=[0.0] * n)
                conn.send(_publish_burst(pubs[ns], msg, rate, count, stamping))
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


# -- receiver -----------------------------------------------------------------------------------
def receiver_main(conn: Connection, namespaces: list[str]) -> None:
    """Keep (stamp, receive time) of every output message; serve 'count', 'take', 'matched'."""
    private_ros_graph()
    import rclpy
    from rclpy.node import Node
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    rclpy.init()
    node = Node('bench_receiver')
    deep = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=200_000,
                      reliability=ReliabilityPolicy.RELIABLE)
    got: dict[str, tuple[list[int], list[int]]] = {ns: ([], []) for ns in namespaces}
    subs = {}
    for ns in namespaces:
        stamps, received = got[ns]

        def on_message(msg: JointState, stamps: list[int] = stamps,
                       received: list[int] = received) -> None:
            received.append(time.time_ns())
            stamps.append(msg.header.stamp.sec * NS_PER_S + msg.header.stamp.nanosec)

        subs[ns] = node.create_subscription(JointState, f'{ns}/{output_topic(ns)}',
                                            on_message, deep)
    # the receiver is a measuring instrument, not under test: the C++ events executor
    # costs it a fraction of the CPU the Python one would take from the node under test
    from rclpy.experimental import EventsExecutor

    executor = EventsExecutor()
    executor.add_node(node)
    conn.send('ready')
    try:
        while True:
            executor.spin_once(timeout_sec=0.005)
            if not conn.poll():
                continue
            request = conn.recv()
            if request[0] == 'stop':
                break
            ns = request[1]
            if request[0] == 'matched':
                conn.send(subs[ns].get_publisher_count())
            elif request[0] == 'count':
                conn.send(len(got[ns][0]))
            elif request[0] == 'take':
                conn.send((list(got[ns][0]), list(got[ns][1])))
                got[ns][0].clear()
                got[ns][1].clear()
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


# -- probe -------------------------------------------------------------------------------------
Summary = Callable[[dict[str, list[Any]], int, int], object]


class Probe:
    """A node, in a process of its own, whose raw readers keep (message, info) tuples.

    One reliable reader (a deep queue) per topic of ``kinds`` (topic without its leading
    slash -> message type), on rclpy's EventsExecutor. rclpy 7.1's EventsExecutor hands a
    WithMessageInfo callback (message, info) as one argument, so each reader's callback is
    ``list.append`` marked WithMessageInfo: one C call per message, decoding after the
    window. ``summarize(kept, t0, t1)`` makes the answer to 'take' from what was kept.
    """

    def __init__(self, kinds: dict[str, type], summarize: Summary) -> None:
        """A probe of these topics; nothing subscribed until 'subscribe'."""
        import gc

        import rclpy
        from rclpy.experimental import EventsExecutor
        from rclpy.task import Future

        gc.disable()  # the kept tuples and dicts make no cycles; collections would only cost
        rclpy.init()
        self.kinds = kinds
        self.summarize = summarize
        self.node = rclpy.create_node('bench_probe')
        self.kept: dict[str, list[Any]] = {topic: [] for topic in kinds}
        self.subs: list[Any] = []
        self.executor = EventsExecutor()
        self.executor.add_node(self.node)
        self.never: Future = Future()

    def spin(self, seconds: float) -> None:
        """Take messages for ``seconds`` s."""
        self.executor.spin_until_future_complete(self.never, timeout_sec=seconds)

    def subscribe(self, on: bool) -> None:
        """Create (or with ``on`` False, only destroy) the readers."""
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rclpy.subscription import Subscription

        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10_000,
                         reliability=ReliabilityPolicy.RELIABLE)
        while self.subs:
            self.node.destroy_subscription(self.subs.pop())
        for topic, kind in self.kinds.items() if on else ():
            sub = self.node.create_subscription(kind, f'/{topic}', self.kept[topic].append, qos,
                                                raw=True)
            sub._callback_type = Subscription.CallbackType.WithMessageInfo  # noqa: SLF001 - doc
            self.subs.append(sub)

    def serve(self, request: tuple[Any, ...]) -> object:
        """Answer 'reset', 'subscribe', 'unsubscribe' (all three forget), 'first', 'take'."""
        what = request[0]
        if what in ('reset', 'subscribe', 'unsubscribe'):
            for messages in self.kept.values():
                messages.clear()
            if what != 'reset':
                self.subscribe(what == 'subscribe')
            return None
        if what == 'first':
            return {t: m[0][1]['source_timestamp'] if m else None for t, m in self.kept.items()}
        t0, t1 = request[1:]  # 'take', once a message sent after t1 came on every stream
        deadline = time.monotonic() + 5.0
        while (any(not m or m[-1][1]['source_timestamp'] < t1 for m in self.kept.values())
               and time.monotonic() < deadline):
            self.spin(0.01)
        return self.summarize(self.kept, t0, t1)


def serve_probe(conn: Connection, probe: Probe) -> None:
    """Serve ``probe``'s requests that come over ``conn`` until 'stop', spinning between."""
    import rclpy

    conn.send('ready')
    try:
        while True:
            probe.spin(0.02)
            if conn.poll():
                request = conn.recv()
                if request[0] == 'stop':
                    break
                conn.send(probe.serve(request))
    finally:
        probe.node.destroy_node()
        rclpy.try_shutdown()


class Helper:
    """A publisher or receiver process and the pipe that drives it."""

    def __init__(self, target: Callable[[Connection, list[str]], None], namespaces: list[str]
                 ) -> None:
        """Start ``target(conn, namespaces)`` in a spawned process; wait until it is ready."""
        ctx = mp.get_context('spawn')
        self.conn, child = ctx.Pipe()
        self.process = ctx.Process(target=target, args=(child, namespaces), daemon=True)
        self.process.start()
        if not self.conn.poll(60) or self.conn.recv() != 'ready':
            msg = f'{target.__name__} did not start'
            raise RuntimeError(msg)

    def ask(self, *request: object, timeout: float = 120.0) -> Any:  # noqa: ANN401 - any answer
        """Send a request and return the answer."""
        self.conn.send(request)
        return self.answer(request[0], timeout)

    def answer(self, what: object, timeout: float) -> Any:  # noqa: ANN401 - any answer
        """The answer to a request sent with ``conn.send``, within ``timeout`` s."""
        if not self.conn.poll(timeout):
            msg = f'no answer to {what!r} within {timeout} s'
            raise RuntimeError(msg)
        return self.conn.recv()

    def close(self) -> None:
        """Stop the process."""
        if self.process.is_alive():
            self.conn.send(('stop',))
            self.process.join(10)
        if self.process.is_alive():
            self.process.kill()


def wait_matched(publisher: Helper, receiver: Helper, namespaces: list[str],
                 timeout: float = 90.0) -> None:
    """Wait until every system under test is connected on both sides, end to end."""
    deadline = time.monotonic() + timeout
    for ns in namespaces:
        while not (publisher.ask('matched', ns) and receiver.ask('matched', ns)):
            if time.monotonic() > deadline:
                msg = f'{ns}: not connected after {timeout} s'
                raise RuntimeError(msg)
            time.sleep(0.1)
        while True:  # a message through the whole chain
            publisher.ask('burst', ns, 100.0, 5, 'grid')
            time.sleep(0.3)
            if receiver.ask('count', ns):
                receiver.ask('take', ns)
                break
            if time.monotonic() > deadline:
                msg = f'{ns}: nothing came through after {timeout} s'
                raise RuntimeError(msg)


def drain(receiver: Helper, ns: str, quiet: float = 0.3, timeout: float = 30.0
          ) -> tuple[list[int], list[int]]:
    """Wait until no message has arrived for ``quiet`` s; return and forget what came."""
    last, since = -1, time.monotonic()
    deadline = since + timeout
    while time.monotonic() < deadline:
        count = receiver.ask('count', ns)
        if count != last:
            last, since = count, time.monotonic()
        elif time.monotonic() - since >= quiet:
            break
        time.sleep(0.05)
    return receiver.ask('take', ns)  # type: ignore[no-any-return]


if __name__ == '__main__':
    cli = argparse.ArgumentParser(description='the bare relay node of the online benchmark')
    cli.add_argument('role', choices=['relay'])
    cli.add_argument('--ns', default=RELAY_NS)
    cli.add_argument('--executor', choices=['single', 'events'],
                     help=f'default: ${EXECUTOR_ENV}, else events')
    cli.add_argument('--mode', choices=RELAY_MODES, default='deserialize')
    cli_args = cli.parse_args()
    relay_main(cli_args.ns, cli_args.executor, cli_args.mode)
