"""The three nodes in one process on a background executor: topics, parameters, watchdog.

Each test runs its nodes in a namespace of its own on the module's private rclpy context
(test/ros_fixtures.py) at 100 Hz, and waits only on conditions with timeouts.
"""

from __future__ import annotations

import ast
import bisect
import itertools
import math
import re
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from ros_fixtures import wait_for

pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import QoSProfile
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

from joint_observer.core.errors import ConfigError
from joint_observer.core.stream.messages import stamp_ns
from joint_observer.core.stream.pipeline import DROP_REASONS, RESET_REASONS
from joint_observer.live import launcher
from joint_observer.nodes.controller import ControllerNode
from joint_observer.nodes.observer import ObserverNode
from joint_observer.nodes.sim_joint import SimJointNode

pytestmark = pytest.mark.ros

REPO_ROOT = Path(__file__).resolve().parent.parent
RATE = 100.0  # Hz: light enough for three Python nodes and a probe in one busy process
PERIOD_NS = round(1e9 / RATE)
SIM = {'rate': RATE, 'encoder_noise': [0.001], 'process_noise': [0.0],
       'initial_position': [0.5]}
OBSERVER = {'rate': RATE, 'estimator': 'luenberger', 'observer_gain': [5.0, 6.0],
            'encoder_noise': [0.001], 'diagnostics_period': 0.2}
CONTROLLER = {'rate': RATE, 'estimate_timeout': 0.05}
RELIABLE = QoSProfile(depth=1000)  # the probe never loses a message
TIMEOUT = 15.0  # s for anything to happen: generous, a loaded machine is slow to start


def record(node, msg_type, topic):
    """Messages on ``topic`` with their arrival time: a list of (monotonic s, msg)."""
    got = []
    node.create_subscription(msg_type, topic, lambda m: got.append((time.monotonic(), m)),
                             RELIABLE)
    return got


def set_parameters(probe, node, **values):
    """Set parameters of ``node`` through its ROS service; return the SetParametersResult."""
    client = AsyncParameterClient(probe, node.get_fully_qualified_name())
    wait_for(client.services_are_ready, TIMEOUT, 'the parameter services')
    future = client.set_parameters([Parameter(k, value=v) for k, v in values.items()])
    wait_for(future.done, TIMEOUT, 'the set_parameters response')
    return future.result().results[0]


def closed_loop(ros, sim=None, observer=None, controller=None):
    """sim_joint -> observer -> controller -> sim_joint, each with its extra parameters."""
    return (ros.start(SimJointNode, {**SIM, **(sim or {})}),
            ros.start(ObserverNode, {**OBSERVER, **(observer or {})}),
            ros.start(ControllerNode, {**CONTROLLER, **(controller or {})}))


