"""Every message of one JointState topic of a bag as arrays, decoded in bulk.

:func:`read_joint_state_arrays` walks the chunks of each MCAP file through its summary,
decompresses them (none, zstd, lz4) and lays out every message record and its CDR with
the loops of :mod:`joint_observer.bags.bulk.kernels`; names are decoded (with
:func:`joint_observer.cdr.decode_joint_state`) only where a message's name bytes differ
from the previous one's. The messages come in the order, and the floats with the bits,
that :func:`joint_observer.bags.read_messages_tolerant` gives: per storage file, the
messages of the topic's channels sorted by log time, ties in file order (rosbags merges
the chunks by log time, then chunk offset), files one after the other.

What the bulk path does not take (sqlite3, a compressed bag, an MCAP without summary or
chunk index, a damaged file or chunk) is read with ``read_messages_tolerant`` and
converted, so the result and the report are the same either way.
"""

from __future__ import annotations

import dataclasses
import struct
import sys
import weakref
import zlib
from dataclasses import dataclass
from typing import TYPE_CHECKING, BinaryIO, TypeVar

import lz4.frame  # type: ignore[import-untyped]
import numpy as np

from joint_observer import cdr
from joint_observer.bags.bulk import kernels
from joint_observer.bags.bulk.batch_writer import RawMessages
from joint_observer.bags.discovery import mcap_summary
from joint_observer.bags.source import BagSource, resolve
from joint_observer.bags.tolerant import ReadReport, _expectations, read_messages_tolerant
from joint_observer.bags.topics import resolve_topic
from joint_observer.core.errors import BagError
from joint_observer.core.stream.arrays import MessageArrays, message_arrays

if sys.version_info >= (3, 14):  # as joint_observer.bags.mcap_scan
    from compression import zstd
else:
    from backports import zstd

if TYPE_CHECKING:
    from collections.abc import Callable, Iterator
    from pathlib import Path

    from mcap.records import Channel, ChunkIndex
    from mcap.summary import Summary
    from numpy.typing import NDArray

    from joint_observer.bags.message_reader import BagMessage

JOINT_STATE = 'sensor_msgs/msg/JointState'
T = TypeVar('T')
_CHUNK_HEAD = struct.Struct('<BQQQQI')  # opcode, length, start, end, uncompressed size, crc
_U32 = struct.Struct('<I')
_U64 = struct.Struct('<Q')


@dataclass(frozen=True, kw_only=True)
class JointStateArrays(MessageArrays):
    """The messages of one JointState topic of a bag, row ``i`` the ``i``-th message.

    The fields of :class:`~joint_observer.core.stream.arrays.MessageArrays` (log_time and stamp
    in ns, name_sets and name_index, position/velocity/effort (T, W) float64 NaN past each
    row's ``*_length``), where a message that does not decode has stamp 0, name_index -1
    and lengths 0, plus:

    Attributes:
        topic: the topic read, as the bag names it.
        error: (T,) int8, 0 for a decoded message, else the index + 1 in
            :data:`joint_observer.cdr.REASONS` of why its CDR does not decode.
        bulk: True if read by the bulk path, False if converted from
            ``read_messages_tolerant``.

    """

    topic: str
    error: NDArray[np.int8]
    bulk: bool

    def reasons(self) -> dict[str, int]:
        """The undecodable messages counted by drop reason (``cdr_truncated``, ...)."""
        counts = np.bincount(self.error, minlength=len(cdr.REASONS) + 1)
        return {r: int(counts[i + 1]) for i, r in enumerate(cdr.REASONS) if counts[i + 1]}


class _NotBulk(Exception):  # noqa: N818 - a signal, not an error
    """The bulk path does not take this bag; read it with read_messages_tolerant."""


