"""Bad configurations, refused at start (node executables, ``joint-observer analyze``) and live.

At start, each node executable (the console script, as ``ros2 run`` would start it) is
given the bad value with ``--ros-args -p`` or ``--params-file``: it must exit with code 2
and write ONE line on stderr that names the parameter, the value and what is allowed, and
no traceback. ``joint-observer analyze FILE`` refuses the same values the same way.

At run time, every bad value that can be set is sent through the node's SetParameters
service: the call is refused with the parameter's name in the reason, the parameter reads
back unchanged, the node keeps its config object, and it goes on publishing the same kind
of output (the observer: estimates of the same joints, with or without covariance as
before; the controller: the torque of the same control law).
"""

from __future__ import annotations

import subprocess
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from reliability_fixtures import (
    NS_PER_S,
    Tap,
    all_finite,
    joint_state,
    node_executable,
    wait_until,
)

from joint_observer.cli import main as cli_main

TIMEOUT = 15.0  # s for anything to happen on a loaded machine
START_TIMEOUT = 120.0  # s for a refused node to exit: it imports rclpy and starts DDS first,
# ~1 s of CPU, but a loaded 2-core machine can take far longer
XFAIL_START_TIMEOUT = 20.0  # s: a known bug lets these start and run; do not wait 2 minutes


@dataclass(frozen=True)
class BadConfig:
    """A bad configuration of ``node``: as ROS arguments, or as a params file's YAML."""

    case: str
    node: str
    expect: tuple[str, ...]  # strings the one stderr line must contain
    args: tuple[str, ...] = ()  # -p NAME:=VALUE overrides
    yaml: str | None = None  # the params file (None: none)
    xfail: str | None = None  # a known bug: strict xfail with this reason
    params: dict[str, Any] = field(default_factory=dict)  # for the analyze CLI


def _p(name: str, value: str) -> tuple[str, str]:
    return ('-p', f'{name}:={value}')


