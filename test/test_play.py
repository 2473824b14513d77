"""joint-observer play: every message of a bag goes out live, in log-time order, with /clock.

A small bag is written in the test (joint states at 1 kHz, effort commands at 100 Hz);
``joint-observer play`` runs as a subprocess on the session's private domain, its topics
remapped into a namespace of the test, and a subscriber node here collects what comes.
The assertions are on counts and order, never on wall time; waits are on conditions.
"""

from __future__ import annotations

import contextlib
import itertools
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from joint_observer.bags import BagWriter, msg_class
from joint_observer.cli import main

T0 = 1_700_000_000_000_000_000  # ns
DT = 1_000_000  # 1 ms
N_STATES = 300  # 0.3 s of joint states
COMMAND_EVERY = 10  # an effort command every 10 ms
TIMEOUT = 30.0  # s, for every wait on a condition
BEST_EFFORT_SLACK = 3  # best-effort messages DDS may drop on the way (1 %)
REPO_ROOT = Path(__file__).resolve().parent.parent

JointState = msg_class('sensor_msgs/msg/JointState')
Header = msg_class('std_msgs/msg/Header')
Time = msg_class('builtin_interfaces/msg/Time')
MultiArray = msg_class('std_msgs/msg/Float64MultiArray')
Layout = msg_class('std_msgs/msg/MultiArrayLayout')
_namespaces = itertools.count()


def stamp(ns: int) -> object:
    sec, nanosec = divmod(ns, 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec)


def write_bag(path: Path, *, storage: str = 'mcap') -> Path:
    """joint_states k at T0 + k ms (q = k mrad), effort_commands every 10 ms (u = k)."""
    empty = np.array([], dtype=np.float64)
    with BagWriter(path, storage=storage) as bag:
        bag.add_topic('joint_states', 'sensor_msgs/msg/JointState', qos='sensor_data')
        bag.add_topic('effort_commands', 'std_msgs/msg/Float64MultiArray')
        for k in range(N_STATES):
            t = T0 + k * DT
            bag.write('joint_states', t, JointState(
                header=Header(stamp=stamp(t), frame_id=''), name=['joint1'],
                position=np.array([1e-3 * k]), velocity=empty, effort=empty))
            if k % COMMAND_EVERY == 0:
                bag.write('effort_commands', t + DT // 2,
                          MultiArray(layout=Layout(dim=[], data_offset=0),
                                     data=np.array([float(k)])))
    return path


@pytest.fixture(scope='module')
def small_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_bag(tmp_path_factory.mktemp('play') / 'small')


