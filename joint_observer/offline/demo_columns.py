"""A demo bag's columns, read once: what the figures, plot, lab's lines and verdict use.

:func:`read_demo_bag` reads the contract topics of a run and ``effort_commands_stamped`` in
one pass of the bulk reader (:func:`joint_observer.bags.bulk.columns.read_columns`) and
lays them out for the joints asked for, matched by name as the message-at-a-time readers
matched them (:class:`joint_observer.core.stream.messages.JointIndex`; a field too short for the
joints is NaN):

- :meth:`DemoBag.run_data`: the :class:`joint_observer.offline.figures.RunData` of
  ``figures.load_run`` (each series in stamp order, the commands in log-time order);
- :attr:`DemoBag.topics`: per JointState topic, its rows in log-time order with their log
  times (and frame_ids for the stamped commands), what the verdict judges;
- :attr:`DemoBag.sources`: the log time and frame_id of every stamped command, whatever
  its joints.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from joint_observer.core.stream.messages import JointIndex
from joint_observer.offline.figures import RunData, Series

if TYPE_CHECKING:
    from pathlib import Path

    from joint_observer.bags.bulk import JointStateArrays
    from joint_observer.bags.bulk.columns import Float64Rows

Array = NDArray[np.float64]
SAMPLES, TRUTH, ESTIMATES = '/joint_states', '/joint_states_true', '/joint_states_estimated'
STAMPED, COMMANDS = '/effort_commands_stamped', '/effort_commands'
JOINT_STATE_TOPICS = (SAMPLES, TRUTH, ESTIMATES, STAMPED)


@dataclass(frozen=True)
class Columns:
    """The rows of one JointState topic that carry the joints, in log-time order.

    ``position``, ``velocity``, ``effort`` (M, N) in joint order (NaN where a message's
    field is too short); ``frame`` the header.frame_id of each row (empty but for the
    stamped commands).
    """

    stamp: NDArray[np.int64]
    position: Array
    velocity: Array
    effort: Array
    log_time: NDArray[np.int64]
    frame: NDArray[np.object_]

    def series(self) -> Series:
        """The rows as a figures Series, in stamp order (ties in log-time order)."""
        if not len(self.stamp) or bool(np.all(self.stamp[1:] >= self.stamp[:-1])):
            return Series(self.stamp, self.position, self.velocity, self.effort)  # no copy
        order = np.argsort(self.stamp, kind='stable')
        return Series(self.stamp[order], self.position[order], self.velocity[order],
                      self.effort[order])


@dataclass(frozen=True)
class DemoBag:
    """A demo bag's columns for ``joints`` (module docstring)."""

    joints: tuple[str, ...]
    topics: dict[str, Columns]
    sources: tuple[NDArray[np.int64], NDArray[np.object_]]  # every stamped command's
    commands: Series  # effort_commands by log time, the torques in joint order

    def run_data(self) -> RunData:
        """The run as ``figures.load_run`` gives it."""
        return RunData(self.joints, self.topics[SAMPLES].series(), self.topics[TRUTH].series(),
                       self.topics[ESTIMATES].series(), self.commands)


def read_demo_bag(bag: str | Path, joints: tuple[str, ...]) -> DemoBag:
    """Read the demo's topics of ``bag`` once and lay them out for ``joints``."""
    from joint_observer.bags.bulk.columns import read_columns

    columns = read_columns(bag, JOINT_STATE_TOPICS, frames=(STAMPED,), multi_arrays=(COMMANDS,))
    index = JointIndex(tuple(joints))
    frames = columns.frames[STAMPED]
    topics = {topic: _columns(columns.joint_states[topic], index,
                              frames if topic == STAMPED else None)
              for topic in JOINT_STATE_TOPICS}
    stamped = columns.joint_states[STAMPED]
    decoded = stamped.error == 0
    sources = (stamped.log_time[decoded], frames[decoded])
    return DemoBag(tuple(joints), topics, sources,
                   _commands(columns.multi_arrays[COMMANDS], len(joints)))


def _columns(arrays: JointStateArrays, index: JointIndex, frames: NDArray[np.object_] | None
             ) -> Columns:
    """The rows of ``arrays`` whose names hold the joints, the fields in joint order."""
    n = len(index.joints)
    rows = len(arrays)
    whole = _as_they_are(arrays, index)
    if whole is not None:  # every row the joints in order: the reader's arrays, not copies
        frame = frames if frames is not None else np.full(rows, '', dtype=object)
        return Columns(arrays.stamp, *whole, arrays.log_time, frame)
    keep = np.zeros(rows, dtype=bool)
    out = [np.full((rows, n), np.nan) for _ in range(3)]
    fields = ((arrays.position, arrays.position_length), (arrays.velocity, arrays.velocity_length),
              (arrays.effort, arrays.effort_length))
    for g, names in enumerate(arrays.name_sets):
        idx = index.lookup(tuple(names))
        if isinstance(idx, str):
            continue
        mine = (arrays.name_index == g) & (arrays.error == 0)
        keep |= mine
        for target, (values, length) in zip(out, fields, strict=True):
            full = mine & (length > int(idx.max()))
            target[full] = values[full][:, idx]
    frame = frames[keep] if frames is not None else np.full(int(keep.sum()), '', dtype=object)
    return Columns(arrays.stamp[keep], out[0][keep], out[1][keep], out[2][keep],
                   arrays.log_time[keep], frame)


def _as_they_are(arrays: JointStateArrays, index: JointIndex) -> tuple[Array, Array, Array] | None:
    """The fields as read where every row is decoded and names the joints in order, else None."""
    n = len(index.joints)
    if len(arrays.name_sets) != 1 or arrays.position.shape[1] != n or not len(arrays):
        return None
    idx = index.lookup(tuple(arrays.name_sets[0]))
    if (isinstance(idx, str) or not np.array_equal(idx, np.arange(n))
            or np.any(arrays.error) or np.any(arrays.name_index)):
        return None
    fields = []
    for values, length in ((arrays.position, arrays.position_length),
                           (arrays.velocity, arrays.velocity_length),
                           (arrays.effort, arrays.effort_length)):
        if values.shape[1] == n and bool(np.all(length == n)):
            fields.append(values)  # NaN past each row's length: a short field is all NaN
        elif values.shape[1] == n and bool(np.all((length == n) | (length < n))):
            fields.append(np.where((length == n)[:, None], values, np.nan))
        else:
            return None
    return fields[0], fields[1], fields[2]


def _commands(rows: Float64Rows, n: int) -> Series:
    """effort_commands as ``figures.run_data`` reads them: data[:n], NaN if shorter."""
    ok = rows.length >= 0
    log_time, data, length = rows.log_time[ok], rows.data[ok], rows.length[ok]
    effort = np.full((len(log_time), n), np.nan)
    full = length >= n
    effort[full] = data[full][:, :n]
    order = np.argsort(log_time, kind='stable')
    nan = np.full((len(log_time), n), np.nan)
    return Series(log_time[order], nan, nan.copy(), effort[order])