OTHER_NODE_YAML = """\
controller:
  ros__parameters:
    estimate_timeout: 0.02
"""
BROKEN_YAML = """\
observer:
  ros__parameters:
    rate: [1000.0
    joints: [joint1]
"""
START_CASES = [
    BadConfig('negative_encoder_noise', 'observer', ("'encoder_noise'", '-0.01', 'expected'),
              _p('encoder_noise', '[-0.01]')),
    BadConfig('nan_process_noise', 'observer', ("'process_noise'", 'nan', 'expected'),
              yaml='observer:\n  ros__parameters:\n    process_noise: [.nan]\n'),
    BadConfig('infinite_sim_encoder_noise', 'sim_joint', ("'encoder_noise'", 'inf', 'expected'),
              yaml='sim_joint:\n  ros__parameters:\n    encoder_noise: [.inf]\n'),
    BadConfig('zero_rate', 'observer', ("'rate'", '0.0', 'expected', '[1, 100000]'),
              _p('rate', '0.0')),
    BadConfig('negative_rate', 'controller', ("'rate'", '-1000.0', 'expected'),
              _p('rate', '-1000.0')),
    BadConfig('integer_for_a_double', 'observer', ("'rate'", '1000', 'write 1000.0'),
              _p('rate', '1000')),
    BadConfig('observer_gain_of_the_wrong_shape', 'observer',
              ("'observer_gain'", '[5.0, 6.0, 7.0]', 'give 2 values'),
              _p('observer_gain', '[5.0,6.0,7.0]')),
    BadConfig('feedback_gain_of_the_wrong_shape', 'controller',
              ("'feedback_gain'", '[3.0]', 'give 2 values'), _p('feedback_gain', '[3.0]')),
    BadConfig('unstable_observer', 'observer', ("'observer_gain'", '[-5.0, 6.0]', 'unstable'),
              (*_p('estimator', 'luenberger'), *_p('observer_gain', '[-5.0,6.0]'))),
    BadConfig('unstable_observer_poles', 'observer', ("'observer_poles'", '[5.0, 6.0]', '< 0'),
              (*_p('estimator', 'luenberger'), *_p('observer_poles', '[5.0,6.0]'))),
    BadConfig('unobservable_model', 'observer', ("'output_matrix'", '[0.0, 1.0]', 'observable'),
              _p('output_matrix', '[0.0,1.0]')),
    BadConfig('unknown_parameter', 'observer', ("'observer_gian'", "did you mean 'observer_gain'"),
              _p('observer_gian', '[5.0,6.0]')),
    BadConfig('unknown_parameter_in_a_file', 'controller', ("'estimate_timout'", 'known:'),
              yaml='controller:\n  ros__parameters:\n    estimate_timout: 0.05\n'),
    BadConfig('joints_listed_twice', 'sim_joint', ("'joints'", "['j1', 'j1']", 'listed twice'),
              _p('joints', '[j1,j1]')),
    BadConfig('effort_min_above_effort_max', 'controller',
              ("'effort_min'", '[5.0]', 'effort_max'),
              (*_p('effort_min', '[5.0]'), *_p('effort_max', '[-5.0]'))),
    BadConfig('watchdog_timeout_shorter_than_the_period', 'controller',
              ("'estimate_timeout'", '0.0005', '0.001 s'), _p('estimate_timeout', '0.0005')),
    BadConfig('bad_fault_spec', 'sim_joint', ("'faults'", 'boom@1', 'KIND@T'),
              _p('faults', '[boom@1]')),
    BadConfig('observer_timeout_shorter_than_the_period', 'observer',
              ("'timeout'", '0.0005', 'expected'), _p('timeout', '0.0005')),
    BadConfig('unstable_zoh_observer_whose_check_overflows', 'observer',
              ("'observer_gain'", '[-1000000.0, 1.0]', 'unstable'),
              (*_p('estimator', 'luenberger'), *_p('discretization', 'zoh'),
               *_p('observer_gain', '[-1000000.0,1.0]')),),
    BadConfig('kalman_bank_without_members', 'observer',
              ("'bank_factors'", '[]', 'at least one member', 'expected'),
              yaml='observer:\n  ros__parameters:\n    estimator: kalman_bank\n'
                   '    bank_factors: []\n'),
    BadConfig('yaml_that_does_not_parse', 'observer', ('params.yaml', 'not valid YAML', 'line'),
              yaml=BROKEN_YAML),
    BadConfig('params_file_for_another_node', 'observer',
              ('params.yaml', "no section for node 'observer'", 'controller'),
              yaml=OTHER_NODE_YAML),
]
#: variations of the cases above: started only in the slow run (each start costs ~1 s of CPU)
SLOW_START_CASES = {'infinite_sim_encoder_noise', 'integer_for_a_double',
                    'feedback_gain_of_the_wrong_shape', 'unstable_observer_poles',
                    'unknown_parameter_in_a_file', 'bad_fault_spec'}


def _start(case: BadConfig, tmp_path: Path) -> tuple[int | None, str]:
    command = [*node_executable(case.node), '--ros-args', *case.args]
    if case.yaml is not None:
        folder = tmp_path / case.case
        folder.mkdir()
        (folder / 'params.yaml').write_text(case.yaml, encoding='utf-8')
        command += ['--params-file', str(folder / 'params.yaml')]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                               stdin=subprocess.DEVNULL, text=True)
    timeout = XFAIL_START_TIMEOUT if case.xfail else START_TIMEOUT
    try:
        _, stderr = process.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        process.kill()
        _, stderr = process.communicate()
        return None, f'(still running after {timeout:g} s) {stderr}'
    return process.returncode, stderr


@pytest.fixture(scope='module')
def started(request, tmp_path_factory):
    """Every start case of this run, started once, concurrently (each imports rclpy)."""
    wanted = {item.callspec.params['case'].case for item in request.session.items
              if item.originalname == 'test_node_refuses_a_bad_config_at_start_in_one_line'
              and not item.get_closest_marker('skip')}
    tmp_path = tmp_path_factory.mktemp('bad_configs')
    with ThreadPoolExecutor(max_workers=3) as pool:
        futures = {case.case: pool.submit(_start, case, tmp_path)
                   for case in START_CASES if case.case in wanted}
        return {name: future.result() for name, future in futures.items()}