def wait_for(condition, what, timeout: float = TIMEOUT) -> None:
    """Wait for ``condition``; ``what`` (a string, or a function giving one) names it."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            pytest.fail(f'timed out after {timeout:g} s waiting for '
                        f'{what() if callable(what) else what}')
        time.sleep(0.005)


class Collector:
    """A node in its own context, spun in a thread, keeping what arrives under ``namespace``."""

    def __init__(self, namespace: str) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState as RosJointState
        from std_msgs.msg import Float64MultiArray

        self.namespace = namespace
        self.context = Context()
        rclpy.init(args=[], context=self.context)
        self.node = Node('play_collector', context=self.context)
        deep = {'history': HistoryPolicy.KEEP_LAST, 'depth': 10000}
        best_effort = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT, **deep)
        reliable = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, **deep)
        self.states: list[tuple[int, float]] = []
        self.commands: list[float] = []
        self.clock: list[int] = []
        self.node.create_subscription(RosJointState, f'{namespace}/joint_states', lambda m:
                                      self.states.append((_ns(m.header.stamp), m.position[0])),
                                      best_effort)
        self.node.create_subscription(Float64MultiArray, f'{namespace}/effort_commands',
                                      lambda m: self.commands.append(m.data[0]), reliable)
        self.node.create_subscription(Clock, f'{namespace}/clock',
                                      lambda m: self.clock.append(_ns(m.clock)), best_effort)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        from rclpy.executors import ExternalShutdownException

        with contextlib.suppress(ExternalShutdownException):
            while self.context.ok():
                self.executor.spin_once(timeout_sec=0.01)

    def remaps(self) -> list[str]:
        return ['--remap', *(f'/{t}:={self.namespace}/{t}'
                             for t in ('joint_states', 'effort_commands', 'clock'))]

    def close(self) -> None:
        self.context.try_shutdown()
        self._thread.join(timeout=5.0)
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()


def _ns(t: object) -> int:
    return int(t.sec) * 1_000_000_000 + int(t.nanosec)


@pytest.fixture
def collector():
    pytest.importorskip('rclpy')
    c = Collector(f'/play_test{os.getpid()}_{next(_namespaces)}')
    yield c
    c.close()


def play(bag: Path, collector: Collector, *args: str, strict: bool = True
         ) -> subprocess.Popen[str]:
    """Start ``joint-observer play`` on the session's domain, into the collector's namespace.

    ``strict``: with ``--wait-for-subscribers`` (exit 2 if one never comes).
    """
    command = [sys.executable, '-m', 'joint_observer.cli', 'play', str(bag),
               *(['--wait-for-subscribers'] if strict else []), *collector.remaps(), *args]
    return subprocess.Popen(command, cwd=REPO_ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def summary(out: str, topic: str) -> int:
    """The message count the play summary gives for ``topic``."""
    return int(next(line.split()[1] for line in out.splitlines()
                    if line.split()[:1] == [topic]))


def finish(process: subprocess.Popen[str]) -> tuple[str, str]:
    try:
        out, err = process.communicate(timeout=TIMEOUT)
    except subprocess.TimeoutExpired:
        process.kill()
        out, err = process.communicate()
        pytest.fail(f'play did not finish within {TIMEOUT:g} s:\n{out}\n{err}')
    assert process.returncode == 0, f'play exited {process.returncode}:\n{out}\n{err}'
    assert 'Traceback' not in err, err
    return out, err


@pytest.mark.ros
def test_play_publishes_every_message_in_log_time_order_with_clock(small_bag, collector):
    out, _ = finish(play(small_bag, collector, '--delay', '0.5'))
    expected = [T0 + k * DT for k in range(N_STATES)]
    # joint_states and /clock are best effort, as recorded: DDS may drop one on a loaded
    # machine (seen once in a CI run), so what arrives is judged up to BEST_EFFORT_SLACK
    wait_for(lambda: len(collector.states) >= N_STATES - BEST_EFFORT_SLACK
             and len(collector.commands) >= N_STATES // COMMAND_EVERY,
             lambda: (f'every message (got {len(collector.states)} of {N_STATES} joint states, '
                      f'{len(collector.commands)} of {N_STATES // COMMAND_EVERY} commands; '
                      f'first stamps {[s for s, _ in collector.states[:3]]}; play said:\n{out})'))
    with contextlib.suppress(pytest.fail.Exception):  # the last few, if they come
        wait_for(lambda: len(collector.states) >= N_STATES, 'the rest', timeout=2.0)
    stamps = [s for s, _ in collector.states]
    assert stamps == sorted(set(stamps))  # each at most once, in order
    assert set(stamps) <= set(expected)
    assert len(stamps) >= N_STATES - BEST_EFFORT_SLACK
    assert all(q == 1e-3 * ((s - T0) // DT) for s, q in collector.states)
    assert collector.commands == [float(k) for k in range(0, N_STATES, COMMAND_EVERY)]  # reliable
    assert summary(out, '/joint_states') == N_STATES  # play published every one
    assert summary(out, '/effort_commands') == N_STATES // COMMAND_EVERY
    # /clock: bag time, never backwards, from the start of the bag (held during --delay) to
    # its end, a tick every 10 ms of bag time (100 Hz) in between
    clock = collector.clock
    assert clock == sorted(clock)
    assert clock[0] == T0
    assert clock[-1] <= T0 + N_STATES * DT
    ticks = sorted(set(clock))
    grid = list(range(T0, T0 + N_STATES * DT, 10 * DT))
    assert set(ticks) <= set(grid)
    assert len(ticks) >= len(grid) - BEST_EFFORT_SLACK
    assert clock.count(T0) > 1  # the start of the bag, repeated while --delay held it
    assert 'x the recorded pace' in out


@pytest.mark.ros
def test_play_rate_and_topics_play_only_those_topics_faster(tmp_path, collector):
    bag = write_bag(tmp_path / 'sqlite', storage='sqlite3')  # any rosbag2 storage plays
    out, _ = finish(play(bag, collector, '--rate', '3', '--topics', 'joint_states',
                         '--no-clock', '--delay', '0.5'))  # the reader matches the writer too
    wait_for(lambda: len(collector.states) >= N_STATES - BEST_EFFORT_SLACK,
             lambda: f'every joint state (got {len(collector.states)}); play said:\n{out}')
    stamps = [s for s, _ in collector.states]
    assert stamps == sorted(set(stamps))
    assert set(stamps) <= {T0 + k * DT for k in range(N_STATES)}
    assert summary(out, '/joint_states') == N_STATES
    assert '/effort_commands' not in out
    assert '/clock' not in out
    assert not collector.clock


@pytest.mark.ros
def test_play_loop_runs_until_interrupted_and_the_clock_starts_again(small_bag, collector):
    process = play(small_bag, collector, '--loop', '--rate', '2', '--delay', '0.5')
    try:
        wait_for(lambda: len(collector.states) > N_STATES + 10, 'the second loop')
    finally:
        process.send_signal(signal.SIGINT)
    out, _ = finish(process)
    assert 'stopped (Ctrl-C)' in out
    stamps = [s for s, _ in collector.states]
    # best effort: a few may be lost, but each loop is the bag in order, from its beginning
    back = next((i for i in range(1, len(stamps)) if stamps[i] < stamps[i - 1]), None)
    assert back is not None, f'the stamps never went back to the start: {stamps[-5:]}'
    first = stamps[:back]
    assert first == sorted(set(first))
    assert set(first) <= {T0 + k * DT for k in range(N_STATES)}
    assert len(first) >= N_STATES - BEST_EFFORT_SLACK
    assert stamps[back] <= T0 + BEST_EFFORT_SLACK * DT  # the second loop starts from the beginning
    jumps = [b < a for a, b in itertools.pairwise(collector.clock)]
    assert sum(jumps) >= 1  # and so does the clock


@pytest.mark.ros
def test_play_waits_for_its_subscribers_so_a_node_up_before_it_gets_every_message(
        small_bag, collector):
    # no --delay: play itself waits until each topic's subscription is matched
    out, err = finish(play(small_bag, collector, strict=False))
    assert 'warning' not in err, err
    def missing() -> list[int]:
        return sorted(set(range(N_STATES)) - {(t - T0) // DT for t, _ in collector.states})

    wait_for(lambda: len(collector.states) == N_STATES
             and len(collector.commands) == N_STATES // COMMAND_EVERY,
             lambda: f'every message (got {len(collector.states)} of {N_STATES} joint states, '
                     f'{len(collector.commands)} commands; missing {missing()}); play said:\n'
                     f'{out}')
    assert [s for s, _ in collector.states] == [T0 + k * DT for k in range(N_STATES)]
    assert collector.commands == [float(k) for k in range(0, N_STATES, COMMAND_EVERY)]
    assert collector.clock[0] == T0


def test_play_skips_a_topic_of_a_type_not_installed_with_one_line(capsys):
    pytest.importorskip('rclpy')
    arm = REPO_ROOT / 'bags' / 'arm_6dof_500hz'  # /dynamic_joint_states: control_msgs
    ns = f'/skip{os.getpid()}'
    remaps = [f'{t}:={ns}{t}' for t in ('/joint_states', '/joint_states_true',
                                         '/dynamic_joint_states', '/tf', '/clock')]
    assert main(['play', str(arm), '--rate', '50', '--wait', '0', '--remap', *remaps]) == 0
    out, err = capsys.readouterr()
    skipped = [line for line in err.splitlines() if line.startswith('skipped ')]
    assert [line.split(':')[0] for line in skipped if 'dynamic' in line] == [
        'skipped /dynamic_joint_states']
    assert 'control_msgs/msg/DynamicJointState is not installed' in skipped[0]
    assert summary(out, '/joint_states') == 10000
    assert '/dynamic_joint_states' not in out
    # asked for by name, it is refused: the user meant to play it
    assert main(['play', str(arm), '--topics', 'dynamic_joint_states', '--wait', '0']) == 2
    err = capsys.readouterr().err
    assert 'control_msgs/msg/DynamicJointState is not installed' in err
    assert len(err.strip().splitlines()) == 1


def test_play_truncated_bag_plays_what_it_can_and_warns(small_bag, tmp_path, capsys):
    pytest.importorskip('rclpy')
    bag = tmp_path / 'cut'
    bag.mkdir()
    for f in small_bag.iterdir():
        data = f.read_bytes()
        (bag / f.name).write_bytes(data[: len(data) // 2] if f.suffix == '.mcap' else data)
    assert main(['play', str(bag), '--rate', '20', '--wait', '0', '--remap',
                 f'/joint_states:=/cut{os.getpid()}/joint_states',
                 f'/effort_commands:=/cut{os.getpid()}/effort_commands',
                 f'/clock:=/cut{os.getpid()}/clock']) == 0
    out, err = capsys.readouterr()
    assert 'warning: the bag is damaged, playing what was salvaged' in err
    assert 'truncated' in err
    assert 0 < summary(out, '/joint_states') < N_STATES


@pytest.mark.parametrize(('args', 'expected'), [
    (['{missing}'], 'does not exist'),
    (['{folder}'], 'is not a bag'),
    (['{bag}', '--topics', 'nope'], "topics ['nope'] are not in the bag"),
    (['{bag}', '--rate', '0'], '--rate must be > 0'),
    (['{bag}', '--clock-rate', '-1'], '--clock-rate must be > 0'),
    (['{bag}', '--delay', '-1'], '--delay must be >= 0'),
    (['{bag}', '--wait', '-1'], '--wait must be >= 0'),
    (['{bag}', '--remap', 'joint_states'], "remap 'joint_states' is malformed"),
], ids=['missing', 'not-a-bag', 'missing-topic', 'rate', 'clock-rate', 'delay', 'wait',
        'remap'])
def test_play_bad_input_is_one_line_and_exit_2(args, expected, small_bag, tmp_path, capsys):
    folder = tmp_path / 'folder'
    folder.mkdir()
    (folder / 'notes.txt').write_text('not a bag')
    values = {'missing': tmp_path / 'nothing', 'folder': folder, 'bag': small_bag}
    assert main(['play', *(a.format(**values) for a in args)]) == 2
    err = capsys.readouterr().err
    assert err.startswith('joint-observer play: error: ')
    assert expected in err
    assert len(err.strip().splitlines()) == 1
