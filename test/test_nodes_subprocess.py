"""The three node executables as processes: a closed loop seen from this process, refusals, SIGINT.

Each node runs as ``python -m joint_observer.nodes.<name>`` (what the console scripts call)
with a params file, in a namespace of this module's own, on the session's private ROS
domain (test/conftest.py). The process tests run once per executor the nodes can spin on
(``JOINT_OBSERVER_EXECUTOR``: rclpy's EventsExecutor and its SingleThreadedExecutor):
timers (on the system clock and on ``/clock``), subscriptions, the ``~/reset`` and
parameter services, and the ends on SIGINT and SIGTERM. Small scripts around the nodes'
shared ``run()`` check its ends: a teardown stuck past its limit, a bug raised before or
after ``rclpy.init``, and a SIGINT that surfaces as another exception.
"""

from __future__ import annotations

import datetime as dt
import itertools
import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import pytest
import yaml
from ros_fixtures import wait_for

pytest.importorskip('rclpy')

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

from joint_observer.core.estimators import NS_PER_S
from joint_observer.core.stream.messages import stamp_ns
from joint_observer.live.launcher import escalate
from joint_observer.live.teardown import TEARDOWN_LIMIT
from joint_observer.nodes.runtime import EXECUTOR_ENV, EXECUTORS

pytestmark = pytest.mark.ros

REPO_ROOT = Path(__file__).resolve().parent.parent
NODES = ('sim_joint', 'observer', 'controller')
RATE = 200.0  # Hz
START_TIMEOUT = 90.0  # s: up to seven interpreters importing rclpy, numpy and scipy on 2 cores
EXIT_TIMEOUT = 20.0  # s



def _estimators(into):
    """A /diagnostics callback keeping the nodes' estimator reports, not their watch's."""
    def keep(message):
        if message.status and ': publishers of ' not in message.status[0].name:
            into.append(message)
    return keep

def _env(executor: str | None = None) -> dict[str, str]:
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join([str(REPO_ROOT), env.get('PYTHONPATH', '')])
    env['PYTHONUNBUFFERED'] = '1'
    env['PYTHONFAULTHANDLER'] = '1'  # SIGABRT dumps every thread's stack into the log
    if executor is not None:
        env[EXECUTOR_ENV] = executor
    return env