def _marks(case: BadConfig) -> list[Any]:
    marks = [pytest.mark.xfail(strict=True, reason=case.xfail)] if case.xfail else []
    return marks + ([pytest.mark.slow] if case.case in SLOW_START_CASES else [])


@pytest.mark.ros
@pytest.mark.parametrize('case', [pytest.param(c, id=c.case, marks=_marks(c))
                                  for c in START_CASES])
def test_node_refuses_a_bad_config_at_start_in_one_line(started, case):
    code, stderr = started[case.case]
    lines = stderr.strip().splitlines()
    assert 'Traceback' not in stderr, stderr
    assert code == 2, f'exit code {code}; stderr:\n{stderr}'
    assert len(lines) == 1, f'expected one stderr line, found {len(lines)}:\n{stderr}'
    assert lines[0].startswith(f'{case.node}: error: ')
    for text in case.expect:
        assert text in lines[0], f'{text!r} not in {lines[0]!r}'


# -- the CLI ------------------------------------------------------------------------------------
GOOD_OBSERVER = {'joints': ['joint1'], 'rate': 1000.0}
GOOD_CONTROLLER = {'joints': ['joint1'], 'rate': 1000.0}


def _yaml_value(value: Any) -> str:
    if isinstance(value, list):
        return '[' + ', '.join(_yaml_value(v) for v in value) + ']'
    if isinstance(value, float):
        return {'nan': '.nan', 'inf': '.inf', '-inf': '-.inf'}.get(str(value), repr(value))
    return str(value).lower() if isinstance(value, bool) else str(value)


def _params_yaml(sections: dict[str, dict[str, Any]]) -> str:
    lines = []
    for node, params in sections.items():
        lines += [f'{node}:', '  ros__parameters:']
        lines += [f'    {k}: {_yaml_value(v)}' for k, v in params.items()]
    return '\n'.join(lines) + '\n'


NAN = float('nan')
ANALYZE_CASES = {  # name: (observer overrides, controller overrides or None, expected texts)
    'negative_encoder_noise': ({'encoder_noise': [-0.01]}, None, ("'encoder_noise'", '-0.01')),
    'nan_process_noise': ({'process_noise': [NAN]}, None, ("'process_noise'", 'nan')),
    'zero_rate': ({'rate': 0.0}, None, ("'rate'", '0.0', '[1, 100000]')),
    'negative_rate': ({'rate': -1000.0}, None, ("'rate'", '-1000.0')),
    'observer_gain_of_the_wrong_shape': ({'observer_gain': [5.0, 6.0, 7.0]}, None,
                                         ("'observer_gain'", 'give 2 values')),
    'unstable_observer': ({'estimator': 'luenberger', 'observer_gain': [-5.0, 6.0]}, None,
                          ("'observer_gain'", 'unstable')),
    'unobservable_model': ({'output_matrix': [0.0, 1.0]}, None, ("'output_matrix'", 'observable')),
    'unknown_parameter': ({'observer_gian': [5.0, 6.0]}, None,
                          ("'observer_gian'", 'did you mean')),
    'joints_listed_twice': ({'joints': ['j1', 'j1']}, None, ("'joints'", 'listed twice')),
    'effort_min_above_effort_max': ({}, {'effort_min': [5.0], 'effort_max': [-5.0]},
                                    ("'effort_min'", '[5.0]', 'effort_max')),
    'watchdog_timeout_shorter_than_the_period': ({}, {'estimate_timeout': 0.0005},
                                                 ("'estimate_timeout'", '0.0005')),
    'feedback_gain_of_the_wrong_shape': ({}, {'feedback_gain': [3.0]}, ("'feedback_gain'",)),
    'kalman_bank_without_members': ({'estimator': 'kalman_bank', 'bank_factors': []}, None,
                                    ("'bank_factors'", '[]', 'at least one member',
                                     'expected a list of numbers in [1e-12, 1e+12]')),
    'kalman_bank_member_of_zero_noise': ({'estimator': 'kalman_bank', 'bank_factors': [1.0, 0.0]},
                                         None, ("'bank_factors'", '0.0', '[1e-12, 1e+12]')),
    'kalman_bank_window_below_one': ({'estimator': 'kalman_bank', 'bank_window': 0.5}, None,
                                     ("'bank_window'", '0.5', '[1, 1e+06] (samples)')),
    'kalman_bank_negative_gap': ({'estimator': 'kalman_bank', 'bank_gap': -1.0}, None,
                                 ("'bank_gap'", '-1.0', '[0, 1e+06] (nats)')),
    'kalman_bank_with_an_outlier_gate': ({'estimator': 'kalman_bank', 'outlier_threshold': 5.0},
                                         None, ("'outlier_threshold'", '5.0', 'no outlier gate')),
}


