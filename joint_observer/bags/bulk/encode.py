"""The CDR of many messages with the same names, in one buffer.

sensor_msgs/JointState (the estimates) and the one-point trajectory_msgs/JointTrajectory of
the acceleration topic: every message has the same layout, so one template from the
encoder of :mod:`joint_observer.cdr` (``JointStateEncoder.template``,
``JointTrajectoryPointEncoder.template``) is tiled, and the stamps and values are written
through strided views of the tiled bytes: each message is byte for byte what the
encoder's ``encode`` gives.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from joint_observer.bags.bulk.kernels import tile_messages
from joint_observer.cdr import FIELDS, JointStateEncoder, JointTrajectoryPointEncoder
from joint_observer.core.units import NS_PER_S

if TYPE_CHECKING:
    from collections.abc import Iterable, Sequence

    from numpy.typing import ArrayLike, NDArray

_INT32 = (-(2**31), 2**31 - 1)


def _values(values: ArrayLike | None, shape: tuple[int, int], field: str
            ) -> NDArray[np.float64] | None:
    """``values`` as (T, N) float64, or None; ValueError names a wrong shape."""
    if values is None:
        return None
    array = np.asarray(values, dtype=np.float64)
    if array.shape != shape:
        msg = f'{field} has shape {array.shape}, expected {shape} (messages, names)'
        raise ValueError(msg)
    return array


def encode_joint_states(names: Sequence[str], stamps: ArrayLike,
                        position: ArrayLike | None = None, velocity: ArrayLike | None = None,
                        effort: ArrayLike | None = None, *, frame_id: str = ''
                        ) -> tuple[NDArray[np.uint8], NDArray[np.int64]]:
    """Little-endian JointState CDR of T messages with these ``names``, in one buffer.

    Args:
        names: the joint names, the same in every message.
        stamps: (T,) int header stamps, ns (sec = floor(stamp / 1e9) must be an int32).
        position: (T, N) rad or m, or None for an empty field; N = len(names).
        velocity: (T, N) rad/s or m/s, or None.
        effort: (T, N) N m or N, or None.
        frame_id: the header's frame_id.

    Returns:
        ``(buffer, offsets)``: message ``i`` is ``buffer[offsets[i]:offsets[i + 1]]``, the
        bytes ``JointStateEncoder(names, frame_id).encode(sec, nanosec, ...)`` gives.

    Raises:
        ValueError: a stamp out of range, a field of another shape, a name with NUL.

    """
    sec, nanosec = _stamps(stamps)
    encoder = JointStateEncoder(names, frame_id)
    shape = (len(sec), len(encoder.names))
    values = dict(zip(FIELDS, (_values(v, shape, f) for v, f in
                               zip((position, velocity, effort), FIELDS, strict=True)),
                      strict=True))
    template, starts = encoder.template(tuple(f for f, v in values.items() if v is not None))
    return _tile(template, sec, nanosec, zip(values.values(), starts, strict=True), shape[1])


def encode_joint_trajectory_points(names: Sequence[str], stamps: ArrayLike,
                                   positions: ArrayLike, velocities: ArrayLike,
                                   accelerations: ArrayLike, *, frame_id: str = ''
                                   ) -> tuple[NDArray[np.uint8], NDArray[np.int64]]:
    """Little-endian one-point JointTrajectory CDR of T messages, in one buffer.

    The bytes ``JointTrajectoryPointEncoder(names, frame_id).encode(sec, nanosec, ...)``
    gives per message (the observer's acceleration topic); fields (T, N) in rad, rad/s,
    rad/s^2. Returns ``(buffer, offsets)`` as :func:`encode_joint_states`.
    """
    sec, nanosec = _stamps(stamps)
    encoder = JointTrajectoryPointEncoder(names, frame_id)
    shape = (len(sec), len(encoder.names))
    fields = ('positions', 'velocities', 'accelerations')
    arrays = [_values(v, shape, f) for v, f in
              zip((positions, velocities, accelerations), fields, strict=True)]
    template, starts = encoder.template()
    return _tile(template, sec, nanosec, zip(arrays, starts, strict=True), shape[1])


def _stamps(stamps: ArrayLike) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """(sec, nanosec) of (T,) integer ns stamps; ValueError if sec leaves int32."""
    stamps = np.asarray(stamps)
    if stamps.ndim != 1 or not np.issubdtype(stamps.dtype, np.integer):
        msg = f'stamps must be a (T,) integer array of ns, found {stamps.dtype} {stamps.shape}'
        raise ValueError(msg)
    sec, nanosec = np.divmod(stamps.astype(np.int64), NS_PER_S)
    if len(sec) and (sec.min() < _INT32[0] or sec.max() > _INT32[1]):
        msg = f'stamps {stamps.min()}..{stamps.max()} ns: sec is out of the int32 range'
        raise ValueError(msg)
    return sec, nanosec


def _tile(template: bytes, sec: NDArray[np.int64], nanosec: NDArray[np.int64],
          fields: Iterable[tuple[NDArray[np.float64] | None, int]], n: int
          ) -> tuple[NDArray[np.uint8], NDArray[np.int64]]:
    """T copies of a message template, each with its stamp and its rows of the fields.

    One pass of a compiled loop (:func:`~joint_observer.bags.bulk.kernels.tile_messages`):
    the values are read where they are (a view of the estimates), never copied first.
    """
    size = len(template)
    out = np.empty(len(sec) * size, dtype=np.uint8)
    arrays, starts, present = [], np.zeros(3, dtype=np.int64), np.zeros(3, dtype=np.bool_)
    for f, (array, start) in enumerate(fields):
        starts[f] = start
        present[f] = array is not None and n > 0
        arrays.append(array if present[f] else _NONE)
    tile_messages(np.frombuffer(template, np.uint8), sec, nanosec, starts, *arrays,
                  present, out)
    offsets = np.arange(len(sec) + 1, dtype=np.int64) * size
    return out, offsets


#: the stand-in of an absent field
_NONE = np.zeros((0, 0))
