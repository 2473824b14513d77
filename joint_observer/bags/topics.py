"""The topics of a bag, from its rosbags connections or its metadata.yaml; names matched to them.

:class:`TopicInfo` (name, type, count, QoS) is what the strict reader
(:mod:`joint_observer.bags.message_reader`) and the tolerant one
(:mod:`joint_observer.bags.tolerant`) both list; :func:`select` resolves requested names
against it ('joint_states' matches '/joint_states'). Nothing here opens a storage file:
:mod:`joint_observer.bags.discovery` does, to list what a bag on disk holds.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from rosbags.interfaces import ConnectionExtRosbag2

from joint_observer.bags.source import BagSource, one_line
from joint_observer.core.errors import BagError

if TYPE_CHECKING:
    from collections.abc import Iterable

    from rosbags.interfaces import Connection, Qos


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a bag; ``rate_hz`` is None unless computed by ``bag_info``."""

    name: str
    msgtype: str
    count: int
    serialization_format: str = 'cdr'
    qos: tuple[Qos, ...] = ()
    rate_hz: float | None = None


def topics_of(source: BagSource, connections: Iterable[Connection]) -> dict[str, TopicInfo]:
    """Summarize rosbags connections per topic; BagError if one topic has two types."""
    topics: dict[str, TopicInfo] = {}
    for conn in connections:
        ext = conn.ext if isinstance(conn.ext, ConnectionExtRosbag2) else None
        old = topics.get(conn.topic)
        if old is not None and old.msgtype != conn.msgtype:
            msg = (
                f'{source.path}: topic {conn.topic!r} has two types, {old.msgtype} and '
                f'{conn.msgtype}; expected one type per topic'
            )
            raise BagError(msg)
        topics[conn.topic] = TopicInfo(
            name=conn.topic,
            msgtype=conn.msgtype,
            count=conn.msgcount + (old.count if old else 0),
            serialization_format=ext.serialization_format if ext else 'cdr',
            qos=tuple(ext.offered_qos_profiles) if ext else (),
        )
    return topics


def resolve_topic(name: str, available: Iterable[str]) -> str | None:
    """Match ``name`` to a bag topic: exactly, or relative 'joint_states' to '/joint_states'."""
    available = set(available)
    if name in available:
        return name
    absolute = name if name.startswith('/') else f'/{name}'
    return absolute if absolute in available else None


def describe_topics(topics: dict[str, TopicInfo]) -> str:
    """List topics with their types for an error message."""
    if not topics:
        return 'no topics'
    return ', '.join(f'{name} ({info.msgtype})' for name, info in sorted(topics.items()))


def select(
    source: BagSource, topics: dict[str, TopicInfo], wanted: Iterable[str] | None
) -> set[str]:
    """Resolve the requested topic names; BagError names those missing and those there."""
    if wanted is None:
        return set(topics)
    if isinstance(wanted, str):
        wanted = [wanted]
    chosen, missing = set(), []
    for name in wanted:
        match = resolve_topic(name, topics)
        if match is None:
            missing.append(name)
        else:
            chosen.add(match)
    if missing:
        msg = (
            f'{source.path}: topics {missing} are not in the bag; '
            f'topics there: {describe_topics(topics)}'
        )
        raise BagError(msg)
    return chosen


def metadata_topics(source: BagSource) -> dict[str, TopicInfo]:
    """The topics metadata.yaml lists, with their types and message counts."""
    info = source.metadata or {}
    try:
        return {
            entry['topic_metadata']['name']: TopicInfo(
                entry['topic_metadata']['name'],
                entry['topic_metadata']['type'],
                int(entry['message_count']),
            )
            for entry in info.get('topics_with_message_count') or []
        }
    except (KeyError, TypeError, ValueError) as err:
        msg = (
            f'{source.path}/metadata.yaml is corrupt: expected topics_with_message_count entries '
            'with topic_metadata name and type and message_count, '
            f'found an entry without {one_line(err)}'
        )
        raise BagError(msg) from err
