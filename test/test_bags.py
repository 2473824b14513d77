"""Bag reading and writing (joint_observer.bags): round trips, damage, errors, metadata."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from joint_observer.bags import (
    METADATA_VERSION,
    TYPESTORE,
    BagWriter,
    DamagedBagError,
    bag_info,
    bag_topics,
    find_topic,
    format_info,
    msg_class,
    read_messages,
    read_messages_tolerant,
)
from joint_observer.core.errors import BagError

JOINT_STATE = 'sensor_msgs/msg/JointState'
MULTI_ARRAY = 'std_msgs/msg/Float64MultiArray'
DIAGNOSTICS = 'diagnostic_msgs/msg/DiagnosticArray'
T0 = 1_700_000_000_000_000_000  # ns since epoch
DT = 1_000_000  # 1 ms in ns

Header = msg_class('std_msgs/msg/Header')
Time = msg_class('builtin_interfaces/msg/Time')
JointState = msg_class(JOINT_STATE)
MultiArray = msg_class(MULTI_ARRAY)
Layout = msg_class('std_msgs/msg/MultiArrayLayout')
Dimension = msg_class('std_msgs/msg/MultiArrayDimension')
DiagnosticArray = msg_class(DIAGNOSTICS)
DiagnosticStatus = msg_class('diagnostic_msgs/msg/DiagnosticStatus')
KeyValue = msg_class('diagnostic_msgs/msg/KeyValue')


def stamp(ns: int) -> object:
    """A builtin_interfaces/Time of ``ns`` nanoseconds since epoch."""
    sec, nsec = divmod(ns, 1_000_000_000)
    return Time(sec=sec, nanosec=nsec)


def joint_state(i: int, joints: int = 2) -> object:
    """Sample ``i``: q = 0.001 i + j (rad), qdot = -j (rad/s), effort = 0.5 i (N m) for joint j."""
    j = np.arange(joints, dtype=np.float64)
    return JointState(
        header=Header(stamp=stamp(T0 + i * DT), frame_id='base'),
        name=[f'joint_{k}' for k in range(joints)],
        position=0.001 * i + j,
        velocity=-j,
        effort=np.full(joints, 0.5 * i),
    )


def effort_command(i: int) -> object:
    """A Float64MultiArray of two efforts (N m), with a one-dimension layout."""
    return MultiArray(
        layout=Layout(dim=[Dimension(label='joints', size=2, stride=2)], data_offset=0),
        data=np.array([0.25 * i, -0.25 * i]),
    )


def diagnostics(i: int) -> object:
    """A DiagnosticArray with one status carrying an input rate."""
    status = DiagnosticStatus(
        level=1,
        name='observer: input',
        message='rate low',
        hardware_id='sim',
        values=[KeyValue(key='rate_hz', value=f'{900 + i}')],
    )
    return DiagnosticArray(header=Header(stamp=stamp(T0 + i * DT), frame_id=''), status=[status])


def write_joint_bag(path: Path, n: int, *, joints: int = 2, storage: str = 'mcap') -> Path:
    """Write ``n`` JointState samples 1 ms apart on /joint_states."""
    with BagWriter(path, storage=storage) as bag:
        bag.add_topic('joint_states', JOINT_STATE, qos='sensor_data')
        for i in range(n):
            bag.write('joint_states', T0 + i * DT, joint_state(i, joints))
    return path


def write_three_topic_bag(path: Path, storage: str = 'mcap') -> Path:
    """10 JointStates, 5 effort commands, 2 diagnostics, interleaved in time."""
    with BagWriter(path, storage=storage) as bag:
        bag.add_topic('/joint_states', JOINT_STATE, qos='sensor_data')
        bag.add_topic('/effort_commands', MULTI_ARRAY)
        bag.add_topic('/diagnostics', DIAGNOSTICS)
        for i in range(10):
            bag.write('/joint_states', T0 + i * DT, joint_state(i))
            if i % 2 == 1:
                bag.write('/effort_commands', T0 + i * DT + 1, effort_command(i))
            if i % 5 == 4:
                bag.write('/diagnostics', T0 + i * DT + 2, diagnostics(i))
    return path


def storage_file(bag: Path) -> Path:
    """The single storage file of a bag directory written by BagWriter."""
    (file,) = [f for f in bag.iterdir() if f.suffix in ('.mcap', '.db3')]
    return file


def assert_joint_state_equal(got: object, want: object) -> None:
    """Every field of two JointStates is equal."""
    assert (got.header.stamp.sec, got.header.stamp.nanosec) == (
        want.header.stamp.sec,
        want.header.stamp.nanosec,
    )
    assert got.header.frame_id == want.header.frame_id
    assert got.name == want.name
    np.testing.assert_array_equal(got.position, want.position)
    np.testing.assert_array_equal(got.velocity, want.velocity)
    np.testing.assert_array_equal(got.effort, want.effort)


# Round trips


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_round_trip_of_joint_state_multiarray_and_diagnostics(
    tmp_path: Path, storage: str
) -> None:
    bag = write_three_topic_bag(tmp_path / 'bag', storage)
    messages = list(read_messages(bag))

    assert len(messages) == 17
    assert [m.log_time for m in messages] == sorted(m.log_time for m in messages)
    joints = [m for m in messages if m.topic == '/joint_states']
    assert [m.log_time for m in joints] == [T0 + i * DT for i in range(10)]
    for i, message in enumerate(joints):
        assert message.msgtype == JOINT_STATE
        assert type(message.msg) is JointState
        assert_joint_state_equal(message.msg, joint_state(i))
        assert message.raw == bytes(TYPESTORE.serialize_cdr(joint_state(i), JOINT_STATE))

    commands = [m.msg for m in messages if m.topic == '/effort_commands']
    assert len(commands) == 5
    assert (commands[1].layout.dim[0].label, commands[1].layout.dim[0].size) == ('joints', 2)
    np.testing.assert_array_equal(commands[1].data, [0.75, -0.75])

    diags = [m.msg for m in messages if m.topic == '/diagnostics']
    assert len(diags) == 2
    status = diags[1].status[0]
    assert (status.level, status.name, status.message, status.hardware_id) == (
        1,
        'observer: input',
        'rate low',
        'sim',
    )
    assert (status.values[0].key, status.values[0].value) == ('rate_hz', '909')
    assert (diags[1].header.stamp.sec, diags[1].header.stamp.nanosec) == divmod(
        T0 + 9 * DT, 1_000_000_000
    )


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_metadata_is_version_9_with_storage_and_offered_qos(tmp_path: Path, storage: str) -> None:
    bag = write_three_topic_bag(tmp_path / 'bag', storage)
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']

    assert info['version'] == METADATA_VERSION == 9
    assert info['storage_identifier'] == storage
    assert info['relative_file_paths'] == [storage_file(bag).name]
    assert info['message_count'] == 17
    topics = {t['topic_metadata']['name']: t for t in info['topics_with_message_count']}
    assert {n: t['message_count'] for n, t in topics.items()} == {
        '/joint_states': 10,
        '/effort_commands': 5,
        '/diagnostics': 2,
    }
    sensor = topics['/joint_states']['topic_metadata']
    assert sensor['offered_qos_profiles'][0]['reliability'] == 'best_effort'
    assert sensor['offered_qos_profiles'][0]['durability'] == 'volatile'
    assert sensor['type_description_hash'] == TYPESTORE.hash_rihs01(JOINT_STATE)
    command = topics['/effort_commands']['topic_metadata']['offered_qos_profiles'][0]
    assert (command['reliability'], command['history'], command['depth']) == (
        'reliable',
        'keep_last',
        10,
    )


def test_independent_mcap_reader_sees_the_same_messages(tmp_path: Path) -> None:
    bag = write_three_topic_bag(tmp_path / 'bag')
    with storage_file(bag).open('rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        decoded = [
            (channel.topic, message.log_time, ros_msg)
            for _, channel, message, ros_msg in reader.iter_decoded_messages()
        ]

    counts = {
        summary.channels[c].topic: n for c, n in summary.statistics.channel_message_counts.items()
    }
    assert counts == {'/joint_states': 10, '/effort_commands': 5, '/diagnostics': 2}
    joints = [(t, m) for topic, t, m in decoded if topic == '/joint_states']
    assert [t for t, _ in joints] == [T0 + i * DT for i in range(10)]
    last = joints[-1][1]
    assert list(last.name) == ['joint_0', 'joint_1']
    assert list(last.position) == pytest.approx([0.009, 1.009])
    assert list(last.effort) == [4.5, 4.5]
    assert (last.header.stamp.sec, last.header.stamp.nanosec) == divmod(T0 + 9 * DT, 1_000_000_000)
    command = next(m for topic, _, m in decoded if topic == '/effort_commands')
    assert list(command.data) == [0.25, -0.25]
    assert (
        next(m for topic, _, m in decoded if topic == '/diagnostics').status[0].values[0].value
        == '904'
    )


def test_write_raw_of_serialized_bytes_gives_the_same_bag(tmp_path: Path) -> None:
    cooked = write_joint_bag(tmp_path / 'cooked', 20)
    with BagWriter(tmp_path / 'raw') as bag:
        bag.add_topic('/joint_states', JOINT_STATE, qos='sensor_data')
        for i in range(20):
            bag.write_raw(
                '/joint_states',
                T0 + i * DT,
                bytes(TYPESTORE.serialize_cdr(joint_state(i), JOINT_STATE)),
            )

    def content(path: Path) -> list[tuple[str, str, int, bytes]]:
        return [(m.topic, m.msgtype, m.log_time, m.raw) for m in read_messages(path)]

    assert len(content(cooked)) == 20
    assert content(tmp_path / 'raw') == content(cooked)
    assert bag_topics(tmp_path / 'raw') == bag_topics(cooked)


def test_folder_without_metadata_reads_its_single_mcap(tmp_path: Path) -> None:
    bag = write_joint_bag(tmp_path / 'bag', 5)
    (bag / 'metadata.yaml').unlink()
    assert [m.log_time for m in read_messages(bag)] == [T0 + i * DT for i in range(5)]
    assert len(list(read_messages(storage_file(bag)))) == 5


def test_type_unknown_to_jazzy_is_read_with_the_definition_in_the_bag(tmp_path: Path) -> None:
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg('float64 x\nstring label', 'acme_msgs/msg/Widget'))
    widget = store.types['acme_msgs/msg/Widget']
    with Writer(tmp_path / 'bag', version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connection = writer.add_connection('/widget', 'acme_msgs/msg/Widget', typestore=store)
        writer.write(
            connection, 7, store.serialize_cdr(widget(x=1.5, label='hi'), 'acme_msgs/msg/Widget')
        )

    (message,) = read_messages(tmp_path / 'bag')
    assert (message.msgtype, message.log_time, message.msg.x, message.msg.label) == (
        'acme_msgs/msg/Widget',
        7,
        1.5,
        'hi',
    )


def test_topic_filter_reads_only_those_topics_and_refuses_missing_ones(tmp_path: Path) -> None:
    bag = write_three_topic_bag(tmp_path / 'bag')
    assert {m.topic for m in read_messages(bag, ['effort_commands'])} == {'/effort_commands'}
    assert len(list(read_messages(bag, ['/joint_states', '/diagnostics']))) == 12
    with pytest.raises(
        BagError, match=r"topics \['/odom'\] are not in the bag; topics there: /diagnostics"
    ):
        list(read_messages(bag, ['/odom']))


# Writing: overwrite protection and bad input


def test_writer_refuses_to_overwrite_an_existing_bag(tmp_path: Path) -> None:
    bag = write_joint_bag(tmp_path / 'bag', 3)
    with pytest.raises(BagError, match=r'bag exists already, not overwriting \(use --force\)$'):
        BagWriter(bag)
    assert len(list(read_messages(bag))) == 3


def test_force_replaces_the_old_bag(tmp_path: Path) -> None:
    bag = write_three_topic_bag(tmp_path / 'bag')
    with BagWriter(bag, force=True) as writer:
        writer.add_topic('/effort_commands', MULTI_ARRAY)
        writer.write('/effort_commands', T0, effort_command(4))

    (message,) = read_messages(bag)
    assert message.topic == '/effort_commands'
    np.testing.assert_array_equal(message.msg.data, [1.0, -1.0])
    assert set(bag_topics(bag)) == {'/effort_commands'}


def test_force_refuses_to_remove_a_folder_that_is_not_a_bag(tmp_path: Path) -> None:
    folder = tmp_path / 'work'
    (folder / 'src').mkdir(parents=True)
    (folder / 'notes.txt').write_text('keep me')
    with pytest.raises(BagError, match=r'is not a bag directory .* not removing it'):
        BagWriter(folder, force=True).open()
    assert (folder / 'notes.txt').read_text() == 'keep me'


def test_writer_refuses_unknown_types_unadded_topics_and_bad_messages(tmp_path: Path) -> None:
    with BagWriter(tmp_path / 'bag') as bag:
        with pytest.raises(BagError, match="unknown message type 'acme_msgs/msg/Widget'"):
            bag.add_topic('/widget', 'acme_msgs/msg/Widget')
        bag.add_topic('/joint_states', JOINT_STATE)
        with pytest.raises(
            BagError, match=r"topic '/odom' was not added.*added: \['/joint_states'\]"
        ):
            bag.write('/odom', T0, joint_state(0))
        with pytest.raises(
            BagError,
            match='carries sensor_msgs/msg/JointState, found a std_msgs/msg/Float64MultiArray',
        ):
            bag.write('/joint_states', T0, effort_command(0))
        with pytest.raises(BagError, match="topic '/joint_states' was added already"):
            bag.add_topic('joint_states', JOINT_STATE)
        with pytest.raises(BagError, match="QoS 'fast' is not known"):
            bag.add_topic('/other', JOINT_STATE, qos='fast')
        with pytest.raises(BagError, match='not CDR: expected >= 4 bytes, found 2 bytes'):
            bag.write_raw('/joint_states', T0, b'\x00\x01')
        for bad_time in (-1, 1.5, True, 2**63):
            with pytest.raises(BagError, match=r'log time .* must be an integer of ns'):
                bag.write('/joint_states', bad_time, joint_state(0))
        bag.write('/joint_states', T0, joint_state(0))
        bag.write('/joint_states', np.int64(T0 + DT), joint_state(1))
    assert bag_topics(tmp_path / 'bag')['/joint_states'].count == 2


def test_writer_that_is_not_open_refuses_to_write(tmp_path: Path) -> None:
    writer = BagWriter(tmp_path / 'bag')
    with pytest.raises(BagError, match='the bag is not open'):
        writer.add_topic('/joint_states', JOINT_STATE)
    assert not (tmp_path / 'bag').exists()


def test_writer_refuses_an_unknown_storage(tmp_path: Path) -> None:
    with pytest.raises(
        BagError, match="storage 'rosbag1' is not supported: expected 'mcap' or 'sqlite3'"
    ):
        BagWriter(tmp_path / 'bag', storage='rosbag1')


# Damaged files


def chunk_spans(file: Path) -> list[tuple[int, int]]:
    """(start offset, length) of each chunk of an MCAP file, from its summary."""
    with file.open('rb') as stream:
        return [
            (c.chunk_start_offset, c.chunk_length)
            for c in make_reader(stream).get_summary().chunk_indexes
        ]


@pytest.mark.parametrize(
    ('joints', 'n', 'chunk', 'fraction'),
    [
        (2, 300, 0, 0.5),  # one chunk, cut in the middle
        (2, 300, 0, 0.999),  # one chunk, cut just before its end
        (64, 1000, 1, 0.3),  # three chunks, cut in the second
    ],
)
def test_truncated_mcap_returns_the_complete_prefix_and_says_so(
    tmp_path: Path,
    joints: int,
    n: int,
    chunk: int,
    fraction: float,
) -> None:
    bag = write_joint_bag(tmp_path / 'bag', n, joints=joints)
    file = storage_file(bag)
    start, length = chunk_spans(file)[chunk]
    file.write_bytes(file.read_bytes()[: start + int(length * fraction)])

    with pytest.raises(DamagedBagError, match=r'corrupt or truncated.*read_messages_tolerant'):
        list(read_messages(bag))
    messages, report = read_messages_tolerant(bag)

    k = len(messages)
    assert 0 < k < n
    assert (report.truncated, report.complete, report.corrupt) == (True, False, False)
    assert (report.messages, report.expected) == (k, n)
    assert 'truncated at byte' in report.detail
    assert [m.log_time for m in messages] == [T0 + i * DT for i in range(k)]
    for i in (0, k - 1):
        assert_joint_state_equal(messages[i].msg, joint_state(i, joints))


def test_mcap_cut_after_its_messages_keeps_all_of_them(tmp_path: Path) -> None:
    bag = write_joint_bag(tmp_path / 'bag', 50)
    file = storage_file(bag)
    file.write_bytes(file.read_bytes()[:-30])  # footer and end magic gone, data intact

    messages, report = read_messages_tolerant(bag)
    assert report.truncated
    assert (len(messages), report.expected) == (50, 50)


def test_corrupt_chunk_stops_at_the_damage_and_reports_corrupt(tmp_path: Path) -> None:
    n = 1000
    bag = write_joint_bag(tmp_path / 'bag', n, joints=64)
    file = storage_file(bag)
    chunks = chunk_spans(file)
    assert len(chunks) >= 2
    data = bytearray(file.read_bytes())
    start = chunks[1][0] + 200  # inside the first message of the second chunk
    data[start : start + 60] = b'\xff' * 60
    file.write_bytes(bytes(data))

    with pytest.raises(DamagedBagError, match=r'corrupt after [1-9][0-9]* good messages'):
        list(read_messages(bag))
    messages, report = read_messages_tolerant(bag)
    assert report.corrupt
    assert 0 < len(messages) < n
    assert [m.log_time for m in messages] == [T0 + i * DT for i in range(len(messages))]


def test_damaged_sqlite3_bag_reports_corrupt_with_what_was_read(tmp_path: Path) -> None:
    n = 500
    bag = write_joint_bag(tmp_path / 'bag', n, storage='sqlite3')
    file = storage_file(bag)
    data = bytearray(file.read_bytes())
    data[len(data) // 2 : len(data) // 2 + 4096] = b'\xa5' * 4096
    file.write_bytes(bytes(data))

    with pytest.raises(DamagedBagError, match='sqlite3 bag, it is corrupt'):
        list(read_messages(bag))
    messages, report = read_messages_tolerant(bag)
    assert (report.corrupt, report.expected) == (True, n)
    assert len(messages) < n
    assert [m.log_time for m in messages] == [T0 + i * DT for i in range(len(messages))]


def test_intact_bag_reads_complete_with_the_tolerant_reader(tmp_path: Path) -> None:
    bag = write_three_topic_bag(tmp_path / 'bag')
    messages, report = read_messages_tolerant(bag, ['/joint_states'])
    assert (report.complete, report.detail) == (True, '')
    assert (len(messages), report.messages, report.expected) == (10, 10, 10)
    assert str(report) == f'{bag}: complete, read 10 of 10 messages'


# Paths that are not bags


def test_random_garbage_file_is_refused(tmp_path: Path) -> None:
    garbage = np.random.default_rng(7).integers(0, 256, 4096, dtype=np.uint8).tobytes()
    (tmp_path / 'noise.mcap').write_bytes(garbage)
    (tmp_path / 'noise.bin').write_bytes(garbage)
    with pytest.raises(
        BagError, match=r'noise.mcap is not a valid mcap file: expected it to start with'
    ):
        list(read_messages(tmp_path / 'noise.mcap'))
    with pytest.raises(BagError, match=r'noise.mcap is not a valid mcap file'):
        read_messages_tolerant(tmp_path / 'noise.mcap')
    with pytest.raises(
        BagError, match=r"noise.bin is not a bag: expected .* found a file with suffix '.bin'"
    ):
        bag_info(tmp_path / 'noise.bin')


def test_bag_whose_mcap_is_garbage_is_refused(tmp_path: Path) -> None:
    bag = write_joint_bag(tmp_path / 'bag', 3)
    storage_file(bag).write_bytes(b'\x00' * 100)
    with pytest.raises(BagError, match=r'bag.mcap is not a valid mcap file'):
        bag_topics(bag)


def test_missing_path_is_refused_with_its_name(tmp_path: Path) -> None:
    missing = tmp_path / 'no_such_bag'
    with pytest.raises(BagError, match=f'^{missing} does not exist: expected a rosbag2 directory'):
        read_messages(missing)
    with pytest.raises(BagError, match='no_such_bag does not exist'):
        find_topic(missing, JOINT_STATE)


def test_empty_folder_is_refused_with_its_name(tmp_path: Path) -> None:
    empty = tmp_path / 'empty'
    empty.mkdir()
    with pytest.raises(
        BagError, match=f'^{empty} is not a bag: expected metadata.yaml .* found an empty folder'
    ):
        bag_info(empty)


@pytest.mark.parametrize(
    ('text', 'match'),
    [
        (
            'rosbag2_bagfile_information: [unclosed',
            'metadata.yaml is corrupt: expected rosbag2 metadata YAML',
        ),
        (
            'something_else: 1',
            r"a mapping with key 'rosbag2_bagfile_information', found \['something_else'\]",
        ),
        (
            'rosbag2_bagfile_information: {version: 9, storage_identifier: tape}',
            "storage_identifier 'mcap' or 'sqlite3'",
        ),
        (
            'rosbag2_bagfile_information: {version: 12, storage_identifier: mcap}',
            'metadata version 1..9, found 12',
        ),
    ],
)
def test_corrupt_metadata_is_refused(tmp_path: Path, text: str, match: str) -> None:
    bag = write_joint_bag(tmp_path / 'bag', 3)
    (bag / 'metadata.yaml').write_text(text)
    with pytest.raises(BagError, match=match):
        list(read_messages(bag))


def test_metadata_naming_a_missing_file_is_refused(tmp_path: Path) -> None:
    bag = write_joint_bag(tmp_path / 'bag', 3)
    storage_file(bag).unlink()
    with pytest.raises(BagError, match=r"names storage files that are missing: \['bag.mcap'\]"):
        bag_topics(bag)


def test_unknown_message_type_without_definition_is_refused(tmp_path: Path) -> None:
    with Writer(tmp_path / 'bag', version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connection = writer.add_connection(
            '/widget', 'acme_msgs/msg/Widget', msgdef='', rihs01='RIHS01_00'
        )
        writer.write(connection, 7, b'\x00\x01\x00\x00')
    with pytest.raises(
        BagError, match="unknown message type 'acme_msgs/msg/Widget' on topic '/widget'"
    ):
        list(read_messages(tmp_path / 'bag'))
    with pytest.raises(BagError, match="unknown message type 'no_msgs/msg/Nothing'"):
        msg_class('no_msgs/msg/Nothing')


# Describing a bag


def write_topics_bag(path: Path, topics: dict[str, str]) -> Path:
    """One message on each of ``topics`` (name -> type)."""
    factories = {JOINT_STATE: joint_state, MULTI_ARRAY: effort_command, DIAGNOSTICS: diagnostics}
    with BagWriter(path) as bag:
        for name, msgtype in topics.items():
            bag.add_topic(name, msgtype)
            bag.write(name, T0, factories[msgtype](0))
    return path


def test_find_topic_picks_the_only_topic_of_the_type(tmp_path: Path) -> None:
    bag = write_three_topic_bag(tmp_path / 'bag')
    assert find_topic(bag, JOINT_STATE) == '/joint_states'
    assert find_topic(bag, 'std_msgs/Float64MultiArray') == '/effort_commands'
    assert find_topic(bag, JOINT_STATE, preferred='joint_states') == '/joint_states'


def test_find_topic_prefers_joint_states_among_several(tmp_path: Path) -> None:
    bag = write_topics_bag(
        tmp_path / 'bag',
        {
            '/joint_states_true': JOINT_STATE,
            '/robot/joint_states': JOINT_STATE,
            '/estimated': JOINT_STATE,
        },
    )
    assert find_topic(bag, JOINT_STATE) == '/robot/joint_states'
    assert find_topic(bag, JOINT_STATE, preferred='/joint_states_true') == '/joint_states_true'


def test_find_topic_errors_list_the_topics_that_are_there(tmp_path: Path) -> None:
    ambiguous = write_topics_bag(
        tmp_path / 'two', {'/a': JOINT_STATE, '/b': JOINT_STATE, '/c': MULTI_ARRAY}
    )
    with pytest.raises(
        BagError, match=r'2 topics of type sensor_msgs/msg/JointState and none or several named '
        r'joint_states; pass the one to use with --topic \(candidates: /a, /b\)'
    ):
        find_topic(ambiguous, JOINT_STATE)
    with pytest.raises(
        BagError,
        match=r"topic '/odom' is not in the bag; topics there: /a \(sensor_msgs/msg/JointState\), "
        r'/b \(sensor_msgs/msg/JointState\), /c \(std_msgs/msg/Float64MultiArray\)',
    ):
        find_topic(ambiguous, JOINT_STATE, preferred='/odom')
    with pytest.raises(
        BagError, match=r"topic '/c' has type std_msgs/msg/Float64MultiArray, expected sensor_msgs"
    ):
        find_topic(ambiguous, JOINT_STATE, preferred='c')
    with pytest.raises(
        BagError, match=r'no topic of type diagnostic_msgs/msg/DiagnosticArray; topics there: /a'
    ):
        find_topic(ambiguous, DIAGNOSTICS)


def test_bag_info_counts_duration_and_rates(tmp_path: Path) -> None:
    bag = write_three_topic_bag(tmp_path / 'bag')
    info = bag_info(bag)

    assert (info.storage_id, info.message_count) == ('mcap', 17)
    assert (info.start_ns, info.end_ns, info.duration_ns) == (T0, T0 + 9 * DT + 2, 9 * DT + 2)
    assert info.files == (bag / 'bag.mcap',)
    assert info.size_bytes == (bag / 'bag.mcap').stat().st_size
    counts = {name: (t.msgtype, t.count) for name, t in info.topics.items()}
    assert counts == {
        '/joint_states': (JOINT_STATE, 10),
        '/effort_commands': (MULTI_ARRAY, 5),
        '/diagnostics': (DIAGNOSTICS, 2),
    }
    assert info.topics['/joint_states'].rate_hz == pytest.approx(1000.0)  # 9 intervals in 9 ms
    assert info.topics['/effort_commands'].rate_hz == pytest.approx(500.0)  # 4 intervals in 8 ms
    assert info.topics['/diagnostics'].rate_hz == pytest.approx(200.0)  # 1 interval in 5 ms


def test_format_info_prints_like_ros2_bag_info(tmp_path: Path) -> None:
    bag = write_three_topic_bag(tmp_path / 'bag', 'sqlite3')
    lines = format_info(bag_info(bag)).splitlines()

    assert lines[0] == 'Files:             bag.db3'
    assert lines[2] == 'Storage id:        sqlite3'
    assert lines[4] == 'Duration:          0.009000002s'
    assert lines[5].startswith('Start:             ')
    assert lines[5].endswith(f'({T0 // 10**9}.000000000)')
    assert lines[6].endswith(f'({T0 // 10**9}.009000002)')
    assert lines[7] == 'Messages:          17'
    assert lines[8] == (
        'Topic information: Topic: /diagnostics | Type: diagnostic_msgs/msg/DiagnosticArray '
        '| Count: 2 | Serialization Format: cdr | Rate: 200.000 Hz'
    )
    assert lines[10].startswith(
        ' ' * 19 + 'Topic: /joint_states | Type: sensor_msgs/msg/JointState | Count: 10'
    )


def test_bags_module_imports_no_ros() -> None:
    code = (
        'import sys, joint_observer.bags; '
        "print(sorted(m for m in sys.modules if m.split('.')[0] == 'rclpy' "
        "or m.split('.')[0].endswith('_msgs')))"
    )
    root = Path(__file__).resolve().parents[1]
    result = subprocess.run(
        [sys.executable, '-c', code], capture_output=True, text=True, check=True, cwd=root
    )
    assert result.stdout.strip() == '[]'