def read_joint_state_arrays(bag: str | Path, topic: str) -> tuple[JointStateArrays, ReadReport]:
    """Read every message of JointState ``topic`` of ``bag`` into arrays, with a report.

    Args:
        bag: a rosbag2 directory (metadata.yaml + .mcap/.db3), a folder holding one bag
            file, or a bare .mcap/.db3 file; or its
            :class:`~joint_observer.bags.source.BagSource`, which serves the arrays again
            without reading them while the caller still holds them.
        topic: the topic ('joint_states' matches '/joint_states').

    Returns:
        The arrays and the :class:`~joint_observer.bags.ReadReport` of the read: status
        'corrupt' where messages do not decode (they are kept, flagged in ``error``), or
        what ``read_messages_tolerant`` reported for a bag it read.

    Raises:
        BagError: as ``read_messages_tolerant`` (not a bag, no such topic, ...), or the
            topic is not a sensor_msgs/msg/JointState.

    """
    source = resolve(bag)
    key = ('joint_state_arrays', topic)
    held = source.memo.get(key)
    if held is not None and (arrays := held[0]()) is not None:
        return arrays, held[1]
    arrays, report = _read_joint_states(source, topic)
    # a weak reference: the arrays of an hour are 0.6 GB, kept no longer than their user
    source.memo[key] = (weakref.ref(arrays), report)
    return arrays, report


def _read_joint_states(source: BagSource, topic: str) -> tuple[JointStateArrays, ReadReport]:
    return _bulk_or_tolerant(source, topic, _read_bulk, _from_messages)


def read_raw_messages(bag: str | Path, topic: str) -> tuple[RawMessages, ReadReport]:
    """Every message of ``topic`` (any type) as its log time and CDR bytes, with a report.

    In the order :func:`read_messages_tolerant` gives them, by the bulk path where it
    takes the bag (the CDR is not decoded: a damaged message is the caller's to find),
    else by ``read_messages_tolerant``. ``bag`` as :func:`read_joint_state_arrays`.
    """
    return _bulk_or_tolerant(resolve(bag), topic, _read_raw, _raw_of)


def _raw_of(messages: list[BagMessage], _topic: str) -> RawMessages:
    """The log times and CDR of messages read_messages_tolerant returned."""
    sizes = np.array([len(m.raw) for m in messages], dtype=np.int64)
    return RawMessages(np.array([m.log_time for m in messages], dtype=np.int64),
                       np.frombuffer(b''.join(m.raw for m in messages), np.uint8),
                       np.concatenate(([0], np.cumsum(sizes))))


def _bulk_or_tolerant(source: BagSource, topic: str,
                      bulk: Callable[[BagSource, str, int | None], tuple[T, ReadReport]],
                      convert: Callable[[list[BagMessage], str], T]) -> tuple[T, ReadReport]:
    """``bulk`` where the bulk path takes the bag, else read_messages_tolerant ``convert`` ed."""
    expected, _ = _expectations(source, [topic])
    if _bulk_storage(source):
        try:
            return bulk(source, topic, expected)
        except _NotBulk:
            pass
    messages, report = read_messages_tolerant(source, [topic])
    return convert(messages, topic), report


def _bulk_storage(source: BagSource) -> bool:
    """Whether the bulk path may take the bag: MCAP, not compressed as a whole file."""
    return source.storage_id == 'mcap' and not (source.metadata or {}).get('compression_mode')


# --- the bulk path -------------------------------------------------------------------------

