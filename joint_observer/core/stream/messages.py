"""What is read of a JointState message, and the reader that turns one into a sample.

The protocols (:class:`JointStateLike` and its header and stamp: an rclpy message or a
rosbags one alike), the stamp in integer nanoseconds, and :class:`MessageReader`, which
matches the configured joints by name (:class:`JointIndex`) and returns a :class:`Sample`
or the reason the message cannot be used. Rule: no estimator and no config here, only
the message and the reader's plain bounds.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from joint_observer.core.compiled import njit
from joint_observer.core.units import NS_PER_S

Array = NDArray[np.float64]

LARGEST = float(np.finfo(np.float64).max)


#: the input_source whose filter takes the JointState's effort as its input
EFFORT_INPUT = 'joint_states'


def reads_effort(input_source: str) -> bool:
    """Whether a JointState's ``effort`` is read at all: only as the filter's input.

    The one rule for every reader of JointState (the nodes, the filler, replay, smooth):
    with any other ``input_source`` (``none``: every kinematic model, the no-config
    default; ``effort_commands``) the field is never looked at, so a NaN, missing or short
    effort (ros2_control's joint_state_broadcaster publishes NaN for a joint without an
    effort interface) drops nothing. With ``joint_states`` it is the filter's input, and a
    message whose effort is short, non-finite or out of range is a counted drop
    (``effort_length``, ``non_finite_effort``, ``effort_out_of_range``).
    """
    return input_source == EFFORT_INPUT


Readings = Sequence[float] | Array  # a float64[] field: a list or array.array (rclpy), numpy


class TimeLike(Protocol):
    """What is read of a builtin_interfaces/Time (rclpy or rosbags alike)."""

    sec: int
    nanosec: int


class HeaderLike(Protocol):
    """What is read of a std_msgs/Header."""

    stamp: TimeLike


class JointStateLike(Protocol):
    """What is read of a sensor_msgs/JointState (rclpy or rosbags alike)."""

    header: HeaderLike
    name: Sequence[str]
    position: Readings
    velocity: Readings
    effort: Readings


def stamp_ns(stamp: TimeLike) -> int:
    """A builtin_interfaces/Time-like ``stamp`` (sec, nanosec) as integer nanoseconds."""
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def split_ns(t: int) -> tuple[int, int]:
    """Integer nanoseconds as (sec, nanosec) for a builtin_interfaces/Time."""
    sec, nanosec = divmod(int(t), NS_PER_S)
    return sec, nanosec


class Sample(NamedTuple):
    """One usable measurement: stamp (ns), position (N,) rad, effort (N,) N m or None.

    A named tuple: built once per message, at a third of a frozen dataclass's cost.
    """

    stamp: int
    position: Array
    effort: Array | None


#: the name of joint i of a stream that names none (read by index): the outputs' names say so
INDEX_NAME = 'index_{}'


class JointIndex:
    """Where each configured joint sits in a message's name list, cached per name list."""

    def __init__(self, joints: tuple[str, ...], *, by_index: bool = False) -> None:
        """Index for ``joints`` (the observer's order); ``by_index``: entry i is joint i."""
        self.joints = joints
        self.by_index = by_index
        self._identity = np.arange(len(joints), dtype=np.intp)
        self._cache: dict[tuple[str, ...], NDArray[np.intp] | str] = {}

    def names(self, names: Sequence[str], n_values: int) -> tuple[str, ...]:
        """A message's name list; by index, n_values unnamed entries if it names none."""
        if self.by_index and not names:
            return ('',) * n_values
        return tuple(names)

    def lookup(self, names: tuple[str, ...]) -> NDArray[np.intp] | str:
        """Indices into ``names`` for each joint, or the drop reason for this name list."""
        hit = self._cache.get(names)
        if hit is None:
            hit = self._build(names)
            if len(self._cache) < 64:
                self._cache[names] = hit
        return hit

    def _build(self, names: tuple[str, ...]) -> NDArray[np.intp] | str:
        if self.by_index:
            return self._identity if len(names) == len(self.joints) else 'length_mismatch'
        if not names:
            return 'empty'
        if len(set(names)) != len(names):
            return 'duplicate_name'
        where = {n: i for i, n in enumerate(names)}
        found = [where.get(j) for j in self.joints]
        if all(i is None for i in found):
            return 'other_joints'
        if any(i is None for i in found):
            return 'missing_joint'
        return np.array(found, dtype=np.intp)


def as_floats(field: ArrayLike) -> Array:
    """A float64[] field of a message (a list, an array.array, numpy) as a float64 array."""
    return np.asarray(field, dtype=np.float64)


class MessageReader:
    """Turns JointState-like messages into :class:`Sample` or a drop reason."""

    def __init__(self, joints: tuple[str, ...], *, max_position: float,
                 max_future: float, use_effort: bool, max_effort: float = np.inf,
                 by_index: bool = False) -> None:
        """Read ``joints``, in this order, from JointState-like messages.

        ``by_index``: joint i is entry i of every message, whatever its names (a driver that
        publishes an empty name list; a message must then carry exactly len(joints) values).
        Positions beyond ``max_position`` (rad), efforts beyond ``max_effort`` (N m) and
        stamps ahead of the receiver's clock by more than ``max_future`` (s) are refused.
        ``use_effort`` (:func:`reads_effort`): the effort is read, its length and values
        checked; without it the field is ignored whatever it holds.
        """
        self.index = JointIndex(joints, by_index=by_index)
        # at most the largest float: with an infinite bound, |inf| <= bound would let inf in
        self.max_effort = min(max_effort, LARGEST)
        self.max_position = min(max_position, LARGEST)
        self.max_future_ns = int(max_future * NS_PER_S)
        self.use_effort = use_effort

    def read(self, msg: JointStateLike, now: int | None = None) -> Sample | str:  # noqa: PLR0911 - a return per drop reason
        """Return the sample in the configured joint order, or why it cannot be used."""
        position = as_floats(msg.position)
        names = self.index.names(msg.name, len(position))
        n = len(names)
        if position.shape != (n,):
            return 'empty' if n == 0 else 'length_mismatch'
        if len(msg.velocity) not in (0, n):
            return 'velocity_length'
        if self.use_effort and len(msg.effort) not in (0, n):
            return 'effort_length'
        idx = self.index.lookup(names)
        if isinstance(idx, str):
            return idx
        q = position[idx]
        # one compiled pass for the common case: the peak is NaN if any value is NaN
        if not peak(q) <= self.max_position:
            return 'non_finite' if not np.isfinite(q).all() else 'out_of_range'
        effort = None
        if self.use_effort and len(msg.effort):
            effort = as_floats(msg.effort)[idx]
            if not peak(effort) <= self.max_effort:
                finite = np.isfinite(effort).all()
                return 'effort_out_of_range' if finite else 'non_finite_effort'
        t = stamp_ns(msg.header.stamp)
        if t == 0:
            return 'zero_stamp'
        if now is not None and t - now > self.max_future_ns:
            return 'stamp_in_future'
        return Sample(t, q, effort)


@njit
def peak(values: Array) -> float:
    """The largest |v| of ``values`` (1-D), NaN if any is NaN; 0 for none. One compiled pass.

    What ``np.abs(values).max()`` gives (NaN propagated), without its two temporaries
    and two calls: a few microseconds per message on the node's path.
    """
    top = 0.0
    for v in values:
        a = abs(v)
        if not a <= top:  # larger, or NaN
            if math.isnan(a):
                return float(a)
            top = a
    return float(top)
