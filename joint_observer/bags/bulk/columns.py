"""Several topics of a bag as columns in one pass: each file opened once, each chunk inflated once.

:func:`read_columns` gives the JointState topics as :class:`JointStateArrays` (the rows and
bits of :func:`joint_observer.bags.bulk.read_joint_state_arrays`), the ``header.frame_id`` of
each message of the JointState topics asked for, and the Float64MultiArray topics as
:class:`Float64Rows`. A bag the bulk path does not take (sqlite3, compressed, no chunk
index, a damaged chunk) is read once with :func:`joint_observer.bags.read_messages_tolerant`
and converted: the same columns either way. A topic the bag does not hold comes back empty.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from joint_observer import cdr
from joint_observer.bags.bulk import kernels
from joint_observer.bags.bulk.array_reader import (
    JOINT_STATE,
    JointStateArrays,
    _add_chunk,
    _arrays,
    _bulk_storage,
    _chunk_data,
    _from_messages,
    _Names,
    _NotBulk,
    _Rows,
)
from joint_observer.bags.discovery import mcap_summary
from joint_observer.bags.source import BagSource, open_bag
from joint_observer.bags.topics import resolve_topic
from joint_observer.core.errors import BagError

if TYPE_CHECKING:
    from collections.abc import Sequence
    from pathlib import Path
    from typing import BinaryIO

    from mcap.records import ChunkIndex
    from mcap.summary import Summary
    from numpy.typing import NDArray

    from joint_observer.bags.message_reader import BagMessage

MULTI_ARRAY = 'std_msgs/msg/Float64MultiArray'
#: frame_ids up to this many bytes are read in bulk; a longer one is decoded by cdr.py
_FRAME_BYTES = 16


@dataclass(frozen=True)
class Float64Rows:
    """The messages of one Float64MultiArray topic: ``data[i, :length[i]]`` of message i.

    ``log_time`` (T,) ns; ``data`` (T, W) float64, NaN past each row's length; a message
    that does not decode has length -1.
    """

    topic: str
    log_time: NDArray[np.int64]
    data: NDArray[np.float64]
    length: NDArray[np.int32]

    def __len__(self) -> int:
        """Messages on the topic."""
        return len(self.log_time)


@dataclass(frozen=True)
class BagColumns:
    """What :func:`read_columns` read, by the topic names it was asked for."""

    joint_states: dict[str, JointStateArrays]
    frames: dict[str, NDArray[np.object_]]  # header.frame_id (str) per row, '' if bad
    multi_arrays: dict[str, Float64Rows]
    bulk: bool = field(default=True)


def read_columns(bag: str | Path, joint_states: Sequence[str], *,
                 frames: Sequence[str] = (), multi_arrays: Sequence[str] = ()) -> BagColumns:
    """Read the ``joint_states`` and ``multi_arrays`` topics of ``bag`` in one pass.

    ``frames``: JointState topics (of ``joint_states``) whose frame_ids are wanted too.

    Raises:
        BagError: not a bag, or a topic of another type than asked.

    """
    with open_bag(bag) as source:  # each storage file opened once, from its magic check on
        if _bulk_storage(source):
            try:
                return _read_bulk(source, joint_states, frames, multi_arrays)
            except _NotBulk:
                pass
        return _read_messages(source, joint_states, frames, multi_arrays)


class _Topic:
    """One wanted topic's channels and rows as the files are read."""

    def __init__(self, name: str, kind: str, *, frames: bool = False) -> None:
        self.name, self.kind, self.want_frames = name, kind, frames
        self.found = name
        self.rows, self.names = _Rows(0), _Names()
        self.frames: list[NDArray[np.object_]] = []
        self.times: list[NDArray[np.int64]] = []  # Float64MultiArray: log times, values
        self.values: list[NDArray[np.float64]] = []
        self.lengths: list[NDArray[np.int32]] = []
        self.wanted = np.zeros(1 << 16, np.uint8)


