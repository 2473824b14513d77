"""Shared helpers of the reliability tests (bad messages, bad configs, faults, fuzz, soak).

- :class:`Trajectory`: the exact motion of joints ``q'' = -d q' + b u`` under a constant
  torque, so an estimate can be compared with the truth at any stamp, whatever the dt.
- :func:`joint_state`: a ``sensor_msgs/JointState`` with any contents, bad ones included.
- :class:`Tap`: every message of a topic with its receive time; :class:`DiagnosticsTap`:
  the newest ``/diagnostics`` values of one observer (found by its hardware_id).
- :func:`vm_rss_kb`, :func:`node_executable`: process-level helpers.
- :func:`write_joint_state_bag`: a generated JointState stream as a bag, in bulk.

Loaded as a pytest plugin by conftest.py (``*_fixtures.py``) and imported by the tests;
rclpy is imported only inside the functions that need it.
"""

from __future__ import annotations

import bisect
import math
import re
import shutil
import sys
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

NS_PER_S = 1_000_000_000


@dataclass(frozen=True)
class Trajectory:
    """Joints ``q'' = -d q' + b u`` under a constant torque u (N m), exactly, from (q0, v0).

    ``v(t) = v_ss + (v0 - v_ss) e^{-d t}``, ``q(t) = q0 + v_ss t + (v0 - v_ss)(1 - e^{-d t}) / d``
    with ``v_ss = b u / d`` (d > 0): the zoh discretization of the joint model is exact
    for it at any dt, so a converged estimator tracks it with zero error.
    """

    q0: tuple[float, ...]
    v0: tuple[float, ...]
    effort: tuple[float, ...]
    damping: float = 0.5
    gain: float = 1.0

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Position (rad) and velocity (rad/s) of every joint at t (s)."""
        d = self.damping
        v_ss = self.gain * np.asarray(self.effort) / d
        v0 = np.asarray(self.v0)
        decay = math.exp(-d * t)
        q = np.asarray(self.q0) + v_ss * t + (v0 - v_ss) * (1.0 - decay) / d
        return q, v_ss + (v0 - v_ss) * decay


def joint_state(names: Sequence[str], position: Iterable[float], stamp_ns: int, *,
                velocity: Iterable[float] = (), effort: Iterable[float] = ()) -> Any:
    """A JointState with exactly these fields (nothing checked: bad contents are the point)."""
    from sensor_msgs.msg import JointState

    msg = JointState(name=list(names), position=[float(v) for v in position],
                     velocity=[float(v) for v in velocity], effort=[float(v) for v in effort])
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(stamp_ns), NS_PER_S)
    return msg


def stamp_of(msg: Any) -> int:
    """The header stamp of ``msg`` in ns."""
    return int(msg.header.stamp.sec) * NS_PER_S + int(msg.header.stamp.nanosec)


def reliable(depth: int = 1000) -> Any:
    """A reliable, volatile QoS with a deep history: a test subscriber never loses a message."""
    from rclpy.qos import QoSProfile

    return QoSProfile(depth=depth)


@dataclass
class Tap:
    """Every message of ``topic`` received by ``node``, with its send time (ns).

    The send time is the publisher's middleware source timestamp (the system clock, as the
    nodes' clocks), so that what is judged is when the publishing node acted, not how long a
    busy test process took to hear of it; the receive time (node clock) where a message has
    none.
    """

    node: Any
    msg_type: Any
    topic: str
    qos: Any = None
    messages: list[tuple[int, Any]] = field(default_factory=list)

    def __post_init__(self) -> None:
        """Subscribe."""
        self.subscription = self.node.create_subscription(
            self.msg_type, self.topic, self._on_message, self.qos or reliable())

    def _on_message(self, msg: Any, info: Any) -> None:
        from joint_observer.live.recorder import send_time

        self.messages.append((send_time(info) or self.node.get_clock().now().nanoseconds, msg))

    def __len__(self) -> int:
        """Number of messages received."""
        return len(self.messages)

    def since(self, index: int) -> list[tuple[int, Any]]:
        """The messages after the first ``index`` ones."""
        return self.messages[index:]

    def connected(self) -> bool:
        """Whether a publisher of the topic is matched."""
        return bool(self.subscription.get_publisher_count())


class DiagnosticsTap:
    """The newest status values of the observer whose hardware_id is ``hardware_id``."""

    def __init__(self, node: Any, hardware_id: str) -> None:
        """Subscribe ``/diagnostics`` on ``node``."""
        from diagnostic_msgs.msg import DiagnosticArray

        self.hardware_id = hardware_id
        self.values: dict[str, str] = {}
        self.level: int | None = None
        self.message = ''
        self.count = 0
        self.levels: list[tuple[int, int]] = []  # (receive ns, level)
        self._lock = threading.Lock()
        self._node = node
        node.create_subscription(DiagnosticArray, '/diagnostics', self._on_message, reliable(100))

    def _on_message(self, msg: Any) -> None:
        for status in msg.status:
            if status.hardware_id == self.hardware_id and status.name.endswith(': estimator'):
                with self._lock:
                    self.values = {kv.key: kv.value for kv in status.values}
                    self.level = int.from_bytes(status.level, 'little') if isinstance(
                        status.level, bytes) else int(status.level)
                    self.message = status.message
                    self.count += 1
                    self.levels.append((self._node.get_clock().now().nanoseconds, self.level))

    def number(self, key: str) -> float:
        """The value of ``key`` as a number (nan while no report has it)."""
        with self._lock:
            value = self.values.get(key)
        return math.nan if value is None else float(value)


def write_joint_state_bag(path: Path, topic: str, stamps: np.ndarray, names: Sequence[str],
                          position: np.ndarray) -> Path:
    """A bag at ``path`` of JointStates on ``topic``: these positions, logged at their stamps."""
    from joint_observer.bags.bulk import RawMessages, encode_joint_states, write_raw_bag

    data = encode_joint_states(names, stamps, position)  # velocity and effort empty
    write_raw_bag(path, {topic: ('sensor_msgs/msg/JointState', RawMessages(stamps, *data))})
    return path


def vm_rss_kb(pid: int) -> int:
    """Resident memory of process ``pid`` (kB) from /proc/PID/status."""
    for line in Path(f'/proc/{pid}/status').read_text(encoding='ascii').splitlines():
        if line.startswith('VmRSS:'):
            return int(line.split()[1])
    msg = f'/proc/{pid}/status has no VmRSS line'
    raise RuntimeError(msg)


def node_executable(name: str) -> list[str]:
    """The console script of node ``name`` next to this Python, else ``python -m``."""
    script = Path(sys.executable).parent / name
    if script.is_file():
        return [str(script)]
    found = shutil.which(name)
    return [found] if found else [sys.executable, '-m', f'joint_observer.nodes.{name}']


def wait_until(predicate: Callable[[], object], timeout: float, what: str,
               step: Callable[[], object] | None = None) -> None:
    """Call ``step`` (or sleep 5 ms) until ``predicate()``; AssertionError naming ``what``."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            msg = f'timed out after {timeout:g} s waiting for {what}'
            raise AssertionError(msg)
        if step is None:
            time.sleep(0.005)
        else:
            step()


