"""A stream of JointState messages as columns, and the compiled pass that reads them.

:class:`MessageArrays` holds a whole record (a bag's topic read in bulk) as arrays;
:func:`plain_messages` marks, in one compiled pass, the messages that
:meth:`~.messages.MessageReader.read` would take as they are, so that
:meth:`~.pipeline.ObserverPipeline.process_arrays` runs them without one Python call per
message; :class:`StreamEstimates` is what that returns.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from joint_observer.core.compiled import njit
from joint_observer.core.stream.messages import (
    HeaderLike,
    JointStateLike,
    Readings,
    TimeLike,
    as_floats,
    split_ns,
    stamp_ns,
)

Array = NDArray[np.float64]


@njit
def plain_messages(  # noqa: C901, PLR0917 - a numba kernel takes its arrays by position
        name_index: NDArray[np.int32], position: Array, effort: Array,
        position_length: NDArray[np.int32], velocity_length: NDArray[np.int32],
        effort_length: NDArray[np.int32], stamp: NDArray[np.int64],
        log_time: NDArray[np.int64], where: NDArray[np.int64], width: NDArray[np.int64],
        limits: Array, max_future_ns: int, use_effort: bool, fill: bool,
        clean: NDArray[np.bool_], Y: Array, U: Array) -> None:
    """Mark the messages :meth:`MessageReader.read` takes as they are; fill Y and U.

    ``where[s]`` (N,) is where each joint sits in name set s (-1: the set is refused),
    ``width[s]`` the values its messages carry; ``limits`` [max_position, max_effort];
    ``fill``: write each clean message's readings into Y (else Y is the positions already).
    """
    N = Y.shape[1]
    for k in range(name_index.shape[0]):
        s = name_index[k]
        if s < 0 or where[s, 0] < 0:
            continue
        n = width[s]
        if position_length[k] != n or (velocity_length[k] != 0 and velocity_length[k] != n):
            continue
        if use_effort and effort_length[k] != 0 and effort_length[k] != n:
            continue
        if stamp[k] == 0 or stamp[k] - log_time[k] > max_future_ns:
            continue
        ok = True
        for i in range(N):
            q = position[k, where[s, i]]
            if not abs(q) <= limits[0]:  # NaN too
                ok = False
            if fill:
                Y[k, i] = q
        if use_effort and effort_length[k] > 0:
            for i in range(N):
                e = effort[k, where[s, i]]
                if not abs(e) <= limits[1]:
                    ok = False
                U[k, i] = e
        clean[k] = ok


@dataclass(frozen=True)
class MessageArrays:
    """A stream of JointState messages as arrays, in the order they were received.

    Message k has receive time ``log_time[k]`` and header stamp ``stamp[k]`` (ns), the
    names ``name_sets[name_index[k]]``, and ``position_length[k]`` positions in
    ``position[k, :position_length[k]]`` (likewise velocity and effort; the arrays are (T, W)
    float64, W the widest message). A bag's reader
    (:class:`joint_observer.bags.bulk.JointStateArrays`) adds the topic and what did not
    decode.
    """

    log_time: NDArray[np.int64]
    stamp: NDArray[np.int64]
    name_sets: tuple[tuple[str, ...], ...]
    name_index: NDArray[np.int32]
    position: Array
    velocity: Array
    effort: Array
    position_length: NDArray[np.int32]
    velocity_length: NDArray[np.int32]
    effort_length: NDArray[np.int32]

    def __len__(self) -> int:
        """Messages in the stream."""
        return len(self.stamp)

    def message(self, k: int) -> ArrayMessage:
        """Message k as a JointState-like object (what :meth:`ObserverPipeline.process` reads)."""
        sec, nanosec = split_ns(int(self.stamp[k]))
        return ArrayMessage(_Header(_Time(sec, nanosec)), self.name_sets[self.name_index[k]],
                            self.position[k, :self.position_length[k]],
                            self.velocity[k, :self.velocity_length[k]],
                            self.effort[k, :self.effort_length[k]])


def message_arrays(messages: Sequence[JointStateLike], log_times: Sequence[int]) -> MessageArrays:
    """The :class:`MessageArrays` of JointState-like messages received at ``log_times`` (ns)."""
    T = len(messages)
    sets: dict[tuple[str, ...], int] = {}
    name_index = np.empty(T, dtype=np.int32)
    fields = [[as_floats(getattr(m, f)) for m in messages]
              for f in ('position', 'velocity', 'effort')]
    lengths = np.array([[len(v) for v in values] for values in fields],
                       dtype=np.int32).reshape(3, T)
    for k, m in enumerate(messages):
        name_index[k] = sets.setdefault(tuple(m.name), len(sets))
    width = int(lengths.max(initial=0))
    padded = []
    for values in fields:
        a = np.full((T, width), np.nan)
        for k, v in enumerate(values):
            a[k, :len(v)] = v
        padded.append(a)
    return MessageArrays(
        log_time=np.asarray(log_times, dtype=np.int64),
        stamp=np.fromiter((stamp_ns(m.header.stamp) for m in messages), dtype=np.int64, count=T),
        name_sets=tuple(sets), name_index=name_index, position=padded[0], velocity=padded[1],
        effort=padded[2], position_length=lengths[0], velocity_length=lengths[1],
        effort_length=lengths[2])


@dataclass
class _Time:
    sec: int
    nanosec: int


@dataclass
class _Header:
    stamp: TimeLike


@dataclass
class ArrayMessage:
    """One message of :class:`MessageArrays`, shaped like a sensor_msgs/JointState."""

    header: HeaderLike
    name: Sequence[str]
    position: Readings
    velocity: Readings
    effort: Readings


@dataclass(frozen=True)
class StreamEstimates:
    """The estimates of :meth:`ObserverPipeline.process_arrays`, one row per estimate.

    ``rows[j]`` is the message estimate j came from, ``state[j]`` its x_hat (N, n),
    ``effort[j]`` the input it used (N,) N m.
    """

    rows: NDArray[np.int64]
    state: Array
    effort: Array
