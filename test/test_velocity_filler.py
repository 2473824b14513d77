"""The velocity filler: its config, its core on bags, the CDR splice and the node.

ROS-free first (the config's refusals, :class:`VelocityFiller` on bags/arm_7dof and on a
generated 14-joint bag whose name order is permuted every message, name-less messages,
``keep_reported_velocity``, bad messages, a joint appearing later, the velocity splice bit
for bit); then the node in-process on the module's private rclpy context (the bag played
into it message by message, remapping, name-less messages, ``keep_reported_velocity``,
drops in /diagnostics) and as a subprocess (the refusal of its own input topic).
"""

from __future__ import annotations

import math
import os
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from ros_fixtures import wait_for

from joint_observer.bags import BagWriter, read_messages
from joint_observer.cdr import (
    JointStateEncoder,
    decode_joint_state,
    decode_joint_state_at,
    replace_velocity,
)
from joint_observer.core import config as cfg
from joint_observer.core.errors import ConfigError
from joint_observer.core.stream.filler import MAX_NAME_SETS, VelocityFiller
from joint_observer.core.stream.messages import stamp_ns

REPO_ROOT = Path(__file__).resolve().parent.parent
ARM = REPO_ROOT / 'bags' / 'arm_7dof'
ARM_SECONDS = 1.0  # of the bag played into the node
SETTLE = 0.2  # s after the first sample before the velocity is judged
JOINTS_14 = tuple(f'j{i:02d}' for i in range(14))
TIMEOUT = 15.0


def filler(**raw):
    return VelocityFiller(cfg.parse_velocity_filler(raw))


def encode(names, t_ns, position, velocity=None, effort=None):
    """JointState CDR bytes, any lengths (name-less, or a bad message's)."""
    sec, nanosec = divmod(t_ns, 10 ** 9)
    out = bytearray(JointStateEncoder(names).encode(sec, nanosec)[:-12])  # 3 empty counts
    for field in (position, velocity, effort):
        values = [] if field is None else list(field)
        out += struct.pack('<I', len(values))
        if values:
            out += bytes(-(len(out) - 4) % 8) + np.asarray(values, '<f8').tobytes()
    return bytes(out)


def arm_messages(seconds=None):
    """(stamp ns, raw CDR) of /joint_states and {stamp: (names, true velocity)} of the truth."""
    states, truth = [], {}
    for m in read_messages(ARM, ['/joint_states', '/joint_states_true']):
        t = stamp_ns(m.msg.header.stamp)
        if m.topic == '/joint_states':
            states.append((t, m.raw))
        else:
            truth[t] = (tuple(m.msg.name), np.array(m.msg.velocity))
    if seconds is not None:
        states = [(t, raw) for t, raw in states if t - states[0][0] < seconds * 1e9]
    return states, truth


def arm_params():
    """The simulator's encoder and process noise per joint of bags/arm_7dof, by name."""
    sim = cfg.node_params(REPO_ROOT / 'config' / 'scenarios' / 'arm_7dof.yaml', 'sim_joint')
    return {'joints': ['*', *sim['joints']], 'encoder_noise': [0.01, *sim['encoder_noise']],
            'process_noise': [1.0, *sim['process_noise']]}


def errors(filled, truth, start):
    """RMS (filled - true velocity) per joint name after ``start`` + SETTLE, and finite diffs'.

    ``filled``: (stamp, names, position, velocity) per message, in any name order.
    """
    by_name = {}
    previous = None
    for t, names, q, v in filled:
        true_names, true_v = truth[t]
        true = dict(zip(true_names, true_v, strict=True))
        if t - start >= SETTLE * 1e9:
            for name, value, qi in zip(names, v, q, strict=True):
                fd = math.nan if previous is None else (qi - previous[1][name]) / (
                    (t - previous[0]) / 1e9)
                by_name.setdefault(name, ([], []))
                by_name[name][0].append(value - true[name])
                by_name[name][1].append(fd - true[name])
        previous = (t, dict(zip(names, q, strict=True)))
    return {name: (float(np.sqrt(np.mean(np.square(e)))), float(np.sqrt(np.mean(np.square(d)))))
            for name, (e, d) in by_name.items()}


