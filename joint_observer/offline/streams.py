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

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from joint_observer.bags import find_topic, listed_topics
from joint_observer.bags.bulk import JointStateArrays, read_joint_state_arrays
from joint_observer.bags.topics import describe_topics
from joint_observer.core.errors import BagError
from joint_observer.core.stream.messages import INDEX_NAME, JointIndex

if TYPE_CHECKING:
    from pathlib import Path

    from joint_observer.bags import ReadReport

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
    topics = listed_topics(bag)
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
                      ) -> tuple[str, JointStateArrays, ReadReport]:
    """The JointState topic of ``bag``, its messages as arrays (bulk read) and the report.

    BagError if the topic has no message that decodes.
    """
    name = joint_state_topic(bag, topic)
    arrays, report = read_joint_state_arrays(bag, name)
    if not np.any(arrays.error == 0):
        msg = f'{bag}: topic {name} has no complete message ({report})'
        raise BagError(msg)
    return name, arrays, report


def read_joint_stream(bag: str | Path, topic: str | None = None) -> JointStream:
    """Read the JointState stream of ``bag`` (see the module docstring); BagError if empty."""
    return joint_stream(*read_joint_states(bag, topic))


def _keys(arrays: JointStateArrays) -> tuple[list[frozenset[str] | int], NDArray[np.int64]]:
    """Each message's name set as an index into the list of distinct sets.

    A message without names counts by its number of positions; one that does not decode
    is -1.
    """
    where: dict[frozenset[str] | int, int] = {}
    per_set = np.full(len(arrays.name_sets), -1, dtype=np.int64)
    for s, names in enumerate(arrays.name_sets):
        if names:
            per_set[s] = where.setdefault(frozenset(names), len(where))
    ok = arrays.error == 0
    key = np.where(ok & (arrays.name_index >= 0), per_set[np.maximum(arrays.name_index, 0)], -1)
    unnamed = ok & (key < 0)
    for n in np.unique(arrays.position_length[unnamed]).tolist():
        key[unnamed & (arrays.position_length == n)] = where.setdefault(int(n), len(where))
    return list(where), key


def joint_stream(topic: str, arrays: JointStateArrays, report: ReadReport) -> JointStream:
    """The stream of ``topic``'s messages (read from a bag, in log-time order)."""
    keys, key = _keys(arrays)
    counts = np.bincount(key[key >= 0], minlength=len(keys))
    chosen = max(range(len(keys)), key=lambda k: (
        counts[k], keys[k] if isinstance(keys[k], int) else len(keys[k])))
    by_index = isinstance(keys[chosen], int)
    if by_index:
        joints = tuple(INDEX_NAME.format(i) for i in range(int(keys[chosen])))  # type: ignore[arg-type]
    else:
        first = int(np.flatnonzero(key == chosen)[0])
        joints = arrays.name_sets[arrays.name_index[first]]
    index = JointIndex(joints, by_index=by_index)
    N = len(joints)
    rows_of, idx_of = [], []
    for s, names in enumerate(arrays.name_sets):
        members = np.flatnonzero((key == chosen) & (arrays.name_index == s))
        if not len(members):
            continue
        idx = index.lookup(index.names(names, N))
        if not isinstance(idx, str):  # (a repeated name is no set of these joints)
            rows_of.append(members)
            idx_of.append(idx)
    rows = np.sort(np.concatenate(rows_of)) if rows_of else np.zeros(0, dtype=np.int64)
    # every message carries the joints in their order: no table of where each one sits, and
    # the bulk columns are the stream's own (no copy: at 3.6 M messages x 7 joints a copy
    # of the three is 600 MB, the table 200 MB more)
    whole = len(rows) == len(arrays) and all(
        np.array_equal(idx, np.arange(N)) for idx in idx_of)
    order = None
    if not whole:
        order = np.empty((len(rows), N), dtype=np.intp)
        for members, idx in zip(rows_of, idx_of, strict=True):
            order[np.searchsorted(rows, members)] = idx
    others = tuple((_describe(keys[k]), int(counts[k])) for k in np.argsort(-counts, kind='stable')
                   if k != chosen and counts[k])
    return JointStream(
        topic=topic, joints=joints, by_index=by_index, messages=len(arrays),
        other_name_sets=others, stamps=arrays.stamp if whole else arrays.stamp[rows],
        log_times=arrays.log_time if whole else arrays.log_time[rows],
        position=_field(arrays.position, arrays.position_length, rows, order, N),
        velocity=_optional(arrays.velocity, arrays.velocity_length, rows, order, N),
        effort=_optional(arrays.effort, arrays.effort_length, rows, order, N),
        report=report)


def _describe(name_set: frozenset[str] | int) -> tuple[str, ...]:
    return (f'{name_set} unnamed',) if isinstance(name_set, int) else tuple(sorted(name_set))


def field_in_order(values: Array, lengths: NDArray[np.int32], rows: NDArray[np.int64],
                   order: NDArray[np.intp]) -> Array:
    """A field (``values`` (T, W), ``lengths`` (T,)) of ``rows`` in joint order.

    ``order`` (len(rows), N): where each joint sits in its row. NaN where a row's field is
    too short for it (as :func:`~joint_observer.offline.figures.joint_values`).
    """
    if values.shape[1] == 0:
        return np.full(order.shape, np.nan)
    out = values[rows[:, None], np.minimum(order, values.shape[1] - 1)]
    short = lengths[rows] <= order.max(axis=1, initial=-1)
    out[short] = np.nan
    return out


def _field(values: Array, lengths: NDArray[np.int32], rows: NDArray[np.int64],
           order: NDArray[np.intp] | None, N: int) -> Array:
    """:func:`field_in_order`; ``order`` None: ``rows`` are every row, each in joint order.

    Then ``values`` itself where every row is exactly as wide as the N joints (no copy).
    """
    if order is None:
        if values.shape[1] == N and np.all(lengths == N):
            return values
        order = np.broadcast_to(np.arange(N), (len(rows), N))
    return field_in_order(values, lengths, rows, order)


def _optional(values: Array, lengths: NDArray[np.int32], rows: NDArray[np.int64],
              order: NDArray[np.intp] | None, N: int) -> Array | None:
    """:func:`_field`, or None when no row reports the field."""
    if not np.any(lengths[rows]):
        return None
    return _field(values, lengths, rows, order, N)
