"""Bulk JointState I/O (joint_observer.bags.bulk): bit for bit against the per-message paths."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from joint_observer import cdr
from joint_observer.bags import (
    TYPESTORE,
    BagWriter,
    bag_info,
    bag_topics,
    msg_class,
    read_messages,
    read_messages_tolerant,
)
from joint_observer.bags.bulk import (
    BulkBagWriter,
    JointStateArrays,
    RawMessages,
    encode_joint_states,
    read_joint_state_arrays,
    write_raw_bag,
)
from joint_observer.cli import main
from joint_observer.core.errors import BagError

if TYPE_CHECKING:
    from joint_observer.bags import BagMessage

REPO_BAGS = sorted(p.parent for p in Path(__file__).resolve().parent.parent.glob(
    'bags/*/metadata.yaml'))
JOINT_STATE = 'sensor_msgs/msg/JointState'
T0 = 1_700_000_000_000_000_000
DT = 1_000_000
JointState = msg_class(JOINT_STATE)
Header = msg_class('std_msgs/msg/Header')
Time = msg_class('builtin_interfaces/msg/Time')


def bits(values: object) -> list[int]:
    """The int64 bits of float64 values, so NaN == NaN and -0.0 != 0.0."""
    return np.asarray(values, np.float64).view(np.int64).tolist()


def assert_row(arrays: JointStateArrays, i: int, log_time: int, msg: object) -> None:
    """Row ``i`` holds this message (a rosbags or cdr.py JointState), bit for bit."""
    stamp = msg.header.stamp  # type: ignore[attr-defined]
    assert arrays.error[i] == 0
    assert arrays.log_time[i] == log_time
    assert arrays.stamp[i] == stamp.sec * 1_000_000_000 + stamp.nanosec
    assert arrays.name_sets[arrays.name_index[i]] == tuple(msg.name)  # type: ignore[attr-defined]
    for field in cdr.FIELDS:
        values = np.asarray(getattr(msg, field))
        n = int(getattr(arrays, f'{field}_length')[i])
        assert n == len(values), field
        row = getattr(arrays, field)[i]
        assert bits(row[:n]) == bits(values), field
        assert np.isnan(row[n:]).all(), field


def assert_same_as_tolerant(arrays: JointStateArrays, messages: list[BagMessage]) -> None:
    """The arrays hold exactly the tolerant reader's messages, in its order."""
    assert len(arrays) == len(messages)
    for i, message in enumerate(messages):
        assert_row(arrays, i, message.log_time, message.msg)


def joint_states_of(bag: Path) -> list[str]:
    """The JointState topics of a bag."""
    return sorted(n for n, t in bag_topics(bag).items() if t.msgtype == JOINT_STATE)


@pytest.mark.parametrize('bag', REPO_BAGS, ids=lambda p: p.name)
def test_bulk_reader_equals_tolerant_reader_on_every_repo_bag(bag: Path) -> None:
    topics = joint_states_of(bag)
    assert topics
    for topic in topics:
        arrays, report = read_joint_state_arrays(bag, topic)
        messages, expected = read_messages_tolerant(bag, [topic])
        assert arrays.bulk  # the bulk path, not the fallback, read it
        assert str(report) == str(expected)
        assert_same_as_tolerant(arrays, messages)


