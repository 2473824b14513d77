"""Write a rosbag2 MCAP bag from whole topics of CDR bytes, with no per-message Python.

:class:`BulkBagWriter` is a :class:`joint_observer.bags.BagWriter` (same directory,
metadata.yaml, QoS, errors) whose MCAP storage also takes a whole batch at once:
:meth:`BulkBagWriter.write_bulk` merges the topics' messages by log time, cuts them into
chunks of about :data:`CHUNK_BYTES`, and builds each chunk's records, its message index
records and its chunk index with numpy and :func:`joint_observer.bags.bulk.kernels.fill_chunk`.
The summary (schemas, channels, chunk indexes, statistics) and metadata.yaml are rosbags'
own, so rosbags, mcap-ros2-support and ``joint-observer info`` read the bag as any other.
"""

from __future__ import annotations

import struct
import sys
from collections.abc import Mapping
from io import BytesIO
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.storage_mcap import McapWriter, PendingChunk

from joint_observer.bags.bag_writer import BagWriter
from joint_observer.bags.bulk import kernels
from joint_observer.core.errors import BagError

if sys.version_info >= (3, 14):  # as joint_observer.bags.mcap_scan
    from compression import zstd
else:
    from backports import zstd

if TYPE_CHECKING:
    from collections import defaultdict
    from pathlib import Path

    from numpy.typing import ArrayLike, NDArray
    from rosbags.interfaces import Qos

#: a chunk is closed once its records pass this size (bytes), as rosbags does
CHUNK_BYTES = 1 << 20
_MAX_TIME = 2**63
_CHUNK = struct.Struct('<QQQI')  # start, end, uncompressed size, crc
_INDEX = np.dtype([('log_time', '<u8'), ('offset', '<u8')])


class RawMessages(NamedTuple):
    """One topic's messages: (T,) log times (ns) and CDR ``buffer[offsets[i]:offsets[i+1]]``."""

    log_times: ArrayLike
    buffer: ArrayLike | bytes
    offsets: ArrayLike


class _Batch(NamedTuple):
    """Checked messages of every topic, in the order they are written."""

    source: NDArray[np.uint8]
    starts: NDArray[np.int64]
    ends: NDArray[np.int64]
    channel: NDArray[np.int64]
    log_time: NDArray[np.int64]


class _BulkMcapStorage(McapWriter):
    """rosbags' MCAP storage writer, plus whole chunks built from arrays."""

    def write_batch(self, batch: _Batch, compression: str) -> None:
        """Write the batch's messages (in order) as chunks; the first carries what is pending."""
        if self.chunk.msgs:  # messages rosbags' write() left pending go first, in their chunk
            self.close_chunk()
        sizes = batch.ends - batch.starts + kernels.MESSAGE_HEADER
        at = np.concatenate(([0], np.cumsum(sizes)))
        cuts = np.searchsorted(at, np.arange(CHUNK_BYTES, at[-1], CHUNK_BYTES), side='left')
        bounds = np.unique(np.concatenate(([0], cuts, [len(sizes)])))
        for a, b in zip(bounds[:-1].tolist(), bounds[1:].tolist(), strict=True):
            self._write_chunk(batch, a, b, int(at[b] - at[a]), compression)
        for channel_id, count in zip(*np.unique(batch.channel, return_counts=True),
                                     strict=True):
            self.channel_stats[int(channel_id)] += int(count)
        if len(sizes):
            self.message_start_time = min(self.message_start_time, int(batch.log_time.min()))
            self.message_end_time = max(self.message_end_time, int(batch.log_time.max()))

    def _write_chunk(self, batch: _Batch, a: int, b: int, size: int, compression: str) -> None:
        """One chunk of messages ``a:b`` (``size`` bytes of records), indexes and all."""
        prefix = self.chunk.bio.getvalue()  # schema and channel records not yet in a chunk
        data = np.empty(len(prefix) + size, np.uint8)
        data[:len(prefix)] = np.frombuffer(prefix, np.uint8)
        record = np.empty(b - a, np.int64)
        kernels.fill_chunk(data, len(prefix), batch.source, batch.starts[a:b],
                           batch.ends[a:b], batch.channel[a:b], batch.log_time[a:b], record)
        times = batch.log_time[a:b]
        start, end = int(times.min()), int(times.max())
        stored = data if compression == '' else np.frombuffer(
            zstd.compress(data.data, level=1), np.uint8)
        head = BytesIO()
        head.write(_CHUNK.pack(start, end, len(data), 0))
        _string(head, compression)
        head.write(struct.pack('<Q', len(stored)))
        chunk_start = self.bio.tell()
        self.bio.write(b'\x06' + struct.pack('<Q', head.tell() + len(stored)))
        self.bio.write(head.getbuffer())
        self.bio.write(stored.data)
        chunk_end = self.bio.tell()
        offsets = BytesIO()
        channels = batch.channel[a:b]
        for channel_id in np.unique(channels).tolist():
            mine = channels == channel_id
            entries = np.empty(int(np.count_nonzero(mine)), _INDEX)
            entries['log_time'] = times[mine]
            entries['offset'] = record[mine]
            offsets.write(struct.pack('<HQ', channel_id, self.bio.tell()))
            body = entries.tobytes()
            self.bio.write(b'\x07' + struct.pack('<QHI', 6 + len(body), channel_id, len(body)))
            self.bio.write(body)
        index = BytesIO()
        index.write(struct.pack('<QQQQI', start, end, chunk_start, chunk_end - chunk_start,
                                offsets.tell()))
        index.write(offsets.getbuffer())
        index.write(struct.pack('<Q', self.bio.tell() - chunk_end))
        _string(index, compression)
        index.write(struct.pack('<QQ', len(stored), len(data)))
        index.seek(0, 2)
        self.chunks.append(index)
        self.chunk = PendingChunk(2**63 - 1, 0, BytesIO(), _empty_msgs())


