"""Any robot's bag, no params file: replay and tune pick the topic, the joints and the noise.

The robot-like bags (bags/arm_6dof_500hz: 6 joints at 500 Hz, jittered stamps, quantized
encoders, joints in changing order, a /dynamic_joint_states of a type nobody knows;
bags/wheel_base_50hz: 2 wheels at 50 Hz, no velocity field) carry their truth on
/joint_states_true; the velocity replay gives with no config is judged against it.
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

from joint_observer.bags import BagWriter, msg_class, read_messages
from joint_observer.cli import main
from joint_observer.core.config import load
from joint_observer.core.errors import BagError
from joint_observer.core.stream.messages import stamp_ns
from joint_observer.offline.replay import replay
from joint_observer.offline.streams import joint_state_topic, read_joint_stream
from joint_observer.offline.tuning import model_free_config

REPO = Path(__file__).resolve().parents[1]
ARM = REPO / 'bags' / 'arm_6dof_500hz'
WHEELS = REPO / 'bags' / 'wheel_base_50hz'
T0 = 1_767_225_600 * 1_000_000_000  # ns


def _truth(bag: Path) -> dict[int, dict[str, float]]:
    """Stamp -> {joint: true velocity} from /joint_states_true."""
    return {stamp_ns(m.msg.header.stamp): dict(zip(m.msg.name, m.msg.velocity, strict=True))
            for m in read_messages(bag, ['/joint_states_true'])}


def _velocity_rmse(bag: Path, settle: float = 1.0) -> tuple[dict[str, float], dict[str, float]]:
    """Per joint: RMSE of the no-config replay's velocity and of finite differences, vs truth."""
    stream = read_joint_stream(bag)
    config, _ = model_free_config(stream)
    result = replay(bag, config, topic=stream.topic)
    truth = _truth(bag)
    keep = result.stamps >= result.stamps[0] + int(settle * 1e9)
    stamps = result.stamps[keep]
    true = np.array([[truth[int(s)][j] for j in result.joints] for s in stamps])
    estimate = result.velocity[keep]
    order = np.argsort(stream.stamps)
    t = stream.stamps[order] / 1e9
    fd = np.diff(stream.position[order], axis=0) / np.diff(t)[:, None]
    fd_stamps = stream.stamps[order][1:]
    fd_keep = fd_stamps >= stamps[0]
    fd_true = np.array([[truth[int(s)][j] for j in stream.joints] for s in fd_stamps[fd_keep]])
    ours = dict(zip(result.joints, np.sqrt(np.mean((estimate - true) ** 2, axis=0)), strict=True))
    theirs = dict(zip(stream.joints, np.sqrt(np.mean((fd[fd_keep] - fd_true) ** 2, axis=0)),
                      strict=True))
    return ours, theirs


@pytest.mark.parametrize(('bag', 'ratio'), [(ARM, 0.35), (WHEELS, 0.9)])
def test_replay_with_no_config_beats_finite_differences_against_the_truth(bag, ratio):
    ours, theirs = _velocity_rmse(bag)
    assert set(ours) == set(theirs)
    for joint, rmse in ours.items():
        assert rmse < ratio * theirs[joint], (joint, rmse, theirs[joint])


def test_the_stream_is_every_joint_by_name_whatever_the_order_of_each_message():
    stream = read_joint_stream(ARM)
    assert stream.topic == '/joint_states'
    assert not stream.by_index
    assert sorted(stream.joints) == sorted(
        ['shoulder_pan_joint', 'shoulder_lift_joint', 'elbow_joint', 'wrist_1_joint',
         'wrist_2_joint', 'wrist_3_joint'])
    assert stream.rows == stream.messages == 10000
    orders = {tuple(m.msg.name) for m in read_messages(ARM, ['/joint_states'])}
    assert len(orders) > 2  # the bag does change its order
    truth = _truth(ARM)
    for k in (0, 4000, 9999):  # each column is its joint, matched by name
        true = [truth[int(stream.stamps[k])][j] for j in stream.joints]
        assert stream.velocity is not None
        assert np.max(np.abs(stream.velocity[k] - true)) < 0.5  # the driver's own FD