def _read_bulk(source: BagSource, joint_states: Sequence[str], frames: Sequence[str],
               multi_arrays: Sequence[str]) -> BagColumns:
    topics = ([_Topic(t, JOINT_STATE, frames=t in frames) for t in joint_states]
              + [_Topic(t, MULTI_ARRAY) for t in multi_arrays])
    for file in source.files:
        summary = mcap_summary(source, file)
        if summary is None or summary[0].profile != 'ros2' or summary[1] is None:
            raise _NotBulk
        with source.reading(file) as stream:
            _read_file(stream, summary[1], topics)
    states = {t.name: _arrays(t.rows, t.names, t.found) for t in topics if t.kind == JOINT_STATE}
    return BagColumns(
        states,
        {t.name: (np.concatenate(t.frames) if t.frames else np.zeros(0, dtype=object))
         for t in topics if t.want_frames},
        {t.name: _multi_rows(t) for t in topics if t.kind == MULTI_ARRAY})


def _read_file(stream: BinaryIO, summary: Summary, topics: list[_Topic]) -> None:
    """Append the file's messages of each topic, sorted by log time (ties in file order)."""
    if not summary.chunk_indexes:
        raise _NotBulk  # rosbags scans a file without chunk index front to back
    present = {c.topic for c in summary.channels.values()}
    active = []
    for topic in topics:
        ids = _channels(topic, summary, present)
        if not ids:
            continue
        if summary.statistics is not None and topic.kind == JOINT_STATE:
            counts = summary.statistics.channel_message_counts
            topic.rows.reserve(sum(counts.get(i, 0) for i in ids), 0)
        active.append((topic, set(ids), topic.rows.n, len(topic.times), len(topic.frames)))
    for index in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        chosen = [a[0] for a in active if a[1] & set(index.message_index_offsets)]
        if chosen:
            _read_chunk(_chunk_data(stream, index), index, chosen)
    for topic, _, first, first_part, first_frames in active:
        _sort_file(topic, first, first_part, first_frames)


def _channels(topic: _Topic, summary: Summary, present: set[str]) -> list[int]:
    """The ids of the file's channels of ``topic`` (none: not in the file), types checked."""
    topic.wanted[:] = 0
    found = resolve_topic(topic.name, present)
    if found is None:
        return []
    topic.found = found
    ids = []
    for channel in summary.channels.values():
        if channel.topic != found:
            continue
        schema = summary.schemas.get(channel.schema_id)
        msgtype = schema.name if schema is not None else '?'
        if msgtype != topic.kind or channel.message_encoding != 'cdr':
            msg = (f'topic {found!r} carries {msgtype} ({channel.message_encoding}), '
                   f'expected {topic.kind} (cdr)')
            raise BagError(msg)
        ids.append(channel.id)
    topic.wanted[ids] = 1
    return ids


def _read_chunk(data: NDArray[np.uint8], index: ChunkIndex, topics: list[_Topic]) -> None:
    """Append one chunk's messages of each of ``topics``."""
    for topic in topics:
        indexed = kernels.index_chunk(data, topic.wanted, index.message_start_time,
                                      index.message_end_time)
        if indexed[0] != kernels.CHUNK_OK:
            raise _NotBulk
        if topic.kind == JOINT_STATE:
            if topic.want_frames:
                topic.frames.append(_frames(data, indexed[2], indexed[3]))
            _add_chunk(data, *indexed[1:], topic.rows, topic.names)
        else:
            _append_multi(data, indexed, topic)