def all_finite(values: Iterable[float]) -> bool:
    """Whether every value is finite (an empty sequence is)."""
    return bool(np.all(np.isfinite(np.asarray(list(values), dtype=np.float64))))


# -- live runs of the graph: a probe, a bag check, network namespaces ----------------------------
RECORDED = ('joint_states_estimated', 'effort_commands')
ERROR_LEVEL = 2  # diagnostic_msgs/DiagnosticStatus.ERROR


def graph_velocity_errors(rate: float, **sections: dict[str, Any]) -> tuple[float, float]:
    """What the velocity error of :func:`graph_params`'s graph must be, from theory (rad/s).

    (the steady-state std of the observer's velocity error on this plant with this plant's
    noise, from the loop's discrete Lyapunov equation; finite differences' sqrt(2) sigma /
    Ts, what any estimate must beat).
    """
    import tempfile

    from joint_observer.core import config
    from joint_observer.core.closed_loop.band import velocity_error_std

    with tempfile.TemporaryDirectory() as tmp:
        path = graph_params(Path(tmp) / 'params.yaml', rate=rate, **sections)
        sim, observer, controller = (config.load(path, n)
                                     for n in ('sim_joint', 'observer', 'controller'))
    lyapunov = float(velocity_error_std(sim, observer, controller)[0])  # type: ignore[arg-type]
    fd = float(np.sqrt(2.0) * sim.encoder_noise[0] * rate)  # type: ignore[attr-defined]
    return lyapunov, fd