def test_the_topic_is_the_jointstate_one_with_most_messages_not_the_packages_own(tmp_path):
    bag = tmp_path / 'two_streams'
    JointState = msg_class('sensor_msgs/msg/JointState')
    Header, Time = msg_class('std_msgs/msg/Header'), msg_class('builtin_interfaces/msg/Time')
    with BagWriter(bag) as writer:
        for topic in ('/gripper/joint_states', '/arm/joint_states', '/arm/joint_states_true'):
            writer.add_topic(topic, 'sensor_msgs/msg/JointState')
        for k in range(30):
            t = T0 + k * 10_000_000
            for topic, n in (('/arm/joint_states', 30), ('/arm/joint_states_true', 30),
                             ('/gripper/joint_states', 10)):
                if k < n:
                    writer.write(topic, t, JointState(
                        header=Header(stamp=Time(sec=t // 10**9, nanosec=t % 10**9), frame_id=''),
                        name=['a'], position=np.array([0.01 * k]), velocity=np.zeros(0),
                        effort=np.zeros(0)))
    assert joint_state_topic(bag) == '/arm/joint_states'
    assert joint_state_topic(bag, 'gripper/joint_states') == '/gripper/joint_states'


def _unnamed_bag(path: Path, n: int = 2, samples: int = 2000) -> Path:
    """A servo driver's stream: no names, n positions, 200 Hz, a seeded random walk."""
    rng = np.random.default_rng(13)
    JointState = msg_class('sensor_msgs/msg/JointState')
    Header, Time = msg_class('std_msgs/msg/Header'), msg_class('builtin_interfaces/msg/Time')
    velocity = np.cumsum(rng.normal(0.0, 0.05, (samples, n)), axis=0)
    position = np.cumsum(velocity, axis=0) * 0.005 + rng.normal(0.0, 1e-3, (samples, n))
    with BagWriter(path) as writer:
        writer.add_topic('/servo/joint_states', 'sensor_msgs/msg/JointState')
        for k in range(samples):
            t = T0 + k * 5_000_000
            writer.write('/servo/joint_states', t, JointState(
                header=Header(stamp=Time(sec=t // 10**9, nanosec=t % 10**9), frame_id=''),
                name=[], position=position[k], velocity=np.zeros(0), effort=np.zeros(0)))
    return path


def test_a_stream_without_names_is_estimated_by_index_and_the_output_names_say_so(tmp_path):
    bag = _unnamed_bag(tmp_path / 'servo')
    out = tmp_path / 'estimates'
    assert main(['replay', str(bag), '-o', str(out)]) == 0
    names = {tuple(m.msg.name) for m in read_messages(out, ['joint_states_estimated'])}
    assert names == {('index_0', 'index_1')}
    stream = read_joint_stream(bag)
    assert stream.by_index
    config, _ = model_free_config(stream)
    assert config.joints_by_index
    result = replay(bag, config, topic=stream.topic)
    assert len(result.stamps) == 2000
    assert not result.drops
    np.testing.assert_allclose(result.position, stream.position, atol=5e-3)


def test_a_bag_without_a_jointstate_topic_is_one_line(tmp_path, capsys):
    bag = tmp_path / 'no_joints'
    Float64 = msg_class('std_msgs/msg/Float64')
    with BagWriter(bag) as writer:
        writer.add_topic('/temperature', 'std_msgs/msg/Float64')
        writer.write('/temperature', T0, Float64(data=21.5))
    for command in ('replay', 'tune'):
        assert main([command, str(bag)]) == 2
        err = capsys.readouterr().err.strip()
        assert '\n' not in err, err
        assert 'no sensor_msgs/msg/JointState topic' in err
        assert '/temperature (std_msgs/msg/Float64)' in err
    with pytest.raises(BagError, match='no sensor_msgs/msg/JointState topic'):
        read_joint_stream(bag)


def test_joints_that_never_move_are_reported_and_still_replayed(tmp_path, capsys):
    bag = tmp_path / 'still'
    JointState = msg_class('sensor_msgs/msg/JointState')
    Header, Time = msg_class('std_msgs/msg/Header'), msg_class('builtin_interfaces/msg/Time')
    with BagWriter(bag) as writer:
        writer.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
        for k in range(500):
            t = T0 + k * 10_000_000
            writer.write('/joint_states', t, JointState(
                header=Header(stamp=Time(sec=t // 10**9, nanosec=t % 10**9), frame_id=''),
                name=['lift', 'gripper'], position=np.array([0.25, -1.0]),
                velocity=np.zeros(0), effort=np.zeros(0)))
    assert main(['tune', str(bag), '--png', str(tmp_path / 'still.png')]) == 0
    out = capsys.readouterr().out
    assert 'the joint does not move' in out
    assert 'no joint moves in the bag' in out
    assert main(['replay', str(bag)]) == 0
    out = capsys.readouterr().out
    assert '500 samples read, 500 estimates' in out


def test_replay_reads_only_the_topics_it_needs_past_a_type_nobody_knows(capsys):
    with pytest.raises(BagError, match='control_msgs/msg/DynamicJointState'):
        list(read_messages(ARM))  # the type is unknown, and the bag has no definition of it
    assert main(['replay', str(ARM)]) == 0
    captured = capsys.readouterr()
    assert 'DynamicJointState' not in captured.out + captured.err
    assert 'velocity RMSE, estimate vs true' in captured.out  # the truth was read too
    assert 'no effort commands: no regulation figure' in captured.out


def test_replay_with_a_config_is_unchanged_on_the_lesson_bag(capsys):
    bag = REPO / 'bags' / 'lesson_1dof'
    lesson = REPO / 'config' / 'scenarios' / 'lesson_1dof.yaml'
    assert main(['replay', str(bag), '--config', str(lesson)]) == 0
    out = capsys.readouterr().out
    assert 'no --config' not in out
    assert 'the replay reproduces the live observer exactly' in out


def _run_observer(params: Path, ns: str) -> subprocess.Popen[str]:
    env = dict(os.environ, PYTHONUNBUFFERED='1')
    env['PYTHONPATH'] = os.pathsep.join([str(REPO), env.get('PYTHONPATH', '')])
    script = Path(sys.executable).with_name('observer')
    cmd = [str(script)] if script.exists() else [sys.executable, '-m',
                                                 'joint_observer.nodes.observer']
    return subprocess.Popen([*cmd, '--ros-args', '--params-file', str(params),
                             '-r', f'__ns:={ns}'], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


def test_tune_writes_a_params_file_the_observer_takes_as_it_is(tmp_path, capsys, ros):
    from sensor_msgs.msg import JointState

    params = tmp_path / 'arm.yaml'
    assert main(['tune', str(ARM), '-o', str(params)]) == 0
    out = capsys.readouterr().out
    assert f'observer parameters written to {params}' in out
    assert (tmp_path / 'arm.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    for joint in ('elbow_joint', 'wrist_3_joint'):
        assert f'{joint}: 10000 samples at 500' in out
    tuned = load(params, 'observer')
    assert tuned.model.name == 'white_jerk'  # the likeliest on the arm's smooth moves
    assert list(tuned.counts_per_revolution) == [65536] * 6
    raw: Any = yaml.safe_load(params.read_text())
    assert set(raw) == {'/**/observer', '/**/velocity_filler'}  # one file for both nodes

    probe = ros.probe()
    samples = probe.create_publisher(JointState, 'joint_states', 100)
    estimates: list[Any] = []
    probe.create_subscription(JointState, 'joint_states_estimated', estimates.append, 100)
    proc = _run_observer(params, ros.namespace)
    sent = list(read_messages(ARM, ['/joint_states']))  # 20 s of the arm, 10 per poll
    try:
        def fed() -> bool:
            assert proc.poll() is None, proc.communicate()[0]
            if not samples.get_subscription_count():  # not matched yet: nothing is lost
                return False
            for m in sent[:10]:
                msg = JointState(name=list(m.msg.name), position=list(m.msg.position),
                                 velocity=list(m.msg.velocity), effort=list(m.msg.effort))
                msg.header.stamp.sec = m.msg.header.stamp.sec
                msg.header.stamp.nanosec = m.msg.header.stamp.nanosec
                samples.publish(msg)
            del sent[:10]
            return len(estimates) > 20
        wait_for(fed, 90.0, 'estimates of the tuned observer')
    finally:
        proc.terminate()
        proc.communicate(timeout=30)
    assert tuple(estimates[-1].name) == tuned.joints
    assert all(np.isfinite(estimates[-1].velocity))
