"""The real-robot bags of scripts/make_robot_bags.py: reproducible, and as robots record them.

The model-free estimate on every one is never worse than finite differences (issue 20).

``arm_6dof_500hz`` and ``wheel_base_50hz`` stand in for bags recorded by other people:
jittered stamps, encoders on their count lattice, joints listed in changing order, a
topic of a type the Jazzy typestore does not know and whose definition the bag lacks. The
four more (issue 20) have the shapes that made the model-free estimate fail on others'
bags: constant speed then turns and stops (``diff_drive_30hz``), long still periods
(``moves_and_stops_100hz``), held samples and a repeating glitch value without names
(``servo_held_25hz``), ros2_control's NaN effort for 14 joints in a mixed order at 10 Hz
with sim-time stamps from 8 s (``ros2_control_sim_10hz``).
"""

from __future__ import annotations

import functools
import importlib.util
import os
import platform
import subprocess
import sys
from pathlib import Path

import cpu_targets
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
BAGS = REPO_ROOT / 'bags'
ARM = BAGS / 'arm_6dof_500hz'
WHEELS = BAGS / 'wheel_base_50hz'
DIFF = BAGS / 'diff_drive_30hz'
STILL = BAGS / 'moves_and_stops_100hz'
SERVO = BAGS / 'servo_held_25hz'
SIM = BAGS / 'ros2_control_sim_10hz'
UNKNOWN = '/dynamic_joint_states'
MAX_BYTES = 2_500_000  # the first two; the four of issue 20 are kept under 1.5 MB
NEW_MAX_BYTES = 1_500_000


def _load_script(path: Path, name: str):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


gen = _load_script(SCRIPT, 'make_robot_bags')
table = _load_script(REPO_ROOT / 'scripts' / 'truth_table.py', 'truth_table')
ALL = [BAGS / name for name in gen.BAGS]
NEW = [DIFF, STILL, SERVO, SIM]

#: numpy's dispatch targets above x86-64-v2, by this numpy's names (a name numpy does not
#: know is ignored without a word, so the subprocess checks they are off)
NUMPY_TARGETS = tuple(cpu_targets.above_v2())
#: glibc's AVX2 and FMA variants of exp, log, ... (the Generator's ziggurat tails call them)
GLIBC_BASELINE = 'glibc.cpu.hwcaps=-AVX2,-FMA'
BASELINE_RUN = f"""
import runpy, sys
from numpy._core._multiarray_umath import __cpu_features__ as features
on = [t for t in {NUMPY_TARGETS!r} if features.get(t)]
if on:
    sys.exit(f'numpy still dispatches to {{on}}')
sys.argv = ['make_robot_bags.py', '--out', sys.argv[1]]
runpy.run_path({str(SCRIPT)!r}, run_name='__main__')
"""


@pytest.fixture(scope='module')
def regenerated(tmp_path_factory):
    """The bags as the documented command writes them now, into a fresh folder.

    On x86-64 the script runs with numpy's SIMD loops cut to the baseline and glibc's AVX2
    and FMA variants off, checked in the subprocess: the bags were written with this
    machine's own (X86_V3 and more where it has them), so equal bytes show the generator
    does not depend on them (issue 19).
    """
    out = tmp_path_factory.mktemp('robot_bags')
    env = {**os.environ, 'PYTHONPATH': os.pathsep.join(
        [str(REPO_ROOT), *filter(None, [os.environ.get('PYTHONPATH')])])}
    if platform.machine() in {'x86_64', 'AMD64'}:
        env |= {'NPY_DISABLE_CPU_FEATURES': ' '.join(NUMPY_TARGETS),
                'GLIBC_TUNABLES': GLIBC_BASELINE}
        command = [sys.executable, '-c', BASELINE_RUN, str(out)]
    else:
        command = [sys.executable, str(SCRIPT), '--out', str(out)]
    result = subprocess.run(command, cwd=REPO_ROOT, env=env, capture_output=True, text=True,
                            timeout=600, check=False)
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
@pytest.mark.parametrize('bag', ALL, ids=lambda b: b.name)
def test_committed_bag_holds_the_messages_the_script_writes_again(bag, regenerated):
    again = regenerated / bag.name
    assert raw_messages(again) == raw_messages(bag)
    meta = [yaml.safe_load((b / 'metadata.yaml').read_text()) for b in (bag, again)]
    assert meta[0] == meta[1]


