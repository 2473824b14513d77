"""The CDR of many sensor_msgs/JointState messages with the same names, in one buffer.

Every message then has the same layout: one template from
:meth:`joint_observer.cdr.JointStateEncoder.template` is tiled, and the stamps and values
are written through strided views of the tiled bytes, so each message is byte for byte
what ``JointStateEncoder.encode`` gives.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from joint_observer.cdr import FIELDS, JointStateEncoder
from joint_observer.core.units import NS_PER_S

if TYPE_CHECKING:
    from collections.abc import Sequence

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


def _bytes(values: NDArray[np.generic], dtype: str) -> NDArray[np.uint8]:
    """(T, ...) values as (T, bytes) of ``dtype`` (little-endian)."""
    array = np.ascontiguousarray(values, dtype=dtype)
    return array.view(np.uint8).reshape(len(array), -1)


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
    stamps = np.asarray(stamps)
    if stamps.ndim != 1 or not np.issubdtype(stamps.dtype, np.integer):
        msg = f'stamps must be a (T,) integer array of ns, found {stamps.dtype} {stamps.shape}'
        raise ValueError(msg)
    sec, nanosec = np.divmod(stamps.astype(np.int64), NS_PER_S)
    if len(sec) and (sec.min() < _INT32[0] or sec.max() > _INT32[1]):
        msg = f'stamps {stamps.min()}..{stamps.max()} ns: sec is out of the int32 range'
        raise ValueError(msg)
    encoder = JointStateEncoder(names, frame_id)
    shape = (len(stamps), len(encoder.names))
    values = dict(zip(FIELDS, (_values(v, shape, f) for v, f in
                               zip((position, velocity, effort), FIELDS, strict=True)),
                      strict=True))
    template, starts = encoder.template(tuple(f for f, v in values.items() if v is not None))
    size = len(template)
    tiled = np.tile(np.frombuffer(template, np.uint8), (len(stamps), 1))
    # byte copies: the float64 in a message are not 8-aligned in the buffer
    tiled[:, 4:8] = _bytes(sec, '<i4')
    tiled[:, 8:12] = _bytes(nanosec, '<u4')
    n = shape[1]
    for array, start in zip(values.values(), starts, strict=True):
        if array is not None and n:
            tiled[:, start:start + 8 * n] = _bytes(array, '<f8')
    offsets = np.arange(len(stamps) + 1, dtype=np.int64) * size
    return tiled.reshape(-1), offsets