def _sort_file(topic: _Topic, first: int, first_part: int, first_frames: int) -> None:
    """Sort one file's rows of ``topic`` by log time, stably (as rosbags merges chunks)."""
    if topic.kind == JOINT_STATE:
        times = topic.rows.log_time[first:topic.rows.n]
        if topic.want_frames and len(topic.frames) > first_frames:
            part = np.concatenate(topic.frames[first_frames:])
            del topic.frames[first_frames:]
            topic.frames.append(part[np.argsort(times, kind='stable')])
        topic.rows.sort_from(first)
        return
    if len(topic.times) <= first_part:
        return
    order = np.argsort(np.concatenate(topic.times[first_part:]), kind='stable')
    width = max(v.shape[1] for v in topic.values[first_part:])
    joined = {'times': np.concatenate(topic.times[first_part:]),
              'values': np.concatenate([_widen(v, width) for v in topic.values[first_part:]]),
              'lengths': np.concatenate(topic.lengths[first_part:])}
    for name, whole in joined.items():
        parts = getattr(topic, name)
        del parts[first_part:]
        parts.append(whole[order])


def _frames(data: NDArray[np.uint8], starts: NDArray[np.int64], ends: NDArray[np.int64]
            ) -> NDArray[np.object_]:
    """``header.frame_id`` of each JointState message ``data[starts[i]:ends[i]]`` ('' if bad)."""
    n = len(starts)
    out = np.full(n, '', dtype=object)
    if not n:
        return out
    size = ends - starts
    head = np.minimum(size, 16)
    ok = head >= 16
    at = np.minimum(starts[:, None] + np.arange(16)[None, :], len(data) - 1)
    prefix = data[at]  # the encapsulation, the stamp and the frame_id's length
    little = prefix[:, 1] == 1
    raw = prefix[:, 12:16].astype(np.int64)
    length = np.where(little, raw[:, 0] | raw[:, 1] << 8 | raw[:, 2] << 16 | raw[:, 3] << 24,
                      raw[:, 3] | raw[:, 2] << 8 | raw[:, 1] << 16 | raw[:, 0] << 24)
    short = ok & (length >= 1) & (length <= _FRAME_BYTES) & (16 + length <= size)
    where = np.minimum(starts[:, None] + 16 + np.arange(_FRAME_BYTES)[None, :], len(data) - 1)
    text = np.where(np.arange(_FRAME_BYTES)[None, :] < (length - 1)[:, None], data[where], 0)
    text = text[short].astype(np.uint8)
    if len(text):  # a message whose frame_id bytes are the previous one's shares its string
        change = np.concatenate(([True], np.any(text[1:] != text[:-1], axis=1)))
        firsts = np.flatnonzero(change)
        names = np.array([text[i].tobytes().rstrip(b'\0').decode('utf-8', errors='replace')
                          for i in firsts.tolist()], dtype=object)
        out[short] = names[np.cumsum(change) - 1]
    for i in np.flatnonzero(ok & ~short & (length > _FRAME_BYTES)).tolist():
        out[i] = _frame_of(data[starts[i]:ends[i]].tobytes())
    return out


def _frame_of(message: bytes) -> str:
    """The frame_id of one JointState's CDR, '' if it does not decode."""
    try:
        return cdr.decode_joint_state(message).header.frame_id
    except cdr.CdrError:
        return ''


def _append_multi(data: NDArray[np.uint8], indexed: tuple[int, NDArray[np.int64],
                  NDArray[np.int64], NDArray[np.int64]], topic: _Topic) -> None:
    """Decode a chunk's Float64MultiArray messages: in bulk where they share one layout."""
    _, log_times, starts, ends = indexed
    n = len(starts)
    if not n:
        return
    size = ends - starts
    values: NDArray[np.float64]
    lengths = np.full(n, -1, dtype=np.int32)
    first = data[starts[0]:ends[0]].tobytes()
    try:
        template = cdr.decode_float64_multi_array(first)
    except cdr.CdrError:
        template = None
    width = 0 if template is None else len(template)
    offset = len(first) - 8 * width  # where the values start, for messages like the first
    same = np.zeros(n, dtype=bool)
    if template is not None:
        at = starts[:, None] + np.arange(offset)[None, :]
        fits = size == len(first)
        same[fits] = np.all(data[at[fits]] == np.frombuffer(first[:offset], np.uint8), axis=1)
    values = np.full((n, width), np.nan)
    if width and same.any():
        at = starts[same][:, None] + offset + np.arange(8 * width)[None, :]
        kind = '<f8' if first[1] else '>f8'
        values[same] = np.ascontiguousarray(data[at]).view(kind).reshape(-1, width)
    lengths[same] = width
    rest = [(i, v) for i in np.flatnonzero(~same).tolist()
            if (v := _multi_array_of(data[starts[i]:ends[i]].tobytes())) is not None]
    if rest:
        wide = max(width, *(len(v) for _, v in rest))
        values = _widen(values, wide)
        for i, v in rest:
            values[i, :len(v)] = v
            lengths[i] = len(v)
    topic.times.append(np.asarray(log_times, dtype=np.int64))
    topic.values.append(values)
    topic.lengths.append(lengths)


