"""Faults of the running loop: nodes killed and restarted, started in any order, the link cut.

Each test runs ``sim_joint``, ``observer`` and ``controller`` as processes
(:class:`joint_observer.live.launcher.Graph`, a private ROS domain) at :data:`RATE` with the
params of :func:`reliability_fixtures.graph_params`, and a :class:`LiveProbe` that
records ``joint_states_estimated`` and ``effort_commands`` into an MCAP bag with the
package's recorder. Every step waits on a condition with a timeout; the graph and the
network namespaces are torn down whatever happens.

After each run the bag (recorded at send times) is checked
(:func:`reliability_fixtures.check_commands`): nothing non-finite; no non-zero effort
command sent more than ``estimate_timeout`` + :data:`TOLERANCE` after the newest estimate
stamp sent before it; during every estimate gap longer than that, only zero commands, and
at least one.
"""

from __future__ import annotations

import contextlib
import math
import os
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import pytest
from reliability_fixtures import (
    ERROR_LEVEL,
    NS_PER_S,
    RECORDED,
    LiveProbe,
    NetnsPair,
    ProbeProcess,
    RecorderProcess,
    check_commands,
    graph_params,
    graph_velocity_errors,
    netns_unavailable,
    spin_for,
)

pytest.importorskip('rclpy')

from joint_observer.live.launcher import NODES, Graph
from joint_observer.live.recorder import ros_session

pytestmark = pytest.mark.ros

RATE = 100.0  # Hz: the faults need no 1 kHz; the nodes, the recorder and the probe share 2 cores
# The graph talks UDP only. Over Fast DDS's shared memory, a SIGKILLed subscriber stalled
# the processes that were sending to it for about a second (CI, observer killed: sim_joint
# 98 samples behind its clock and the controller's 10 ms watchdog silent, both for 1.0 s,
# until Fast DDS's port health check; eProsima/Fast-DDS#5469 is of that family). UDP sends
# do not wait for a dead reader. README: "Crashing nodes and shared memory". (Across the
# network namespaces, shared memory would also bypass the veth link that test cuts.)
FAULT_ENV = {'FASTDDS_BUILTIN_TRANSPORTS': 'UDPv4'}
ESTIMATE_TIMEOUT = 0.05  # s, the controller's watchdog
OBSERVER_TIMEOUT = 0.1  # s, the observer's gap timeout
TOLERANCE = 0.05  # s: a controller's clock read to its send, on a loaded 2-core machine
WATCHDOG_SLACK = 0.1  # s: the watchdog's period (10 ms) and its process's scheduling
START_TIMEOUT = 90.0  # s for processes to start and connect on a loaded machine
STEP_TIMEOUT = 20.0  # s for anything else to happen
# rad/s over 100 estimates: the observer's velocity error std on this plant (the loop's
# Lyapunov equation: 0.0565 at 100 Hz) with room for one short window, below finite
# differences' sqrt(2) sigma / Ts = 0.141 (which 0.2 let the naive estimator pass)
VELOCITY_ERROR, FD_ERROR = graph_velocity_errors(RATE)
VELOCITY_RMS_BOUND = 1.6 * VELOCITY_ERROR
WINDOW = 100  # estimates of a convergence check


def test_the_convergence_bound_is_one_finite_differences_would_fail():
    assert VELOCITY_RMS_BOUND < 0.7 * FD_ERROR