def test_estimates_flow_at_the_encoder_rate_with_the_measurement_stamps(ros):
    probe = ros.probe()
    measured = record(probe, JointState, 'joint_states')
    estimated = record(probe, JointState, 'joint_states_estimated')
    efforts = record(probe, Float64MultiArray, 'effort_commands')
    sim, _, _ = closed_loop(ros)

    def full_second():
        """Whether some 1 s of estimate stamps holds >= 95 % of the samples of 1 s."""
        stamps = [stamp_ns(m.header.stamp) for _, m in list(estimated)]
        return any(bisect.bisect_left(stamps, s + 1e9) - i >= 0.95 * RATE
                   for i, s in enumerate(stamps))
    wait_for(full_second, TIMEOUT, f'1 s of stamps with {0.95 * RATE:g} estimates')

    stamps = [stamp_ns(m.header.stamp) for _, m in measured]
    steps = [b - a for a, b in itertools.pairwise(stamps)]
    # one period, or whole periods where the simulator fell behind and skipped samples
    assert {dt % PERIOD_NS for dt in steps} == {0}, 'dt in the stamps'
    assert PERIOD_NS in steps
    missed = sum(dt // PERIOD_NS - 1 for dt in steps)
    assert missed <= sim.skipped, (missed, sim.skipped)
    estimate_stamps = [stamp_ns(m.header.stamp) for _, m in estimated]
    echoed = {s for s in estimate_stamps if s <= stamps[-1]}  # the probe may lag a little
    assert echoed <= set(stamps), 'estimates carry the measurement stamps'
    assert estimate_stamps == sorted(estimate_stamps)
    assert all(m.name == ['joint1'] and len(m.velocity) == 1 for _, m in estimated)
    u = [m.data[0] for _, m in efforts]
    assert all(math.isfinite(x) for x in u)
    assert min(u) < -0.5, 'the controller pushes the joint from 0.5 rad towards 0'


def test_multi_joint_observer_matches_joints_by_name_in_its_own_order(ros):
    probe = ros.probe()
    estimated = record(probe, JointState, 'joint_states_estimated')
    efforts = record(probe, Float64MultiArray, 'efforts_open')
    ros.start(SimJointNode, {**SIM, 'joints': ['a', 'b', 'c'],
                             'initial_position': [0.1, 0.2, 0.3]})
    ros.start(ObserverNode, {**OBSERVER, 'joints': ['c', 'a', 'b']})
    ros.start(ControllerNode, {**CONTROLLER, 'joints': ['a', 'b', 'c'],
                               'feedback_gain': [3.0, 0.0]},
              args=('-r', 'effort_commands:=efforts_open'))  # open loop: the joints stay put
    wait_for(lambda: len(estimated) > 20 and len(efforts) > 20, TIMEOUT, 'estimates, efforts')

    last = estimated[-1][1]
    assert last.name == ['c', 'a', 'b']
    assert last.position.tolist() == pytest.approx([0.3, 0.1, 0.2], abs=0.01)
    # the newest torque from an estimate (a stall of this process can leave a watchdog zero last)
    torque = next((m.data.tolist() for _, m in reversed(efforts) if any(m.data)), None)
    assert torque is not None, 'no torque from an estimate at all'
    assert torque == pytest.approx([-0.3, -0.6, -0.9], abs=0.03)


def test_unstable_observer_gain_is_refused_and_nothing_changes(ros):
    probe = ros.probe()
    _, observer, _ = closed_loop(ros)
    before = observer.config

    result = set_parameters(probe, observer, observer_gain=[-5.0, 6.0])

    assert not result.successful
    assert "parameter 'observer_gain'" in result.reason
    assert 'unstable' in result.reason
    assert list(observer.get_parameter('observer_gain').value) == [5.0, 6.0]
    assert observer.config is before
    assert observer.pipeline.config is before


def test_read_only_and_out_of_range_changes_are_refused(ros):
    probe = ros.probe()
    sim = ros.start(SimJointNode, SIM)

    assert not set_parameters(probe, sim, joints=['x']).successful
    result = set_parameters(probe, sim, rate=-1.0)
    assert not result.successful
    assert 'rate' in result.reason
    assert sim.config.values['rate'] == RATE


def test_estimator_switch_takes_effect_and_publishes_the_covariance(ros):
    probe = ros.probe()
    covariance = record(probe, Float64MultiArray, 'joint_states_estimated/covariance')
    estimated = record(probe, JointState, 'joint_states_estimated')
    _, observer, _ = closed_loop(ros)
    wait_for(lambda: len(estimated) > 20, TIMEOUT, 'estimates')
    assert not covariance, 'luenberger has no covariance'

    assert set_parameters(probe, observer, estimator='kalman').successful

    assert observer.pipeline.estimator.name == 'kalman'
    assert observer.get_parameter('estimator').value == 'kalman'
    wait_for(lambda: len(covariance) > 5, TIMEOUT, 'covariance messages')
    msg = covariance[-1][1]
    assert [d.label for d in msg.layout.dim] == ['joints', 'P_qq,P_qv,P_vv,innovation']
    P_qq, _, P_vv, _ = msg.data
    assert 0.0 < P_qq < 1e-4
    assert P_vv > 0.0


def test_controller_gain_change_takes_effect(ros):
    probe = ros.probe()
    efforts = record(probe, Float64MultiArray, 'efforts_open')
    ros.start(SimJointNode, SIM)
    ros.start(ObserverNode, OBSERVER)
    controller = ros.start(ControllerNode, {**CONTROLLER, 'feedback_gain': [3.0, 0.0]},
                           args=('-r', 'effort_commands:=efforts_open'))
    wait_for(lambda: efforts and efforts[-1][1].data[0] == pytest.approx(-1.5, abs=0.05),
             TIMEOUT, 'u = -3 q at q = 0.5')

    assert set_parameters(probe, controller, feedback_gain=[1.0, 0.0]).successful

    wait_for(lambda: efforts[-1][1].data[0] == pytest.approx(-0.5, abs=0.05), TIMEOUT,
             'u = -1 q at q = 0.5')


def test_watchdog_sends_zero_torque_without_estimates_and_resumes_with_them(ros):
    probe = ros.probe()
    efforts = record(probe, Float64MultiArray, 'effort_commands')
    _, observer, controller = closed_loop(ros)
    wait_for(lambda: efforts and efforts[-1][1].data[0] != 0.0, TIMEOUT, 'feedback torque')

    ros.stop(observer)
    stopped = len(efforts)
    wait_for(lambda: controller.status == 'stale', TIMEOUT, 'the watchdog')
    wait_for(lambda: len(efforts) > stopped + 3
             and all(m.data.tolist() == [0.0] for _, m in efforts[-3:]), TIMEOUT,
             'zero torque, repeated by the watchdog')

    ros.start(ObserverNode, OBSERVER)
    wait_for(lambda: controller.status == 'ok' and efforts[-1][1].data[0] != 0.0, TIMEOUT,
             'feedback torque again')


def test_sim_holds_the_command_then_zero_after_the_timeout_and_drops_bad_ones(ros):
    probe = ros.probe()
    measured = record(probe, JointState, 'joint_states')
    commands = probe.create_publisher(Float64MultiArray, 'effort_commands', 10)
    # a timeout long enough that this busy process cannot let the command go stale unapplied
    sim = ros.start(SimJointNode, {**SIM, 'command_timeout': 0.5})
    wait_for(lambda: len(measured) > 5, TIMEOUT, 'joint states')
    assert measured[-1][1].effort.tolist() == [0.0]

    def first(effort: float, since: int) -> int | None:
        return next((i for i in range(since, len(measured))
                     if measured[i][1].effort.tolist() == [effort]), None)

    before = len(measured)
    commands.publish(Float64MultiArray(data=[1.0, 2.0]))  # wrong length
    commands.publish(Float64MultiArray(data=[math.nan]))
    commands.publish(Float64MultiArray(data=[1.0]))
    wait_for(lambda: first(1.0, before) is not None, TIMEOUT, 'the command applied')
    applied = first(1.0, before)
    wait_for(lambda: first(0.0, applied) is not None, TIMEOUT, 'zero after 0.5 s')
    stamps = [stamp_ns(measured[i][1].header.stamp) * 1e-9
              for i in (applied, first(0.0, applied))]
    held = stamps[1] - stamps[0]  # sample times: the sim's clock, not this process's delays
    assert 0.4 < held < 1.0, f'the command was held {held:.3f} s; its timeout is 0.5 s'
    assert sim.rejected == {'length': 1, 'non_finite': 1}


def test_sim_faults_reach_the_observer_as_drops_and_resets(ros):
    # observer first, faults a second in: its subscription matches long before they come
    observer = ros.start(ObserverNode, OBSERVER)
    ros.start(SimJointNode, {**SIM, 'faults': ['nan@1.0', 'dropout@1.2+0.2']})

    wait_for(lambda: observer.pipeline.resets['gap'] == 1 and observer.pipeline.used > 50,
             TIMEOUT, 'a reset after the 0.2 s drop-out, then estimates again')
    assert observer.pipeline.drops['non_finite'] == 1


def test_diagnostics_report_ok_warn_on_drops_and_error_without_input(ros):
    probe = ros.probe()
    diagnostics = record(probe, DiagnosticArray, '/diagnostics')
    bad = probe.create_publisher(JointState, 'joint_states', 10)
    sim = ros.start(SimJointNode, SIM)
    ros.start(ObserverNode, OBSERVER)

    def latest(level):
        statuses = [s for _, m in diagnostics for s in m.status
                    if s.name == 'observer: estimator' and s.hardware_id == 'joint1']
        return next((s for s in reversed(statuses) if s.level == level), None)

    def values(level):
        return {kv.key: kv.value for kv in latest(level).values}

    wait_for(lambda: latest(DiagnosticStatus.OK)
             and float(values(DiagnosticStatus.OK)['input rate (Hz)']) > 0.7 * RATE,
             TIMEOUT, 'an OK status at the encoder rate')
    ok = values(DiagnosticStatus.OK)
    expected = {'estimator', 'input rate (Hz)', 'used', 'dropped',
                'innovation mean joint1 (rad)', 'innovation rms joint1 (rad)',
                'time since last sample (s)'}
    expected |= {f'dropped {r}' for r in DROP_REASONS} | {f'resets {r}' for r in RESET_REASONS}
    assert expected <= set(ok)
    assert float(ok['input rate (Hz)']) < 1.5 * RATE  # a late 1 s window can catch up a stall
    assert float(ok['time since last sample (s)']) < 0.1
    assert int(ok['used']) > 0

    nan = JointState(name=['joint1'], position=[math.nan])
    nan.header.stamp = probe.get_clock().now().to_msg()
    bad.publish(nan)
    wait_for(lambda: latest(DiagnosticStatus.WARN), TIMEOUT, 'a WARN status')
    assert values(DiagnosticStatus.WARN)['dropped non_finite'] == '1'

    ros.stop(sim)
    wait_for(lambda: latest(DiagnosticStatus.ERROR), TIMEOUT, 'an ERROR status')


def test_reset_service_restarts_the_estimate(ros):
    probe = ros.probe()
    estimated = record(probe, JointState, 'joint_states_estimated')
    _, observer, _ = closed_loop(ros)
    wait_for(lambda: len(estimated) > 10, TIMEOUT, 'estimates')
    client = probe.create_client(Trigger, 'observer/reset')
    wait_for(client.service_is_ready, TIMEOUT, 'the reset service')

    future = client.call_async(Trigger.Request())
    wait_for(future.done, TIMEOUT, 'the reset response')

    assert future.result().success
    assert observer.pipeline.resets['request'] == 1
    after = len(estimated)
    wait_for(lambda: len(estimated) > after + 10, TIMEOUT, 'estimates after the reset')


@pytest.mark.parametrize(('params', 'message'), [
    ({'rate': -1.0}, (r"parameter 'rate': -1.0 is not allowed \(out of range\); expected a "
                      r'number in \[1, 100000\] \(Hz\)')),
    ({'rate': 100}, r"parameter 'rate': 100 is not allowed .*write 100.0"),
    ({'rait': 100.0}, r"unknown parameter 'rait'; did you mean 'rate'\?"),
    ({'joints': ['a', 'a']}, r"parameter 'joints'.*listed twice: a"),
])
def test_bad_parameter_at_start_is_refused_naming_it(ros, params, message):
    with pytest.raises(ConfigError, match=message):
        ros.start(SimJointNode, params)


@pytest.mark.parametrize(('section', 'node', 'applies'), [
    ('observer', '/observer', True),
    ('/observer', '/observer', True),
    ('observer', '/ns/observer', False),  # rcl: a plain name is the root namespace's
    ('/**/observer', '/ns/deeper/observer', True),
    ('/**/observer', '/observer', True),
    ('/**', '/ns/observer', True),
    ('/*/observer', '/ns/observer', True),
    ('/*/observer', '/a/b/observer', False),
    ('/**/controller', '/ns/observer', False),
])
def test_params_file_sections_apply_as_rcl_matches_them(section, node, applies):
    from joint_observer.nodes.parameters import applies as section_applies

    assert section_applies(section, node) is applies


def test_launch_file_names_executables_and_files_that_exist():
    source = (REPO_ROOT / 'launch' / 'demo.launch.py').read_text(encoding='utf-8')
    tree = ast.parse(source)
    compile(tree, 'demo.launch.py', 'exec')
    assert any(isinstance(n, ast.FunctionDef) and n.name == 'generate_launch_description'
               for n in tree.body)
    setup = (REPO_ROOT / 'setup.py').read_text(encoding='utf-8')
    scripts = set(re.findall(r"'(\w+) = joint_observer\.nodes\.\w+:main'", setup))
    names = {n.value for n in ast.walk(tree) if isinstance(n, ast.Constant)
             and isinstance(n.value, str)}
    imported = {a.name for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)
                and n.module == 'joint_observer.live.launcher' for a in n.names}
    assert {'NODES', 'write_lockstep_params'} <= imported  # the demo's nodes and lockstep
    executables = {*launcher.NODES, *({'loop'} & names)}
    assert executables == {'sim_joint', 'observer', 'controller', 'loop'}
    assert executables <= scripts, 'every executable is a console script in setup.py'
    yaml_files = {n for n in names if n.endswith('.yaml')} - {'params.yaml'}  # lockstep's own
    assert yaml_files == {'default.yaml'}
    for name in yaml_files:
        assert (REPO_ROOT / 'config' / name).is_file(), f'config/{name} (share/.../config)'
    assert "glob('config/*.yaml')" in setup, 'config/*.yaml installed under share/'
    assert "glob('launch/*.launch.py')" in setup, 'launch/ installed under share/'


