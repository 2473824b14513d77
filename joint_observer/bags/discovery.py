"""Which topics a bag on disk holds, damaged or not, and which one carries a type.

:func:`bag_topics` reads the index (strict); :func:`readable_topics` falls back, for a
damaged bag, to its metadata.yaml or to the messages
:func:`~joint_observer.bags.tolerant.read_messages_tolerant` recovers; :func:`find_topic`
picks the topic of a message type among them. :func:`listed_topics` is what a command
needs to choose its topics (name, type, count), read without opening the bag's reader:
from metadata.yaml, or a bare MCAP file's summary (:func:`mcap_summary`).

Each is read once per :class:`~joint_observer.bags.source.BagSource` (what
:func:`~joint_observer.bags.source.open_bag` gives): a command asks again for free.
"""

from __future__ import annotations

import struct
from typing import TYPE_CHECKING

from mcap.exceptions import McapError
from mcap.reader import make_reader

from joint_observer.bags.message_reader import open_reader
from joint_observer.bags.source import BagSource, DamagedBagError, one_line, resolve
from joint_observer.bags.tolerant import read_messages_tolerant
from joint_observer.bags.topics import (
    TopicInfo,
    describe_topics,
    metadata_topics,
    resolve_topic,
    topics_of,
)
from joint_observer.bags.types import normalize_msgtype
from joint_observer.core.errors import BagError

if TYPE_CHECKING:
    from pathlib import Path

    from mcap.records import Header
    from mcap.summary import Summary


def bag_topics(path: str | Path) -> dict[str, TopicInfo]:
    """Return the topics of a bag with type, message count and QoS, from its metadata only."""
    source = resolve(path)
    return source.remember('bag_topics', lambda: _bag_topics(source))


def _bag_topics(source: BagSource) -> dict[str, TopicInfo]:
    with open_reader(source) as reader:
        return topics_of(source, reader.connections)


def mcap_summary(source: BagSource, file: Path) -> tuple[Header, Summary | None] | None:
    """The header and summary of the bag's MCAP ``file``, read once; None if they do not read."""
    def read() -> tuple[Header, Summary | None] | None:
        with source.reading(file) as stream:
            try:
                reader = make_reader(stream)
                return reader.get_header(), reader.get_summary()
            except (McapError, struct.error, EOFError, ValueError, KeyError):
                return None

    return source.remember(('mcap_summary', file), read)


def listed_topics(path: str | Path) -> dict[str, TopicInfo]:
    """The topics the bag lists, with type and message count (no QoS), its reader not opened.

    From metadata.yaml, else a bare MCAP file's summary (channels, schemas, statistics);
    where neither says, :func:`readable_topics`. BagError if a topic has two types.
    """
    source = resolve(path)
    return source.remember('listed_topics', lambda: _listed_topics(source))


def _listed_topics(source: BagSource) -> dict[str, TopicInfo]:
    if source.metadata is not None:
        entries = source.metadata.get('topics_with_message_count') or []
        types: dict[str, set[str]] = {}
        for entry in entries if isinstance(entries, list) else []:
            meta = entry.get('topic_metadata') if isinstance(entry, dict) else None
            if isinstance(meta, dict):
                types.setdefault(str(meta.get('name')), set()).add(str(meta.get('type')))
        _refuse_two_types(source, types)
        return metadata_topics(source)
    found = mcap_summary(source, source.files[0]) if source.storage_id == 'mcap' else None
    if found is None or found[1] is None or found[1].statistics is None \
            or found[0].profile != 'ros2':
        return readable_topics(source)
    summary = found[1]
    counts = summary.statistics.channel_message_counts  # type: ignore[union-attr]
    by_topic: dict[str, set[str]] = {}
    topics: dict[str, TopicInfo] = {}
    for channel in summary.channels.values():
        schema = summary.schemas.get(channel.schema_id)
        msgtype = schema.name if schema is not None else ''
        by_topic.setdefault(channel.topic, set()).add(msgtype)
        old = topics.get(channel.topic)
        topics[channel.topic] = TopicInfo(
            channel.topic, msgtype, counts.get(channel.id, 0) + (old.count if old else 0),
            channel.message_encoding)
    _refuse_two_types(source, by_topic)
    return topics


def _refuse_two_types(source: BagSource, types: dict[str, set[str]]) -> None:
    """BagError for a topic listed with two types (as :func:`topics_of`)."""
    for topic, names in types.items():
        if len(names) > 1:
            msg = (f'{source.path}: topic {topic!r} has two types, '
                   f'{one_line(" and ".join(sorted(names)))}; expected one type per topic')
            raise BagError(msg)


def salvaged_topics(path: str | Path) -> dict[str, TopicInfo]:
    """The topics of a damaged bag: from metadata.yaml if it has one, else from what is read."""
    source = resolve(path)
    if source.metadata is not None:
        return metadata_topics(source)
    counts: dict[tuple[str, str], int] = {}
    for m in read_messages_tolerant(path)[0]:
        counts[m.topic, m.msgtype] = counts.get((m.topic, m.msgtype), 0) + 1
    return {name: TopicInfo(name, msgtype, n) for (name, msgtype), n in counts.items()}


def readable_topics(path: str | Path) -> dict[str, TopicInfo]:
    """:func:`bag_topics`, or for a damaged bag the topics its complete part still has."""
    source = resolve(path)
    return source.remember('readable_topics', lambda: _readable_topics(source))


def _readable_topics(source: BagSource) -> dict[str, TopicInfo]:
    try:
        return bag_topics(source)
    except DamagedBagError:  # a truncated bag still has topics to read
        return salvaged_topics(source)


def find_topic(path: str | Path, msgtype: str, preferred: str | None = None) -> str:
    """Return the topic of type ``msgtype`` in the bag at ``path``.

    With ``preferred``, that topic ('joint_states' matches '/joint_states'), which must
    exist and have that type. Without it, the only topic of that type; among several, the
    one named ``joint_states`` or ending in ``/joint_states``.

    Raises:
        BagError: no such topic, or a choice that is not unique; the message lists the
            topics of that type (the candidates of ``--topic``) and, for a topic not there,
            every topic.

    """
    msgtype = normalize_msgtype(msgtype)
    topics = listed_topics(path)
    candidates = sorted(name for name, info in topics.items() if info.msgtype == msgtype)
    if preferred is not None:
        match = resolve_topic(preferred, topics)
        if match is None:
            msg = (
                f'{path}: topic {preferred!r} is not in the bag; topics there: '
                f'{describe_topics(topics)}; of type {msgtype}: {", ".join(candidates) or "none"}'
            )
            raise BagError(msg)
        if topics[match].msgtype != msgtype:
            msg = f'{path}: topic {match!r} has type {topics[match].msgtype}, expected {msgtype}'
            raise BagError(msg)
        return match
    if len(candidates) == 1:
        return candidates[0]
    if not candidates:
        msg = f'{path}: no topic of type {msgtype}; topics there: {describe_topics(topics)}'
        raise BagError(msg)
    named = [
        n
        for n in candidates
        if n in ('joint_states', '/joint_states') or n.endswith('/joint_states')
    ]
    if len(named) == 1:
        return named[0]
    msg = (
        f'{path}: {len(candidates)} topics of type {msgtype} and none or several named '
        f'joint_states; pass the one to use with --topic (candidates: {", ".join(candidates)})'
    )
    raise BagError(msg)
