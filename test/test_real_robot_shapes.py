"""Bags in the shapes real robots publish, tuned and replayed with no config.

ros2_control's joint_state_broadcaster publishes NaN effort for every joint without an
effort interface, all joints of a robot in one message in the order of its interfaces
(wheels, arm and gripper mixed), at the controller manager's rate. With ``input_source:
none`` (the no-config default) the effort is never read, so every sample is used.
"""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from joint_observer.bags import BagWriter, msg_class
from joint_observer.cli import main
from joint_observer.core import config as cfg
from joint_observer.core.stream.arrays import message_arrays
from joint_observer.core.stream.pipeline import ObserverPipeline
from joint_observer.offline.replay import replay
from joint_observer.offline.streams import read_joint_stream
from joint_observer.offline.tuning import model_free_config

T0 = 1_767_225_600 * 1_000_000_000  # ns
PERIOD = 100_000_000  # ns: 10 Hz
SAMPLES = 600
#: a Husky's wheels, a UR arm and a Robotiq gripper, in a mixed order as the broadcaster's
JOINTS = ('front_left_wheel_joint', 'shoulder_pan_joint', 'robotiq_85_left_knuckle_joint',
          'front_right_wheel_joint', 'shoulder_lift_joint', 'elbow_joint',
          'rear_left_wheel_joint', 'robotiq_85_right_knuckle_joint', 'wrist_1_joint',
          'rear_right_wheel_joint', 'wrist_2_joint', 'robotiq_85_left_inner_knuckle_joint',
          'wrist_3_joint', 'robotiq_85_right_inner_knuckle_joint')
WHEELS = tuple(j for j in JOINTS if 'wheel' in j)
STILL = ('robotiq_85_left_inner_knuckle_joint', 'robotiq_85_right_inner_knuckle_joint')
MOVING = tuple(j for j in JOINTS if j not in STILL)