def mixed_order_bag(path, *, rate=500.0, seconds=2.0, seed=14):
    """A rosbag2 MCAP of 14 joints on sines, the name order permuted every message.

    /joint_states: noisy positions (sigma 1e-3 rad), no velocity; /joint_states_true: the
    true velocity in the same order. Stamps start now, so no check takes them for future ones.
    """
    rng = np.random.default_rng(seed)
    n = len(JOINTS_14)
    amplitude, omega = rng.uniform(0.1, 0.5, n), rng.uniform(1.0, 3.0, n)  # rad, rad/s
    phase = rng.uniform(0.0, 2 * np.pi, n)
    t0 = (os.getpid() % 1000 + 1_700_000_000) * 10 ** 9
    with BagWriter(path) as writer:
        writer.add_topic('/joint_states', 'sensor_msgs/msg/JointState', qos='sensor_data')
        writer.add_topic('/joint_states_true', 'sensor_msgs/msg/JointState')
        for k in range(round(rate * seconds)):
            t = t0 + round(k * 1e9 / rate)
            s = k / rate
            order = rng.permutation(n)
            names = [JOINTS_14[i] for i in order]
            q = (amplitude * np.sin(omega * s + phase))[order]
            v = (amplitude * omega * np.cos(omega * s + phase))[order]
            noisy = q + rng.normal(0.0, 1e-3, n)
            writer.write_raw('/joint_states', t, encode(names, t, noisy))
            writer.write_raw('/joint_states_true', t, encode(names, t, q, velocity=v))
    return path


# -- config --------------------------------------------------------------------------------
def test_per_joint_values_go_by_name_and_star_stands_for_the_others():
    config = cfg.parse_velocity_filler({'joints': ['*', 'wrist'],
                                        'encoder_noise': [0.001, 0.02]})
    assert config.observer(('wrist', 'elbow')).encoder_noise.tolist() == [0.02, 0.001]
    unnamed = config.observer(('index_0', 'index_1'), by_index=True)
    assert unnamed.encoder_noise.tolist() == [0.001, 0.001]
    assert unnamed.joints_by_index
    assert (unnamed.model.name, unnamed.estimator, unnamed.input_source) == (
        'white_acceleration', 'kalman', 'none')


@pytest.mark.parametrize(('raw', 'match'), [
    ({'encoder_noise': [0.1, 0.2]},
     (r"parameter 'encoder_noise': \[0.1, 0.2\] is not allowed \(give 1 value \(every "
      r"joint\), or 1 per entry of joints \['\*'\]\)")),
    ({'joints': ['a', 'b'], 'process_noise': [1.0, 2.0]},
     (r"parameter 'joints': \['a', 'b'\] is not allowed \(process_noise gives a value per "
      r"joint: list '\*' too")),
    ({'joints': ['a', 'a']}, r"parameter 'joints'.*listed twice: a"),
    ({'timeout': 1e-4}, r"parameter 'timeout': 0.0001 is not allowed \(shorter than the sample"),
    ({'encoder_noise': [-1.0]}, (r"parameter 'encoder_noise': \[-1.0\] is not allowed; "
                                 r'expected a list of numbers in \[0, 1000\] \(rad\)')),
    ({'keep_reported_velocity': 'yes'}, (r"parameter 'keep_reported_velocity': 'yes' is not "
                                         r'allowed; expected true or false')),
    ({'estimator': 'kalman'}, r"unknown parameter 'estimator'"),
])
def test_bad_configuration_is_refused_naming_the_parameter(raw, match):
    with pytest.raises(ConfigError, match=match):
        cfg.parse_velocity_filler(raw)


# -- core ----------------------------------------------------------------------------------
def fill_all(f, messages):
    """Every (stamp, names, position, velocity) the filler gives for raw CDR messages."""
    out = []
    for t, raw in messages:
        msg = decode_joint_state(raw)
        v = f.fill(msg)
        if v is not None:
            out.append((t, msg.name, msg.position.copy(), v))
    return out


def test_arm_bag_velocity_is_far_better_than_finite_differences():
    states, truth = arm_messages()
    f = filler(rate=1000.0, **arm_params())
    filled = fill_all(f, states)
    assert len(filled) == len(states)
    assert f.drops.total() == 0
    for name, (rms, fd) in errors(filled, truth, states[0][0]).items():
        assert rms < fd / 20, (name, rms, fd)


def test_mixed_order_14_joints_are_matched_by_name_every_message(tmp_path):
    bag = mixed_order_bag(tmp_path / 'mixed')
    states, truth = [], {}
    for m in read_messages(bag):
        t = stamp_ns(m.msg.header.stamp)
        if m.topic == '/joint_states':
            states.append((t, m.raw))
        else:
            truth[t] = (tuple(m.msg.name), np.array(m.msg.velocity))
    f = filler(rate=500.0, encoder_noise=[1e-3], process_noise=[1.0])
    filled = fill_all(f, states)
    assert len(filled) == len(states)
    assert len(f.pipelines) == 1, 'one name set, whatever the order'
    result = errors(filled, truth, states[0][0])
    assert sorted(result) == list(JOINTS_14)
    for name, (rms, fd) in result.items():
        assert rms < fd / 8, (name, rms, fd)  # 0.05 against 0.66 rad/s