def graph_params(path: Path, *, rate: float, joints: Sequence[str] = ('joint1',),
                 **sections: dict[str, Any]) -> Path:
    """Write a params file for the three nodes at ``rate`` (Hz); ``sections`` override values.

    The plant and the Kalman observer share the zoh model (d = 0.5, b = 1), the observer
    takes the applied effort from joint_states, and the controller tracks a 0.3 rad sine so
    that the torque is never exactly zero while the loop runs.
    """
    import yaml

    def common() -> dict[str, Any]:  # fresh lists for each node: no YAML aliases (rcl refuses)
        return {'joints': list(joints), 'rate': float(rate), 'damping': [0.5], 'gain': [1.0]}

    data = {
        'sim_joint': {**common(), 'discretization': 'zoh', 'encoder_noise': [0.001],
                      'process_noise': [0.0], 'initial_position': [0.2], 'seed': 3,
                      'command_timeout': 0.1, 'publish_truth': True},
        'observer': {**common(), 'model': 'damped_joint', 'estimator': 'kalman',
                     'discretization': 'zoh',
                     'encoder_noise': [0.001], 'process_noise': [1.0],
                     'input_source': 'joint_states', 'timeout': 0.1,
                     'diagnostics_period': 0.1},
        'controller': {**common(), 'feedback_gain': [3.0, 2.0], 'estimate_timeout': 0.05,
                       'effort_min': [-10.0], 'effort_max': [10.0], 'reference': 'sine',
                       'reference_offset': [0.0], 'reference_amplitude': [0.3],
                       'reference_frequency': 0.5},
    }
    for node, values in sections.items():
        data[node].update(values)
    path.write_text(yaml.safe_dump({n: {'ros__parameters': v} for n, v in data.items()}),
                    encoding='utf-8')
    return path


@dataclass
class ErrorBuckets:
    """Velocity error of the estimates against the truth, summed per second of stamp."""

    sums: dict[int, float] = field(default_factory=dict)
    counts: dict[int, int] = field(default_factory=dict)

    def add(self, stamp: int, error: float) -> None:
        """Add one velocity error (rad/s) at ``stamp`` (ns)."""
        second = stamp // NS_PER_S
        self.sums[second] = self.sums.get(second, 0.0) + error * error
        self.counts[second] = self.counts.get(second, 0) + 1

    def rms(self, first: int, last: int) -> tuple[float, int]:
        """RMS velocity error (rad/s) and sample count over the seconds [first, last]."""
        keys = [s for s in self.sums if first <= s <= last]
        n = sum(self.counts[s] for s in keys)
        return (math.sqrt(sum(self.sums[s] for s in keys) / n) if n else math.nan), n