def _node(name: str, *ros_args: str, log: Path | None = None,
          executor: str | None = None) -> subprocess.Popen:
    cmd = [sys.executable, '-m', f'joint_observer.nodes.{name}', *ros_args]
    if log is None:
        return subprocess.Popen(cmd, env=_env(executor), stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
    with log.open('w') as out:  # a file: a chatty node can never block on a full pipe
        return subprocess.Popen(cmd, env=_env(executor), stdout=out,
                                stderr=subprocess.STDOUT, text=True)


def _exit_code(proc: subprocess.Popen, timeout: float) -> int | None:
    """The exit code of ``proc`` within ``timeout`` s, or None if it is still running."""
    try:
        return proc.wait(timeout=max(0.0, timeout))
    except subprocess.TimeoutExpired:
        return None


def _stop(procs: dict[str, subprocess.Popen], sig: int,
          logs: dict[str, Path]) -> dict[str, int]:
    """Send ``sig`` to every process still running; their exit codes.

    A process still running EXIT_TIMEOUT s after the signal fails the test with its log, after
    a SIGABRT has made the interpreter's fault handler write every thread's stack into it.
    """
    for proc in procs.values():
        if proc.poll() is None:
            proc.send_signal(sig)
    deadline = time.monotonic() + EXIT_TIMEOUT
    codes = {name: _exit_code(proc, deadline - time.monotonic()) for name, proc in procs.items()}
    hung = [name for name, code in codes.items() if code is None]
    for name in hung:
        escalate(procs[name], (signal.SIGABRT, signal.SIGKILL), EXIT_TIMEOUT)
    if hung:
        pytest.fail(f'still running {EXIT_TIMEOUT:g} s after {signal.Signals(sig).name}: {hung}\n'
                    + '\n'.join(f'--- {n}:\n{logs[n].read_text()}' for n in hung))
    return {name: code for name, code in codes.items() if code is not None}


def _abandoned(log: str, limit: float = TEARDOWN_LIMIT) -> bool:
    """True if ``log`` shows a teardown ended by its limit while it destroyed the node."""
    return f'Timeout ({dt.timedelta(seconds=limit)})!' in log and 'in destroy_node' in log


def _run_script(script: str, executor: str | None = None) -> subprocess.CompletedProcess:
    """Run ``python -c script`` in the nodes' environment; its output, within START_TIMEOUT."""
    return subprocess.run([sys.executable, '-c', script], env=_env(executor),
                          capture_output=True, text=True, timeout=START_TIMEOUT, check=False)


def _params_file(path: Path, **changes: dict) -> Path:
    """config/default.yaml at RATE, with ``changes`` merged into each node's section."""
    data = yaml.safe_load((REPO_ROOT / 'config' / 'default.yaml').read_text(encoding='utf-8'))
    section = {key.rsplit('/', 1)[-1]: body['ros__parameters'] for key, body in data.items()}
    for node in NODES:
        section[node]['rate'] = RATE
    for node, values in changes.items():
        section[node].update(values)
    path.write_text(yaml.safe_dump(data), encoding='utf-8')
    return path


@pytest.mark.parametrize('executor', EXECUTORS)
def test_closed_loop_processes_publish_estimates_and_efforts_then_stop_on_sigint(
        ros, tmp_path, executor):
    params = _params_file(tmp_path / 'params.yaml')
    probe = ros.probe()
    estimates, efforts, diagnostics = [], [], []
    probe.create_subscription(JointState, 'joint_states_estimated', estimates.append, 100)
    probe.create_subscription(Float64MultiArray, 'effort_commands', efforts.append, 100)
    probe.create_subscription(DiagnosticArray, 'diagnostics', _estimators(diagnostics), 10)
    logs = {name: tmp_path / f'{name}.log' for name in NODES}
    procs = {name: _node(name, '--ros-args', '--params-file', str(params),
                         '-r', f'__ns:={ros.namespace}',
                         '-r', f'/diagnostics:={ros.namespace}/diagnostics', log=logs[name],
                         executor=executor)
             for name in NODES}
    try:
        def running():
            dead = {n: p.returncode for n, p in procs.items() if p.poll() is not None}
            assert not dead, f'exited early: {dead}\n' + '\n'.join(
                logs[n].read_text() for n in dead)
            return (len(estimates) > 2 * RATE and any(m.data[0] != 0.0 for m in efforts)
                    and diagnostics)
        wait_for(running, START_TIMEOUT, 'estimates, efforts and diagnostics from the nodes')
        assert estimates[-1].name == ['joint1']
        values = {kv.key: kv.value for kv in diagnostics[-1].status[0].values}
        assert values['estimator'] == 'luenberger', 'the params file applies (default: kalman)'
        # the rate in sample time (stamps): a stall of this process does not enter it
        s0 = stamp_ns(estimates[-1].header.stamp)
        wait_for(lambda: stamp_ns(estimates[-1].header.stamp) >= s0 + NS_PER_S // 2,
                 START_TIMEOUT, 'half a second of estimates')
        n = sum(1 for m in estimates if s0 < stamp_ns(m.header.stamp) <= s0 + NS_PER_S // 2)
        assert n > 0.5 * RATE * 0.5, f'{n} estimates in half a second of stamps'
    finally:
        codes = _stop(procs, signal.SIGINT, logs)
    for name, code in codes.items():
        text = logs[name].read_text()
        assert 'Traceback' not in text, f'{name}:\n{text}'
        # the middleware's livelock (joint_observer.live.teardown)
        if code == 1 and _abandoned(text):
            warnings.warn(f'{name}: teardown stuck in the middleware, ended by its limit',
                          stacklevel=1)
            continue
        assert code in (0, -signal.SIGINT, 130), f'{name} exited {code}:\n{text}'


def _result(future, what):
    """The result of an rclpy future the probe's executor completes, within START_TIMEOUT."""
    wait_for(future.done, START_TIMEOUT, what)
    return future.result()


@pytest.mark.parametrize('executor', EXECUTORS)
def test_observer_process_on_sim_time_serves_reset_and_parameters_then_stops_on_sigterm(
        ros, tmp_path, executor):
    """use_sim_time: estimates and the /diagnostics timer run on the /clock this test ticks."""
    ns = ros.namespace
    probe = ros.probe()
    clock = probe.create_publisher(Clock, 'clock', 10)
    samples = probe.create_publisher(JointState, 'joint_states', 10)
    estimates, diagnostics = [], []
    probe.create_subscription(JointState, 'joint_states_estimated', estimates.append, 100)
    probe.create_subscription(DiagnosticArray, 'diagnostics', _estimators(diagnostics), 10)
    log = tmp_path / 'observer.log'
    proc = _node('observer', '--ros-args', '-r', f'__ns:={ns}', '-r', f'/clock:={ns}/clock',
                 '-r', f'/diagnostics:={ns}/diagnostics', '-p', 'use_sim_time:=true',
                 '-p', 'rate:=100.0', '-p', 'diagnostics_period:=0.5', log=log,
                 executor=executor)
    tick = itertools.count(1)

    def ticked(condition):
        """Advance /clock by 10 ms with a sample stamped at it, then check ``condition``."""
        assert proc.poll() is None, f'observer exited {proc.returncode}:\n{log.read_text()}'
        t = 1_000_000_000_000 + next(tick) * 10_000_000  # ns: sim time starts at 1000 s
        sec, nanosec = divmod(t, 1_000_000_000)
        clock.publish(Clock(clock=Time(sec=sec, nanosec=nanosec)))
        sample = JointState(name=['joint1'], position=[0.5], effort=[0.0])
        sample.header.stamp = Time(sec=sec, nanosec=nanosec)
        samples.publish(sample)
        return condition()

    def latest(key):
        """The value of ``key`` in the newest /diagnostics report (None before any)."""
        if not diagnostics:
            return None
        return {kv.key: kv.value for kv in diagnostics[-1].status[0].values}.get(key)

    try:
        wait_for(lambda: ticked(lambda: len(estimates) > 20 and diagnostics), START_TIMEOUT,
                 'estimates and a /diagnostics report on sim time')
        stamps = [stamp_ns(m.header.stamp) for m in estimates]
        # every stamp on the 10 ms grid of the ticked clock, in order; a reliable stream that
        # a stalled process overran may miss one or two
        steps = [b - a for a, b in itertools.pairwise(stamps[-10:])]
        assert all(d > 0 and d % 10_000_000 == 0 for d in steps), stamps
        assert sum(steps) <= 11 * 10_000_000, stamps
        assert stamps[-1] > 1_000 * 1_000_000_000, 'the stamps of the ticked /clock'

        reset = probe.create_client(Trigger, 'observer/reset')
        wait_for(reset.service_is_ready, START_TIMEOUT, 'the ~/reset service')
        assert _result(reset.call_async(Trigger.Request()), 'the ~/reset response').success
        wait_for(lambda: ticked(lambda: latest('resets request') == '1'), START_TIMEOUT,
                 'a /diagnostics report counting the reset')

        params = AsyncParameterClient(probe, f'{ns}/observer')
        wait_for(params.services_are_ready, START_TIMEOUT, 'the parameter services')
        for value, successful in ((-1.0, False), (50.0, True)):
            result = _result(params.set_parameters([Parameter('rate', value=value)]),
                             'the set_parameters response')
            assert result.results[0].successful is successful, value
        result = _result(params.get_parameters(['rate']), 'the get_parameters response')
        assert result.values[0].double_value == 50.0
        count = len(estimates)
        wait_for(lambda: ticked(lambda: len(estimates) > count + 5), START_TIMEOUT,
                 'estimates after the parameter change')
    finally:
        code = _stop({'observer': proc}, signal.SIGTERM, {'observer': log})['observer']
    text = log.read_text()
    assert code == 0, f'observer exited {code} on SIGTERM:\n{text}'
    assert 'Traceback' not in text, text


STUCK_TEARDOWN = """
import sys

from rclpy.node import Node

from joint_observer.live import teardown
from joint_observer.nodes import runtime

teardown.TEARDOWN_LIMIT = 0.2


class Stuck(Node):
    def __init__(self):
        super().__init__('stuck_teardown')
        self.context.try_shutdown()  # stops at once

    def destroy_node(self):
        if STUCK:
            sum(range(10**12))  # stuck in C code that holds the GIL, as the middleware was
        super().destroy_node()


sys.exit(runtime.run(Stuck, 'observer', 'an observer whose teardown takes long', []))
"""


@pytest.mark.parametrize(('stuck', 'code'), [(True, 1), (False, 0)])
def test_a_teardown_stuck_past_its_limit_writes_every_threads_stack_and_exits_1(stuck, code):
    script = STUCK_TEARDOWN.replace('STUCK', repr(stuck))
    proc = _run_script(script)
    assert proc.returncode == code, proc.stderr
    assert _abandoned(proc.stderr, 0.2) is bool(code), proc.stderr


SETTLED_NODE = """
import gc
import sys

from rclpy.node import Node

from joint_observer.nodes import runtime


class Settled(Node):
    def __init__(self):
        super().__init__('settled')
        self.kept = [[i] for i in range(20000)]  # the node's own objects, built before it spins
        self.create_timer(0.01, self.tick)

    def tick(self):
        seen = any(o is self.kept for o in gc.get_objects())  # the collector's, frozen left out
        print('frozen', gc.get_freeze_count(), 'kept seen', seen, flush=True)
        self.context.try_shutdown()


sys.exit(runtime.run(Settled, 'observer', 'a node reporting the collector at its first tick', []))
"""


def test_the_objects_a_node_is_built_with_are_frozen_before_it_spins():
    """No collection walks the start's objects again: gc.freeze() before the first callback.

    A full collection of a node's objects stalls its callbacks (a demo under load lost 232 ms
    of samples to one); frozen, they are out of every collection after the start.
    """
    proc = _run_script(SETTLED_NODE)
    assert proc.returncode == 0, proc.stderr
    line = next(t for t in proc.stdout.splitlines() if t.startswith('frozen '))
    frozen = int(line.split()[1])
    assert frozen > 20000, line  # the node's 20 000 lists and the imports' objects
    assert line.endswith('kept seen False'), line  # frozen after the node was built


BROKEN_NODE = """
import sys

from rclpy.node import Node

from joint_observer.nodes import runtime


class Broken(Node):
    def __init__(self):
        super().__init__('broken')
        raise RuntimeError('a bug in the node')


sys.exit(runtime.run(Broken, KIND, 'a node that cannot be built', []))
"""


@pytest.mark.parametrize(('kind', 'error'), [
    ('observer', 'RuntimeError: a bug in the node'),  # raised after rclpy.init
    ('no_such_node', "KeyError: 'no_such_node'"),  # raised before it: no context to shut down
])
def test_a_bug_in_a_node_is_not_taken_for_a_clean_stop(kind, error):
    script = BROKEN_NODE.replace('KIND', repr(kind))
    proc = _run_script(script)
    assert proc.returncode == 1, proc.stderr
    assert error in proc.stderr, proc.stderr


INTERRUPTED_NODE = """
import os
import signal
import sys

import rclpy
from rclpy.node import Node
from rclpy.signals import uninstall_signal_handlers

from joint_observer.nodes import runtime


class Interrupted(Node):
    def __init__(self):
        super().__init__('interrupted')
        # the context stays ok: as if rclpy's signal thread had not run yet
        uninstall_signal_handlers()
        self.create_timer(0.01, self.tick)

    def tick(self):
        try:
            os.kill(os.getpid(), signal.SIGINT)
            while True:  # until Python runs its SIGINT handler, in this callback
                pass
        except KeyboardInterrupt:
            assert rclpy.ok()
            # what pybind11 makes of a KeyboardInterrupt in rclpy's take_message
            raise RuntimeError('Unable to convert call argument') from None


sys.exit(runtime.run(Interrupted, 'observer', 'an observer interrupted in a callback', []))
"""


@pytest.mark.parametrize('executor', EXECUTORS)
def test_a_sigint_that_surfaces_as_another_exception_is_a_clean_stop(executor):
    """The exception after a SIGINT is the stop, even while rclpy's context is still ok."""
    proc = _run_script(INTERRUPTED_NODE, executor)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert 'Traceback' not in proc.stderr, proc.stderr
    assert 'observer: stopping on RuntimeError: Unable to convert call argument' in proc.stderr


RACED_NODE = """
import os
import signal
import sys

from rclpy.node import Node

from joint_observer.nodes import runtime


class Raced(Node):
    def __init__(self):
        super().__init__('raced')
        self.create_timer(0.01, runtime.quiet_at_stop(self, self.tick))

    def tick(self):
        self.context.try_shutdown()  # rclpy's signal thread first, as it may be
        os.kill(os.getpid(), signal.SIGINT)
        while not runtime._sigints:  # then Python's own SIGINT handler, in this callback
            pass


sys.exit(runtime.run(Raced, 'observer', 'a node whose context is down at its SIGINT', []))
"""


@pytest.mark.parametrize('executor', EXECUTORS)
def test_a_sigint_after_the_context_is_down_is_a_clean_stop_without_fatal(executor):
    """A SIGINT whose context rclpy had shut before Python's handler ran: no FATAL.

    The handler used to raise a KeyboardInterrupt there, which the events executor logged
    as FATAL with its traceback (CI saw it once in the demo's log).
    """
    proc = _run_script(RACED_NODE, executor)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert 'FATAL' not in proc.stdout + proc.stderr, proc.stdout + proc.stderr
    assert 'Traceback' not in proc.stdout + proc.stderr, proc.stdout + proc.stderr


def test_an_unknown_executor_is_refused_in_one_line():
    proc = _node('observer', executor='threads')
    _, stderr = proc.communicate(timeout=START_TIMEOUT)
    assert proc.returncode == 2, stderr
    expected = (f"observer: error: {EXECUTOR_ENV}='threads' is not an executor; expected "
                "one of 'events', 'single'")
    assert stderr.strip().splitlines() == [expected]


def _refusals(tmp_path: Path) -> dict[str, tuple[subprocess.Popen, tuple[str, ...]]]:
    unknown = _params_file(tmp_path / 'unknown.yaml', observer={'observer_gian': [5.0, 6.0]})
    invalid = _params_file(tmp_path / 'invalid.yaml', controller={'reference': 'ramp'})
    integer = _params_file(tmp_path / 'integer.yaml', sim_joint={'rate': 1000})
    broken = tmp_path / 'broken.yaml'
    broken.write_text('observer:\n  ros__parameters:\n    rate: [1000.0\n    joints: [j]\n',
                      encoding='utf-8')
    other = tmp_path / 'other.yaml'
    other.write_text('controller:\n  ros__parameters:\n    rate: 100.0\n', encoding='utf-8')
    plain = tmp_path / 'plain.yaml'  # rcl applies 'observer:' to /observer only
    plain.write_text('observer:\n  ros__parameters:\n    rate: 100.0\n', encoding='utf-8')
    cases = {
        'rate -1.0 on the command line': (
            ('sim_joint', '--ros-args', '-p', 'rate:=-1.0'),
            ("parameter 'rate': -1.0", 'out of range', '[1, 100000]')),
        'unknown name in a params file': (
            ('observer', '--ros-args', '--params-file', str(unknown)),
            ("unknown parameter 'observer_gian'", "did you mean 'observer_gain'")),
        'invalid choice in a params file': (
            ('controller', '--ros-args', '--params-file', str(invalid)),
            ("parameter 'reference': 'ramp'", "one of 'constant', 'step', 'sine'")),
        'integer for a double in a params file': (
            ('sim_joint', '--ros-args', '--params-file', str(integer)),
            ("parameter 'rate': 1000", 'write 1000.0')),
        'params file that does not parse': (
            ('observer', '--ros-args', '--params-file', str(broken)),
            (str(broken), 'not valid YAML at line 4')),
        'params file for another node only': (
            ('observer', '--ros-args', '--params-file', str(other)),
            (str(other), "no section for node 'observer' (/observer)", 'found: controller',
             '/**/observer')),
        'a plain section under a namespace': (
            ('observer', '--ros-args', '--params-file', str(plain), '-r', '__ns:=/elsewhere'),
            ("no section for node 'observer' (/elsewhere/observer)", 'found: observer')),
    }
    return {what: (_node(*cmd), words) for what, (cmd, words) in cases.items()}


def test_bad_parameters_exit_2_with_one_line_naming_them(tmp_path):
    running = _refusals(tmp_path)  # all at once: each start costs an interpreter
    for what, (proc, words) in running.items():
        _, stderr = proc.communicate(timeout=START_TIMEOUT)
        assert proc.returncode == 2, f'{what}: exit {proc.returncode}\n{stderr}'
        assert 'Traceback' not in stderr, f'{what}:\n{stderr}'
        lines = stderr.strip().splitlines()
        assert len(lines) == 1, f'{what}: expected one line, found:\n{stderr}'
        for word in words:
            assert word in lines[0], f'{what}: {word!r} not in {lines[0]!r}'


def test_help_prints_usage_and_parameters_without_starting_ros():
    procs = {name: _node(name, '--help') for name in NODES}
    for name, proc in procs.items():
        stdout, stderr = proc.communicate(timeout=START_TIMEOUT)
        assert proc.returncode == 0, f'{name} --help: exit {proc.returncode}\n{stderr}'
        assert stdout.startswith(f'usage: {name}')
        assert 'joints (default' in stdout
        assert '--ros-args' in stdout