def rosbags_joint_state(i: int, names: list[str], *, width: int | None = None) -> object:
    """A JointState with distinct, seeded values; ``width`` values per field if given."""
    rng = np.random.default_rng(i)
    n = len(names) if width is None else width
    stamp = T0 + i * DT - 7 * DT * (i % 3)
    return JointState(
        header=Header(stamp=Time(sec=stamp // 10**9, nanosec=stamp % 10**9), frame_id=f'f{i % 2}'),
        name=names, position=rng.normal(size=n), velocity=rng.normal(size=n if i % 4 else 0),
        effort=np.array([-0.0, np.nan, np.inf][:n] + [0.5] * max(0, n - 3)))


def pack(raws: list[bytes]) -> tuple[np.ndarray, np.ndarray]:
    """One buffer and offsets of these messages."""
    offsets = np.cumsum([0] + [len(r) for r in raws]).astype(np.int64)
    return np.frombuffer(b''.join(raws), np.uint8), offsets


def mixed_messages(count: int) -> tuple[list[int], list[bytes]]:
    """Log times (ties, not in order) and CDR of varied JointStates.

    The names change, are reordered, are empty (with 4 values); some are big-endian.
    """
    name_lists = [['a', 'b', 'c'], ['c', 'a', 'b'], [], ['a', 'b', 'c'], ['long_joint_name'] * 2]
    log_times, raws = [], []
    for i in range(count):
        names = name_lists[(i // 7) % len(name_lists)]
        msg = rosbags_joint_state(i, names, width=4 if not names else None)
        raw = bytes(TYPESTORE.serialize_cdr(msg, JOINT_STATE, little_endian=i % 5 != 0))
        log_times.append(T0 + (i // 3) * DT - (DT if i % 11 == 0 else 0))
        raws.append(raw)
    return log_times, raws


def test_bulk_reader_orders_and_decodes_a_mixed_bag_as_the_tolerant_reader(tmp_path: Path
                                                                            ) -> None:
    log_times, raws = mixed_messages(9000)  # about 4 chunks
    with BulkBagWriter(tmp_path / 'bag') as bag:
        bag.add_topic('/joint_states', JOINT_STATE, qos='sensor_data')
        bag.add_topic('/other', JOINT_STATE)
        for part in (0, 1):  # two batches: chunks that overlap in time, ties across chunks
            buffer, offsets = pack(raws[part::2])
            times = np.array(log_times[part::2], np.int64)
            bag.write_bulk({'/joint_states': RawMessages(times, buffer, offsets),
                            '/other': RawMessages(times[::-1].copy(), buffer, offsets)})
    for topic in ('/joint_states', 'other'):
        arrays, report = read_joint_state_arrays(tmp_path / 'bag', topic)
        messages, expected = read_messages_tolerant(tmp_path / 'bag', [topic])
        assert arrays.bulk
        assert report.complete
        assert str(report) == str(expected)
        assert_same_as_tolerant(arrays, messages)
        assert len(arrays.name_sets) == 4  # [] and the reordered list are sets of their own
        assert arrays.position.shape == (len(raws), 4)


def damaged(raw: bytes, how: int) -> bytes:
    """A message cdr.py refuses: truncated, XCDR2, a frame_id length 0, a non-UTF-8 name."""
    if how == 0:
        return raw[:30]
    if how == 1:
        return b'\x00\x07' + raw[2:]
    if how == 2:
        return raw[:12] + b'\x00\x00\x00\x00' + raw[16:]
    return raw.replace(b'b\x00', b'\xff\x00', 1)


def reason_code(raw: bytes) -> int:
    """0 if cdr.py decodes the message, else its reason's index + 1 in cdr.REASONS."""
    try:
        cdr.decode_joint_state(raw)
    except cdr.CdrError as err:
        return cdr.REASONS.index(err.reason) + 1
    return 0


def test_bulk_reader_flags_undecodable_messages_with_cdr_reasons(tmp_path: Path) -> None:
    log_times, raws = mixed_messages(400)
    bad = {17: 0, 18: 1, 60: 2, 61: 3, 62: 3, 200: 0}
    raws = [damaged(r, bad[i]) if i in bad else r for i, r in enumerate(raws)]
    buffer, offsets = pack(raws)
    write_raw_bag(tmp_path / 'bag', {'/joint_states': (
        JOINT_STATE, RawMessages(np.array(log_times, np.int64), buffer, offsets))})

    arrays, report = read_joint_state_arrays(tmp_path / 'bag', 'joint_states')

    order = np.argsort(log_times, kind='stable')
    assert arrays.log_time.tolist() == np.array(log_times)[order].tolist()
    for row, i in enumerate(order.tolist()):
        code = reason_code(raws[i])
        assert arrays.error[row] == code
        if code:
            assert arrays.name_index[row] == -1
            assert np.isnan(arrays.position[row]).all()
        else:
            assert_row(arrays, row, log_times[i], cdr.decode_joint_state(raws[i]))
    assert arrays.reasons() == {'cdr_truncated': 2, 'cdr_encoding': 1, 'cdr_malformed': 3}
    assert report.corrupt
    assert '6 messages' in report.detail


def test_encode_joint_states_gives_joint_state_encoder_bytes() -> None:
    names = ['shoulder', 'elbow', 'w']
    rng = np.random.default_rng(3)
    stamps = np.array([-1, 0, 1, T0, T0 + 999_999_999, 2**31 * 10**9 - 1], np.int64)
    values = rng.normal(size=(3, len(stamps), 3))
    values[0, 1, 0] = np.nan
    encoder = cdr.JointStateEncoder(names, frame_id='base')
    for present in ((0, 1, 2), (0,), (2,), ()):
        fields = [values[k] if k in present else None for k in range(3)]
        buffer, offsets = encode_joint_states(names, stamps, *fields, frame_id='base')
        for i, stamp in enumerate(stamps.tolist()):
            sec, nanosec = divmod(stamp, 10**9)
            one = [None if f is None else f[i] for f in fields]
            assert buffer[offsets[i]:offsets[i + 1]].tobytes() == encoder.encode(
                sec, nanosec, *one), (present, i)


def test_encode_joint_states_refuses_a_bad_stamp_or_shape() -> None:
    with pytest.raises(ValueError, match='int32'):
        encode_joint_states(['a'], np.array([2**31 * 10**9]), np.zeros((1, 1)))
    with pytest.raises(ValueError, match=r'position has shape \(2, 2\), expected \(2, 1\)'):
        encode_joint_states(['a'], np.array([0, 1]), np.zeros((2, 2)))


def written_bag(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A 7-joint, 3000-message bag written in bulk; its stamps and (3, T, 7) values."""
    rng = np.random.default_rng(7)
    stamps = T0 + np.arange(3000, dtype=np.int64) * DT
    values = rng.normal(size=(3, len(stamps), 7))
    buffer, offsets = encode_joint_states([f'j{k}' for k in range(7)], stamps, *values)
    counts = write_raw_bag(path, {'joint_states': (JOINT_STATE, RawMessages(
        stamps + 50_000, buffer, offsets))}, qos={'joint_states': 'sensor_data'},
        compression='zstd')
    assert counts == {'/joint_states': len(stamps)}
    return stamps, values, buffer


def test_written_bag_reads_back_bit_for_bit_with_rosbags_and_mcap_ros2(tmp_path: Path) -> None:
    stamps, values, _ = written_bag(tmp_path / 'bag')
    by_rosbags = list(read_messages(tmp_path / 'bag'))
    with (tmp_path / 'bag' / 'bag.mcap').open('rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        by_mcap = [(m.log_time, d) for _, _, m, d in reader.iter_decoded_messages()]
    assert len(by_rosbags) == len(by_mcap) == len(stamps)
    for i, (message, (log_time, decoded)) in enumerate(zip(by_rosbags, by_mcap, strict=True)):
        for msg, t in ((message.msg, message.log_time), (decoded, log_time)):
            assert t == stamps[i] + 50_000
            assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == stamps[i]
            assert list(msg.name) == [f'j{k}' for k in range(7)]
            for k, field in enumerate(cdr.FIELDS):
                assert bits(getattr(msg, field)) == bits(values[k, i])
    qos = bag_topics(tmp_path / 'bag')['/joint_states'].qos
    with BagWriter(tmp_path / 'ref') as ref:  # the same QoS as BagWriter stores
        ref.add_topic('joint_states', JOINT_STATE, qos='sensor_data')
    assert qos == bag_topics(tmp_path / 'ref')['/joint_states'].qos


def test_written_bag_is_read_by_info_and_the_bulk_reader(tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]
                                                        ) -> None:
    stamps, values, _ = written_bag(tmp_path / 'bag')
    info = bag_info(tmp_path / 'bag')
    assert info.message_count == len(stamps)
    assert info.topics['/joint_states'].rate_hz == pytest.approx(1000.0)
    assert main(['info', str(tmp_path / 'bag')]) == 0
    assert f'Count: {len(stamps)}' in capsys.readouterr().out
    arrays, report = read_joint_state_arrays(tmp_path / 'bag', 'joint_states')
    assert arrays.bulk
    assert report.complete
    assert arrays.stamp.tolist() == stamps.tolist()
    assert bits(arrays.velocity) == bits(values[1])


def test_bulk_writer_refuses_an_existing_bag_and_bad_arrays(tmp_path: Path) -> None:
    written_bag(tmp_path / 'bag')
    topic = {'/j': (JOINT_STATE, RawMessages(np.array([1]), b'\x00\x01\x00\x00', [0, 4]))}
    with pytest.raises(BagError, match='exists already, not overwriting'):
        write_raw_bag(tmp_path / 'bag', topic)
    write_raw_bag(tmp_path / 'bag', topic, force=True)
    assert bag_info(tmp_path / 'bag').message_count == 1
    with pytest.raises(BagError, match=r'offsets must rise by >= 4 bytes'):
        write_raw_bag(tmp_path / 'b2', {'/j': (JOINT_STATE, RawMessages(
            np.array([1, 2]), b'\x00\x01\x00\x00', [0, 4, 4]))})
    with pytest.raises(BagError, match=r'log times must be ns in \[0, 2\*\*63\)'):
        write_raw_bag(tmp_path / 'b3', {'/j': (JOINT_STATE, RawMessages(
            np.array([-1]), b'\x00\x01\x00\x00', [0, 4]))})


def test_bulk_reader_falls_back_to_the_tolerant_reader(tmp_path: Path) -> None:
    with BagWriter(tmp_path / 'sqlite', storage='sqlite3') as bag:
        bag.add_topic('joint_states', JOINT_STATE)
        for i in range(20):
            bag.write('joint_states', T0 + i * DT, rosbags_joint_state(i, ['a', 'b']))
    _, _, _ = written_bag(tmp_path / 'cut')
    mcap = tmp_path / 'cut' / 'cut.mcap'
    mcap.write_bytes(mcap.read_bytes()[:200_000])  # the recorder died: no summary
    for bag in (tmp_path / 'sqlite', tmp_path / 'cut'):
        arrays, report = read_joint_state_arrays(bag, 'joint_states')
        messages, expected = read_messages_tolerant(bag, ['joint_states'])
        assert not arrays.bulk
        assert str(report) == str(expected)
        assert_same_as_tolerant(arrays, messages)
    assert report.truncated
    with pytest.raises(BagError, match='not in the bag'):
        read_joint_state_arrays(tmp_path / 'sqlite', 'no_such_topic')
    with pytest.raises(BagError, match='expected sensor_msgs/msg/JointState'):
        read_joint_state_arrays(REPO_BAGS[0].parent / 'arm_7dof', 'effort_commands')
