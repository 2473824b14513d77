"""The real-robot bags of scripts/make_robot_bags.py: reproducible, and as robots record them.

``arm_6dof_500hz`` and ``wheel_base_50hz`` stand in for bags recorded by other people:
jittered stamps, encoders on their count lattice, joints listed in changing order, a
topic of a type the Jazzy typestore does not know and whose definition the bag lacks.
"""

from __future__ import annotations

import functools
import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.exceptions import DecoderNotFoundError
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from joint_observer.bags import TYPESTORE, bag_info, format_info, read_messages
from joint_observer.core.errors import BagError

REPO_ROOT = Path(__file__).resolve().parent.parent
SCRIPT = REPO_ROOT / 'scripts' / 'make_robot_bags.py'
ARM = REPO_ROOT / 'bags' / 'arm_6dof_500hz'
WHEELS = REPO_ROOT / 'bags' / 'wheel_base_50hz'
UNKNOWN = '/dynamic_joint_states'
MAX_BYTES = 2_500_000


def _load_script():
    spec = importlib.util.spec_from_file_location('make_robot_bags', SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


gen = _load_script()


@pytest.fixture(scope='module')
def regenerated(tmp_path_factory):
    """The bags as the documented command writes them now, into a fresh folder."""
    out = tmp_path_factory.mktemp('robot_bags')
    env = {**os.environ, 'PYTHONPATH': os.pathsep.join(
        [str(REPO_ROOT), *filter(None, [os.environ.get('PYTHONPATH')])])}
    result = subprocess.run([sys.executable, str(SCRIPT), '--out', str(out)], cwd=REPO_ROOT,
                            env=env, capture_output=True, text=True, timeout=300, check=False)
    assert result.returncode == 0, result.stderr
    return out


def mcap_file(bag: Path) -> Path:
    return bag / f'{bag.name}.mcap'


def raw_messages(bag: Path) -> list[tuple[str, int, int, bytes]]:
    """Every message as an outside reader sees it: topic, log time, publish time, bytes."""
    with mcap_file(bag).open('rb') as stream:
        return [(channel.topic, m.log_time, m.publish_time, m.data)
                for _, channel, m in make_reader(stream).iter_messages(log_time_order=False)]


@functools.cache
def messages(bag: Path, topic: str) -> tuple:
    return tuple(read_messages(bag, [topic]))


def stamps(bag: Path, topic: str) -> np.ndarray:
    return np.array([m.msg.header.stamp.sec * 10**9 + m.msg.header.stamp.nanosec
                     for m in messages(bag, topic)])


def by_name(bag: Path, topic: str, field: str, names: list[str]) -> np.ndarray:
    """(samples, joints) of a JointState field, in ``names`` order whatever the message's."""
    rows = []
    for m in messages(bag, topic):
        values = dict(zip(m.msg.name, getattr(m.msg, field), strict=True))
        rows.append([values[n] for n in names])
    return np.array(rows)


# -- reproducible ------------------------------------------------------------------------------
@pytest.mark.parametrize('bag', [ARM, WHEELS], ids=lambda b: b.name)
def test_committed_bag_holds_the_messages_the_script_writes_again(bag, regenerated):
    again = regenerated / bag.name
    assert raw_messages(again) == raw_messages(bag)
    meta = [yaml.safe_load((b / 'metadata.yaml').read_text()) for b in (bag, again)]
    assert meta[0] == meta[1]


def test_the_script_refuses_to_overwrite_a_bag_without_force(regenerated, capsys):
    assert gen.main(['--out', str(regenerated)]) == 1
    assert 'exists already, not overwriting (use --force)' in capsys.readouterr().err


@pytest.mark.parametrize('bag', [ARM, WHEELS], ids=lambda b: b.name)
def test_bag_stays_small(bag):
    assert mcap_file(bag).stat().st_size < MAX_BYTES


# -- valid rosbag2 MCAP, read from the outside ---------------------------------------------------
@pytest.mark.parametrize('bag', [ARM, WHEELS], ids=lambda b: b.name)
def test_mcap_library_decodes_every_known_topic_and_counts_agree_with_metadata(bag):
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    expected = {t['topic_metadata']['name']: t['message_count']
                for t in meta['topics_with_message_count']}
    with mcap_file(bag).open('rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        counts = {summary.channels[c].topic: n
                  for c, n in summary.statistics.channel_message_counts.items()}
        decoded = {}
        known = [t for t in expected if t != UNKNOWN]
        for _, channel, _, msg in reader.iter_decoded_messages(topics=known):
            decoded[channel.topic] = decoded.get(channel.topic, 0) + 1
            assert msg is not None
    assert counts == expected
    assert decoded == {t: expected[t] for t in known}
    assert meta['version'] == 9
    assert summary.statistics.message_count == meta['message_count']


def test_unknown_topic_has_an_empty_schema_and_no_outside_decoder():
    with mcap_file(ARM).open('rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        (channel,) = [c for c in summary.channels.values() if c.topic == UNKNOWN]
        schema = summary.schemas[channel.schema_id]
        assert (schema.name, schema.encoding, schema.data) == (gen.DYNAMIC_JOINT_STATE, '', b'')
        with pytest.raises(DecoderNotFoundError):
            next(reader.iter_decoded_messages(topics=[UNKNOWN]))


def test_unknown_type_is_not_in_the_jazzy_typestore_and_the_reader_names_it():
    assert gen.DYNAMIC_JOINT_STATE not in TYPESTORE.types
    with pytest.raises(BagError, match=r"unknown message type 'control_msgs/msg/DynamicJointSta"
                                       r"te' on topic '/dynamic_joint_states'"):
        list(read_messages(ARM))
    assert len(messages(ARM, '/joint_states')) == 10_000


def test_unknown_topic_is_the_cdr_of_the_joint_states_it_mirrors():
    store = gen.control_msgs_store()
    names = sorted(gen.ARM_JOINTS)
    position = by_name(ARM, '/joint_states', 'position', names)
    index = {s: i for i, s in enumerate(stamps(ARM, '/joint_states'))}
    with mcap_file(ARM).open('rb') as stream:
        raw = [m.data for _, _, m in make_reader(stream).iter_messages(topics=[UNKNOWN])]
    assert len(raw) == 1000
    for data in raw[::97]:
        msg = store.deserialize_cdr(data, gen.DYNAMIC_JOINT_STATE)
        stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        assert list(msg.joint_names) == names
        assert [v.values[0] for v in msg.interface_values] == list(position[index[stamp]])


def test_info_describes_the_arm_with_its_unknown_topic():
    info = bag_info(ARM)
    assert info.topics[UNKNOWN].msgtype == gen.DYNAMIC_JOINT_STATE
    assert info.topics[UNKNOWN].count == 1000
    assert info.message_count == 23_000
    text = format_info(info)
    assert 'Topic: /dynamic_joint_states | Type: control_msgs/msg/DynamicJointState' in text
    assert 'Topic: /tf | Type: tf2_msgs/msg/TFMessage | Count: 2000' in text


# -- as a robot records them ---------------------------------------------------------------------
@pytest.mark.parametrize(('bag', 'rate', 'jitter'), [(ARM, 500.0, 0.15), (WHEELS, 50.0, 0.2)],
                         ids=['arm', 'wheels'])
def test_stamps_jitter_around_the_nominal_rate(bag, rate, jitter):
    dt = np.diff(stamps(bag, '/joint_states')) * rate / 1e9  # in nominal periods
    assert dt.mean() == pytest.approx(1.0, abs=1e-3)
    assert dt.min() < 1 - 1.5 * jitter
    assert dt.max() > 1 + 1.5 * jitter
    # each sample time moves by U(-jitter, +jitter) periods: dt's spread is jitter sqrt(2/3)
    assert dt.std() == pytest.approx(jitter * np.sqrt(2 / 3), rel=0.05)
    assert dt.min() > 0


@pytest.mark.parametrize('bag', [ARM, WHEELS], ids=lambda b: b.name)
def test_log_time_is_stamp_plus_transport_delay_and_keeps_stamp_order(bag):
    for topic in ('/joint_states', '/joint_states_true'):
        log = np.array([m.log_time for m in messages(bag, topic)])
        delay = log - stamps(bag, topic)
        assert delay.min() > 0
        assert delay.max() < 6e6  # ns
        assert len(np.unique(delay)) > 100
        assert np.all(np.diff(stamps(bag, topic)) > 0)


@pytest.mark.parametrize('bag', [ARM, WHEELS], ids=lambda b: b.name)
def test_truth_and_measurement_share_stamps(bag):
    assert np.array_equal(stamps(bag, '/joint_states'), stamps(bag, '/joint_states_true'))


def test_arm_joint_order_changes_and_starts_alphabetical():
    orders = [tuple(m.msg.name) for m in messages(ARM, '/joint_states')]
    assert all(sorted(o) == sorted(gen.ARM_JOINTS) for o in orders)
    changes = [i for i in range(1, len(orders)) if orders[i] != orders[i - 1]]
    assert len(changes) >= 4
    assert orders[0] == tuple(sorted(gen.ARM_JOINTS))
    assert changes[0] >= 1000  # 2 s and more in alphabetical order
    assert tuple(gen.ARM_JOINTS) in orders
    assert {tuple(m.msg.name) for m in messages(ARM, '/joint_states_true')} == {
        tuple(gen.ARM_JOINTS)}


@pytest.mark.parametrize(('bag', 'names', 'counts'), [
    (ARM, gen.ARM_JOINTS, 2**16), (WHEELS, gen.WHEELS, 4096)], ids=['arm', 'wheels'])
def test_positions_lie_on_the_encoder_lattice_near_the_truth(bag, names, counts):
    step = 2 * np.pi / counts
    measured = by_name(bag, '/joint_states', 'position', names) / step
    truth = by_name(bag, '/joint_states_true', 'position', names) / step
    assert np.abs(measured - np.round(measured)).max() < 1e-6
    error = measured - truth  # in counts: rounding plus the reading's noise
    assert np.abs(error).max() < 4
    assert 0.25 < error.std() < 0.8


def test_arm_velocity_is_the_drivers_finite_difference_of_its_readings():
    position = by_name(ARM, '/joint_states', 'position', gen.ARM_JOINTS)
    velocity = by_name(ARM, '/joint_states', 'velocity', gen.ARM_JOINTS)
    dt = np.diff(stamps(ARM, '/joint_states')) / 1e9
    np.testing.assert_allclose(velocity[1:], np.diff(position, axis=0) / dt[:, None],
                               rtol=1e-6, atol=1e-6)
    truth = by_name(ARM, '/joint_states_true', 'velocity', gen.ARM_JOINTS)
    assert np.abs(truth).max() > 1.0  # rad/s: the arm moves
    holding = np.abs(truth[:, :5]) < 1e-9  # wrist_3 has its sine
    assert holding.mean(axis=0).min() > 0.2  # and each joint holds between moves


def test_arm_effort_is_a_torque_per_joint():
    effort = by_name(ARM, '/joint_states', 'effort', gen.ARM_JOINTS)
    assert np.all(np.isfinite(effort))
    assert 10 < np.abs(effort[:, 1]).max() < 100  # N m: the shoulder lifts against gravity
    assert np.abs(effort[:, 5]).max() < 10


def test_wheel_base_reports_positions_only_and_they_grow_unbounded():
    msgs = messages(WHEELS, '/joint_states')
    assert len(msgs) == 3000
    assert all(len(m.msg.velocity) == 0 and len(m.msg.effort) == 0 for m in msgs)
    position = by_name(WHEELS, '/joint_states', 'position', gen.WHEELS)
    assert position.max() > 30 * 2 * np.pi


def test_wheel_base_drives_accelerates_cruises_turns_and_stops():
    rate = by_name(WHEELS, '/joint_states_true', 'velocity', gen.WHEELS)  # rad/s
    t = (stamps(WHEELS, '/joint_states_true') - gen.EPOCH_NS) / 1e9
    assert np.abs(rate[t < 2]).max() == 0
    assert rate[(t > 6) & (t < 15)] == pytest.approx(8.0)  # 0.8 m/s on 0.1 m wheels
    turning = rate[(t > 18) & (t < 25)]
    assert np.all(turning[:, 1] > turning[:, 0])  # left turn: the right wheel runs faster
    spin = rate[(t > 43) & (t < 43.5)]
    assert np.all(spin[:, 0] * spin[:, 1] < 0)  # in place: the wheels turn opposite ways
    assert np.abs(rate[t > 52]).max() < 1e-12