def test_name_less_messages_are_estimated_by_index():
    f = filler(rate=100.0, encoder_noise=[1e-4])
    t0 = 1_700_000_000 * 10 ** 9
    velocities = []
    for k in range(100):
        t = t0 + k * 10 ** 7
        velocities.append(f.fill(decode_joint_state(encode([], t, [0.5 * k / 100, -0.1]))))
    assert all(v is not None and v.shape == (2,) for v in velocities)
    assert velocities[-1] == pytest.approx([0.5, 0.0], abs=0.02)
    assert len(f.pipelines) == 1


def test_keep_reported_velocity_keeps_finite_entries_bit_for_bit():
    reported = [1.25, math.nan, -0.0, math.inf]
    names = ['a', 'b', 'c', 'd']
    t0 = 1_700_000_000 * 10 ** 9
    for keep in (False, True):
        f = filler(keep_reported_velocity=keep)
        for k in range(3):
            v = f.fill(decode_joint_state(encode(names, t0 + k * 10 ** 6, [0.0] * 4,
                                                 velocity=reported)))
        assert np.isfinite(v).all()
        kept = v[[0, 2]].tobytes() == np.array([1.25, -0.0]).tobytes()
        assert kept == keep


@pytest.mark.parametrize(('bad', 'reason'), [
    ({'position': [math.nan, 0.0]}, 'non_finite'),
    ({'position': [0.0]}, 'length_mismatch'),
    ({'velocity': [0.0]}, 'velocity_length'),
    ({'names': ['a', 'a']}, 'duplicate_name'),
    ({'dt': -10 ** 6}, 'stamp_not_increasing'),
    ({'names': [], 'position': []}, 'empty'),
])
def test_a_bad_message_is_dropped_counted_by_reason(bad, reason):
    f = filler()
    t0 = 1_700_000_000 * 10 ** 9
    assert f.fill(decode_joint_state(encode(['a', 'b'], t0, [0.0, 0.0]))) is not None
    msg = encode(bad.get('names', ['a', 'b']), t0 + bad.get('dt', 10 ** 6),
                 bad.get('position', [0.0] * 2), bad.get('velocity'), bad.get('effort'))
    assert f.fill(decode_joint_state(msg)) is None
    assert f.drops == {reason: 1}
    assert f.last_event == f'dropped ({reason})'


@pytest.mark.parametrize('effort', [[0.0, 0.0, 0.0], [math.nan, 0.0], [1e300, 0.0]],
                         ids=['long', 'nan', 'huge'])
def test_the_effort_it_does_not_use_drops_nothing(effort):
    """The filler has no input: a short, long, NaN or huge effort is ignored (issue 20)."""
    f = filler()
    t0 = 1_700_000_000 * 10 ** 9
    assert f.fill(decode_joint_state(encode(['a', 'b'], t0, [0.0, 0.0]))) is not None
    v = f.fill(decode_joint_state(encode(['a', 'b'], t0 + 10 ** 6, [0.0, 0.0], None, effort)))
    assert v is not None
    assert np.isfinite(v).all()
    assert f.drops == {}


def test_a_joint_appearing_later_is_filled_too():
    f = filler(rate=100.0)
    t0 = 1_700_000_000 * 10 ** 9
    for k in range(5):
        assert f.fill(decode_joint_state(encode(['a'], t0 + k * 10 ** 7, [0.0]))).shape == (1,)
    v = f.fill(decode_joint_state(encode(['b', 'a'], t0 + 5 * 10 ** 7, [1.0, 0.0])))
    assert v is not None
    assert v.shape == (2,)
    assert np.isfinite(v).all()
    assert len(f.pipelines) == 2


