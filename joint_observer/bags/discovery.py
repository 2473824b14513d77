"""Which topics a bag on disk holds, damaged or not, and which one carries a type.

:func:`bag_topics` reads the index (strict); :func:`readable_topics` falls back, for a
damaged bag, to its metadata.yaml or to the messages
:func:`~joint_observer.bags.tolerant.read_messages_tolerant` recovers; :func:`find_topic`
picks the topic of a message type among them.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from joint_observer.bags.reader import open_reader
from joint_observer.bags.source import DamagedBagError, resolve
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


def bag_topics(path: str | Path) -> dict[str, TopicInfo]:
    """Return the topics of a bag with type, message count and QoS, from its metadata only."""
    source = resolve(path)
    with open_reader(source) as reader:
        return topics_of(source, reader.connections)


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
    try:
        return bag_topics(path)
    except DamagedBagError:  # a truncated bag still has topics to read
        return salvaged_topics(path)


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
    topics = readable_topics(path)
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
