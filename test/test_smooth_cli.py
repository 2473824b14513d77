"""``joint-observer smooth BAG``: outputs (MCAP, CSV, PNG), segments, one-line errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from joint_observer.bags import BagWriter, msg_class, read_messages
from joint_observer.cli import main
from joint_observer.core.estimators.kalman import Kalman
from joint_observer.core.linear.system import LinearModel
from joint_observer.core.smoothing.rts import smooth
from joint_observer.core.stream.messages import stamp_ns
from joint_observer.offline.smooth_bag import SmoothResult, write_bag

REPO = Path(__file__).resolve().parent.parent
SINE = REPO / 'bags' / 'sine'  # 1 joint, 1 kHz, 3 s, with /joint_states_true
FAULTS = REPO / 'bags' / 'faults'  # gaps, a non-finite reading, stale stamps


def _one_line_error(capsys, args, match):
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert match in err[0]


def test_smooth_writes_its_topics_and_a_png_and_beats_the_filter_against_the_truth(
        tmp_path, capsys):
    out = tmp_path / 'smoothed'
    assert main(['smooth', str(SINE), '-o', str(out)]) == 0
    text = capsys.readouterr().out
    ratio = float(text.split('smoothed / filter ')[1].split(')')[0])
    assert ratio < 0.75  # the truth figure the command prints
    messages = list(read_messages(out))
    topics = {m.topic for m in messages}
    assert topics == {'/joint_states_smoothed', '/joint_states_smoothed_std'}
    smoothed = [m.msg for m in messages if m.topic == '/joint_states_smoothed']
    std = [m.msg for m in messages if m.topic == '/joint_states_smoothed_std']
    assert len(smoothed) == len(std) == 3001
    assert smoothed[0].header.frame_id == 'segment 0: start'
    assert len(smoothed[0].effort) == 0
    assert all(0 < s.velocity[0] < 1.0 for s in std)  # rad/s
    assert stamp_ns(smoothed[5].header.stamp) == stamp_ns(std[5].header.stamp)
    assert (tmp_path / 'smoothed.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


def test_smooth_with_a_params_file_takes_its_model_and_the_effort(tmp_path, capsys):
    lesson = REPO / 'bags' / 'lesson_1dof'  # the damped joint driven by its reported torque
    config = REPO / 'config' / 'scenarios' / 'lesson_1dof.yaml'
    assert main(['smooth', str(lesson), '--config', str(config), '-o',
                 str(tmp_path / 'lesson.csv')]) == 0
    text = capsys.readouterr().out
    assert 'no --config' not in text
    assert float(text.split('smoothed / filter ')[1].split(')')[0]) < 0.75


def test_smooth_refuses_to_overwrite_without_force(tmp_path, capsys):
    out = tmp_path / 'smoothed.csv'
    out.write_text('keep me', encoding='utf-8')
    _one_line_error(capsys, ['smooth', str(SINE), '-o', str(out)], 'exists already')
    assert out.read_text(encoding='utf-8') == 'keep me'
    assert main(['smooth', str(SINE), '-o', str(out), '--force']) == 0
    header = out.read_text(encoding='utf-8').splitlines()[0]
    assert header == 'stamp_ns,segment,joint1/q,joint1/q_std,joint1/qdot,joint1/qdot_std'


def test_smooth_splits_at_the_gaps_and_says_so(tmp_path, capsys):
    out = tmp_path / 'faults.csv'
    assert main(['smooth', str(FAULTS), '-o', str(out)]) == 0
    text = capsys.readouterr().out
    assert '3 segment(s), each smoothed alone (start 1, gap 2)' in text
    assert "'non_finite': 1" in text
    segments = np.loadtxt(out, delimiter=',', skiprows=1, usecols=1)
    assert sorted(set(segments.astype(int))) == [0, 1, 2]
    assert np.all(np.diff(segments) >= 0)


def test_a_jump_back_in_time_starts_a_segment_in_the_bag_it_writes(tmp_path, capsys):
    bag, T0 = tmp_path / 'jump', 1_767_225_600 * 10**9
    JointState = msg_class('sensor_msgs/msg/JointState')
    Header, Time = msg_class('std_msgs/msg/Header'), msg_class('builtin_interfaces/msg/Time')
    rng = np.random.default_rng(4)
    with BagWriter(bag) as writer:
        writer.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
        for k in range(600):  # 3 s at 200 Hz; at k = 400 the stamps go back 1.5 s
            t = T0 + (k if k < 400 else k - 300) * 5_000_000
            writer.write('/joint_states', T0 + k * 5_000_000, JointState(
                header=Header(stamp=Time(sec=t // 10**9, nanosec=t % 10**9), frame_id=''),
                name=['a'], position=np.array([0.1 * k / 200 + 1e-4 * rng.standard_normal()]),
                velocity=np.zeros(0), effort=np.zeros(0)))
    out = tmp_path / 'smoothed'
    assert main(['smooth', str(bag), '-o', str(out)]) == 0
    assert 'time_jump_backward 1' in capsys.readouterr().out
    frames = [m.msg.header.frame_id for m in read_messages(out)
              if m.topic == '/joint_states_smoothed']
    assert len(frames) == 599  # the lone far-past sample is dropped, the next confirms it
    assert frames[0] == 'segment 0: start'
    assert frames[-1] == 'segment 1: time_jump_backward'


@pytest.mark.parametrize(('args', 'match'), [
    (['smooth', str(REPO / 'README.md')], 'is not a bag'),
    (['smooth', '/no/such/bag'], 'joint-observer smooth: error:'),
    (['smooth', str(SINE), '--config', str(REPO / 'config/scenarios/sine.yaml'), '--model',
      'white_jerk'], '--model is for the model-free tuning'),
])
def test_bad_input_is_one_line_exit_2(capsys, args, match):
    _one_line_error(capsys, args, match)


def test_help_has_an_example(capsys):
    with pytest.raises(SystemExit):
        main(['smooth', '--help'])
    text = capsys.readouterr().out
    assert 'examples:' in text
    assert 'joint-observer smooth bags/arm_6dof_500hz -o' in text
    assert 'joint-observer smooth bags/ -o out/smoothed --jobs 2' in text


def test_three_states_write_the_acceleration_as_a_one_point_joint_trajectory(tmp_path):
    model = LinearModel(A=np.diag([1.0, 1.0], 1), B=np.zeros((3, 1)), C=np.eye(1, 3))
    Q = np.zeros((3, 3))
    Q[2, 2] = 100.0
    kalman = Kalman([model, model], Q, 1e-6, steady_state=False)
    stamps = np.arange(500, dtype=np.int64) * 1_000_000
    t = stamps / 1e9
    smoothed = smooth(kalman, stamps, np.column_stack([t ** 2, -t ** 2]), timeout_ns=10**8)
    result = SmoothResult(topic='/joint_states', joints=('a', 'b'),
                          states=('q', 'qdot', 'qddot'), log_times=stamps, read=500,
                          smoothed=smoothed)
    write_bag(result, tmp_path / 'bag')
    messages = list(read_messages(tmp_path / 'bag'))
    accel = [m.msg for m in messages if m.topic == '/joint_states_smoothed_acceleration']
    accel_std = [m.msg for m in messages if m.topic == '/joint_states_smoothed_acceleration_std']
    assert len(accel) == len(accel_std) == 500
    assert list(accel[250].joint_names) == ['a', 'b']
    assert len(accel[250].points) == 1
    np.testing.assert_allclose(accel[250].points[0].accelerations, [2.0, -2.0], rtol=0.05)
    assert np.all(np.asarray(accel_std[250].points[0].accelerations) > 0)