class FaultRun:
    """A graph on a private domain, and a LiveProbe on it in this process (spun in waits)."""

    def __init__(self, tmp_path: Path, *, order: Sequence[str] = NODES) -> None:
        self.tmp_path = tmp_path
        self.params = graph_params(tmp_path / 'params.yaml', rate=RATE)
        self.graph = Graph(self.params, log_dir=tmp_path / 'logs', env=FAULT_ENV)
        self.order = tuple(order)
        self.bag = tmp_path / 'bag'
        self._stack = contextlib.ExitStack()

    def __enter__(self) -> FaultRun:  # noqa: PYI034 - not subclassed
        try:
            self._stack.callback(self.graph.close)
            self.recorder = RecorderProcess(self.bag, RECORDED, self.graph.env,
                                            self.tmp_path / 'recorder.log')
            self._stack.callback(self.stop_recording)
            self.session = self._stack.enter_context(ros_session(self.graph.domain_id))
            self.probe = LiveProbe(self.session.context, self.session.executor, None)
            self.wait(self.recorder.started, 'the recorder to subscribe', START_TIMEOUT)
            for name in self.order:
                self.graph.start(name)
        except BaseException:
            self._stack.close()
            raise
        return self

    def stop_recording(self) -> None:
        if self.recorder.process.poll() is None:
            code = self.recorder.stop()
            assert code == 0, self.recorder.log.read_text(encoding='utf-8')

    def __exit__(self, *exc: object) -> None:
        self._stack.close()

    def wait(self, condition: Callable[[], object], what: str,
             timeout: float = STEP_TIMEOUT) -> None:
        self.graph.wait_for(lambda: bool(condition()), timeout=timeout, what=what,
                            step=lambda: spin_for(self.session, 0.02))

    def steady(self, timeout: float = START_TIMEOUT) -> None:
        """Estimates flowing, torque non-zero, and the estimate tracking the truth."""
        start = self.probe.now()
        self.wait(lambda: self.probe.estimates_after(start) >= RATE
                  and self.probe.nonzero_after(start) >= RATE / 2
                  and all(self.recorder.matches(topic)[-1:] >= [1] for topic in RECORDED),
                  'a second of estimates and torque, the recorder matched to both', timeout)
        self.converged(self.probe.last_stamp or 0)

    def converged(self, since_stamp: int) -> float:
        """Wait for WINDOW estimates after ``since_stamp`` whose velocity RMS is in bound."""
        rms: list[float] = []

        def ok() -> bool:
            rms.append(self.probe.velocity_rms(since_stamp, WINDOW))
            return rms[-1] < VELOCITY_RMS_BOUND

        self.wait(ok, f'the velocity error RMS over {WINDOW} estimates < '
                  f'{VELOCITY_RMS_BOUND} rad/s (last: {rms[-1:]})')
        return rms[-1]

    def zero_torque_after(self, t: int) -> None:
        """Wait for a zero command sent after t (ns)."""
        self.wait(lambda: self.probe.last_zero > t, 'a zero-torque command')

    def diagnostics_error_after(self, t: int) -> None:
        levels = self.probe.diagnostics.levels
        self.wait(lambda: any(recv > t and level == ERROR_LEVEL for recv, level in levels),
                  'the observer to report ERROR in /diagnostics')

    def check_bag(self, *, gaps: int = 0, new_publisher_at: Sequence[int] = ()) -> Any:
        """Close the bag and check it; ``gaps``: how many estimate gaps the run must show."""
        self.stop_recording()
        report = check_commands(self.bag, timeout=ESTIMATE_TIMEOUT, tolerance=TOLERANCE,
                                new_publisher_at=new_publisher_at)
        assert not report.problems(), '\n'.join(report.problems()[:20])
        assert report.nonzero > 0, 'no torque at all in the bag'
        assert len(report.gaps) >= gaps, f'expected {gaps} estimate gaps, found {report.gaps}'
        assert self.probe.non_finite == 0
        return report


def _now_ns() -> int:
    return time.time_ns()


def test_sim_joint_killed_and_restarted_observer_reports_resets_and_converges(tmp_path):
    with FaultRun(tmp_path) as run:
        run.steady()
        resets = run.probe.diagnostics.number('resets gap')
        killed = _now_ns()
        run.graph.kill('sim_joint')
        run.diagnostics_error_after(killed + int(OBSERVER_TIMEOUT * NS_PER_S))
        assert 'no usable sample' in run.probe.diagnostics.message
        run.zero_torque_after(killed + int((ESTIMATE_TIMEOUT + TOLERANCE) * NS_PER_S))
        last_stamp = run.probe.last_stamp or 0

        run.graph.start('sim_joint')
        run.wait(lambda: run.probe.diagnostics.number('resets gap') >= resets + 1,
                 "the observer's 'resets gap' to count the new stream", START_TIMEOUT)
        run.wait(lambda: (run.probe.last_stamp or 0) > last_stamp + NS_PER_S // 2,
                 'estimates of the new stream')
        run.converged(last_stamp)
        restarted = _now_ns()
        run.wait(lambda: run.probe.nonzero_after(restarted) >= RATE / 4, 'torque again')
        run.check_bag(gaps=1)