def _motion(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """True position and velocity (T, 14), and the encoder noise std per joint (rad)."""
    dt = PERIOD / 1e9
    velocity = np.zeros((SAMPLES, len(JOINTS)))
    sigma = np.zeros(len(JOINTS))
    for j, name in enumerate(JOINTS):
        if name in WHEELS:  # the wheels turn at one constant speed from the first sample on
            velocity[:, j] = 1.3
            sigma[j] = 1e-4
        elif name in STILL:
            continue
        else:  # the arm and the gripper's driven knuckles: white acceleration
            velocity[:, j] = np.cumsum(rng.normal(0.0, 0.02, SAMPLES))
            sigma[j] = 2e-3
    position = 0.1 + np.cumsum(velocity, axis=0) * dt
    return position, velocity, sigma


def write_ros2_control_bag(path: Path, storage: str = 'sqlite3'
                           ) -> tuple[np.ndarray, np.ndarray]:
    """joint_state_broadcaster's /joint_states: NaN effort, 14 joints, 10 Hz; (y, velocity)."""
    rng = np.random.default_rng(20)
    position, velocity, sigma = _motion(rng)
    measured = position + rng.normal(0.0, 1.0, position.shape) * sigma
    JointState = msg_class('sensor_msgs/msg/JointState')
    Header, Time = msg_class('std_msgs/msg/Header'), msg_class('builtin_interfaces/msg/Time')
    nan = np.full(len(JOINTS), np.nan)
    with BagWriter(path, storage=storage) as writer:
        writer.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
        for k in range(SAMPLES):
            t = T0 + k * PERIOD
            writer.write('/joint_states', t + 300_000, JointState(
                header=Header(stamp=Time(sec=t // 10**9, nanosec=t % 10**9), frame_id=''),
                name=list(JOINTS), position=measured[k], velocity=velocity[k], effort=nan))
    return measured, velocity


@pytest.mark.parametrize('storage', ['sqlite3', 'mcap'])
def test_nan_effort_of_ros2_control_tunes_and_replays_every_sample(tmp_path, capsys, storage):
    bag = tmp_path / 'husky_ur'
    write_ros2_control_bag(bag, storage)
    params = tmp_path / 'params.yaml'
    assert main(['tune', str(bag), '-o', str(params), '--png', str(tmp_path / 't.png')]) == 0
    out = capsys.readouterr().out
    assert 'no joint moves' not in out
    assert 'left out' not in out
    for name in JOINTS:
        assert f'{name}: {SAMPLES} samples at 10 Hz' in out, out
    assert main(['replay', str(bag)]) == 0
    out = capsys.readouterr().out
    assert f'{SAMPLES} samples read, {SAMPLES} estimates' in out, out


def test_nan_effort_estimates_are_finite_and_beat_finite_differences(tmp_path):
    bag = tmp_path / 'husky_ur'
    measured, velocity = write_ros2_control_bag(bag)
    stream = read_joint_stream(bag)
    assert stream.joints == JOINTS
    config, tunings = model_free_config(stream)
    assert [t.samples for t in tunings] == [SAMPLES] * len(JOINTS)
    assert [t.name for t in tunings if not t.moves] == list(STILL)
    result = replay(bag, config, topic=stream.topic)
    assert not result.drops
    assert len(result.stamps) == SAMPLES
    assert np.isfinite(result.position).all()
    assert np.isfinite(result.velocity).all()
    fd = np.diff(measured, axis=0) / (PERIOD / 1e9)
    settle = 10  # samples: the start, from P0
    ours = np.sqrt(np.mean((result.velocity[settle:] - velocity[settle:]) ** 2, axis=0))
    theirs = np.sqrt(np.mean((fd[settle - 1:] - velocity[settle:]) ** 2, axis=0))
    ratios = {name: ours[j] / theirs[j] for j, name in enumerate(JOINTS) if name in MOVING}
    assert max(ratios.values()) < 0.7, ratios
    # the wheels' q is not identified: the rule's q, and the filter from P0 (no lag)
    assert max(ratios[name] for name in WHEELS) < 0.06, ratios


def _message(k: int, effort: list[float]) -> SimpleNamespace:
    sec, nanosec = divmod(T0 + k * PERIOD, 10**9)
    return SimpleNamespace(header=SimpleNamespace(stamp=SimpleNamespace(sec=sec, nanosec=nanosec)),
                           name=['wheel', 'arm'], position=[0.01 * k, 0.2], velocity=[],
                           effort=effort)


@pytest.mark.parametrize(('input_source', 'model', 'dropped'), [
    ('none', 'white_acceleration', {}),
    ('joint_states', 'damped_joint',
     {'non_finite_effort': 10, 'effort_length': 10, 'effort_out_of_range': 10})])
def test_effort_is_read_only_as_the_input_on_both_paths(input_source, model, dropped):
    efforts = ([math.nan, math.nan], [1.0], [1e9, 0.0], [0.5, -0.5])  # NaN, short, too large, fine
    messages = [_message(k, efforts[k % 4]) for k in range(40)]
    config = cfg.parse_observer({'joints': ['wheel', 'arm'], 'model': model, 'rate': 10.0,
                                 'estimator': 'kalman', 'input_source': input_source,
                                 'max_effort': 100.0, 'timeout': 1.0})
    node = ObserverPipeline(config)  # the node's path
    used = [node.process(m, now=T0 + k * PERIOD) is not None for k, m in enumerate(messages)]
    assert dict(node.drops) == dropped
    assert sum(used) == 40 - sum(dropped.values())
    replayed = ObserverPipeline(config)  # replay's: the reader's check in the kernel's arrays
    out = replayed.process_arrays(message_arrays(messages, [T0 + k * PERIOD for k in range(40)]))
    assert dict(replayed.drops) == dropped
    np.testing.assert_array_equal(out.rows, np.flatnonzero(used))