class _Clock:
    """A node clock the test sets: ``now().nanoseconds``."""

    def __init__(self, ns: int) -> None:
        self.ns = ns

    def now(self) -> Any:
        return SimpleNamespace(nanoseconds=self.ns)


def test_a_simulator_far_behind_its_clock_skips_the_samples_rather_than_sending_them_late(
        ros_context):
    """Up to MAX_LAG of samples are caught up; further behind, the joint steps through them."""
    from joint_observer.cdr import decode_joint_state
    from joint_observer.core.config import make_simulator, parse_sim_joint
    from joint_observer.nodes.sim_joint import MAX_LAG

    MS = 1_000_000  # the period at 1 kHz, ns
    overrides = [Parameter(k, value=v) for k, v in {**SIM, 'rate': 1000.0}.items()]
    node = SimJointNode(context=ros_context, parameter_overrides=overrides,
                        namespace='/skip_test')  # never spun: the test calls its timer
    try:
        clock, sent = _Clock(5 * 10**9), []
        node.get_clock = lambda: clock
        node.states = SimpleNamespace(publish=sent.append)
        node.truth = SimpleNamespace(publish=lambda _data: None, get_subscription_count=lambda: 0)

        def stamps() -> list[int]:
            return [stamp_ns(decode_joint_state(d).header.stamp) for d in sent]

        node._on_timer()  # sample 0 at the clock
        clock.ns += round(0.5 * MAX_LAG * 1e9)  # 10 ms late: caught up, every stamp sent
        node._on_timer()
        assert np.diff(stamps()).tolist() == [MS] * 10
        assert node.skipped == 0
        clock.ns += 100 * MS  # 100 samples late: only the newest is sent
        node._on_timer()
        assert stamps()[-1] - stamps()[-2] == 100 * MS
        assert stamps()[-1] == clock.ns
        assert node.skipped == 99
        # the joint moved through the skipped samples: the state of 111 steps of the plant
        reference = make_simulator(parse_sim_joint({**SIM, 'rate': 1000.0}))
        for _ in range(110):
            reference.step(np.zeros(1))
        np.testing.assert_array_equal(node.sim.x, reference.x)
    finally:
        node.destroy_node()