class LiveProbe:
    """Watches a running loop and records it: estimates vs truth, commands, diagnostics.

    Records :data:`RECORDED` into an MCAP bag with :class:`joint_observer.live.recorder.Recorder`
    at send times (``bag_path``; None: no bag; see :func:`check_commands`), and keeps, from
    its own subscriptions: the estimates' send times (the publisher's source timestamps: a
    busy test process does not delay them) and stamps, the velocity error against
    ``joint_states_true`` (joined by stamp), every command, and the observer's newest
    /diagnostics (by ``hardware_id``).
    Everything non-finite seen anywhere is counted in ``non_finite``. The lists keep the
    newest ``keep`` to ``2 keep`` entries; the counters count everything.
    """

    def __init__(self, context: Any, executor: Any, bag_path: Path | None, *,
                 hardware_id: str = 'joint1', keep: int = 50000) -> None:
        """Create the probe (and recorder) nodes on ``context`` and add them to ``executor``."""
        from rclpy.node import Node
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray

        self.node = Node('reliability_probe', context=context, start_parameter_services=False)
        self.clock = self.node.get_clock()
        self.bag: Any = None
        self.recorder: Any = None
        if bag_path is not None:
            from joint_observer.bags import BagWriter
            from joint_observer.live.recorder import CONTRACT_TYPES, Recorder

            self.bag = BagWriter(bag_path).open()
            self.recorder = Recorder(self.bag, context=context, log_time='send')
            for topic in RECORDED:
                self.recorder.record(topic, CONTRACT_TYPES[topic])
            executor.add_node(self.recorder)
        self.keep = keep
        self.estimates: list[tuple[int, int]] = []  # (send ns, stamp ns)
        self.estimate_times: list[int] = []  # send ns, for bisect
        self.commands: list[tuple[int, tuple[float, ...]]] = []  # (send ns, efforts)
        self.nonzero_times: list[int] = []  # send ns of the non-zero commands
        self.errors: list[tuple[int, float]] = []  # (stamp ns, |velocity error| rad/s)
        self.buckets = ErrorBuckets()
        self.n_estimates = self.n_commands = self.n_nonzero = self.non_finite = 0
        self.first_stamp: int | None = None
        self.last_stamp: int | None = None
        self.last_zero = self.last_nonzero = 0  # send ns of the newest such command
        self._truth: dict[int, float] = {}
        self._pending: dict[int, float] = {}
        self.node.create_subscription(JointState, 'joint_states_estimated', self._on_estimate,
                                      reliable())
        self.node.create_subscription(JointState, 'joint_states_true', self._on_truth, reliable())
        self.node.create_subscription(Float64MultiArray, 'effort_commands', self._on_command,
                                      reliable())
        self.diagnostics = DiagnosticsTap(self.node, hardware_id)
        executor.add_node(self.node)
        self.executor = executor

    def now(self) -> int:
        """The probe's clock (ns): the system clock, as the send times."""
        return int(self.clock.now().nanoseconds)

    def sent(self, info: Any) -> int:
        """The send time (ns) of a message from its message info; now if it has none."""
        from joint_observer.live.recorder import send_time

        return send_time(info) or self.now()

    def _append(self, items: list[Any], item: Any) -> None:
        items.append(item)
        if len(items) > 2 * self.keep:
            del items[:self.keep]

    def _on_estimate(self, msg: Any, info: Any) -> None:
        now = self.sent(info)
        stamp = stamp_of(msg)
        self.n_estimates += 1
        if not all_finite([*msg.position, *msg.velocity, *msg.effort]):
            self.non_finite += 1
        self._append(self.estimates, (now, stamp))
        self._append(self.estimate_times, now)
        self.first_stamp = stamp if self.first_stamp is None else self.first_stamp
        self.last_stamp = stamp if self.last_stamp is None else max(self.last_stamp, stamp)
        velocity = float(msg.velocity[0]) if len(msg.velocity) else math.nan
        self._join(stamp, velocity, self._truth, self._pending)

    def _on_truth(self, msg: Any) -> None:
        if len(msg.velocity):
            self._join(stamp_of(msg), float(msg.velocity[0]), self._pending, self._truth)

    def _join(self, stamp: int, value: float, other: dict[int, float],
              mine: dict[int, float]) -> None:
        """Pair an estimate with the truth of its stamp, whichever came first."""
        match = other.pop(stamp, None)
        if match is None:
            mine[stamp] = value
            if len(mine) > 4000:  # forget the oldest unmatched half
                for key in sorted(mine)[:2000]:
                    del mine[key]
            return
        error = abs(match - value)
        self._append(self.errors, (stamp, error))
        self.buckets.add(stamp, error)

    def _on_command(self, msg: Any, info: Any) -> None:
        now = self.sent(info)
        data = tuple(msg.data)
        self.n_commands += 1
        if not all_finite(data):
            self.non_finite += 1
        if any(data):
            self.n_nonzero += 1
            self.last_nonzero = now
            self._append(self.nonzero_times, now)
        else:
            self.last_zero = now
        self._append(self.commands, (now, data))

    def velocity_rms(self, since_stamp: int, count: int) -> float:
        """RMS velocity error (rad/s) of the newest ``count`` estimates, all after ``since``."""
        window = self.errors[-count:]
        if len(window) < count or window[0][0] <= since_stamp:
            return math.inf
        return math.sqrt(sum(e * e for _, e in window) / count)

    def estimates_after(self, t: int) -> int:
        """Estimates sent after t (ns), among those kept."""
        return len(self.estimate_times) - bisect.bisect_right(self.estimate_times, t)

    def nonzero_after(self, t: int) -> int:
        """Non-zero commands sent after t (ns), among those kept."""
        return len(self.nonzero_times) - bisect.bisect_right(self.nonzero_times, t)

    def recorded(self, topic: str = 'joint_states_estimated') -> int:
        """Messages of ``topic`` written by the recorder (its subscriptions match on their own)."""
        return 0 if self.recorder is None else int(self.recorder.counts.get(f'/{topic}', 0))

    def status(self) -> dict[str, Any]:
        """The numbers a test waits on, as plain JSON values."""
        return {'t': self.now(), 'estimates': self.n_estimates, 'commands': self.n_commands,
                'recorded_estimates': self.recorded(),
                'recorded_commands': self.recorded('effort_commands'),
                'nonzero': self.n_nonzero, 'non_finite': self.non_finite,
                'last_zero': self.last_zero, 'last_nonzero': self.last_nonzero,
                'last_estimate': self.estimates[-1][0] if self.estimates else 0,
                'diagnostics_level': self.diagnostics.level}

    def close(self) -> None:
        """Stop recording and close the bag."""
        if self.recorder is not None:
            self.recorder.finish()
            self.bag.close()
            self.recorder = None