class _Rows:
    """Output arrays that grow as chunks are read: T rows; fields (3, T, W) as int64 bits."""

    def __init__(self, capacity: int) -> None:
        self.n = 0
        self.log_time = np.empty(capacity, np.int64)
        self.stamp = np.zeros(capacity, np.int64)
        self.error = np.zeros(capacity, np.int8)
        self.name_index = np.full(capacity, -1, np.int32)
        self.lengths = np.zeros((capacity, 3), np.int32)
        self.fields = np.empty((3, capacity, 0), np.int64)

    def reserve(self, rows: int, width: int) -> None:
        """Make room for ``rows`` more rows of ``width`` values (old rows kept)."""
        need = self.n + rows
        cap = len(self.log_time)
        if need > cap:
            cap = max(need, 2 * cap)
            for name in ('log_time', 'stamp', 'error', 'name_index', 'lengths'):
                old = getattr(self, name)
                new = np.zeros((cap, *old.shape[1:]), old.dtype)
                new[:self.n] = old[:self.n]
                setattr(self, name, new)
            self.name_index[self.n:] = -1
        old_width = self.fields.shape[2]
        if cap > self.fields.shape[1] or width > old_width:
            fields = np.empty((3, cap, max(width, old_width)), np.int64)
            fields[:, :self.n, :old_width] = self.fields[:, :self.n]
            fields[:, :self.n, old_width:] = kernels.NAN_BITS
            self.fields = fields

    def sort_from(self, first: int) -> None:
        """Sort rows ``first:`` by log time, ties in their order (stable)."""
        times = self.log_time[first:self.n]
        if len(times) < 2 or bool(np.all(times[1:] >= times[:-1])):
            return
        order = np.argsort(times, kind='stable') + first
        for name in ('log_time', 'stamp', 'error', 'name_index', 'lengths'):
            array = getattr(self, name)
            array[first:self.n] = array[order]
        self.fields[:, first:self.n] = self.fields[:, order]


class _Names:
    """Name lists by their CDR bytes; decoded with cdr.py when the bytes change."""

    def __init__(self) -> None:
        self.sets: dict[tuple[str, ...], int] = {}
        self.by_bytes: dict[bytes, int] = {}  # byte order + frame_id + names -> index or -code
        self.last = -1

    def index(self, message: bytes, names_end: int) -> int:
        """The name set index of a message, or -(error code) if its strings are bad."""
        key = message[1:2] + message[12:names_end]
        found = self.by_bytes.get(key)
        if found is None:
            try:
                names = cdr.decode_joint_state(message).name
            except cdr.CdrError as err:
                found = -(cdr.REASONS.index(err.reason) + 1)
            else:
                found = self.sets.setdefault(names, len(self.sets))
            self.by_bytes[key] = found
        return found


def _read_bulk(source: BagSource, topic: str, expected: int | None
               ) -> tuple[JointStateArrays, ReadReport]:
    """The bulk read of every file; _NotBulk where a file is not one it takes."""
    rows = _Rows(0)
    names = _Names()
    name = topic
    for file in source.files:
        first = rows.n
        with source.reading(file) as stream:
            name, channels, summary = _topic_channels(source, file, topic)
            for channel in channels:
                schema = summary.schemas.get(channel.schema_id)
                msgtype = schema.name if schema is not None else '?'
                if msgtype != JOINT_STATE or channel.message_encoding != 'cdr':
                    msg = (f'topic {name!r} carries {msgtype} ({channel.message_encoding}), '
                           f'expected {JOINT_STATE} (cdr)')
                    raise BagError(msg)
            ids = {c.id for c in channels}
            if summary.statistics is not None:
                counts = summary.statistics.channel_message_counts
                rows.reserve(sum(counts.get(i, 0) for i in ids), 0)
            for _, data, log_times, starts, ends in _chunks(stream, summary, ids):
                _add_chunk(data, log_times, starts, ends, rows, names)
        rows.sort_from(first)
    arrays = _arrays(rows, names, name)
    bad = int(np.count_nonzero(arrays.error))
    status, detail = 'complete', ''
    if bad:
        counts_text = ', '.join(f'{n} {r}' for r, n in arrays.reasons().items())
        status, detail = 'corrupt', f'{bad} messages on {name!r} do not decode: {counts_text}'
    return arrays, ReadReport(source.path, len(arrays), expected, status, detail)  # type: ignore[arg-type]