def test_the_script_refuses_to_overwrite_a_bag_without_force(regenerated, capsys):
    assert gen.main(['--out', str(regenerated)]) == 1
    assert 'exists already, not overwriting (use --force)' in capsys.readouterr().err


@pytest.mark.parametrize('bag', ALL, ids=lambda b: b.name)
def test_bag_stays_small(bag):
    assert mcap_file(bag).stat().st_size < (NEW_MAX_BYTES if bag in NEW else MAX_BYTES)


# -- valid rosbag2 MCAP, read from the outside ---------------------------------------------------
@pytest.mark.parametrize('bag', ALL, ids=lambda b: b.name)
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


@pytest.mark.parametrize('bag', [b for b in ALL if b != SIM], ids=lambda b: b.name)
def test_log_time_is_stamp_plus_transport_delay_and_keeps_stamp_order(bag):
    for topic in ('/joint_states', '/joint_states_true'):
        log = np.array([m.log_time for m in messages(bag, topic)])
        delay = log - stamps(bag, topic)
        assert delay.min() > 0
        period = np.median(np.diff(stamps(bag, topic)))
        assert delay.max() < 0.6 * period  # ns: well within a period, so logs keep stamp order
        assert len(np.unique(delay)) > 100
        assert np.all(np.diff(stamps(bag, topic)) > 0)


@pytest.mark.parametrize('bag', ALL, ids=lambda b: b.name)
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


# -- the shapes of issue 20 ----------------------------------------------------------------------
def seconds(bag: Path, start: int = gen.EPOCH_NS) -> np.ndarray:
    return (stamps(bag, '/joint_states_true') - start) / 1e9


def test_diff_drive_holds_a_constant_speed_then_turns_and_stops():
    rate = by_name(DIFF, '/joint_states_true', 'velocity', gen.DIFF_WHEELS)
    t = seconds(DIFF)
    assert np.diff(stamps(DIFF, '/joint_states')).mean() == pytest.approx(1e9 / 30, rel=1e-3)
    cruise = rate[(t > 4) & (t < 39)]
    assert len(cruise) > 1000
    assert np.all(cruise == pytest.approx(1.3, abs=1e-12))  # 35 s at exactly 1.3 rad/s
    turning = rate[(t > 42) & (t < 54)]
    assert np.all(turning[:, 1] > turning[:, 0] + 0.9)  # one wheel faster: a left turn
    assert np.all(rate[(t > 81) & (t < 84)] == 0)
    assert np.abs(rate[t > 117]).max() == 0


def test_moves_and_stops_is_still_most_of_the_time():
    rate = by_name(STILL, '/joint_states_true', 'velocity', gen.STILL_JOINTS)
    still = rate == 0
    assert still.mean(axis=0).min() > 0.85
    runs = np.diff(np.flatnonzero(np.diff(still[:, 0].astype(int))))  # between changes
    assert runs.max() > 15 * 100  # a still period of more than 15 s at 100 Hz
    assert np.abs(rate).max() > 0.5


def test_servo_bag_has_no_names_and_holds_each_reading_for_6_or_7_samples():
    msgs = messages(SERVO, '/joint_states')
    assert all(len(m.msg.name) == 0 and len(m.msg.position) == 3 for m in msgs)
    position = np.array([m.msg.position for m in msgs])
    glitch = gen.SERVO_GLITCH[0]
    clean = position[:, [j for j in range(3) if j != glitch]]  # the joints without glitches
    changes = np.flatnonzero(np.any(np.diff(clean, axis=0) != 0, axis=1))
    held = np.diff(changes)  # samples between new readings, where the joints move
    assert np.median(held) in {6, 7}  # 25 Hz / 3.8 Hz = 6.6 samples per reading
    assert held.min() >= 5
    assert np.mean(np.diff(position[:, 0]) == 0) > 0.8


def test_servo_bag_reads_the_same_glitch_value_again_and_again():
    joint, value, count = gen.SERVO_GLITCH
    position = np.array([m.msg.position for m in messages(SERVO, '/joint_states')])
    truth = np.array([m.msg.position for m in messages(SERVO, '/joint_states_true')])
    bad = position[:, joint] == value
    assert np.count_nonzero(bad) == count
    assert np.abs(position[bad, joint] - truth[bad, joint]).min() > 0.5  # far off
    assert np.abs(position[~bad, joint] - truth[~bad, joint]).max() < 0.5


