"""What a user is told when a bag is not what a command expects: one line saying what to do.

A ROS 1 ``.bag`` names the ``rosbags-convert`` command line that converts it (the command
is run here and its output replayed); a bag with two JointState topics, replayed with a
config, names ``--topic`` and its candidates.
"""

from __future__ import annotations

import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from joint_observer.bags import BagWriter, msg_class
from joint_observer.cli import main

REPO = Path(__file__).resolve().parents[1]
N = 200
DT = 10_000_000  # ns: 100 Hz
T0 = 8_000_000_000  # sim time, as a Gazebo bag's


def _ros1_bag(path: Path) -> Path:
    """A ROS 1 bag of N JointState messages of two joints (the ROS 1 Header has a seq)."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    js, header, time = (store.types[f'{t}'] for t in (
        'sensor_msgs/msg/JointState', 'std_msgs/msg/Header', 'builtin_interfaces/msg/Time'))
    with Writer(path) as bag:
        conn = bag.add_connection('/joint_states', js.__msgtype__, typestore=store)
        for k in range(N):
            t = T0 + k * DT
            msg = js(header=header(seq=k, stamp=time(sec=t // 10**9, nanosec=t % 10**9),
                                   frame_id=''),
                     name=['j1', 'j2'], position=np.array([0.01 * k, np.sin(k / 20)]),
                     velocity=np.array([1.0, np.cos(k / 20) * 5.0]), effort=np.array([]))
            bag.write(conn, t, store.serialize_ros1(msg, js.__msgtype__))
    return path


def _one_error_line(capsys: pytest.CaptureFixture[str], command: str) -> str:
    err = capsys.readouterr().err
    assert err.startswith(f'joint-observer {command}: error: '), err
    assert len(err.strip().splitlines()) == 1, err
    return err.strip()


@pytest.mark.parametrize('command', ['replay', 'tune', 'info', 'play'])
def test_a_ros1_bag_gets_the_rosbags_convert_command_line(tmp_path, capsys, command):
    bag = _ros1_bag(tmp_path / 'robot.bag')
    assert main([command, str(bag)]) == 2
    err = _one_error_line(capsys, command)
    assert 'is a ROS 1 bag' in err
    assert f'rosbags-convert --src {bag} --dst {tmp_path / "robot_ros2"}' in err


def test_the_named_rosbags_convert_command_makes_a_bag_that_replays(tmp_path, capsys):
    bag = _ros1_bag(tmp_path / 'robot.bag')
    assert main(['replay', str(bag)]) == 2
    err = _one_error_line(capsys, 'replay')
    command = shlex.split(err[err.index('rosbags-convert'):])
    script = Path(sys.executable).with_name('rosbags-convert')
    assert command[command.index('--src') + 1] == str(bag)
    subprocess.run([str(script), *command[1:]], check=True, capture_output=True, timeout=120)
    converted = Path(command[command.index('--dst') + 1])
    out = tmp_path / 'estimates.csv'
    assert main(['replay', str(converted), '-o', str(out)]) == 0
    assert f'/joint_states: {N} samples read, {N} estimates, dropped 0' in capsys.readouterr().out
    rows = out.read_text(encoding='utf-8').splitlines()
    assert len(rows) == N + 1  # a header and a row per message


def test_replay_config_on_two_joint_state_topics_names_topic_and_the_candidates(tmp_path,
                                                                               capsys):
    joint_state = msg_class('sensor_msgs/msg/JointState')
    header, time = msg_class('std_msgs/msg/Header'), msg_class('builtin_interfaces/msg/Time')
    empty = np.array([], dtype=np.float64)
    bag = tmp_path / 'two_arms'
    with BagWriter(bag) as writer:
        for topic in ('/left/joint_states', '/right/joint_states'):
            writer.add_topic(topic, 'sensor_msgs/msg/JointState')
            for k in range(3):
                t = T0 + k * DT
                writer.write(topic, t, joint_state(
                    header=header(stamp=time(sec=t // 10**9, nanosec=t % 10**9), frame_id=''),
                    name=['joint1'], position=np.array([0.0]), velocity=empty, effort=empty))
    assert main(['replay', str(bag), '--config', str(REPO / 'config' / 'default.yaml')]) == 2
    err = _one_error_line(capsys, 'replay')
    assert 'pass the one to use with --topic' in err
    assert '(candidates: /left/joint_states, /right/joint_states)' in err
