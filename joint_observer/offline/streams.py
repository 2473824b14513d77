"""A robot's JointState stream in a bag: which topic, which joints, and their arrays.

A bag recorded on someone else's robot comes with no params file: :func:`joint_state_topic`
picks its JointState topic (the one with the most messages, leaving out the package's own
``*_true``, ``*_estimated`` and ``*_filled``), and :func:`read_joint_stream` the joints on
it: the set of names most of its messages carry, in the order they first came (each
message is matched by name, in whatever order it lists them). A driver that publishes no
names is read by index, its joints named ``index_0``, ``index_1``, ... Only that topic is
read: a topic of a type the package does not know is never decoded.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from joint_observer.bags import find_topic, read_messages_tolerant, readable_topics
from joint_observer.bags.topics import describe_topics
from joint_observer.core.errors import BagError
from joint_observer.core.pipeline import INDEX_NAME, JointIndex, stamp_ns
from joint_observer.offline.figures import joint_values

if TYPE_CHECKING:
    from pathlib import Path

    from joint_observer.bags import BagMessage, ReadReport

JOINT_STATE = 'sensor_msgs/msg/JointState'
#: the package's own JointState topics beside a robot's: truth, estimates, filled velocity
OWN_SUFFIXES = ('_true', '_estimated', '_filled')
Array = NDArray[np.float64]


def joint_state_topic(bag: str | Path, topic: str | None = None) -> str:
    """The bag's JointState topic: ``topic`` if given, else the one with the most messages.

    The package's own ``*_true``, ``*_estimated`` and ``*_filled`` topics are left out;
    among equal counts the first by name is taken. BagError if the bag has none.
    """
    if topic is not None:
        return find_topic(bag, JOINT_STATE, preferred=topic)
    topics = readable_topics(bag)
    candidates = sorted((info for info in topics.values()
                         if info.msgtype == JOINT_STATE and not info.name.endswith(OWN_SUFFIXES)),
                        key=lambda info: (-info.count, info.name))
    if not candidates:
        msg = (f"{bag}: no {JOINT_STATE} topic to estimate (the package's own "
               f'{", ".join("*" + s for s in OWN_SUFFIXES)} left out); topics there: '
               f'{describe_topics(topics)}')
        raise BagError(msg)
    return candidates[0].name


@dataclass(frozen=True)
class JointStream:
    """The joints of a bag's JointState topic, as arrays in log-time order.

    One row per message that carries exactly ``joints`` (in any order; by index: as many
    positions as joints), columns in the order of ``joints``. ``velocity`` and ``effort``
    are None when no message reports them, NaN in a row that does not.
    """

    topic: str
    joints: tuple[str, ...]
    by_index: bool
    messages: int  # JointState messages on the topic
    other_name_sets: tuple[tuple[tuple[str, ...], int], ...]  # name sets left out, with counts
    stamps: NDArray[np.int64]  # header stamps, ns
    log_times: NDArray[np.int64]  # when the recorder received each message, ns
    position: Array  # (T, N) rad
    velocity: Array | None  # (T, N) rad/s, the robot's own
    effort: Array | None  # (T, N) N m
    report: ReadReport

    @property
    def rows(self) -> int:
        """Messages of the stream that carry its joints."""
        return len(self.stamps)


def read_joint_states(bag: str | Path, topic: str | None = None
                      ) -> tuple[str, list[BagMessage], ReadReport]:
    """The JointState topic of ``bag``, its messages and the read's report; BagError if none."""
    name = joint_state_topic(bag, topic)
    messages, report = read_messages_tolerant(bag, [name])
    if not messages:
        msg = f'{bag}: topic {name} has no complete message ({report})'
        raise BagError(msg)
    return name, messages, report


def read_joint_stream(bag: str | Path, topic: str | None = None) -> JointStream:
    """Read the JointState stream of ``bag`` (see the module docstring); BagError if empty."""
    return joint_stream(*read_joint_states(bag, topic))


def _name_sets(messages: list[BagMessage]) -> Counter[frozenset[str] | int]:
    """How many messages carry each set of names; a message without names counts by its size."""
    sets: Counter[frozenset[str] | int] = Counter()
    for m in messages:
        msg: Any = m.msg
        sets[frozenset(msg.name) if len(msg.name) else len(msg.position)] += 1
    return sets


def joint_stream(topic: str, messages: list[BagMessage], report: ReadReport) -> JointStream:
    """The stream of ``topic``'s messages (read from a bag, in log-time order)."""
    sets = _name_sets(messages)
    chosen = max(sets, key=lambda s: (sets[s], s if isinstance(s, int) else len(s)))
    by_index = isinstance(chosen, int)
    if by_index:
        joints = tuple(INDEX_NAME.format(i) for i in range(int(chosen)))  # type: ignore[arg-type]
    else:
        first = next(m for m in messages if frozenset(m.msg.name) == chosen)  # type: ignore[attr-defined]
        joints = tuple(first.msg.name)  # type: ignore[attr-defined]
    index = JointIndex(joints, by_index=by_index)
    rows, order, log_times = [], [], []
    for m in messages:
        msg: Any = m.msg
        if (frozenset(msg.name) if len(msg.name) else len(msg.position)) != chosen:
            continue
        idx = index.lookup(index.names(msg.name, len(msg.position)))
        if not isinstance(idx, str):  # (a repeated name is no set of these joints)
            rows.append(msg)
            order.append(idx)
            log_times.append(m.log_time)
    others = tuple((_describe(s), n) for s, n in sets.most_common() if s != chosen)
    return JointStream(
        topic=topic, joints=joints, by_index=by_index, messages=len(messages),
        other_name_sets=others,
        stamps=np.array([stamp_ns(msg.header.stamp) for msg in rows], dtype=np.int64),
        log_times=np.array(log_times, dtype=np.int64),
        position=_field(rows, order, 'position', len(joints)),
        velocity=_optional(rows, order, 'velocity', len(joints)),
        effort=_optional(rows, order, 'effort', len(joints)), report=report)


def _describe(name_set: frozenset[str] | int) -> tuple[str, ...]:
    return (f'{name_set} unnamed',) if isinstance(name_set, int) else tuple(sorted(name_set))


def _field(rows: list[Any], order: list[NDArray[np.intp]], field: str, n: int) -> Array:
    """The field of every row in joint order; NaN where a row does not report it."""
    return np.array([joint_values(getattr(msg, field), idx, n)
                     for msg, idx in zip(rows, order, strict=True)]).reshape(-1, n)


def _optional(rows: list[Any], order: list[NDArray[np.intp]], field: str, n: int
              ) -> Array | None:
    """:func:`_field`, or None when no row reports the field."""
    if not any(len(getattr(msg, field)) for msg in rows):
        return None
    return _field(rows, order, field, n)