def test_counts_of_a_forgotten_name_set_stay_in_the_totals():
    f = filler(rate=100.0)
    t0 = 1_700_000_000 * 10 ** 9
    for k in range(3):
        assert f.fill(decode_joint_state(encode(['a'], t0 + k * 10 ** 7, [0.0]))) is not None
    assert f.fill(decode_joint_state(encode(['a'], t0, [0.0]))) is None  # stamp not after
    f.reset()
    counts = (f.used, dict(f.drops), dict(f.resets))
    assert counts == (3, {'stamp_not_increasing': 1}, {'request': 1})
    for i in range(MAX_NAME_SETS):  # as many other sets: set 'a' is forgotten
        assert f.fill(decode_joint_state(encode([f'b{i}'], t0, [0.0]))) is not None
        assert (f.resets['request'], f.drops['stamp_not_increasing']) == (1, 1)
    assert frozenset(['a']) not in f.pipelines
    assert (f.used, dict(f.drops), dict(f.resets)) == (
        3 + MAX_NAME_SETS, {'stamp_not_increasing': 1}, {'request': 1})


def test_replace_velocity_keeps_every_other_field_bit_for_bit():
    rng = np.random.default_rng(3)
    nan_payload = np.frombuffer(b'\x01\x00\x00\x00\x00\x00\xf8\x7f', '<f8')[0]
    for velocity_in, effort in [(None, None), (None, [1.0, -0.0, nan_payload]),
                                ([7.0, 8.0, 9.0], [1.0, 2.0, 3.0]), ([7.0, 8.0, 9.0], None)]:
        position = [nan_payload, -0.0, float(rng.normal())]
        data = JointStateEncoder(['x', 'yy', 'zzz'], frame_id='base').encode(
            12, 34, position=position, velocity=velocity_in, effort=effort) + b'\x00\x00'
        data, msg, at = decode_joint_state_at(data)
        new = rng.normal(size=3)
        out = decode_joint_state(replace_velocity(data, at, new, msg.effort))
        assert out.velocity.tobytes() == new.tobytes()
        assert out.position.tobytes() == msg.position.tobytes()
        assert out.effort.tobytes() == msg.effort.tobytes()
        assert (out.header.stamp.sec, out.header.stamp.nanosec, out.header.frame_id,
                out.name) == (12, 34, 'base', ('x', 'yy', 'zzz'))
        assert replace_velocity(data, at, new, msg.effort)[:at] == data[:at]


# -- the node ------------------------------------------------------------------------------
def _node_modules():
    pytest.importorskip('rclpy')
    from joint_observer.nodes.velocity_filler import VelocityFillerNode

    return VelocityFillerNode


def raw_probe(ros, input_topic='joint_states', output_topic='joint_states_filled'):
    """A publisher of raw JointState bytes and the raw messages the filler publishes."""
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import JointState

    probe = ros.probe()
    publisher = probe.create_publisher(JointState, input_topic, QoSProfile(depth=100))
    got: list[bytes] = []
    probe.create_subscription(JointState, output_topic, got.append, QoSProfile(depth=10_000),
                              raw=True)
    return publisher, got


def play_lockstep(publisher, got, messages):
    """Publish each message once the filler has answered the one before (or dropped it)."""
    wait_for(lambda: publisher.get_subscription_count() > 0, TIMEOUT, 'the filler to subscribe')
    for raw in messages:
        before = len(got)
        publisher.publish(raw)
        wait_for(lambda before=before: len(got) > before, TIMEOUT, 'a filled message')


@pytest.mark.ros
def test_node_fills_the_arm_bag_and_passes_every_other_field_bit_for_bit(ros):
    node_class = _node_modules()
    states, truth = arm_messages(ARM_SECONDS)
    publisher, got = raw_probe(ros)
    ros.start(node_class, {'rate': 1000.0, 'max_future': 1e9, **arm_params()})
    play_lockstep(publisher, got, [raw for _, raw in states])

    assert len(got) == len(states)
    filled = []
    for (t, raw), out in zip(states, got, strict=True):
        src, dst = decode_joint_state(raw), decode_joint_state(out)
        assert (dst.header.stamp.sec, dst.header.stamp.nanosec, dst.header.frame_id) == (
            src.header.stamp.sec, src.header.stamp.nanosec, src.header.frame_id)
        assert dst.name == src.name
        assert dst.position.tobytes() == src.position.tobytes()
        assert dst.effort.tobytes() == src.effort.tobytes()
        assert len(dst.velocity) == len(dst.name)
        assert np.isfinite(dst.velocity).all()
        filled.append((t, dst.name, dst.position.copy(), dst.velocity.copy()))
    for name, (rms, fd) in errors(filled, truth, states[0][0]).items():
        assert rms < fd / 10, (name, rms, fd)


