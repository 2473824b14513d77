"""A replay's estimates written out (a rosbag2 MCAP bag, a CSV, a table): replay and smooth.

An existing output is refused unless ``force``; a large result is written in slices
(:data:`WRITE_SLICE` messages at a time) so that memory stays bounded.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from joint_observer.bags import refuse_existing
from joint_observer.bags.bulk import (
    BulkBagWriter,
    RawMessages,
    encode_joint_states,
    encode_joint_trajectory_points,
)
from joint_observer.offline.replay import JOINT_STATE, JOINT_TRAJECTORY, ReplayResult

Array = NDArray[np.float64]

#: estimates encoded and written at a time: a buffer of some 17 MB (7 joints), which the
#: allocator hands out again and again, where one for a whole hour (1.2 GB) would be fresh
#: memory, whose first touch costs more than its encoding
WRITE_SLICE = 50_000


#: encodes the messages of some rows (a slice of the estimates): (CDR buffer, offsets)
Encode = Callable[[slice], tuple[NDArray[np.uint8], NDArray[np.int64]]]


def write_sliced(out: str | Path, topics: Mapping[str, tuple[str, Encode]],
                 log_times: NDArray[np.int64], *, force: bool = False) -> None:
    """A rosbag2 MCAP bag of topics with a message per row, :data:`WRITE_SLICE` rows at a time.

    ``topics``: topic -> (message type, its encoder of a slice of rows); every topic has
    a message per row, logged at ``log_times`` (ns).
    """
    with BulkBagWriter(out, force=force) as bag:
        for topic, (msgtype, _) in topics.items():
            bag.add_topic(topic, msgtype)
        for a in range(0, max(len(log_times), 1), WRITE_SLICE):
            rows = slice(a, a + WRITE_SLICE)
            bag.write_bulk({topic: RawMessages(log_times[rows], *encode(rows))
                            for topic, (_, encode) in topics.items()})


def write_bag(result: ReplayResult, out: str | Path, *, force: bool = False,
              topic: str = 'joint_states_estimated') -> None:
    """Write the estimates as a rosbag2 MCAP bag, at the measurement's receive time.

    In bulk (:func:`write_sliced`): the bytes the node's encoders give. With an
    acceleration, also ``<topic>/acceleration``: the one-point JointTrajectory the observer
    node publishes beside each estimate.
    """
    r = result
    topics: dict[str, tuple[str, Encode]] = {topic: (JOINT_STATE, lambda rows: (
        encode_joint_states(r.joints, r.stamps[rows], r.position[rows], r.velocity[rows],
                            r.effort[rows])))}
    if r.acceleration is not None:
        acceleration = r.acceleration
        topics[f'{topic}/acceleration'] = (JOINT_TRAJECTORY, lambda rows: (
            encode_joint_trajectory_points(r.joints, r.stamps[rows], r.position[rows],
                                           r.velocity[rows], acceleration[rows])))
    write_sliced(out, topics, r.log_times, force=force)


def write_csv(result: ReplayResult, out: str | Path, *, force: bool = False) -> None:
    """Write the estimates as CSV: stamp (ns), then position, velocity, effort per joint.

    With an acceleration, then ``<joint>/acceleration`` (rad/s^2) per joint.
    """
    fields = ['position', 'velocity', 'effort']
    columns = [result.stamps, result.position, result.velocity, result.effort]
    if result.acceleration is not None:
        fields.append('acceleration')
        columns.append(result.acceleration)
    header = ['stamp_ns'] + [f'{j}/{f}' for f in fields for j in result.joints]
    write_table(out, header, result.stamps[:, None], np.column_stack(columns[1:]), force=force)


def write_table(out: str | Path, header: Sequence[str], ints: NDArray[np.integer],
                values: Array, *, force: bool = False) -> None:
    """Write a CSV: the header, then a row per stamp.

    Each row holds its integer columns ``ints`` (T, k), then its ``values`` (T, m) as Python
    reprs, so every float64 reads back as it was.
    """
    refuse_existing(out, force=force)
    with Path(out).open('w', encoding='utf-8') as f:
        f.write(','.join(header) + '\n')
        for whole, row in zip(ints, values, strict=True):
            f.write(','.join([*(str(int(i)) for i in whole), *(repr(float(v)) for v in row)])
                    + '\n')
