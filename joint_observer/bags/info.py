"""Summarize a bag like ``ros2 bag info``, with each topic's mean rate in Hz."""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

from joint_observer.bags.message_reader import open_reader, raw_messages
from joint_observer.bags.source import resolve
from joint_observer.bags.topics import TopicInfo, topics_of
from joint_observer.core.units import NS_PER_S

if TYPE_CHECKING:
    from pathlib import Path

_LABEL = 19  # column of the values in ``ros2 bag info``


@dataclass(frozen=True)
class BagInfo:
    """What a bag holds.

    Attributes:
        path: the bag directory or file.
        storage_id: 'mcap' or 'sqlite3'.
        files: the storage files.
        size_bytes: total size of the storage files (bytes).
        ros_distro: the distro metadata.yaml names ('rosbags' for bags written here), or None.
        message_count: number of messages, counted by reading the bag.
        start_ns: log time of the first message (ns since epoch), None if empty.
        end_ns: log time of the last message (ns since epoch), None if empty.
        topics: per topic: type, count, QoS and mean rate (Hz) between its first and last
            message, None for a topic with fewer than two messages.

    """

    path: Path
    storage_id: str
    files: tuple[Path, ...]
    size_bytes: int
    ros_distro: str | None
    message_count: int
    start_ns: int | None
    end_ns: int | None
    topics: dict[str, TopicInfo]

    @property
    def duration_ns(self) -> int:
        """Time from the first to the last message (ns); 0 for an empty bag."""
        return 0 if self.start_ns is None or self.end_ns is None else self.end_ns - self.start_ns


def bag_info(path: str | Path) -> BagInfo:
    """Read a bag's metadata and timestamps (messages are not deserialized) into a BagInfo."""
    source = resolve(path)
    first: dict[str, int] = {}
    last: dict[str, int] = {}
    counts: dict[str, int] = {}
    with open_reader(source) as reader:
        topics = topics_of(source, reader.connections)
        for conn, log_time, _ in raw_messages(source, reader, reader.connections):
            first.setdefault(conn.topic, log_time)
            last[conn.topic] = log_time
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
        distro = reader.ros_distro
    for name, info in topics.items():
        n, span = counts.get(name, 0), last.get(name, 0) - first.get(name, 0)
        topics[name] = replace(
            info, count=n, rate_hz=(n - 1) * 1e9 / span if n > 1 and span > 0 else None
        )
    return BagInfo(
        path=source.path,
        storage_id=source.storage_id,
        files=source.files,
        size_bytes=sum(f.stat().st_size for f in source.files),
        ros_distro=distro,
        message_count=sum(counts.values()),
        start_ns=min(first.values(), default=None),
        end_ns=max(last.values(), default=None),
        topics=topics,
    )


def _size(n: int) -> str:
    """Format a byte count like rosbag2: '512 B', '3.5 KiB', '1.2 MiB', ..."""
    if n < 1024:
        return f'{n} B'
    value = float(n)
    for unit in ('KiB', 'MiB', 'GiB'):
        value /= 1024
        if value < 1024:
            return f'{value:.1f} {unit}'
    return f'{value / 1024:.1f} TiB'


def _stamp(ns: int | None) -> str:
    """Format a time (local) like rosbag2: 'May  6 2024 13:38:59.339734546 (1715020739.3...)'."""
    if ns is None:
        return 'n/a'
    sec, nsec = divmod(ns, NS_PER_S)
    local = time.localtime(sec)
    month, rest = time.strftime('%b', local), time.strftime('%Y %H:%M:%S', local)
    return f'{month} {local.tm_mday:2d} {rest}.{nsec:09d} ({sec}.{nsec:09d})'


def _row(label: str, value: object) -> str:
    """One ``Label:   value`` row aligned like ``ros2 bag info``."""
    return f'{label + ":":<{_LABEL}}{value}'


def format_info(info: BagInfo) -> str:
    """Format a BagInfo as ``ros2 bag info`` prints it, with '| Rate: ... Hz' per topic."""
    sec, nsec = divmod(info.duration_ns, NS_PER_S)
    topic_lines = [
        f'Topic: {name} | Type: {t.msgtype} | Count: {t.count} | Serialization Format: '
        f'{t.serialization_format}'
        + (f' | Rate: {t.rate_hz:.3f} Hz' if t.rate_hz is not None else '')
        for name, t in sorted(info.topics.items())
    ]
    lines = [
        _row(
            'Files',
            '\n'.join(
                f.name if i == 0 else ' ' * _LABEL + f.name for i, f in enumerate(info.files)
            ),
        ),
        _row('Bag size', _size(info.size_bytes)),
        _row('Storage id', info.storage_id),
        _row('ROS Distro', info.ros_distro or 'unknown'),
        _row('Duration', f'{sec}.{nsec:09d}s'),
        _row('Start', _stamp(info.start_ns)),
        _row('End', _stamp(info.end_ns)),
        _row('Messages', info.message_count),
        'Topic information: ' + f'\n{" " * _LABEL}'.join(topic_lines),
        _row('Services', 0),
        'Service information: ',
    ]
    return '\n'.join(lines)