@pytest.mark.parametrize('feedforward', [False, True])
@pytest.mark.parametrize(('reference', 'extra'), [
    ('constant', {'reference_offset': [0.2]}),
    ('step', {'reference_offset': [0.1], 'reference_amplitude': [0.3],
              'reference_step_time': 0.02}),
    ('sine', {'reference_amplitude': [0.004], 'reference_frequency': 3.0}),
])
def test_the_controller_sends_bit_for_bit_what_the_law_and_reference_compute(
        ros_context, reference, extra, feedforward):
    """Fed estimates on a fixed clock, the node's torques and x_ref are the core's, exactly."""
    from joint_observer.cdr import decode_float64_multi_array, decode_joint_state
    from joint_observer.core.config import make_feedback, make_reference, parse_controller

    values = {**CONTROLLER, 'rate': 1000.0, 'reference': reference, 'feedforward': feedforward,
              'effort_min': [-2.0], 'effort_max': [2.0], **extra}  # limits reached, too
    node = ControllerNode(context=ros_context, namespace='/law_test',
                          parameter_overrides=[Parameter(k, value=v) for k, v in values.items()])
    try:
        start = 7 * 10**9
        clock, efforts, stamped = _Clock(start), [], []
        node._clock = clock
        node.efforts = SimpleNamespace(publish=efforts.append)
        node.stamped = SimpleNamespace(publish=stamped.append, get_subscription_count=lambda: 1)
        config = parse_controller(values)
        law, ref = make_feedback(config), make_reference(config)
        rng = np.random.default_rng(3)
        clock.ns = start - 5 * 10**8  # a watchdog tick before any estimate: zero torque,
        node._on_watchdog()  # and the reference's clock does not start with it
        assert decode_joint_state(stamped.pop()).header.frame_id == 'no_estimate'
        assert not decode_float64_multi_array(efforts.pop()).any()
        expected_u, expected_ref = [], []
        for k in range(60):
            clock.ns = start + k * 10**6
            x_hat = rng.normal(0.0, 0.4, (1, 2))
            node.take(clock.ns, x_hat)
            t = (clock.ns - start) / 1e9  # the reference's time: from the first estimate
            if feedforward:
                x_ref, u_ff = ref.at(t, config.damping, config.gain)
                command = law.compute(clock.ns, clock.ns, x_hat, x_ref, u_ff)
            else:
                x_ref, _ = ref.at(t)
                command = law.compute(clock.ns, clock.ns, x_hat, x_ref)
            expected_u.append(command.effort.tobytes())
            expected_ref.append(x_ref.tobytes())
        assert [decode_float64_multi_array(d).tobytes() for d in efforts] == expected_u
        views = [decode_joint_state(d) for d in stamped]
        got_ref = [np.stack([v.position, v.velocity], axis=1).tobytes() for v in views]
        assert got_ref == expected_ref
        assert [v.header.frame_id for v in views] == ['ok'] * 60
        assert [stamp_ns(v.header.stamp) for v in views] == [start + k * 10**6 for k in range(60)]
        torques = np.frombuffer(b''.join(expected_u))
        assert len(set(expected_u)) > 20  # the torques vary: the comparison means something
        assert np.any(np.abs(torques) == 2.0)  # and the limits were reached
    finally:
        node.destroy_node()


def test_a_simulator_waits_at_rest_for_its_start_subscribers(ros_context):
    """start_subscribers: no sample, and no clock origin, until joint_states_true is read."""
    overrides = [Parameter(k, value=v)
                 for k, v in {**SIM, 'rate': 1000.0, 'start_subscribers': 1}.items()]
    node = SimJointNode(context=ros_context, parameter_overrides=overrides,
                        namespace='/start_test')  # never spun: the test calls its timer
    try:
        clock, sent, readers = _Clock(5 * 10**9), [], [0]
        node.get_clock = lambda: clock
        node.states = SimpleNamespace(publish=sent.append)
        node.truth = SimpleNamespace(publish=lambda _data: None,
                                     get_subscription_count=lambda: readers[0])
        x0 = node.sim.x.copy()
        for _ in range(3):
            clock.ns += 10**7
            node._on_timer()
        assert sent == []
        assert node.t0 is None
        np.testing.assert_array_equal(node.sim.x, x0)  # the joint waited
        readers[0] = 1
        node._on_timer()
        assert len(sent) == 1
        assert node.t0 == clock.ns  # the stamps start when the recorder does
    finally:
        node.destroy_node()