def test_observer_killed_and_restarted_controller_watchdog_zeroes_then_resumes(tmp_path):
    with FaultRun(tmp_path) as run:
        run.steady()
        killed = _now_ns()
        run.graph.kill('observer')
        run.zero_torque_after(killed)
        last_sent, last_stamp = run.probe.estimates[-1]
        run.zero_torque_after(last_sent)
        first_zero = min(t for t, data in run.probe.commands if t > last_sent and not any(data))
        # the watchdog: zero torque once the last estimate is older than its timeout (send
        # times: when the controller acted, however late this process heard of it)
        assert first_zero - last_stamp <= (ESTIMATE_TIMEOUT + WATCHDOG_SLACK) * NS_PER_S
        run.zero_torque_after(killed + NS_PER_S)  # and the watchdog keeps it zero
        assert run.probe.nonzero_after(
            last_stamp + int((ESTIMATE_TIMEOUT + TOLERANCE) * NS_PER_S)) == 0

        restarted = _now_ns()
        run.graph.start('observer')
        run.wait(lambda: run.probe.nonzero_after(restarted) >= RATE / 2,
                 'control to resume with the new observer', START_TIMEOUT)
        run.converged(run.probe.estimates[-1][1])
        report = run.check_bag(gaps=1, new_publisher_at=[restarted])
        assert any(end - start > 0.5 * NS_PER_S for start, end in report.gaps)


@pytest.mark.parametrize('order', [
    ('controller', 'sim_joint', 'observer'),
    ('observer', 'controller', 'sim_joint'),
    pytest.param(('controller', 'observer', 'sim_joint'), marks=pytest.mark.slow),
    pytest.param(('sim_joint', 'controller', 'observer'), marks=pytest.mark.slow),
    pytest.param(('observer', 'sim_joint', 'controller'), marks=pytest.mark.slow),
    pytest.param(('sim_joint', 'observer', 'controller'), marks=pytest.mark.slow),
], ids='-'.join)
def test_nodes_started_in_any_order_reach_the_same_closed_loop(tmp_path, order):
    run = FaultRun(tmp_path, order=())
    with run:
        for name in order:
            started = _now_ns()
            run.graph.start(name)
            others = [n for n in NODES if n not in order[:order.index(name) + 1]]
            if name == 'controller' and 'observer' in others:
                # no estimates yet: the watchdog must say zero torque, and only that
                run.zero_torque_after(started)
                assert run.probe.n_nonzero == 0
        run.steady()
        run.check_bag()