@pytest.mark.ros
def test_node_remapped_fills_name_less_and_keeps_reported_velocity(ros):
    node_class = _node_modules()
    publisher, got = raw_probe(ros, 'my/in', 'my/out')
    ros.start(node_class, {'rate': 100.0, 'keep_reported_velocity': True},
              args=('-r', 'joint_states:=my/in', '-r', 'joint_states_filled:=my/out'))
    t0 = 1_700_000_000 * 10 ** 9
    messages = [encode([], t0 + k * 10 ** 7, [0.01 * k, 0.2], velocity=[math.nan, 3.5])
                for k in range(20)]
    play_lockstep(publisher, got, messages)

    last = decode_joint_state(got[-1])
    assert last.name == ()
    assert math.isfinite(last.velocity[0])
    assert last.velocity[0] == pytest.approx(1.0, abs=0.3)
    assert last.velocity[1] == 3.5, 'a finite reported velocity is kept'


@pytest.mark.ros
def test_node_drops_bad_messages_and_counts_them_in_diagnostics(ros):
    from diagnostic_msgs.msg import DiagnosticArray

    node_class = _node_modules()
    publisher, got = raw_probe(ros)
    statuses = []
    ros.nodes[-1].create_subscription(DiagnosticArray, '/diagnostics', statuses.append, 10)
    node = ros.start(node_class, {'diagnostics_period': 0.05})
    t0 = 1_700_000_000 * 10 ** 9
    play_lockstep(publisher, got, [encode(['a'], t0, [0.0])])
    publisher.publish(encode(['a'], t0 + 10 ** 6, [math.nan]))
    publisher.publish(b'\x00\x01\x00\x00\x01')  # cut short
    wait_for(lambda: node.filler.drops.total() == 2, TIMEOUT, 'two drops')

    def counted():
        mine = [s for a in statuses for s in a.status
                if s.name == 'velocity_filler: velocity filler']
        values = {kv.key: kv.value for kv in mine[-1].values} if mine else {}
        return values.get('dropped non_finite') == '1' and values.get(
            'dropped cdr_truncated') == '1'
    wait_for(counted, TIMEOUT, 'the drops in /diagnostics')
    assert len(got) == 1, 'nothing published for a bad message'


def run_node(*ros_args):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO_ROOT),
                                                       os.environ.get('PYTHONPATH', '')]))
    return subprocess.run([sys.executable, '-m', 'joint_observer.nodes.velocity_filler',
                           '--ros-args', *ros_args], capture_output=True, text=True,
                          timeout=60, env=env, check=False)


@pytest.mark.ros
@pytest.mark.parametrize(('args', 'topic'), [
    (('-r', 'joint_states_filled:=joint_states'), '/joint_states'),
    (('-r', '__ns:=/arm', '-r', 'joint_states_filled:=/arm/joint_states'), '/arm/joint_states'),
    (('-r', 'joint_states:=/x', '-r', 'joint_states_filled:=/x'), '/x'),
])
def test_node_refuses_to_publish_on_its_own_input(args, topic):
    pytest.importorskip('rclpy')
    done = run_node(*args)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert lines[0].startswith('velocity_filler: error: joint_states_filled and joint_states '
                               f'both resolve to {topic}:')


@pytest.mark.ros
def test_node_refuses_a_bad_parameter_naming_it():
    pytest.importorskip('rclpy')
    done = run_node('-p', 'encoder_noise:=[0.1, 0.2]')
    assert done.returncode == 2
    assert done.stderr.strip() == (
        "velocity_filler: error: parameter 'encoder_noise': [0.1, 0.2] is not allowed (give 1 "
        "value (every joint), or 1 per entry of joints ['*']); expected a list of numbers in "
        '[0, 1000] (rad)')


@pytest.mark.ros
def test_node_on_the_mixed_order_bag_gives_the_core_velocity_bit_for_bit(ros, tmp_path):
    node_class = _node_modules()
    bag = mixed_order_bag(tmp_path / 'mixed', seconds=0.4)
    states = [(stamp_ns(m.msg.header.stamp), m.raw)
              for m in read_messages(bag, ['/joint_states'])]
    params = {'rate': 500.0, 'encoder_noise': [1e-3], 'process_noise': [1.0],
              'max_future': 1e9}
    publisher, got = raw_probe(ros)
    ros.start(node_class, params)
    play_lockstep(publisher, got, [raw for _, raw in states])

    core = fill_all(filler(**params), states)
    assert len(got) == len(core) == len(states)
    for out, (_, names, _, velocity) in zip(got, core, strict=True):
        filled = decode_joint_state(out)
        assert filled.name == names
        assert filled.velocity.tobytes() == velocity.tobytes()
