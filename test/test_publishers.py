"""Two publishers on a node's input: logged, on /diagnostics, zero torque from the controller.

The three nodes run in one process on a background executor (test/ros_fixtures.py), each
test in a namespace of its own. A second observer (a node of the same class, renamed) starts
publishing ``joint_states_estimated`` beside the first: the controller must answer with
zero torque (``multiple_estimators``) while both publish, and go back to the control law
once the second stops; with ``allow_multiple_estimators`` it does not stop. The one-process
loop (the hot path handed over, no subscription) must notice it too. Every wait is on a
condition with a timeout.
"""

from __future__ import annotations

from typing import Any

import pytest
from ros_fixtures import wait_for

pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from joint_observer.nodes.controller import STAMPED_COMMANDS, ControllerNode
from joint_observer.nodes.loop import hand_over
from joint_observer.nodes.observer import ObserverNode
from joint_observer.nodes.sim_joint import SimJointNode

pytestmark = pytest.mark.ros

RATE = 100.0
SIM = {'rate': RATE, 'encoder_noise': [0.001], 'process_noise': [0.0],
       'initial_position': [0.5]}
OBSERVER = {'rate': RATE, 'estimator': 'luenberger', 'observer_gain': [5.0, 6.0],
            'encoder_noise': [0.001]}
CONTROLLER = {'rate': RATE, 'estimate_timeout': 0.5}
TIMEOUT = 20.0
RELIABLE = QoSProfile(depth=1000)


class Commands:
    """The controller's stamped commands (frame_id = why), and /diagnostics, tapped."""

    def __init__(self, ros: Any) -> None:
        probe = ros.probe('publishers_probe')
        self.stamped: list[JointState] = []
        self.statuses: list[DiagnosticStatus] = []
        probe.create_subscription(JointState, STAMPED_COMMANDS, self.stamped.append, RELIABLE)
        probe.create_subscription(DiagnosticArray, '/diagnostics',
                                  lambda m: self.statuses.extend(m.status), RELIABLE)

    def wait_source(self, source: str, *, nonzero: bool | None = None, after: int = -1) -> int:
        """Wait for a command of ``source`` (nonzero torque or not) after index ``after``."""
        def found() -> int | None:
            for i in range(after + 1, len(self.stamped)):
                msg = self.stamped[i]
                if msg.header.frame_id == source and (
                        nonzero is None or any(msg.effort) == nonzero):
                    return i
            return None

        wait_for(lambda: found() is not None, TIMEOUT, f'a command of source {source!r}')
        index = found()
        assert index is not None
        return index

    def status(self, prefix: str) -> DiagnosticStatus | None:
        """The newest /diagnostics status whose name starts with ``prefix``."""
        return next((s for s in reversed(self.statuses) if s.name.startswith(prefix)), None)


def _second_observer(ros: Any) -> Any:
    return ros.start(ObserverNode, OBSERVER, args=('-r', '__node:=second_observer'))


def _graph(ros: Any, controller: dict[str, Any] | None = None) -> tuple[Any, ...]:
    sim = ros.start(SimJointNode, SIM)
    observer = ros.start(ObserverNode, OBSERVER)
    ctrl = ros.start(ControllerNode, {**CONTROLLER, **(controller or {})})
    return sim, observer, ctrl


def test_a_second_observer_gives_zero_torque_until_it_stops(ros) -> None:
    taps = Commands(ros)
    _, _, controller = _graph(ros)
    taps.wait_source('ok', nonzero=True)
    assert not controller.sources.multiple
    second = _second_observer(ros)
    before = taps.wait_source('multiple_estimators')
    assert all(v == 0.0 for v in taps.stamped[before].effort)
    topic = controller.sources.topic
    wait_for(lambda: (s := taps.status(f'controller: publishers of {topic}')) is not None
             and s.level == DiagnosticStatus.ERROR, TIMEOUT, 'the ERROR on /diagnostics')
    status = taps.status(f'controller: publishers of {topic}')
    assert status is not None
    values = {kv.key: kv.value for kv in status.values}
    assert values['publishers'] == '2'
    assert f'{ros.namespace}/observer' in values['nodes']
    assert f'{ros.namespace}/second_observer' in values['nodes']
    # while both publish, every command that answers an estimate is zero
    count = len(taps.stamped)
    wait_for(lambda: len(taps.stamped) >= count + 20, TIMEOUT, '20 more commands')
    during = taps.stamped[count:count + 20]
    assert all(m.header.frame_id == 'multiple_estimators' and not any(m.effort)
               for m in during), [(m.header.frame_id, list(m.effort)) for m in during]
    ros.stop(second)
    taps.wait_source('ok', nonzero=True, after=count + 20)
    wait_for(lambda: (s := taps.status(f'controller: publishers of {topic}')) is not None
             and s.level == DiagnosticStatus.OK, TIMEOUT, 'the OK on /diagnostics')


def test_allow_multiple_estimators_keeps_the_law_and_can_be_set_at_run_time(ros) -> None:
    taps = Commands(ros)
    _, _, controller = _graph(ros, {'allow_multiple_estimators': True})
    _second_observer(ros)
    wait_for(lambda: controller.sources.multiple, TIMEOUT, 'the controller to see two')
    count = len(taps.stamped)
    wait_for(lambda: len(taps.stamped) >= count + 20, TIMEOUT, '20 more commands')
    assert all(m.header.frame_id == 'ok' for m in taps.stamped[count:count + 20])
    result = controller.set_parameters([Parameter('allow_multiple_estimators', value=False)])
    assert result[0].successful, result[0].reason
    taps.wait_source('multiple_estimators', after=count + 20)


def test_the_observer_and_sim_joint_report_a_second_publisher(ros) -> None:
    taps = Commands(ros)
    sim, observer, _ = _graph(ros)
    probe = ros.probe('stray_publisher')
    stray_states = probe.create_publisher(JointState, 'joint_states', 10)
    stray_commands = probe.create_publisher(Float64MultiArray, 'effort_commands', 10)
    wait_for(lambda: observer.sources.multiple and sim.sources.multiple, TIMEOUT,
             'the observer and sim_joint to see two publishers')
    for node, topic in ((observer, observer.sources.topic), (sim, sim.sources.topic)):
        name = f'{node.get_name()}: publishers of {topic}'
        wait_for(lambda n=name: (s := taps.status(n)) is not None
                 and s.level == DiagnosticStatus.ERROR, TIMEOUT, f'{name} ERROR')
        status = taps.status(name)
        assert status is not None
        assert f'{ros.namespace}/stray_publisher' in status.message
    probe.destroy_publisher(stray_states)
    probe.destroy_publisher(stray_commands)
    wait_for(lambda: not observer.sources.multiple and not sim.sources.multiple, TIMEOUT,
             'one publisher each again')


def test_the_one_process_loop_notices_a_publisher_outside_it(ros) -> None:
    taps = Commands(ros)
    with ros.paused():
        nodes = _graph(ros)
        wired = hand_over(nodes)
    controller = nodes[2]
    assert f'{ros.namespace}/joint_states_estimated' in wired  # no subscription left
    taps.wait_source('ok', nonzero=True)
    second = _second_observer(ros)
    before = taps.wait_source('multiple_estimators')
    assert controller.sources.multiple
    ros.stop(second)
    taps.wait_source('ok', nonzero=True, after=before)
    assert not controller.sources.multiple
