"""CDR bytes of the messages the nodes exchange at 1 kHz, without rclpy: decode and encode.

The nodes subscribe with ``create_subscription(..., raw=True)`` and publish bytes with
``publisher.publish(data)``: at 1 kHz rclpy's own message conversions are the largest cost
of a sample (docs/BENCHMARKS.md, "Measurements behind the code's choices"). This module
reads and writes those bytes with ``struct`` and ``numpy`` only, so it also serves offline
tools that have no ROS install.

Covered: ``sensor_msgs/JointState`` (:func:`decode_joint_state`,
:class:`JointStateEncoder`, and :func:`replace_velocity` of a decoded one),
``std_msgs/Float64MultiArray`` (:func:`decode_float64_multi_array`,
:class:`Float64MultiArrayEncoder`), ``trajectory_msgs/JointTrajectory`` of one point
(:class:`JointTrajectoryPointEncoder`, :func:`decode_joint_trajectory_point`) and
``rosgraph_msgs/Clock`` (:func:`encode_clock`).

The format is plain CDR (XCDR1) as Fast DDS writes ROS 2 messages: a 4-byte encapsulation
header (``00 00`` big-endian or ``00 01`` little-endian, then two option bytes, ignored),
then the fields in order, each primitive aligned to ``min(size, 8)`` counted from the byte
after the header. A string is a uint32 length that counts the terminating NUL, the UTF-8
bytes, then the NUL; a sequence is a uint32 count, then the elements (float64 elements
aligned to 8, which an empty sequence does not do). Both byte orders are decoded; the
encoders write little-endian, as rclpy does. Bytes after the message are ignored (rclpy's
``serialize_message`` leaves a few there).

A message that cannot be decoded raises :class:`CdrError`, whose ``reason`` is the word a
node counts the drop under: ``cdr_truncated`` (the bytes end before the message does),
``cdr_encoding`` (not plain CDR, e.g. XCDR2) or ``cdr_malformed`` (a string without its
NUL, of length 0 or not UTF-8, a length beyond :data:`MAX_LENGTH`). Nothing else is raised,
whatever the bytes.

Decoding returns read-only numpy views into the message bytes (copies for big-endian
data), and keeps the ``frame_id`` and names of the last JointState (and the layout of the
last Float64MultiArray): when the next message has the same bytes there, they are not
decoded again. Padding bytes are compared too, so a writer that leaves garbage in them (Fast
DDS does) costs a full decode whenever the garbage changes, never a wrong result.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

from joint_observer.core.errors import JointObserverError

Array = NDArray[np.float64]
Buffer = bytes | bytearray | memoryview
Values = Sequence[float] | NDArray[np.floating[Any]]  # a float64[] field to encode

#: the drop reasons a :class:`CdrError` can carry
REASONS: Final = ('cdr_truncated', 'cdr_encoding', 'cdr_malformed')
#: the JointState float64[] fields, in message order
FIELDS: Final = ('position', 'velocity', 'effort')
#: the JointTrajectoryPoint float64[] fields, in message order
POINT_FIELDS: Final = ('positions', 'velocities', 'accelerations', 'effort')
#: longest string (bytes, with its NUL) and longest sequence (elements) accepted; a larger
#: length is not a cut message but a broken one (``cdr_malformed``)
MAX_LENGTH: Final = 1 << 24

TRUNCATED: Final = 'cdr_truncated'
ENCODING: Final = 'cdr_encoding'
MALFORMED: Final = 'cdr_malformed'

_HEADER_LE: Final = b'\x00\x01\x00\x00'  # CDR_LE, no options
_EMPTY: Final[Array] = np.empty(0, dtype=np.float64)
_EMPTY.flags.writeable = False

# [0] big-endian, [1] little-endian: indexed by the encapsulation's second byte
_U32: Final = (struct.Struct('>I').unpack_from, struct.Struct('<I').unpack_from)
_STAMP_LENGTH: Final = (struct.Struct('>iII').unpack_from, struct.Struct('<iII').unpack_from)
_TIME: Final = (struct.Struct('>iI').unpack_from, struct.Struct('<iI').unpack_from)
_F8: Final = (np.dtype('>f8'), np.dtype('<f8'))

_PACK_U32: Final = (struct.Struct('>I').pack, struct.Struct('<I').pack)
_PACK_STAMP: Final = struct.Struct('<iI').pack_into
_CLOCK: Final = struct.Struct('<4siI')


class CdrError(JointObserverError):
    """A message the codec cannot decode; ``reason`` is the word its drop is counted under.

    ``reason`` is one of :data:`REASONS`: ``cdr_truncated``, ``cdr_encoding`` or
    ``cdr_malformed``; ``detail``, which is also ``str(error)``, says what and where
    (the reason alone when there is no detail), so ``f'{error.reason}: {error}'`` reads
    well in a log.
    """

    reason: str
    detail: str

    def __init__(self, reason: str, detail: str = '') -> None:
        """An error with drop reason ``reason`` (one of :data:`REASONS`)."""
        super().__init__(detail or reason)
        self.reason = reason
        self.detail = detail

    def __reduce__(self) -> tuple[type[CdrError], tuple[str, str]]:
        """Pickle as (reason, detail), which is what the constructor takes."""
        return type(self), (self.reason, self.detail)


class Time:
    """A builtin_interfaces/Time: ``sec`` (int32) and ``nanosec`` (uint32)."""

    __slots__ = ('nanosec', 'sec')

    sec: int
    nanosec: int

    def __init__(self, sec: int, nanosec: int) -> None:
        """A stamp of ``sec`` seconds and ``nanosec`` nanoseconds."""
        self.sec = sec
        self.nanosec = nanosec

    def __repr__(self) -> str:
        """``Time(sec=..., nanosec=...)``."""
        return f'Time(sec={self.sec}, nanosec={self.nanosec})'


class Header:
    """A std_msgs/Header: ``stamp`` (:class:`Time`) and ``frame_id`` (str)."""

    __slots__ = ('frame_id', 'stamp')

    stamp: Time
    frame_id: str

    def __init__(self, stamp: Time, frame_id: str) -> None:
        """A header with ``stamp`` and ``frame_id``."""
        self.stamp = stamp
        self.frame_id = frame_id

    def __repr__(self) -> str:
        """``Header(stamp=..., frame_id=...)``."""
        return f'Header(stamp={self.stamp!r}, frame_id={self.frame_id!r})'


class JointStateView:
    """A decoded sensor_msgs/JointState, shaped like the rclpy message for reading.

    ``header`` (:class:`Header`), ``name`` (tuple of str), and ``position``, ``velocity``,
    ``effort``: float64 arrays, each of its own length (0 included). The arrays are
    read-only views into the message bytes, or copies for big-endian data.
    """

    __slots__ = ('effort', 'header', 'name', 'position', 'velocity')

    header: Header
    name: tuple[str, ...]
    position: Array
    velocity: Array
    effort: Array

    def __init__(self, header: Header, name: tuple[str, ...], position: Array,
                 velocity: Array, effort: Array) -> None:
        """A view of the given fields."""
        self.header = header
        self.name = name
        self.position = position
        self.velocity = velocity
        self.effort = effort

    def __repr__(self) -> str:
        """All fields, arrays as lists."""
        return (f'JointStateView(header={self.header!r}, name={self.name!r}, '
                f'position={self.position.tolist()}, velocity={self.velocity.tolist()}, '
                f'effort={self.effort.tolist()})')


# --- decoding ------------------------------------------------------------------------------

def _as_bytes(data: Buffer) -> bytes:
    """``data`` as bytes (a copy unless it is bytes already), its encapsulation checked."""
    if type(data) is not bytes:
        data = bytes(data)
    if len(data) >= 2 and (data[0] != 0 or data[1] > 1):
        raise CdrError(ENCODING,
                       f'encapsulation {data[:2].hex()} is not CDR_BE (0000) or CDR_LE (0001)')
    if len(data) < 4:
        raise CdrError(TRUNCATED, f'{len(data)} bytes: no room for the encapsulation header')
    return data


def _string(data: bytes, pos: int, kind: int) -> tuple[str, int]:
    """The string at ``pos`` (4-aligned) and the offset after its NUL."""
    (length,) = _U32[kind](data, pos)
    start = pos + 4
    end = start + length
    if not 0 < length <= MAX_LENGTH:
        raise CdrError(MALFORMED,
                       f'string length {length} at byte {pos} (with its NUL: 1..{MAX_LENGTH})')
    if end > len(data):
        raise CdrError(TRUNCATED,
                       f'string of {length} bytes at byte {pos} runs past the end ({len(data)})')
    if data[end - 1] != 0:
        raise CdrError(MALFORMED, f'string at byte {pos} does not end in NUL')
    try:
        return data[start:end - 1].decode(), end
    except UnicodeDecodeError:
        raise CdrError(MALFORMED, f'string at byte {pos} is not UTF-8') from None


def _count(data: bytes, pos: int, kind: int) -> int:
    """The sequence length at ``pos``, at most :data:`MAX_LENGTH`."""
    count: int = _U32[kind](data, pos)[0]
    if count > MAX_LENGTH:
        raise CdrError(MALFORMED, f'sequence length {count} at byte {pos} is beyond {MAX_LENGTH}')
    return count


def _floats(data: bytes, pos: int, kind: int) -> tuple[Array, int]:
    """The float64[] at ``pos`` (4-aligned) and the offset after it."""
    count = _count(data, pos, kind)
    if not count:
        return _EMPTY, pos + 4
    start = ((pos + 7) & ~7) + 4  # after the count, aligned to 8 counted from byte 4
    end = start + 8 * count
    if end > len(data):
        raise CdrError(TRUNCATED,
                       f'float64[{count}] at byte {pos} runs past the end ({len(data)} bytes)')
    return np.frombuffer(data, _F8[kind], count, start), end


def _native(values: Array) -> Array:
    return values if values.dtype.isnative else values.astype(np.float64)


# The last JointState's frame_id and names: (byte order, its bytes from the frame_id length
# at byte 12 to the position count, frame_id, names). A list of one, replaced whole, so a
# thread reads one consistent entry.
_names_cache: list[tuple[int, bytes, str, tuple[str, ...]]] = [(-1, b'', '', ())]
# The last Float64MultiArray layout with dimensions: (byte order, its bytes from byte 4 to
# data_offset).
_layout_cache: list[tuple[int, bytes]] = [(-1, b'')]


def _frame_and_names(data: bytes, kind: int) -> tuple[str, tuple[str, ...], int]:
    """frame_id, name and the offset of the position count, decoded from byte 12 on."""
    frame_id, pos = _string(data, 12, kind)
    pos = (pos + 3) & ~3
    count = _count(data, pos, kind)
    pos += 4
    names = []
    for _ in range(count):
        name, pos = _string(data, pos, kind)
        names.append(name)
        pos = (pos + 3) & ~3
    if pos > len(data):  # the padding after the last string is missing
        raise CdrError(TRUNCATED,
                       f'the message ends in the padding after the names ({len(data)} bytes)')
    return frame_id, tuple(names), pos


def prefix_end(data: Buffer) -> tuple[int, tuple[str, ...], int]:
    """Where a JointState's frame_id and names end, its names and its position count.

    The bytes from 12 (the frame_id's length) to that offset (the position count) are
    what the decoder compares with the last message's to skip decoding the names again
    (:mod:`joint_observer.fused` compares them too).

    Raises:
        CdrError: the bytes are no JointState up to the position count.
    """
    data = _as_bytes(data)
    try:
        kind = data[1]
        _, names, pos = _frame_and_names(data, kind)
        return pos, names, _count(data, pos, kind)
    except struct.error:
        raise CdrError(TRUNCATED, f'a field runs past the end ({len(data)} bytes)') from None


def _decode_joint_state(data: bytes) -> tuple[JointStateView, int]:
    """The message and the offset of its velocity count."""
    kind = data[1]
    sec, nanosec, _ = _STAMP_LENGTH[kind](data, 4)
    cached_kind, prefix, frame_id, names = _names_cache[0]
    pos = 12 + len(prefix)
    if cached_kind != kind or data[12:pos] != prefix:
        frame_id, names, pos = _frame_and_names(data, kind)
        _names_cache[0] = (kind, data[12:pos], frame_id, names)
    position, velocity_at = _floats(data, pos, kind)
    velocity, pos = _floats(data, velocity_at, kind)
    effort, _ = _floats(data, pos, kind)
    if not kind:
        position, velocity, effort = _native(position), _native(velocity), _native(effort)
    return JointStateView(Header(Time(sec, nanosec), frame_id), names, position, velocity,
                          effort), velocity_at


def decode_joint_state(data: Buffer) -> JointStateView:
    """The sensor_msgs/JointState in ``data``, CDR bytes from the encapsulation header on.

    Raises:
        CdrError: the bytes are no JointState; ``reason`` says why.
    """
    return decode_joint_state_at(data)[1]


def decode_joint_state_at(data: Buffer) -> tuple[bytes, JointStateView, int]:
    """:func:`decode_joint_state`, with the bytes decoded and where its velocity starts.

    Returns ``(data as bytes, message, offset of the velocity count)``, what
    :func:`replace_velocity` takes.

    Raises:
        CdrError: the bytes are no JointState; ``reason`` says why.
    """
    data = _as_bytes(data)
    try:
        msg, velocity_at = _decode_joint_state(data)
    except struct.error:  # a fixed-size field past the end
        raise CdrError(TRUNCATED, f'a field runs past the end ({len(data)} bytes)') from None
    return data, msg, velocity_at


def replace_velocity(data: bytes, velocity_at: int, velocity: Values, effort: Values) -> bytes:
    """A JointState's CDR bytes with another velocity; every other field bit for bit.

    ``data``, ``velocity_at`` and the message's ``effort`` are what
    :func:`decode_joint_state_at` gave. The bytes before ``velocity_at`` (header, names,
    position, and their padding) are kept as they are; the velocity (any length) and the
    effort after it are written in the message's byte order, the effort's values bit for
    bit, aligned anew. Bytes after the message are not kept.
    """
    kind = data[1]
    out = bytearray(data[:velocity_at])
    for values in (velocity, effort):
        out += _PACK_U32[kind](len(values))
        if len(values):
            out += bytes(-(len(out) - 4) % 8)
            out += np.asarray(values, dtype=_F8[kind]).tobytes()
    return bytes(out)


def _skip_layout(data: bytes, kind: int) -> int:
    """The offset of data_offset, after the layout's dimensions (from byte 4)."""
    count = _count(data, 4, kind)
    pos = 8
    for _ in range(count):
        _, pos = _string(data, pos, kind)  # the label, checked
        pos = ((pos + 3) & ~3) + 8  # size and stride, not used
    if pos > len(data):
        raise CdrError(TRUNCATED, f'the message ends inside the layout ({len(data)} bytes)')
    return pos


def _decode_float64_multi_array(data: bytes) -> Array:
    kind = data[1]
    if data[4:8] == b'\x00\x00\x00\x00':  # no dimensions, the usual case
        pos = 8
    else:
        cached_kind, prefix = _layout_cache[0]
        pos = 4 + len(prefix)
        if cached_kind != kind or data[4:pos] != prefix:
            pos = _skip_layout(data, kind)
            _layout_cache[0] = (kind, data[4:pos])
    values, _ = _floats(data, pos + 4, kind)  # after data_offset, which is not used
    return values if kind else _native(values)


def decode_float64_multi_array(data: Buffer) -> Array:
    """The ``data`` of the std_msgs/Float64MultiArray in ``data`` (CDR bytes, header on).

    The layout is checked (each label must be a valid string) but not returned.

    Raises:
        CdrError: the bytes are no Float64MultiArray; ``reason`` says why.
    """
    data = _as_bytes(data)
    try:
        return _decode_float64_multi_array(data)
    except struct.error:  # a fixed-size field past the end
        raise CdrError(TRUNCATED, f'a field runs past the end ({len(data)} bytes)') from None


class TrajectoryPointView:
    """A decoded trajectory_msgs/JointTrajectory of one point, its fields flattened.

    ``header`` (:class:`Header`), ``joint_names`` (tuple of str), the point's
    ``positions``, ``velocities``, ``accelerations``, ``effort`` (float64 arrays, each of
    its own length) and ``time_from_start`` (sec, nanosec).
    """

    __slots__ = ('accelerations', 'effort', 'header', 'joint_names', 'positions',
                 'time_from_start', 'velocities')

    header: Header
    joint_names: tuple[str, ...]
    positions: Array
    velocities: Array
    accelerations: Array
    effort: Array
    time_from_start: tuple[int, int]

    def __init__(self, header: Header, joint_names: tuple[str, ...], floats: Sequence[Array],
                 time_from_start: tuple[int, int]) -> None:
        """A view of the header, names, the four float fields in order and the duration."""
        self.header = header
        self.joint_names = joint_names
        self.positions, self.velocities, self.accelerations, self.effort = floats
        self.time_from_start = time_from_start


def decode_joint_trajectory_point(data: Buffer) -> TrajectoryPointView:
    """The trajectory_msgs/JointTrajectory of exactly one point in ``data`` (CDR bytes).

    Raises:
        CdrError: the bytes are no JointTrajectory, or it has not one point (``cdr_malformed``).
    """
    data = _as_bytes(data)
    kind = data[1]
    try:
        sec, nanosec, _ = _STAMP_LENGTH[kind](data, 4)
        frame_id, names, pos = _frame_and_names(data, kind)
        count = _count(data, pos, kind)
        if count != 1:
            raise CdrError(MALFORMED, f'{count} trajectory points, expected 1')
        pos += 4
        floats = []
        for _ in POINT_FIELDS:
            values, pos = _floats(data, (pos + 3) & ~3, kind)
            floats.append(_native(values))
        duration = _TIME[kind](data, (pos + 3) & ~3)
    except struct.error:  # a fixed-size field past the end
        raise CdrError(TRUNCATED, f'a field runs past the end ({len(data)} bytes)') from None
    return TrajectoryPointView(Header(Time(sec, nanosec), frame_id), names, floats,
                               (int(duration[0]), int(duration[1])))


# --- encoding ------------------------------------------------------------------------------

class _Writer:
    """Little-endian CDR into a growing bytearray, encapsulation header first."""

    def __init__(self) -> None:
        self.buf = bytearray(_HEADER_LE)

    def align(self, size: int) -> None:
        """Pad with zeros to a multiple of ``size`` counted from the byte after the header."""
        self.buf += bytes(-(len(self.buf) - 4) % size)

    def u32(self, value: int) -> None:
        """A uint32, aligned to 4."""
        self.align(4)
        try:
            self.buf += struct.pack('<I', value)
        except struct.error as exc:
            msg = f'{value!r} is not a uint32'
            raise ValueError(msg) from exc

    def string(self, value: str) -> None:
        """A string: its UTF-8 bytes with their NUL, after their length."""
        encoded = value.encode()
        if b'\x00' in encoded:
            msg = f'{value!r}: a CDR string cannot hold NUL'
            raise ValueError(msg)
        if len(encoded) >= MAX_LENGTH:
            msg = f'a string of {len(encoded)} bytes is longer than MAX_LENGTH'
            raise ValueError(msg)
        self.u32(len(encoded) + 1)
        self.buf += encoded + b'\x00'

    def floats(self, count: int) -> int:
        """A float64[] of ``count`` zeros (aligned unless empty); returns where they start."""
        self.u32(count)
        if count:
            self.align(8)
        start = len(self.buf)
        self.buf += bytes(8 * count)
        return start


def _view(buf: bytearray, count: int, start: int) -> Array:
    """A writable float64 view of ``count`` values at ``start`` in ``buf``."""
    if not count:
        return np.empty(0, dtype=np.float64)  # frombuffer refuses an offset at the end
    return np.frombuffer(buf, '<f8', count, start)


def _checked(values: Values, n: int, what: str) -> Values:
    if len(values) != n:
        msg = f'{what} has {len(values)} values, expected {n}'
        raise ValueError(msg)
    return values


class JointStateEncoder:
    """sensor_msgs/JointState CDR bytes (little-endian, as rclpy writes) for fixed names.

    The bytes up to the float fields (frame_id, names) are built once; :meth:`encode` writes
    the stamp and the floats into a preallocated buffer per combination of fields present,
    and returns a copy. One encoder per thread: the buffers are shared between calls.
    """

    def __init__(self, names: Sequence[str], frame_id: str = '',
                 fields: tuple[str, ...] = FIELDS) -> None:
        """An encoder for messages with these ``names`` and ``frame_id``.

        Args:
            names: the joint names; every float field given to :meth:`encode` has one
                value per name.
            frame_id: the header's frame_id.
            fields: the float fields :meth:`encode` may fill (any of ``position``,
                ``velocity``, ``effort``); the others are always empty.

        Raises:
            ValueError: a name or frame_id holds NUL, or ``fields`` names an unknown field.
        """
        unknown = sorted(set(fields) - set(FIELDS))
        if unknown:
            msg = f'unknown JointState fields {unknown}, expected some of {FIELDS}'
            raise ValueError(msg)
        if isinstance(names, str):
            msg = 'names must be a sequence of str, not one str'
            raise TypeError(msg)
        self.names: tuple[str, ...] = tuple(names)
        self.frame_id = frame_id
        self.fields = tuple(f for f in FIELDS if f in fields)
        self._wanted = tuple(f in fields for f in FIELDS)
        writer = _Writer()
        writer.buf += bytes(8)  # the stamp, written per message
        writer.string(frame_id)
        writer.u32(len(self.names))
        for name in self.names:
            writer.string(name)
        writer.align(4)
        self._prefix = bytes(writer.buf)
        # per mask of present fields (bit 0 position, 1 velocity, 2 effort): the buffer and a
        # writable float64 view of each present field in it
        self._layouts: dict[int, tuple[bytearray, tuple[Array, ...]]] = {}

    def _template(self, mask: int) -> tuple[bytearray, tuple[int, int, int]]:
        """The zero-stamped, zero-valued message for ``mask`` and where each field starts."""
        writer = _Writer()
        writer.buf[:] = self._prefix
        n = len(self.names)
        p, v, e = (writer.floats(n if mask >> i & 1 else 0) for i in range(3))
        return writer.buf, (p, v, e)

    def _layout(self, mask: int) -> tuple[bytearray, tuple[Array, ...]]:
        buf, starts = self._template(mask)
        n = len(self.names)
        views = tuple(_view(buf, n if mask >> i & 1 else 0, starts[i]) for i in range(3))
        self._layouts[mask] = (buf, views)
        return buf, views

    def template(self, present: tuple[str, ...] = FIELDS) -> tuple[bytes, tuple[int, int, int]]:
        """The bytes :meth:`encode` writes, stamp and values zero, and where the values go.

        Args:
            present: the float fields given values (those not in the encoder's ``fields``
                are sent empty, as by :meth:`encode`).

        Returns:
            ``(message bytes, (position, velocity, effort) byte offsets)``: a present
            field's ``len(names)`` little-endian float64 values start at its offset (the
            offset of an empty field is where it would start); the stamp is the int32 sec
            at byte 4 and the uint32 nanosec at byte 8.
        """
        mask = sum(1 << i for i, f in enumerate(FIELDS) if f in present and f in self.fields)
        buf, starts = self._template(mask)
        return bytes(buf), starts

    def encode(self, sec: int, nanosec: int, position: Values | None = None,
               velocity: Values | None = None, effort: Values | None = None) -> bytes:
        """The CDR bytes of the message stamped (``sec``, ``nanosec``) with these values.

        A field passed None, or not in the encoder's ``fields``, is sent empty.

        Raises:
            ValueError: a field does not have one value per name, or the stamp is out of
                the int32 / uint32 range.
        """
        want_p, want_v, want_e = self._wanted
        mask = ((want_p and position is not None)
                | (want_v and velocity is not None) << 1
                | (want_e and effort is not None) << 2)
        layout = self._layouts.get(mask)
        buf, (p, v, e) = self._layout(mask) if layout is None else layout
        try:
            _PACK_STAMP(buf, 4, sec, nanosec)
        except struct.error as exc:
            msg = f'stamp ({sec!r}, {nanosec!r}) is not (int32, uint32)'
            raise ValueError(msg) from exc
        n = len(self.names)
        if want_p and position is not None:
            p[:] = _checked(position, n, 'position')
        if want_v and velocity is not None:
            v[:] = _checked(velocity, n, 'velocity')
        if want_e and effort is not None:
            e[:] = _checked(effort, n, 'effort')
        return bytes(buf)


class JointTrajectoryPointEncoder:
    """trajectory_msgs/JointTrajectory CDR bytes (little-endian) of one point, fixed names.

    The point holds ``positions``, ``velocities`` and ``accelerations`` (one value per
    name), no ``effort`` and ``time_from_start`` 0: the state at the header's stamp. The
    bytes are laid out once; :meth:`encode` writes the stamp and the values into views of a
    preallocated buffer and returns a copy. One encoder per thread.
    """

    def __init__(self, names: Sequence[str], frame_id: str = '') -> None:
        """An encoder for messages with these joint ``names`` and ``frame_id``.

        Raises:
            ValueError: a name or frame_id holds NUL.
        """
        if isinstance(names, str):
            msg = 'names must be a sequence of str, not one str'
            raise TypeError(msg)
        self.names: tuple[str, ...] = tuple(names)
        self.frame_id = frame_id
        n = len(self.names)
        writer = _Writer()
        writer.buf += bytes(8)  # the stamp, written per message
        writer.string(frame_id)
        writer.u32(n)
        for name in self.names:
            writer.string(name)
        writer.u32(1)  # one point
        starts = [writer.floats(n) for _ in range(3)]
        writer.floats(0)  # effort
        writer.align(4)
        writer.buf += bytes(8)  # time_from_start: 0 s
        self._buf = writer.buf
        self._starts = (starts[0], starts[1], starts[2])
        self._views = tuple(_view(self._buf, n, start) for start in starts)

    def template(self) -> tuple[bytes, tuple[int, int, int]]:
        """The bytes :meth:`encode` writes, stamp and values zero, and where the values go.

        ``(message bytes, (positions, velocities, accelerations) byte offsets)``, each field
        ``len(names)`` little-endian float64; the stamp at bytes 4 (sec) and 8 (nanosec).
        """
        buf = bytearray(self._buf)
        buf[4:12] = bytes(8)
        for start in self._starts:
            buf[start:start + 8 * len(self.names)] = bytes(8 * len(self.names))
        return bytes(buf), self._starts

    def encode(self, sec: int, nanosec: int, positions: Values, velocities: Values,
               accelerations: Values) -> bytes:
        """The CDR bytes of the point stamped (``sec``, ``nanosec``) with these values.

        Units: rad, rad/s, rad/s^2, one value per name each.

        Raises:
            ValueError: a field does not have one value per name, or the stamp is out of
                the int32 / uint32 range.
        """
        try:
            _PACK_STAMP(self._buf, 4, sec, nanosec)
        except struct.error as exc:
            msg = f'stamp ({sec!r}, {nanosec!r}) is not (int32, uint32)'
            raise ValueError(msg) from exc
        n = len(self.names)
        p, v, a = self._views
        p[:] = _checked(positions, n, 'positions')
        v[:] = _checked(velocities, n, 'velocities')
        a[:] = _checked(accelerations, n, 'accelerations')
        return bytes(self._buf)


class Float64MultiArrayEncoder:
    """std_msgs/Float64MultiArray CDR bytes (little-endian) of ``size`` values, fixed layout.

    One encoder per thread: the buffer is shared between calls.
    """

    def __init__(self, size: int, dims: Sequence[tuple[str, int, int]] = ()) -> None:
        """An encoder for ``size`` values with layout ``dims`` and data_offset 0.

        Args:
            size: the number of values :meth:`encode` takes.
            dims: the layout's dimensions, each (label, size, stride).

        Raises:
            ValueError: a size or stride is not a uint32, a label holds NUL, or ``size``
                is negative or beyond :data:`MAX_LENGTH`.
        """
        if not 0 <= size <= MAX_LENGTH:
            msg = f'size {size} is not in 0..{MAX_LENGTH}'
            raise ValueError(msg)
        self.size = size
        self.dims = tuple((label, n, stride) for label, n, stride in dims)
        writer = _Writer()
        writer.u32(len(self.dims))
        for label, n, stride in self.dims:
            writer.string(label)
            writer.u32(n)
            writer.u32(stride)
        writer.u32(0)  # data_offset
        start = writer.floats(size)
        self._buf = writer.buf
        self._view = _view(self._buf, size, start)

    def encode(self, data: Values) -> bytes:
        """The CDR bytes of the message holding ``data`` (``size`` float64 values).

        Raises:
            ValueError: ``data`` does not hold ``size`` values.
        """
        self._view[:] = _checked(data, self.size, 'data')
        return bytes(self._buf)


def encode_clock(sec: int, nanosec: int) -> bytes:
    """rosgraph_msgs/Clock CDR bytes (little-endian) for the time (``sec``, ``nanosec``).

    Raises:
        ValueError: the time is out of the int32 / uint32 range.
    """
    try:
        return _CLOCK.pack(_HEADER_LE, sec, nanosec)
    except struct.error as exc:
        msg = f'clock ({sec!r}, {nanosec!r}) is not (int32, uint32)'
        raise ValueError(msg) from exc