@pytest.mark.parametrize('case', list(ANALYZE_CASES))
def test_analyze_refuses_a_bad_config_in_one_line(case, tmp_path, capsys):
    observer, controller, expect = ANALYZE_CASES[case]
    sections = {'observer': {**GOOD_OBSERVER, **observer}}
    if controller is not None:
        sections['controller'] = {**GOOD_CONTROLLER, **controller}
    path = tmp_path / 'params.yaml'
    path.write_text(_params_yaml(sections), encoding='utf-8')
    code = cli_main(['analyze', str(path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1, err
    assert err[0].startswith('joint-observer analyze: error: ')
    for text in expect:
        assert text in err[0], f'{text!r} not in {err[0]!r}'


def test_analyze_refuses_an_unstable_zoh_observer_whose_check_overflows(tmp_path, capsys):
    path = tmp_path / 'params.yaml'
    path.write_text(_params_yaml({'observer': {**GOOD_OBSERVER, 'estimator': 'luenberger',
                                               'discretization': 'zoh',
                                               'observer_gain': [-1e6, 1.0]}}), encoding='utf-8')
    code = cli_main(['analyze', str(path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1
    assert "'observer_gain'" in err[0]


@pytest.mark.parametrize(('case', 'text', 'expect'), [
    ('yaml_that_does_not_parse', BROKEN_YAML, ('not valid YAML', 'line')),
    ('params_file_for_another_node', OTHER_NODE_YAML, ("no section for node 'observer'",
                                                       'controller')),
    ('not_a_mapping', '- just\n- a list\n', ('expected a mapping',)),
    ('section_without_ros__parameters', 'observer:\n  rate: 1000.0\n', ('ros__parameters',)),
])
def test_analyze_refuses_a_bad_params_file_in_one_line(case, text, expect, tmp_path, capsys):
    path = tmp_path / f'{case}.yaml'
    path.write_text(text, encoding='utf-8')
    code = cli_main(['analyze', str(path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1, err
    assert str(path) in err[0]
    for text_part in expect:
        assert text_part in err[0], f'{text_part!r} not in {err[0]!r}'


def test_analyze_console_script_exits_2_without_a_traceback(tmp_path):
    path = tmp_path / 'params.yaml'
    path.write_text(_params_yaml({'observer': {**GOOD_OBSERVER, 'output_matrix': [0.0, 1.0]}}),
                    encoding='utf-8')
    result = subprocess.run([*node_executable('joint-observer'), 'analyze', str(path)],
                            capture_output=True, text=True, timeout=60, check=False)
    assert result.returncode == 2
    assert 'Traceback' not in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert "'output_matrix'" in result.stderr


# -- at run time: set_parameters through the service ----------------------------------------------
RUNTIME_OBSERVER = {'joints': ['rt_a', 'rt_b'], 'estimator': 'luenberger', 'rate': 1000.0,
                    'observer_gain': [5.0, 6.0], 'diagnostics_period': 0.05}
RUNTIME_CONTROLLER = {'joints': ['rt_a', 'rt_b'], 'rate': 1000.0, 'feedback_gain': [3.0, 2.0],
                      'estimate_timeout': 0.05}
OBSERVER_CHANGES = {
    'negative_encoder_noise': {'encoder_noise': [-0.01]},
    'nan_process_noise': {'process_noise': [NAN]},
    'zero_rate': {'rate': 0.0},
    'negative_rate': {'rate': -1000.0},
    'observer_gain_of_the_wrong_shape': {'observer_gain': [5.0, 6.0, 7.0]},
    'unstable_observer': {'observer_gain': [-5.0, 6.0]},
    'unstable_observer_poles': {'observer_poles': [5.0, 6.0]},
    'unobservable_model': {'output_matrix': [0.0, 1.0]},
    'unknown_parameter': {'observer_gian': [5.0, 6.0]},
    'joints_listed_twice': {'joints': ['rt_a', 'rt_a']},
    'kalman_with_zero_noise': {'estimator': 'kalman', 'encoder_noise': [0.0]},
    'wrong_type': {'rate': 'fast'},  # refused by rclpy, whose reason names no parameter
    'observer_timeout_shorter_than_the_period': {'timeout': 0.0005},
    'effort_bound_not_finite': {'max_effort': float('inf')},
}
RCLPY_REASON = {'wrong_type'}
CONTROLLER_CHANGES = {
    'effort_min_above_effort_max': {'effort_min': [20.0]},
    'watchdog_timeout_shorter_than_the_period': {'estimate_timeout': 0.0005},
    'feedback_gain_of_the_wrong_shape': {'feedback_gain': [3.0]},
    'nan_feedback_gain': {'feedback_gain': [NAN, 2.0]},
    'zero_rate': {'rate': 0.0},
    'unknown_parameter': {'feedback_gian': [3.0, 2.0]},
    'joints_listed_twice': {'joints': ['rt_a', 'rt_a']},
}


def _set_atomically(probe: Any, node: Any, values: dict[str, Any],
                    timeout: float = TIMEOUT) -> Any:
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    client = AsyncParameterClient(probe, node.get_fully_qualified_name())
    wait_until(client.services_are_ready, TIMEOUT, 'the parameter services')
    future = client.set_parameters_atomically([Parameter(k, value=v) for k, v in values.items()])
    wait_until(future.done, timeout, 'the set_parameters_atomically response')
    return future.result().result


def _read_back(node: Any, names: list[str]) -> dict[str, Any]:
    """The node's values of the declared ``names`` (arrays as lists)."""
    values = {}
    for name in names:
        value = node.get_parameter_or(name).value  # an unset array reads as None
        values[name] = list(value) if isinstance(value, (list, tuple)) else value
    return values


class Feeder:
    """A probe timer publishing good samples (or estimates) at 200 Hz, stamped now."""

    def __init__(self, probe: Any, topic: str, joints: list[str], *, velocity: bool) -> None:
        from sensor_msgs.msg import JointState

        self.publisher = probe.create_publisher(JointState, topic, 10)
        self.clock = probe.get_clock()
        self.joints = joints
        self.velocity = velocity
        self.k = 0
        probe.create_timer(0.005, self._tick)

    def _tick(self) -> None:
        self.k += 1
        position = [0.5 + 1e-4 * self.k, -0.3]
        self.publisher.publish(joint_state(self.joints, position, self.clock.now().nanoseconds,
                                           velocity=[0.1, 0.2] if self.velocity else ()))


def _declared(node: Any, names: list[str]) -> list[str]:
    return [n for n in names if node.has_parameter(n)]


def _refusal_problem(probe, node, change, baseline, *, named=True) -> str | None:
    """Why ``change`` was not properly refused (None: it was), see :func:`_check_refused`."""
    try:
        _check_refused(probe, node, change, baseline, named=named)
    except AssertionError as exc:
        return str(exc)
    return None


def _check_refused(probe, node, change, baseline, *, named=True):
    """Refused through the service, names the parameter (if declared), nothing changed."""
    before = node.config
    names = _declared(node, list(change))
    values_before = _read_back(node, names)
    result = _set_atomically(probe, node, change)
    assert not result.successful, f'{change} was accepted'
    if names and named:  # rclpy refuses an undeclared one with a reason naming nothing
        assert any(name in result.reason for name in names), result.reason
    assert node.config is before
    assert _read_back(node, names) == values_before
    baseline()


def _fed_node(ros: Any, probe_name: str, node_class: Any, params: dict[str, Any],
              fed_topic: str, *taps: tuple[Any, str]) -> tuple[Any, Any, list[Tap]]:
    """A probe tapping ``taps`` (type, topic), then the node under test, then a Feeder.

    The Feeder publishes on ``fed_topic`` for the node's joints: encoder positions to an
    observer, estimates (with velocity) to a controller. Taps come first, so that they
    miss nothing the node publishes.
    """
    probe = ros.probe(probe_name)
    tapped = [Tap(probe, msg_type, topic) for msg_type, topic in taps]
    node = ros.start(node_class, params)
    Feeder(probe, fed_topic, params['joints'], velocity=fed_topic == 'joint_states_estimated')
    return probe, node, tapped


@pytest.mark.ros
def test_observer_refuses_every_bad_change_at_run_time_and_keeps_estimating(ros):
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from joint_observer.nodes.observer import ObserverNode

    probe, node, (estimates, covariance) = _fed_node(
        ros, 'runtime_observer_probe', ObserverNode, RUNTIME_OBSERVER, 'joint_states',
        (JointState, 'joint_states_estimated'),
        (Float64MultiArray, 'joint_states_estimated/covariance'))

    def keeps_estimating():
        count = len(estimates)
        wait_until(lambda: len(estimates) >= count + 10, TIMEOUT, '10 more estimates')
        for _, msg in estimates.since(count):
            assert list(msg.name) == RUNTIME_OBSERVER['joints']
            assert all_finite([*msg.position, *msg.velocity])
        assert not covariance.messages, 'a luenberger observer publishes no covariance'

    keeps_estimating()
    failures = []
    for case, change in OBSERVER_CHANGES.items():
        problem = _refusal_problem(probe, node, change, keeps_estimating,
                                   named=case not in RCLPY_REASON)
        if problem:
            failures.append(f'{case}: {problem}')
    assert node.config.values['estimator'] == 'luenberger'
    assert not failures, '\n'.join(failures)


@pytest.mark.ros
def test_controller_refuses_every_bad_change_at_run_time_and_keeps_its_law(ros):
    from std_msgs.msg import Float64MultiArray

    from joint_observer.nodes.controller import ControllerNode

    probe, node, (commands,) = _fed_node(
        ros, 'runtime_controller_probe', ControllerNode, RUNTIME_CONTROLLER,
        'joint_states_estimated', (Float64MultiArray, 'effort_commands'))

    def keeps_its_law():
        count = len(commands)
        wait_until(lambda: sum(1 for _, m in commands.since(count) if any(m.data)) >= 10,
                   TIMEOUT, '10 more non-zero commands')
        for _, msg in commands.since(count):
            assert all_finite(msg.data)
            if any(msg.data):  # u = -K x with K = [3 2], x = [q ~0.5.., 0.1] and [-0.3, 0.2]
                assert msg.data[1] == pytest.approx(-(3.0 * -0.3 + 2.0 * 0.2))
                assert -10.0 <= msg.data[0] <= 0.0

    keeps_its_law()
    failures = []
    for case, change in CONTROLLER_CHANGES.items():
        problem = _refusal_problem(probe, node, change, keeps_its_law)
        if problem:
            failures.append(f'{case}: {problem}')
    assert not failures, '\n'.join(failures)
    assert node.stamp is not None
    assert abs(node.get_clock().now().nanoseconds - node.stamp) < NS_PER_S


@pytest.mark.ros
def test_observer_survives_a_change_whose_stability_check_overflows(ros):
    from sensor_msgs.msg import JointState

    from joint_observer.nodes.observer import ObserverNode

    probe, node, (estimates,) = _fed_node(
        ros, 'runtime_overflow_probe', ObserverNode, RUNTIME_OBSERVER, 'joint_states',
        (JointState, 'joint_states_estimated'))
    wait_until(lambda: len(estimates) > 10, TIMEOUT, 'estimates')
    result = _set_atomically(probe, node, {'observer_gain': [-1e6, 1.0]})
    assert not result.successful
    count = len(estimates)
    wait_until(lambda: len(estimates) > count + 10, TIMEOUT, 'estimates after the refusal')
