"""One params file for the robot: ``tune -o`` is taken as it is by the observer and the filler.

``joint-observer tune`` on the arm bag writes a section for each node, the topic and the
bag in a comment; both console scripts (``observer``, ``velocity_filler``) start on it in
a namespace, with their input remapped, log their topics as resolved, and publish from
the arm's samples sent here.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from ros_fixtures import wait_for

from joint_observer.bags import read_messages_tolerant
from joint_observer.cli import main
from joint_observer.core.config import ANY_JOINT, load
from joint_observer.offline.streams import read_joint_stream
from joint_observer.offline.tuning import model_free_config

REPO = Path(__file__).resolve().parents[1]
ARM = REPO / 'bags' / 'arm_6dof_500hz'
START_TIMEOUT = 90.0  # s: two interpreters importing rclpy, numpy and scipy on a busy machine
NODES = {'observer': 'joint_states_estimated', 'velocity_filler': 'joint_states_filled'}


def _console(name: str, params: Path, ns: str, *remaps: str) -> subprocess.Popen[str]:
    """The console script ``name`` (python -m where it is not installed) on ``params``."""
    env = dict(os.environ, PYTHONUNBUFFERED='1')
    env['PYTHONPATH'] = os.pathsep.join([str(REPO), env.get('PYTHONPATH', '')])
    script = Path(sys.executable).with_name(name)
    cmd = [str(script)] if script.exists() else [sys.executable, '-m',
                                                 f'joint_observer.nodes.{name}']
    return subprocess.Popen([*cmd, '--ros-args', '--params-file', str(params),
                             '-r', f'__ns:={ns}', *(a for r in remaps for a in ('-r', r))],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)


def test_tune_writes_one_file_both_nodes_take_and_publish_from(tmp_path, capsys):
    params = tmp_path / 'robot.yaml'
    assert main(['tune', str(ARM), '-o', str(params)]) == 0
    assert f'observer parameters written to {params}' in capsys.readouterr().out
    text = params.read_text(encoding='utf-8')
    comments = [line for line in text.splitlines() if line.startswith('#')]
    assert any('/joint_states' in c and str(ARM) in c for c in comments), comments
    raw: Any = yaml.safe_load(text)
    assert list(raw) == ['/**/observer', '/**/velocity_filler']
    observer, filler = load(params, 'observer'), load(params, 'velocity_filler')
    assert filler.joints == (*observer.joints, ANY_JOINT)
    assert filler.rate == observer.rate
    # the observer runs the likeliest model, white_jerk here; each joint's filter in the
    # filler (white acceleration) has the noise identified for white acceleration
    assert observer.model.name == 'white_jerk'
    theirs, _ = model_free_config(read_joint_stream(ARM), 'white_acceleration')
    assert theirs.joints == observer.joints
    for k, joint in enumerate(observer.joints):
        mine = filler.observer((joint,))
        assert mine.encoder_noise[0] == theirs.encoder_noise[k]
        assert mine.process_noise[0] == theirs.process_noise[k]


@pytest.mark.ros
def test_both_console_scripts_start_on_the_tuned_file_and_publish(tmp_path, ros):
    from sensor_msgs.msg import JointState

    params = tmp_path / 'robot.yaml'
    assert main(['tune', str(ARM), '-o', str(params)]) == 0
    ns = ros.namespace
    probe = ros.probe()
    samples = probe.create_publisher(JointState, f'{ns}/robot/joint_states', 100)
    got: dict[str, list[Any]] = {name: [] for name in NODES}
    for name, topic in NODES.items():
        probe.create_subscription(JointState, f'{ns}/{topic}', got[name].append, 100)
    procs = {name: _console(name, params, ns, 'joint_states:=robot/joint_states')
             for name in NODES}
    sent = [m.raw for m in read_messages_tolerant(ARM, ['/joint_states'])[0]]  # CDR as recorded
    try:
        def fed() -> bool:
            for name, proc in procs.items():
                assert proc.poll() is None, f'{name} exited:\n{proc.communicate()[0]}'
            if samples.get_subscription_count() < len(procs):  # not matched: nothing lost
                return False
            for raw in sent[:10]:
                samples.publish(raw)  # serialized: published as it is
            del sent[:10]
            return all(len(v) > 20 for v in got.values())

        wait_for(fed, START_TIMEOUT, 'estimates of the tuned observer and filled states')
    finally:
        for proc in procs.values():
            proc.terminate()
        logs = {name: proc.communicate(timeout=30)[0] for name, proc in procs.items()}
    tuned = load(params, 'observer')
    assert tuple(got['observer'][-1].name) == tuned.joints
    filled = got['velocity_filler'][-1]
    assert set(filled.name) == set(tuned.joints)
    assert np.isfinite(filled.velocity).all()
    # each logs its topics once at start, as resolved: the namespace and the remap applied
    for name, topic in NODES.items():
        lines = [line for line in logs[name].splitlines() if 'topics: in ' in line]
        assert len(lines) == 1, logs[name]
        assert f'in {ns}/robot/joint_states (sensor_msgs/msg/JointState)' in lines[0]
        assert f'out {ns}/{topic} (sensor_msgs/msg/JointState)' in lines[0]
        assert '/diagnostics (diagnostic_msgs/msg/DiagnosticArray)' in lines[0]


@pytest.mark.parametrize('model', ['white_acceleration', 'white_jerk'])
@pytest.mark.parametrize('by_index', [False, True], ids=['by_name', 'by_index'])
def test_the_filler_section_is_valid_for_every_stream_and_model(by_index, model):
    from joint_observer.core.config import parse_velocity_filler
    from joint_observer.offline.tune_report import filler_parameters

    joints = ['index_0', 'index_1'] if by_index else ['b', 'a']
    observer = {'joints': joints, 'joints_by_index': by_index, 'model': model,
                'estimator': 'kalman', 'input_source': 'none', 'rate': 25.0, 'timeout': 0.4,
                'encoder_noise': [1e-3, 3e-3], 'counts_per_revolution': [4096, 4096],
                'process_noise': [0.5, 2.0], 'max_position': 100.0}
    section, notes = filler_parameters(observer)
    filler = parse_velocity_filler(section)
    if by_index:  # one value for every joint: the filler estimates unnamed joints alike
        assert filler.joints == (ANY_JOINT,)
        assert list(filler.values['encoder_noise']) == [2e-3]
        assert list(filler.values['counts_per_revolution']) == [4096]
    else:
        assert filler.joints == ('b', 'a', ANY_JOINT)
        assert list(filler.values['encoder_noise'])[:2] == [1e-3, 3e-3]
    assert ('process_noise' in section) == (model == 'white_acceleration')
    assert any('white_jerk' in n for n in notes) == (model == 'white_jerk')


@pytest.mark.parametrize(('rate', 'written'), [
    (9.999999999999858, 10.0), (29.999538607096223, 30.0), (49.93326668573785, 50.0),
    (1000.0, 1000.0), (12.5, 12.5), (3.6114674144734815, 3.61), (333.3333333, 333.0),
    (1.0004, 1.0), (0.5004, 0.5)])
def test_a_tuned_rate_is_written_as_a_user_writes_it(rate, written):
    from joint_observer.offline.tuning import nominal_rate

    assert nominal_rate(rate) == written
    assert repr(nominal_rate(rate)) == repr(written)  # no 29.999538607096223 in the file


def test_the_params_file_of_a_jittered_bag_has_its_nominal_rate():
    # diff_drive_30hz's steps are jittered (27 to 40 ms): their median is 33.333846 ms
    from joint_observer.offline.tune_report import params_yaml
    from joint_observer.offline.tuning import observer_parameters, tune_stream

    stream = read_joint_stream(REPO / 'bags' / 'diff_drive_30hz', None)
    tunings = tune_stream(stream)
    assert all(abs(t.rate - 30.0) > 1e-6 for t in tunings)  # the medians are not 30 exactly
    params = observer_parameters(stream, tunings)
    assert params['rate'] == 30.0
    text = params_yaml(params, source='diff_drive_30hz', topic=stream.topic)
    assert '\n    rate: 30.0\n' in text


def test_a_servo_that_holds_its_reading_is_tuned_at_its_message_rate():
    # servo_held_25hz publishes at 25 Hz; two of its joints hold their reading for a second
    # or so, and their new values (what their noise is identified from) come at 3.6 Hz
    from joint_observer.offline.tuning import message_rate, observer_parameters, tune_stream

    stream = read_joint_stream(REPO / 'bags' / 'servo_held_25hz', None)
    tunings = tune_stream(stream)
    assert sorted(t.rate < 5.0 for t in tunings) == [False, True, True]
    assert abs(message_rate(stream) - 25.0) < 0.25
    params = observer_parameters(stream, tunings)
    assert params['rate'] == 25.0