def spin_for(session: Any, seconds: float) -> None:
    """Run a session's ready callbacks for ``seconds`` (a step between condition checks)."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        session.spin_once(0.005)


@dataclass
class CommandReport:
    """What :func:`check_commands` found in a bag."""

    commands: int = 0
    nonzero: int = 0
    estimates: int = 0
    non_finite: list[str] = field(default_factory=list)
    stale_torque: list[str] = field(default_factory=list)  # non-zero from a too old estimate
    gaps: list[tuple[int, int]] = field(default_factory=list)  # (stale from, next estimate) ns
    silent_gaps: list[str] = field(default_factory=list)  # no zero command during a gap
    max_age_nonzero: float = 0.0  # s
    before_first_estimate: int = 0  # commands the bag holds before its first estimate
    unjudged: int = 0  # commands while the recorder had not matched a new estimate publisher

    def problems(self) -> list[str]:
        """Every violation, one line each."""
        return self.non_finite + self.stale_torque + self.silent_gaps


def check_commands(bag_path: Path, *, timeout: float, tolerance: float,
                   watchdog_period: float = 0.01, new_publisher_at: Sequence[int] = (),
                   settle: float = 0.5) -> CommandReport:
    """Check a recorded run: no torque from an estimate older than ``timeout`` (s).

    The bag's log times are send times (recorded with ``log_time='send'``: the publishers'
    source timestamps), so what is judged is what the controller did, not how late the
    recorder heard of it. For every non-zero effort_commands message sent at c, the newest
    estimate stamp among the estimates sent before c (the only ones the controller can have
    used) must be >= c - ``timeout`` - ``tolerance``; ``tolerance`` is the controller's own
    time from reading its clock to sending the command, which a busy machine can stretch.
    During every gap (the stamps jump by more than ``timeout``; from the newest stamp +
    timeout + tolerance to the next estimate's send time) every command must be zero, and
    one at least must come (the watchdog's) when the gap is longer than ``watchdog_period +
    tolerance``; a gap still open at the last judged command (the bag ends in it, or a
    blind window below begins in it) is judged up to that command. Nothing non-finite, in
    estimates or commands.
    Commands before the first recorded estimate are counted, not judged; so are those from
    each time in ``new_publisher_at`` (ns: an estimate publisher was (re)started) to the
    next recorded estimate: the controller may match a new publisher before the recorder
    does, and the bag cannot show what the controller received meanwhile; and so are those
    of the first ``settle`` s of the bag, for the same reason at start-up (the recorder
    matches each publisher on its own).
    """
    from joint_observer.bags import read_messages

    report = CommandReport()
    estimates: list[tuple[int, int]] = []  # (send ns, stamp ns)
    commands: list[tuple[int, list[float]]] = []
    for m in read_messages(bag_path, topics=[f'/{t}' for t in RECORDED]):
        msg: Any = m.msg
        if m.topic == '/joint_states_estimated':
            if not all_finite([*msg.position, *msg.velocity, *msg.effort]):
                report.non_finite.append(f'estimate at {m.log_time}: {msg}')
            estimates.append((m.log_time, stamp_of(msg)))
        else:
            if not all_finite(msg.data):
                report.non_finite.append(f'command at {m.log_time}: {list(msg.data)}')
            commands.append((m.log_time, list(msg.data)))
    report.estimates, report.commands = len(estimates), len(commands)
    blind = [(t, next((r for r, _ in estimates if r >= t), math.inf)) for t in new_publisher_at]
    if estimates or commands:
        start = min([r for r, _ in estimates[:1]] + [t for t, _ in commands[:1]])
        blind.append((start, start + int(settle * NS_PER_S)))
    judged = [(t, d) for t, d in commands if not any(a <= t <= b for a, b in blind)]
    report.unjudged = len(commands) - len(judged)
    _judge_commands(report, estimates, judged, int(timeout * NS_PER_S),
                    int(tolerance * NS_PER_S), int((watchdog_period + tolerance) * NS_PER_S))
    return report


def _judge_commands(report: CommandReport, estimates: list[tuple[int, int]],
                    commands: list[tuple[int, list[float]]], timeout: int, tolerance: int,
                    minimum_gap: int) -> None:
    """Fill ``report``: stale torque (per command) and the estimate gaps (from the estimates)."""
    if not estimates:
        report.before_first_estimate = len(commands)
        return
    limit = timeout + tolerance
    newest, i = None, 0
    for t, data in commands:  # the newest stamp sent before each command
        while i < len(estimates) and estimates[i][0] < t:
            newest = estimates[i][1] if newest is None else max(newest, estimates[i][1])
            i += 1
        if newest is None:  # the recorder's estimate subscription may match later
            report.before_first_estimate += 1
            continue
        if any(data):
            report.nonzero += 1
            age = t - newest
            report.max_age_nonzero = max(report.max_age_nonzero, age / NS_PER_S)
            if age > limit:
                report.stale_torque.append(
                    f'torque {data} sent at {t} from an estimate {age / 1e6:.1f} ms old '
                    f'(> {timeout / 1e6:g} + {tolerance / 1e6:g} ms)')
    if commands:
        _judge_gaps(report, estimates, commands, limit, timeout, minimum_gap)


def _judge_gaps(report: CommandReport, estimates: list[tuple[int, int]],
                commands: list[tuple[int, list[float]]], limit: int, timeout: int,
                minimum_gap: int) -> None:
    """Fill ``report.gaps`` and ``report.silent_gaps``.

    A gap: the stamps jump by more than the timeout. It lasts from the newest stamp +
    ``limit`` (timeout + tolerance) to the send time of the next estimate, judged only while
    both topics are recorded (the recorder matches each on its own).
    """
    first, last = max(estimates[0][0], commands[0][0]), commands[-1][0]
    newest = estimates[0][1]
    for sent, stamp in estimates[1:]:
        start = max(newest + limit, first)
        if stamp - newest > timeout and min(sent, last) > start:
            _close_gap(report, start, min(sent, last), commands, minimum_gap)
        newest = max(newest, stamp)
    # a gap still open at the last judged command (the bag ends, or a blind window begins
    # that the recorder never matched out of): its commands are judged all the same
    if last > max(newest + limit, first):
        _close_gap(report, max(newest + limit, first), last, commands, minimum_gap)


def _close_gap(report: CommandReport, start: int, end: int,
               commands: list[tuple[int, list[float]]], minimum: int) -> None:
    report.gaps.append((start, end))
    zeros = sum(1 for t, data in commands if start <= t <= end and not any(data))
    if end - start > minimum and not zeros:
        report.silent_gaps.append(f'no zero-torque command during the estimate gap '
                                  f'{start}..{end} ({(end - start) / 1e6:.0f} ms)')


def netns_unavailable() -> str | None:
    """Why network namespaces cannot be used here (None: they can)."""
    import os
    import subprocess

    if shutil.which('ip') is None:
        return "no 'ip' command (iproute2)"
    if os.geteuid() != 0:
        return 'network namespaces need root'
    name = f'jo_probe_{os.getpid()}'
    made = subprocess.run(['ip', 'netns', 'add', name], capture_output=True, text=True,
                          check=False)
    if made.returncode:
        return f'ip netns add failed: {made.stderr.strip()}'
    subprocess.run(['ip', 'netns', 'del', name], capture_output=True, check=False)
    return None


class NetnsPair:
    """Two network namespaces joined by a veth pair, on a /24 of their own; cut and restore.

    ``a`` and ``b`` are the namespace names; ``ip_a``/``ip_b`` their addresses. Both have
    ``lo`` up and a multicast route on the veth (DDS discovery), nothing else.
    """

    def __init__(self, tag: str) -> None:
        """Names from ``tag`` (unique per run: a pid), nothing created yet."""
        import os

        octet = os.getpid() % 200 + 20
        self.a, self.b = f'jo_{tag}_a', f'jo_{tag}_b'
        self.veth_a, self.veth_b = f'jo{tag}a'[:15], f'jo{tag}b'[:15]
        self.ip_a, self.ip_b = f'10.213.{octet}.1', f'10.213.{octet}.2'
        self.created = False

    def _ip(self, *args: str) -> None:
        import subprocess

        result = subprocess.run(['ip', *args], capture_output=True, text=True, check=False)
        if result.returncode:
            msg = f'ip {" ".join(args)}: {result.stderr.strip()}'
            raise RuntimeError(msg)

    def create(self) -> NetnsPair:
        """Create both namespaces, the veth pair, addresses and routes."""
        self.created = True
        self._ip('netns', 'add', self.a)
        self._ip('netns', 'add', self.b)
        self._ip('link', 'add', self.veth_a, 'type', 'veth', 'peer', 'name', self.veth_b)
        for ns, dev, ip in ((self.a, self.veth_a, self.ip_a), (self.b, self.veth_b, self.ip_b)):
            self._ip('link', 'set', dev, 'netns', ns)
            self._ip('-n', ns, 'addr', 'add', f'{ip}/24', 'dev', dev)
            self._ip('-n', ns, 'link', 'set', 'lo', 'up')
        self.restore()
        return self

    def cut(self) -> None:
        """Take the link down (both ends lose carrier)."""
        self._ip('-n', self.a, 'link', 'set', self.veth_a, 'down')

    def restore(self) -> None:
        """Bring the link up again, with the multicast routes DDS discovery needs."""
        for ns, dev in ((self.a, self.veth_a), (self.b, self.veth_b)):
            self._ip('-n', ns, 'link', 'set', dev, 'up')
            self._ip('-n', ns, 'route', 'replace', '224.0.0.0/4', 'dev', dev)

    def exec_prefix(self, ns: str) -> list[str]:
        """The command prefix that runs a program in namespace ``ns``."""
        return ['ip', 'netns', 'exec', ns]

    def delete(self) -> None:
        """Remove both namespaces (and with them the veth pair)."""
        import subprocess

        if self.created:
            for ns in (self.a, self.b):
                subprocess.run(['ip', 'netns', 'del', ns], capture_output=True, check=False)
            self.created = False


RECORDER_NICE = -5  # a starved recorder overflows its queues: keep its backlog short


def interrupt(process: Any, timeout: float) -> int:
    """SIGINT a ``subprocess.Popen`` still running, kill it after ``timeout`` s; its exit code."""
    import signal

    from joint_observer.live.launcher import escalate

    return escalate(process, (signal.SIGINT, signal.SIGKILL), timeout)


def prefer(pid: int, nice: int = RECORDER_NICE) -> None:
    """Raise the scheduling priority of a recording process (root only; else left as is).

    A recorder that falls behind on a busy machine (seen: 1.3 s behind, when its log times
    were its callback times) fills its queues and loses messages, and the bag then misses
    what the nodes did. The nodes under test keep the default priority.
    """
    import contextlib
    import os

    with contextlib.suppress(OSError):
        os.setpriority(os.PRIO_PROCESS, pid, nice)


def run_probe_process(argv: Sequence[str]) -> int:
    """``python reliability_fixtures.py probe BAG HARDWARE_ID``: a LiveProbe as a process.

    Prints its :meth:`LiveProbe.status` as one JSON line every 50 ms on stdout; SIGINT or
    SIGTERM closes the bag and ends it with exit code 0.
    """
    import json
    import signal

    from joint_observer.live.recorder import ros_session

    bag, hardware_id = argv
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    with ros_session() as session:
        probe = LiveProbe(session.context, session.executor, Path(bag), hardware_id=hardware_id)
        next_print = 0.0
        while not stop.is_set():
            session.spin_once(0.01)
            if time.monotonic() >= next_print:
                next_print = time.monotonic() + 0.05
                sys.stdout.write(json.dumps(probe.status()) + '\n')
                sys.stdout.flush()
        probe.close()
    return 0


class ProbeProcess:
    """A :func:`run_probe_process` child (e.g. in a network namespace), its status read live."""

    def __init__(self, prefix: Sequence[str], bag: Path, hardware_id: str,
                 env: dict[str, str], log: Path) -> None:
        """Start it: ``prefix`` (e.g. ``ip netns exec NS``) + this Python + this file."""
        import json
        import subprocess

        self.status: dict[str, Any] = {}
        self._log = log.open('w', encoding='utf-8')
        self.process = subprocess.Popen(
            [*prefix, sys.executable, __file__, 'probe', str(bag), hardware_id],
            stdout=subprocess.PIPE, stderr=self._log, stdin=subprocess.DEVNULL, env=env,
            text=True)
        prefer(self.process.pid)

        def read() -> None:
            assert self.process.stdout is not None
            for line in self.process.stdout:
                if line.startswith('{'):
                    self.status = json.loads(line)

        self._reader = threading.Thread(target=read, name='probe-status', daemon=True)
        self._reader.start()

    def get(self, key: str, default: Any = 0) -> Any:
        """The newest value of a status field."""
        value = self.status.get(key, default)
        return default if value is None else value

    def stop(self, timeout: float = 20.0) -> int:
        """SIGINT, wait for the bag to be closed; returns the exit code."""
        code = interrupt(self.process, timeout)
        self._reader.join(timeout=5.0)
        self._log.close()
        return code


class RecorderProcess:
    """``joint-observer record BAG --log-time send --topics ...``: the package's recorder.

    A process of its own, so that it does not take CPU from the test's own subscriptions;
    at send times, so that :func:`check_commands` judges the controller, not the recorder.
    """

    def __init__(self, bag: Path, topics: Sequence[str], env: dict[str, str], log: Path, *,
                 prefix: Sequence[str] = ()) -> None:
        """Start recording ``topics`` into ``bag``; ``prefix``: e.g. ``ip netns exec NS``."""
        import subprocess

        self.bag = bag
        self._log = log.open('w', encoding='utf-8')
        self.process = subprocess.Popen(
            [*prefix, *node_executable('joint-observer'), 'record', str(bag), '--log-time',
             'send', '--topics', *topics], stdout=self._log, stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL, env=env, text=True)
        prefer(self.process.pid)
        self.log = log

    def started(self) -> bool:
        """Whether it has subscribed (its 'recording ...' line)."""
        return self.log.read_text(encoding='utf-8').startswith('recording')

    def matches(self, topic: str) -> list[int]:
        """The publisher counts its log gave for ``topic`` ('/name: N publishers matched')."""
        name = topic if topic.startswith('/') else f'/{topic}'
        found = re.findall(rf'^{re.escape(name)}: (\d+) publishers? matched$',
                           self.log.read_text(encoding='utf-8'), flags=re.MULTILINE)
        return [int(n) for n in found]

    def stop(self, timeout: float = 60.0) -> int:
        """SIGINT (it closes the bag and prints the counts); returns the exit code."""
        code = interrupt(self.process, timeout)
        self._log.close()
        return code


if __name__ == '__main__':
    if sys.argv[1:2] == ['probe']:
        sys.exit(run_probe_process(sys.argv[2:]))
    sys.exit(f'usage: {sys.argv[0]} probe BAG HARDWARE_ID')