def _multi_array_of(message: bytes) -> NDArray[np.float64] | None:
    """The data of one Float64MultiArray's CDR, None if it does not decode."""
    try:
        return cdr.decode_float64_multi_array(message)
    except cdr.CdrError:
        return None


def _widen(values: NDArray[np.float64], width: int) -> NDArray[np.float64]:
    """``values`` with NaN columns up to ``width``."""
    if values.shape[1] >= width:
        return values
    out = np.full((values.shape[0], width), np.nan)
    out[:, :values.shape[1]] = values
    return out


def _multi_rows(topic: _Topic) -> Float64Rows:
    if not topic.times:
        return Float64Rows(topic.found, np.zeros(0, np.int64), np.zeros((0, 0)),
                           np.zeros(0, np.int32))
    width = max(v.shape[1] for v in topic.values)
    return Float64Rows(topic.found, np.concatenate(topic.times),
                       np.concatenate([_widen(v, width) for v in topic.values]),
                       np.concatenate(topic.lengths))


# --- the tolerant path ---------------------------------------------------------------------

def _read_messages(bag: BagSource, joint_states: Sequence[str], frames: Sequence[str],
                   multi_arrays: Sequence[str]) -> BagColumns:
    """The columns of a bag the bulk path does not take, from one tolerant read."""
    from joint_observer.bags import read_messages_tolerant, readable_topics

    wanted = [*joint_states, *multi_arrays]
    present = readable_topics(bag)
    chosen = {w: resolve_topic(w, set(present)) for w in wanted}
    topics = sorted({t for t in chosen.values() if t is not None})
    messages = read_messages_tolerant(bag, topics)[0] if topics else []
    by_topic: dict[str, list[BagMessage]] = {t: [] for t in topics}
    for m in messages:
        by_topic[m.topic].append(m)
    states, frame_ids, arrays = {}, {}, {}
    for name in joint_states:
        items = by_topic.get(chosen[name] or '', [])
        states[name] = _from_messages(items, chosen[name] or name)
        if name in frames:
            frame_ids[name] = np.array([str(m.msg.header.frame_id) for m in items],  # type: ignore[attr-defined]
                                       dtype=object)
    for name in multi_arrays:
        items = by_topic.get(chosen[name] or '', [])
        for m in items:
            if m.msgtype != MULTI_ARRAY:
                msg = f'topic {m.topic!r} carries {m.msgtype}, expected {MULTI_ARRAY}'
                raise BagError(msg)
        data = [np.asarray(m.msg.data, dtype=np.float64) for m in items]  # type: ignore[attr-defined]
        width = max((len(d) for d in data), default=0)
        values = np.full((len(data), width), np.nan)
        for i, d in enumerate(data):
            values[i, :len(d)] = d
        arrays[name] = Float64Rows(chosen[name] or name,
                                   np.array([m.log_time for m in items], dtype=np.int64),
                                   values, np.array([len(d) for d in data], dtype=np.int32))
    return BagColumns(states, frame_ids, arrays, bulk=False)