# -- the link between two network namespaces cut and restored ----------------------------------
class NetnsGraph(Graph):
    """A Graph whose nodes run in given network namespaces, discovering over the veth."""

    def __init__(self, *args: Any, netns: NetnsPair, where: dict[str, str],
                 **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.netns = netns
        self.where = where

    def command(self, name: str) -> list[str]:
        return [*self.netns.exec_prefix(self.where[name]), *super().command(name)]

    @property
    def env(self) -> dict[str, str]:
        env = super().env
        env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'SUBNET'  # across the veth, not localhost only
        return env


@pytest.fixture
def netns_pair() -> Iterator[NetnsPair]:
    reason = netns_unavailable()
    if reason:
        pytest.skip(f'network namespaces are not available here: {reason}')
    pair = NetnsPair(str(os.getpid() % 100000))
    try:
        yield pair.create()
    finally:
        pair.delete()


def test_link_cut_and_restored_between_network_namespaces(tmp_path, netns_pair):
    """sim_joint and observer in namespace A (the robot), controller in B (the controller PC).

    The probe records in B, so the bag holds what the controller saw: during the cut no
    estimate arrives, the watchdog must give zero torque and no stale torque may appear;
    after the restore, estimates and torque come back.
    """
    pair = netns_pair
    params = graph_params(tmp_path / 'params.yaml', rate=RATE)
    graph = NetnsGraph(params, log_dir=tmp_path / 'logs', env=FAULT_ENV, netns=pair,
                       where={'sim_joint': pair.a, 'observer': pair.a, 'controller': pair.b})
    bag = tmp_path / 'bag'
    probe: ProbeProcess | None = None
    try:
        graph.start_all()
        probe = ProbeProcess(pair.exec_prefix(pair.b), bag, 'joint1', graph.env,
                             tmp_path / 'logs' / 'probe.log')

        def wait(condition: Callable[[], object], what: str, timeout: float = STEP_TIMEOUT):
            graph.wait_for(lambda: bool(condition()) or probe.process.poll() is not None,
                           timeout=timeout, what=what)
            assert probe.process.poll() is None, f'the probe exited: {probe.process.returncode}'

        wait(lambda: probe.get('nonzero') > RATE and probe.get('recorded_estimates') > RATE / 2,
             'torque across the link, and its estimates recorded', START_TIMEOUT)
        estimates = probe.get('estimates')
        pair.cut()
        cut = _now_ns()  # the link is down by now (`ip` may have taken a while to run)
        stale_from = cut + int((ESTIMATE_TIMEOUT + TOLERANCE) * NS_PER_S)
        wait(lambda: probe.get('last_zero') > stale_from + NS_PER_S // 2,
             'zero torque for half a second while the link is down')
        cut_estimates = probe.get('estimates')
        restored = _now_ns()  # before: estimates may flow as soon as the link is up
        pair.restore()
        wait(lambda: probe.get('last_nonzero') > restored and probe.get('estimates')
             > cut_estimates + RATE, 'estimates and torque after the restore', START_TIMEOUT)
        assert probe.get('non_finite') == 0
        assert cut_estimates - estimates < (0.5 + ESTIMATE_TIMEOUT + TOLERANCE) * RATE * 2
    finally:
        code = probe.stop() if probe is not None else None
        graph.close()
    assert code == 0
    report = check_commands(bag, timeout=ESTIMATE_TIMEOUT, tolerance=TOLERANCE)
    assert not report.problems(), '\n'.join(report.problems()[:20])
    long_gaps = [(s, e) for s, e in report.gaps if e - s > 0.5 * NS_PER_S]
    assert long_gaps, f'the cut left no estimate gap in the bag: {report.gaps}'
    assert any(s <= stale_from + TOLERANCE * NS_PER_S and e >= restored for s, e in long_gaps), (
        f'no gap covers the cut: cut at {cut}, stale from {stale_from}, restored at {restored}, '
        f'gaps {long_gaps}')
    assert math.isfinite(report.max_age_nonzero)


# -- a burst of samples: sim_joint catching up a late tick, or a stalled observer -------------
BURST = 20  # sim_joint catches up at most 20 ms of samples per tick: 20 at 1 kHz


@pytest.mark.parametrize(('rate', 'burst'), [(1000.0, BURST), (1000.0, 600), (2000.0, 1200)])
def test_observer_takes_a_burst_of_samples_without_loss(ros, rate, burst):
    """A late observer must queue a burst, not drop it: it delays samples, it does not lose them.

    sim_joint catches a late tick up with a burst of :data:`BURST` (found with depth 5,
    qos_profile_sensor_data: 5 of 20 taken; fixed in 65ccf88). A stalled observer (a busy
    machine) finds 0.6 s of samples queued: six times what its former 100-sample queue held
    (the 30 s soak lost 4.3 % of its samples with it beside two busy loops). The observer
    uses every one and publishes their estimates with exactly those stamps, in order.
    """
    from reliability_fixtures import Tap, joint_state, reliable, wait_until
    from sensor_msgs.msg import JointState

    from joint_observer.core.stream.messages import stamp_ns
    from joint_observer.nodes.observer import ObserverNode

    node = ros.start(ObserverNode, {'joints': ['burst_j'], 'rate': rate})
    probe = ros.probe('burst_probe')
    publisher = probe.create_publisher(JointState, 'joint_states', reliable())
    estimates = Tap(probe, JointState, 'joint_states_estimated')
    wait_until(lambda: publisher.get_subscription_count() and estimates.connected(),
               STEP_TIMEOUT, 'the observer to connect')
    period = round(NS_PER_S / rate)
    base = probe.get_clock().now().nanoseconds - NS_PER_S  # every stamp in the past
    publisher.publish(joint_state(['burst_j'], [0.0], base))
    wait_until(lambda: len(estimates) == 1, STEP_TIMEOUT, 'the first estimate')
    with ros.paused():  # the observer is busy (a late callback): the burst queues up
        for k in range(1, burst + 1):
            publisher.publish(joint_state(['burst_j'], [1e-3 * k], base + k * period))
    wait_until(lambda: len(estimates) >= burst + 1, STEP_TIMEOUT, 'the burst to be taken')

    assert node.pipeline.used == burst + 1
    assert sum(node.pipeline.drops.values()) == 0
    stamps = [stamp_ns(m.header.stamp) for _, m in estimates.messages]
    assert stamps == [base + k * period for k in range(burst + 1)]


# -- the bag check itself, on made-up bags ----------------------------------------------------
def _made_up_bag(path: Path, estimates: list[tuple[int, int]],
                 commands: list[tuple[int, float]]) -> Path:
    """A bag with estimates (send ms, stamp ms) and commands (send ms, effort), as log times."""
    import numpy as np

    from joint_observer.bags import BagWriter, msg_class

    header, time_ = msg_class('std_msgs/msg/Header'), msg_class('builtin_interfaces/msg/Time')
    state = msg_class('sensor_msgs/msg/JointState')
    array, layout = msg_class('std_msgs/msg/Float64MultiArray'), msg_class(
        'std_msgs/msg/MultiArrayLayout')
    base = 1_700_000_000 * NS_PER_S
    ms = 1_000_000
    with BagWriter(path) as bag:
        bag.add_topic('/joint_states_estimated', 'sensor_msgs/msg/JointState')
        bag.add_topic('/effort_commands', 'std_msgs/msg/Float64MultiArray')
        rows = [(r, 'e', s) for r, s in estimates] + [(r, 'c', u) for r, u in commands]
        for received, kind, value in sorted(rows, key=lambda row: row[0]):
            t = base + int(received * ms)
            if kind == 'e':
                stamp = base + int(value * ms)
                msg = state(header=header(stamp=time_(sec=stamp // NS_PER_S,
                                                      nanosec=stamp % NS_PER_S), frame_id=''),
                            name=['joint1'], position=np.array([0.0]),
                            velocity=np.array([0.0]), effort=np.array([0.0]))
                bag.write('/joint_states_estimated', t, msg)
            else:
                bag.write('/effort_commands', t, array(
                    layout=layout(dim=[], data_offset=0), data=np.array([value])))
    return path


def _steady(until_ms: int) -> tuple[list[tuple[int, int]], list[tuple[int, float]]]:
    """Estimates every 10 ms sent 2 ms after their stamp, a torque right after each."""
    return ([(t + 2, t) for t in range(0, until_ms, 10)],
            [(t + 3, 1.0) for t in range(0, until_ms, 10)])


def test_bag_check_passes_a_clean_run_with_a_gap_of_zeros(tmp_path):
    estimates, commands = _steady(500)
    commands += [(t, 0.0) for t in range(560, 900, 10)]  # the watchdog during a gap
    later_e, later_c = _steady(400)
    estimates += [(r + 900, s + 900) for r, s in later_e]
    commands += [(r + 900, u) for r, u in later_c]
    report = check_commands(_made_up_bag(tmp_path / 'bag', estimates, commands),
                            timeout=0.05, tolerance=0.05, settle=0.0)
    assert not report.problems()
    assert len(report.gaps) == 1
    assert report.max_age_nonzero < 0.01


def test_bag_check_judges_a_gap_the_bag_ends_in(tmp_path):
    """Estimates stop for good (the recorder never matched the restarted observer)."""
    estimates, commands = _steady(300)
    zeros = [(t, 0.0) for t in range(360, 900, 10)]  # the watchdog
    report = check_commands(_made_up_bag(tmp_path / 'ok', estimates, commands + zeros),
                            timeout=0.05, tolerance=0.05, settle=0.0)
    assert not report.problems()
    assert [(e - s) / 1e6 for s, e in report.gaps] == [pytest.approx(890 - 390)]
    silent = check_commands(_made_up_bag(tmp_path / 'silent', estimates, [*commands, (900, 0.0)]),
                            timeout=0.05, tolerance=0.05, watchdog_period=0.01, settle=0.0)
    assert len(silent.gaps) == 1
    assert silent.silent_gaps == []  # the one zero at 900 ms is in it
    loud = check_commands(_made_up_bag(tmp_path / 'loud', estimates, [*commands, (900, 1.0)]),
                          timeout=0.05, tolerance=0.05, settle=0.0)
    assert len(loud.stale_torque) == 1
    assert len(loud.silent_gaps) == 1  # and no zero torque at all in 510 ms


def test_bag_check_finds_torque_from_a_stale_estimate(tmp_path):
    estimates, commands = _steady(500)
    commands += [(700, 2.0)]  # 200 ms after the newest stamp (490 ms)
    report = check_commands(_made_up_bag(tmp_path / 'bag', estimates, commands),
                            timeout=0.05, tolerance=0.05, settle=0.0)
    assert len(report.stale_torque) == 1
    assert 'sent at' in report.stale_torque[0]
    assert '210.0 ms old' in report.stale_torque[0]


def test_bag_check_finds_a_gap_without_the_watchdog_and_non_finite_values(tmp_path):
    estimates, commands = _steady(300)
    estimates += [(1000, 998)]  # 700 ms of nothing at all: no zero torque came
    commands += [(1001, math.nan)]
    report = check_commands(_made_up_bag(tmp_path / 'bag', estimates, commands),
                            timeout=0.05, tolerance=0.05, settle=0.0)
    assert len(report.silent_gaps) == 1
    assert len(report.non_finite) == 1