def _read_raw(source: BagSource, topic: str, expected: int | None
              ) -> tuple[RawMessages, ReadReport]:
    """The bulk path of :func:`read_raw_messages`; _NotBulk where a file is not one it takes."""
    times: list[np.ndarray] = [np.zeros(0, np.int64)]
    pieces: list[np.ndarray] = [np.zeros(0, np.uint8)]
    sizes: list[np.ndarray] = [np.zeros(0, np.int64)]
    for file in source.files:
        first = len(times)
        with source.reading(file) as stream:
            _, channels, summary = _topic_channels(source, file, topic)
            for _, data, log_times, starts, ends in _chunks(stream, summary,
                                                            {c.id for c in channels}):
                times.append(log_times)
                sizes.append(ends - starts)
                pieces.append(_gather(data, starts, ends))
        in_file = np.concatenate(times[first:] or [times[0]])
        order = np.argsort(in_file, kind='stable')  # as _Rows.sort_from
        if np.any(order[1:] < order[:-1]):
            file_sizes = np.concatenate(sizes[first:])
            at = np.concatenate(([0], np.cumsum(file_sizes)))
            pieces[first:] = [_gather(np.concatenate(pieces[first:]), at[:-1][order],
                                      at[1:][order])]
            times[first:], sizes[first:] = [in_file[order]], [file_sizes[order]]
    log_time, size = np.concatenate(times), np.concatenate(sizes)
    raw = RawMessages(log_time, np.concatenate(pieces), np.concatenate(([0], np.cumsum(size))))
    return raw, ReadReport(source.path, len(log_time), expected, 'complete')