def test_ros2_control_bag_has_nan_effort_14_joints_in_a_mixed_order_at_10_hz():
    msgs = messages(SIM, '/joint_states')
    names = tuple(msgs[0].msg.name)
    assert len(names) == 14
    assert names != tuple(sorted(names))
    assert names != tuple(gen.MANIPULATOR_JOINTS)
    assert all(tuple(m.msg.name) == names for m in msgs)
    assert all(np.isnan(m.msg.effort).all() and len(m.msg.effort) == 14 for m in msgs)
    assert all(np.isfinite(m.msg.position).all() for m in msgs)
    dt = np.diff(stamps(SIM, '/joint_states')) / 1e9
    assert dt.mean() == pytest.approx(0.1, rel=1e-3)


def test_ros2_control_bag_is_stamped_in_sim_time_from_8_s_and_logged_in_wall_time():
    stamp = stamps(SIM, '/joint_states')
    assert 8e9 <= stamp[0] < 8.2e9
    assert np.all(np.diff(stamp) > 0)
    log = np.array([m.log_time for m in messages(SIM, '/joint_states')])
    assert log[0] >= gen.EPOCH_NS  # wall time: the recorder did not use sim time
    assert np.all(np.diff(log) > 0)


# -- never worse than finite differences, with no config (issue 20) ------------------------------
@functools.cache
def truth_rows(bag: Path) -> tuple:
    return tuple(table.bag_rows(bag))


def test_every_bag_with_truth_is_in_the_table():
    assert set(table.bags_with_truth()) == set(ALL)


#: per bag, the joints that miss the 0.5x bound, each with its floor in docs/TUNING.md: none
#: now. The gripper of ros2_control_sim_10hz (1 s closes at 10 Hz, still for 30 s around
#: them, 1 mrad of noise), 0.78-0.89x with one (or adapted) q, meets it with the no-config
#: default's bank of white-jerk filters (core.estimators.kalman_bank, 0.39-0.42x; docs/
#: TUNING.md, "The floor of ros2_control_sim_10hz"). A joint listed here must still meet its
#: 1.0x bound, and test_the_joints_that_miss_the_bound_still_miss_it fails when it meets 0.5x.
LAG_BOUND_NOT_MET: dict[str, frozenset[str]] = {}


def _failing(rows, bound=None) -> list[str]:
    return [f'{r.joint}: {r.estimate:.4g} / {r.finite_differences:.4g} rad/s = '
            f'{r.ratio:.3g}x (bound {bound or r.bound:g}x)'
            for r in rows if not r.ratio <= (bound or r.bound)]


@pytest.mark.parametrize('bag', ALL, ids=lambda b: b.name)
def test_model_free_velocity_rmse_at_most_finite_differences(bag):
    """At most 1.0x finite differences' velocity RMSE on every joint, 0.5x above quantization.

    0.5x where the encoder noise is above the quantization (scripts/truth_table.py prints
    the table, docs/TUNING.md has it).
    """
    rows = truth_rows(bag)
    assert {r.joint for r in rows} == {r.joint for r in rows if np.isfinite(r.estimate)}
    assert not _failing(rows, table.BOUND_BELOW), '\n'.join(_failing(rows, table.BOUND_BELOW))
    expected = LAG_BOUND_NOT_MET.get(bag.name, frozenset())
    failing = _failing([r for r in rows if r.joint not in expected])
    assert not failing, '\n'.join(failing)


def test_the_joints_that_miss_the_bound_still_miss_it():
    """LAG_BOUND_NOT_MET lists only joints that miss the 0.5x bound: one meeting it leaves it."""
    for name, joints in LAG_BOUND_NOT_MET.items():
        rows = [r for r in truth_rows(BAGS / name) if r.joint in joints]
        assert {r.joint for r in rows} == joints
        met = [f'{r.joint} ({r.ratio:.3g}x)' for r in rows if r.passes]
        assert not met, f'{name}: {", ".join(met)} meet the bound now: take them out'