def _empty_msgs() -> defaultdict[int, list[tuple[int, int]]]:
    """A pending chunk's (empty) message lists per channel, as rosbags keeps them."""
    from collections import defaultdict

    return defaultdict(list)


def _string(bio: BytesIO, text: str) -> None:
    """An MCAP string: uint32 length, then the UTF-8 bytes."""
    data = text.encode()
    bio.write(struct.pack('<I', len(data)) + data)


class _BulkWriter(Writer):
    """rosbags' rosbag2 writer on the bulk MCAP storage."""

    STORAGE_PLUGINS = {StoragePlugin.MCAP: _BulkMcapStorage}  # noqa: RUF012 - as rosbags


class BulkBagWriter(BagWriter):
    """A :class:`~joint_observer.bags.BagWriter` (MCAP) that also writes whole topics at once.

    Example::

        with BulkBagWriter('out_bag') as bag:
            bag.add_topic('/joint_states', 'sensor_msgs/msg/JointState', qos='sensor_data')
            bag.write_bulk({'/joint_states': RawMessages(log_times, buffer, offsets)})
    """

    rosbags_writer = _BulkWriter

    def __init__(self, path: str | Path, *, force: bool = False, compression: str = '') -> None:
        """Prepare to write an MCAP bag directory at ``path``.

        Args:
            path: the bag directory to create; it must not exist unless ``force``.
            force: remove an existing bag at ``path`` when opening.
            compression: the chunks' compression: '' (none, as BagWriter) or 'zstd'.

        Raises:
            BagError: ``path`` exists and ``force`` is False, or an unknown compression.

        """
        if compression not in ('', 'zstd'):
            msg = f"chunk compression {compression!r} is not supported: expected '' or 'zstd'"
            raise BagError(msg)
        super().__init__(path, storage='mcap', force=force)
        self.compression = compression

    def write_bulk(self, topics: Mapping[str, RawMessages]) -> None:
        """Write every message of these added topics, merged by log time (stable).

        Raises:
            BagError: a topic was not added, or its arrays are not T log times in
                [0, 2**63) ns and T + 1 rising offsets into the buffer, each message of
                at least 4 bytes.

        """
        writer = self._require_open()
        parts = []
        for topic, messages in topics.items():
            connection, _ = self._connection(topic)
            parts.append((connection.id, connection.topic, *_checked(self.path, topic,
                                                                     messages)))
        batch = _merge(parts)
        storage = writer.storage
        if not isinstance(storage, _BulkMcapStorage):
            msg = f'{self.path}: the bag is not open on the bulk MCAP storage'
            raise BagError(msg)
        storage.write_batch(batch, self.compression)
        for connection_id, topic, log_times, *_ in parts:
            writer.counts[connection_id] += len(log_times)
            self.counts[topic] += len(log_times)
            if len(log_times):
                writer.min_timestamp = min(writer.min_timestamp, int(log_times.min()))
                writer.max_timestamp = max(writer.max_timestamp, int(log_times.max()))