def _gather(data: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """The bytes ``data[starts[i]:ends[i]]`` of every i, one after the other."""
    sizes = ends - starts
    before = np.concatenate(([0], np.cumsum(sizes)[:-1]))
    return data[np.arange(int(sizes.sum())) + np.repeat(starts - before, sizes)]


def _topic_channels(source: BagSource, file: Path, topic: str
                    ) -> tuple[str, list[Channel], Summary]:
    """The topic's name in ``file``, its channels and the file's summary; _NotBulk if none."""
    found = mcap_summary(source, file)
    if found is None:
        raise _NotBulk
    header, summary = found
    if header.profile != 'ros2' or summary is None or not summary.chunk_indexes:
        raise _NotBulk  # rosbags scans a file without chunk index front to back
    name = resolve_topic(topic, {c.topic for c in summary.channels.values()})
    if name is None:
        raise _NotBulk  # let read_messages_tolerant name what is there
    return name, [c for c in summary.channels.values() if c.topic == name], summary


def _chunks(stream: BinaryIO, summary: Summary, ids: set[int]
            ) -> Iterator[tuple[ChunkIndex, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """Each chunk holding a channel of ``ids``, in file order, read and indexed.

    Yields its index, its records, and the log times and CDR starts and ends of those
    channels' messages in it.
    """
    wanted = np.zeros(1 << 16, np.uint8)
    wanted[list(ids)] = 1
    for index in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        if ids & set(index.message_index_offsets):
            data = _chunk_data(stream, index)
            status, log_times, starts, ends = kernels.index_chunk(
                data, wanted, index.message_start_time, index.message_end_time)
            if status != kernels.CHUNK_OK:
                raise _NotBulk
            yield index, data, log_times, starts, ends


def _chunk_data(stream: BinaryIO, index: ChunkIndex) -> np.ndarray:
    """The uncompressed records of a chunk, its size and CRC checked (_NotBulk if bad)."""
    stream.seek(index.chunk_start_offset)
    record = stream.read(index.chunk_length)
    if len(record) != index.chunk_length or len(record) < _CHUNK_HEAD.size + 4:
        raise _NotBulk
    opcode, _, _, _, size, crc = _CHUNK_HEAD.unpack_from(record)
    pos = _CHUNK_HEAD.size
    (n,) = _U32.unpack_from(record, pos)
    compression = record[pos + 4:pos + 4 + n].decode(errors='replace')
    pos += 4 + n
    if opcode != 0x06 or pos + 8 > len(record):
        raise _NotBulk
    (stored,) = _U64.unpack_from(record, pos)
    pos += 8
    body = memoryview(record)[pos:pos + stored]
    try:
        if compression == '':
            data: bytes | memoryview = body
        elif compression == 'zstd':
            data = zstd.ZstdDecompressor().decompress(body)
        elif compression == 'lz4':
            data = lz4.frame.decompress(body)
        else:
            raise _NotBulk
    except (zstd.ZstdError, RuntimeError, ValueError) as err:
        raise _NotBulk from err
    if len(data) != size or (crc and zlib.crc32(data) != crc):
        raise _NotBulk
    return np.frombuffer(data, np.uint8)


def _add_chunk(data: np.ndarray, log_times: np.ndarray, starts: np.ndarray, ends: np.ndarray,
               rows: _Rows, names: _Names) -> None:
    """Append the JointStates of one chunk (``data``, where its messages are) to ``rows``."""
    n = len(starts)
    layout = np.empty((n, kernels.LAYOUT_COLUMNS), np.int64)
    width = kernels.parse_joint_states(data, starts, ends, layout)
    same = kernels.same_names(data, starts, layout)
    error = layout[:, kernels.ERROR].astype(np.int8)
    kernel_ok = error == 0
    index_of = np.full(n, -1, np.int32)
    for i in np.flatnonzero(~same).tolist():
        message = data[starts[i]:ends[i]].tobytes()
        if error[i]:
            error[i] = _reason(message, int(error[i]))
        else:
            found = names.index(message, int(layout[i, kernels.NAMES_END]))
            error[i] = max(-found, 0)
            index_of[i] = found
    ok = np.flatnonzero(kernel_ok)
    if len(ok):  # a message with the names of the previous decodable one shares its result
        source = ok[np.maximum.accumulate(np.where(same[ok], 0, np.arange(len(ok))))]
        index_of[ok] = index_of[source]
        error[ok] = error[source]
    rows.reserve(n, width)
    row0 = rows.n
    stop = row0 + n
    good = error == 0
    counts = layout[:, kernels.FIELD_COUNT:kernels.FIELD_COUNT + 3]
    rows.log_time[row0:stop] = log_times
    rows.stamp[row0:stop] = np.where(good, layout[:, kernels.STAMP], 0)
    rows.error[row0:stop] = error
    rows.name_index[row0:stop] = np.where(good, index_of, -1)
    rows.lengths[row0:stop] = np.where(good[:, None], counts, 0)
    kernels.gather_fields(data, starts, layout, error, rows.fields, row0)
    rows.n = stop


def _reason(message: bytes, code: int) -> int:
    """The error code cdr.py gives ``message`` (which checks UTF-8 before later fields)."""
    try:
        cdr.decode_joint_state(message)
    except cdr.CdrError as err:
        return cdr.REASONS.index(err.reason) + 1
    return code


def _arrays(rows: _Rows, names: _Names, topic: str) -> JointStateArrays:
    """The arrays of the first ``rows.n`` rows."""
    n = rows.n
    fields = rows.fields[:, :n].view(np.float64)
    lengths = rows.lengths[:n]
    return JointStateArrays(
        topic=topic, log_time=rows.log_time[:n], stamp=rows.stamp[:n],
        name_sets=tuple(names.sets), name_index=rows.name_index[:n],
        position=fields[0], velocity=fields[1], effort=fields[2],
        position_length=lengths[:, 0], velocity_length=lengths[:, 1],
        effort_length=lengths[:, 2], error=rows.error[:n], bulk=True)


# --- the tolerant path ---------------------------------------------------------------------

def _from_messages(messages: list[BagMessage], topic: str) -> JointStateArrays:
    """The arrays of the JointState messages read_messages_tolerant returned."""
    for message in messages:
        if message.msgtype != JOINT_STATE:
            msg = f'topic {message.topic!r} carries {message.msgtype}, expected {JOINT_STATE}'
            raise BagError(msg)
    arrays = message_arrays([m.msg for m in messages],  # type: ignore[misc]
                            [m.log_time for m in messages])
    found = messages[-1].topic if messages else topic
    return JointStateArrays(**{f.name: getattr(arrays, f.name)
                               for f in dataclasses.fields(arrays)},
                            topic=found, error=np.zeros(len(messages), dtype=np.int8),
                            bulk=False)