def _checked(path: Path, topic: str, messages: RawMessages
             ) -> tuple[NDArray[np.int64], NDArray[np.uint8], NDArray[np.int64]]:
    """A topic's log times, buffer and offsets as arrays; BagError says what is wrong."""
    log_times = np.asarray(messages.log_times)
    buffer = np.frombuffer(messages.buffer, np.uint8) if isinstance(
        messages.buffer, (bytes, bytearray, memoryview)) else np.asarray(messages.buffer)
    offsets = np.asarray(messages.offsets)
    problem = ''
    if log_times.ndim != 1 or not np.issubdtype(log_times.dtype, np.integer):
        problem = f'log times must be (T,) integers, found {log_times.dtype} {log_times.shape}'
    elif len(log_times) and (int(log_times.min()) < 0 or int(log_times.max()) >= _MAX_TIME):
        problem = f'log times must be ns in [0, 2**63), found {log_times.min()}..{log_times.max()}'
    elif buffer.dtype != np.uint8 or buffer.ndim != 1:
        problem = f'the buffer must be (bytes,) uint8, found {buffer.dtype} {buffer.shape}'
    elif offsets.shape != (len(log_times) + 1,) or not np.issubdtype(offsets.dtype, np.integer):
        problem = (f'offsets must be (T + 1,) = ({len(log_times) + 1},) integers, found '
                   f'{offsets.dtype} {offsets.shape}')
    elif offsets[0] < 0 or offsets[-1] > len(buffer) or bool(np.any(np.diff(offsets) < 4)):
        problem = (f'offsets must rise by >= 4 bytes (a CDR header) from >= 0 to at most the '
                   f'buffer size {len(buffer)}')
    if problem:
        msg = f'{path}: raw messages for {topic!r}: {problem}'
        raise BagError(msg)
    return log_times.astype(np.int64), buffer, offsets.astype(np.int64)


def _merge(parts: list[tuple[int, str, NDArray[np.int64], NDArray[np.uint8],
                             NDArray[np.int64]]]) -> _Batch:
    """All topics' messages in one batch, sorted by log time (ties: topic order, then theirs)."""
    if len(parts) == 1:
        channel_id, _, log_time, source, offsets = parts[0]
        starts, ends = offsets[:-1], offsets[1:]
        channel = np.full(len(log_time), channel_id, np.int64)
    else:
        base = np.cumsum([0] + [len(p[3]) for p in parts[:-1]])
        source = np.concatenate([p[3] for p in parts]) if parts else np.empty(0, np.uint8)
        starts = np.concatenate([p[4][:-1] + o for p, o in zip(parts, base, strict=True)]
                                or [np.empty(0, np.int64)])
        ends = np.concatenate([p[4][1:] + o for p, o in zip(parts, base, strict=True)]
                              or [np.empty(0, np.int64)])
        channel = np.concatenate([np.full(len(p[2]), p[0], np.int64) for p in parts]
                                 or [np.empty(0, np.int64)])
        log_time = np.concatenate([p[2] for p in parts] or [np.empty(0, np.int64)])
    if len(log_time) > 1 and not bool(np.all(log_time[1:] >= log_time[:-1])):
        order = np.argsort(log_time, kind='stable')
        starts, ends, channel, log_time = starts[order], ends[order], channel[order], \
            log_time[order]
    return _Batch(source, np.ascontiguousarray(starts), np.ascontiguousarray(ends),
                  channel, log_time)


def write_raw_bag(out: str | Path, topics: Mapping[str, tuple[str, RawMessages]], *,
                  force: bool = False, qos: Mapping[str, str | Qos] | None = None,
                  compression: str = '') -> dict[str, int]:
    """Write a rosbag2 MCAP bag at ``out`` from whole topics of CDR; the counts per topic.

    Args:
        out: the bag directory to create; it must not exist unless ``force``.
        topics: topic -> (message type, :class:`RawMessages`).
        force: remove an existing bag at ``out`` first.
        qos: topic -> QoS offered ('reliable', the default, 'sensor_data' or a rosbags Qos).
        compression: '' (none) or 'zstd' chunks.

    Raises:
        BagError: as :class:`~joint_observer.bags.BagWriter` and
            :meth:`BulkBagWriter.write_bulk`.

    """
    qos = qos or {}
    with BulkBagWriter(out, force=force, compression=compression) as bag:
        names = {topic: bag.add_topic(topic, msgtype, qos=qos.get(topic, 'reliable'))
                 for topic, (msgtype, _) in topics.items()}
        bag.write_bulk({names[topic]: messages for topic, (_, messages) in topics.items()})
    return dict(bag.counts)
