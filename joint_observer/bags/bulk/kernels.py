"""The loops of the bulk MCAP reader and writer, over the bytes of a chunk (numba where installed).

Each is a plain function over numpy arrays decorated with
:func:`joint_observer.core.compiled.njit`. Offsets are int64 byte positions; integers in
the MCAP records are little-endian, those in the CDR follow the message's byte order
(``kind`` 0 big-endian, 1 little-endian, as in :mod:`joint_observer.cdr`). The CDR checks
are those of :func:`joint_observer.cdr.decode_joint_state`, in its order, except UTF-8,
which the caller checks where the names change.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from joint_observer.core.compiled import njit

U8 = NDArray[np.uint8]
I64 = NDArray[np.int64]

#: error codes: :data:`joint_observer.cdr.REASONS` index + 1
OK, TRUNCATED, ENCODING, MALFORMED = 0, 1, 2, 3
#: status of :func:`index_chunk`: the records overrun the chunk or a message record is short
CHUNK_OK, CHUNK_OVERRUN, CHUNK_SHORT_MESSAGE = 0, 1, 2
#: a message record's header: opcode u8, length u64, channel u16, sequence u32, log and
#: publish time u64
MESSAGE_HEADER = 31
_MAX_LENGTH = 1 << 24  # cdr.MAX_LENGTH
#: the int64 bits of the NaN that fills the values a message does not have
NAN_BITS = 0x7FF8000000000000


@njit
def _le(data: U8, pos: int, size: int) -> int:
    """The unsigned little-endian integer of ``size`` bytes at ``pos`` (8 bytes wrap to int64)."""
    value = np.int64(0)
    for k in range(size - 1, -1, -1):
        value = (value << 8) | np.int64(data[pos + k])
    return int(value)


@njit
def _u32(data: U8, pos: int, kind: int) -> int:
    """The CDR uint32 at ``pos`` in byte order ``kind``."""
    if kind:
        return _le(data, pos, 4)
    value = np.int64(0)
    for k in range(4):
        value = (value << 8) | np.int64(data[pos + k])
    return int(value)


@njit
def index_chunk(data: U8, wanted: U8, start: int, stop: int
                ) -> tuple[int, I64, I64, I64]:
    """The message records of the ``wanted`` channels with ``start <= log time <= stop``.

    ``wanted`` has one byte per channel id (65536), nonzero for a wanted one. Returns
    ``(status, log times, CDR starts, CDR ends)`` in record order; status is
    :data:`CHUNK_OK` unless a record overruns ``data`` or a message record is too short
    for its header (then the lists stop there).
    """
    size = len(data)
    cap = size // MESSAGE_HEADER + 1
    log_times = np.empty(cap, np.int64)
    starts = np.empty(cap, np.int64)
    ends = np.empty(cap, np.int64)
    n = 0
    pos = 0
    status = CHUNK_OK
    while pos < size:
        if size - pos < 9:
            status = CHUNK_OVERRUN
            break
        length = _le(data, pos + 1, 8)
        if length < 0 or length > size - pos - 9:
            status = CHUNK_OVERRUN
            break
        end = pos + 9 + length
        if data[pos] == 5:
            if length < MESSAGE_HEADER - 9:
                status = CHUNK_SHORT_MESSAGE
                break
            log_time = _le(data, pos + 15, 8)
            if wanted[_le(data, pos + 9, 2)] and start <= log_time <= stop:
                log_times[n] = log_time
                starts[n] = pos + MESSAGE_HEADER
                ends[n] = end
                n += 1
        pos = end
    return status, log_times[:n], starts[:n], ends[:n]


@njit
def _string_end(data: U8, s: int, size: int, p: int, kind: int) -> int:
    """The offset after the CDR string at message offset ``p``, or -code if it is bad."""
    if p + 4 > size:
        return -TRUNCATED
    length = _u32(data, s + p, kind)
    if not 0 < length <= _MAX_LENGTH:
        return -MALFORMED
    end = p + 4 + length
    if end > size:
        return -TRUNCATED
    if data[s + end - 1] != 0:
        return -MALFORMED
    return end


@njit
def _names_end(data: U8, s: int, size: int, kind: int) -> int:
    """The offset after frame_id and the names (and their padding), or -code."""
    p = _string_end(data, s, size, 12, kind)
    if p < 0:
        return p
    p = (p + 3) & ~3
    if p + 4 > size:
        return -TRUNCATED
    count = _u32(data, s + p, kind)
    if count > _MAX_LENGTH:
        return -MALFORMED
    p += 4
    for _ in range(count):
        p = _string_end(data, s, size, p, kind)
        if p < 0:
            return p
        p = (p + 3) & ~3
    if p > size:
        return -TRUNCATED
    return p


#: the columns of a message's layout (:func:`parse_joint_states`)
ERROR, KIND, STAMP, NAMES_END, FIELD_START, FIELD_COUNT = 0, 1, 2, 3, 4, 7
LAYOUT_COLUMNS = 10


@njit
def _fields(data: U8, s: int, size: int, p: int, row: I64) -> int:
    """Lay out position, velocity, effort from message offset ``p`` into ``row``; error code."""
    k = row[KIND]
    for f in range(3):
        if p + 4 > size:
            return TRUNCATED
        count = _u32(data, s + p, k)
        if count > _MAX_LENGTH:
            return MALFORMED
        first = p + 4 if count == 0 else ((p + 7) & ~7) + 4
        end = first + 8 * count
        if end > size:
            return TRUNCATED
        row[FIELD_START + f] = first
        row[FIELD_COUNT + f] = count
        p = end
    return OK


@njit
def parse_joint_states(data: U8, starts: I64, ends: I64, layout: I64) -> int:
    """Lay out the JointState CDR of each message ``data[starts[i]:ends[i]]`` in ``layout[i]``.

    The columns: :data:`ERROR` (0 or the code of the first check that fails), :data:`KIND`
    (byte order), :data:`STAMP` (ns: sec * 1e9 + nanosec), :data:`NAMES_END` (message
    offset after the names' padding), then from :data:`FIELD_START` and :data:`FIELD_COUNT`
    the message offset and length of position, velocity and effort. Returns the widest
    field of the decodable messages.
    """
    widest = 0
    for i in range(len(starts)):
        s = starts[i]
        size = ends[i] - s
        row = layout[i]
        row[:] = 0
        if size >= 2 and (data[s] != 0 or data[s + 1] > 1):
            row[ERROR] = ENCODING
            continue
        if size < 16:  # the encapsulation, the stamp and the frame_id length
            row[ERROR] = TRUNCATED
            continue
        k = 1 if data[s + 1] else 0
        row[KIND] = k
        sec = _u32(data, s + 4, k)
        if sec >= 1 << 31:
            sec -= 1 << 32
        row[STAMP] = sec * 1_000_000_000 + _u32(data, s + 8, k)
        p = _names_end(data, s, size, k)
        if p < 0:
            row[ERROR] = -p
            continue
        row[NAMES_END] = p
        row[ERROR] = _fields(data, s, size, p, row)
        if row[ERROR] == OK:
            for f in range(3):
                widest = max(widest, row[FIELD_COUNT + f])
    return widest


@njit
def same_names(data: U8, starts: I64, layout: I64) -> NDArray[np.bool_]:
    """Per message: are its byte order, frame_id and names bytes the previous ones'.

    Compared with the previous decodable message; False for the first and the undecodable.
    """
    same = np.zeros(len(starts), np.bool_)
    previous = -1
    for i in range(len(starts)):
        if layout[i, ERROR]:
            continue
        end = layout[i, NAMES_END]
        if previous >= 0 and end == layout[previous, NAMES_END]:
            a, b = starts[i], starts[previous]
            equal = data[a + 1] == data[b + 1]
            for j in range(12, end):
                if data[a + j] != data[b + j]:
                    equal = False
                    break
            same[i] = equal
        previous = i
    return same


@njit
def gather_fields(data: U8, starts: I64, layout: I64, error: NDArray[np.int8], out: I64,
                  row0: int) -> None:
    """Copy each message's float64 bits into ``out[f, row0 + i]`` (3, T, W).

    The values of field ``f`` go to ``out[f, row, :count]`` and NaN bits to the rest; the
    rows of the messages with an ``error`` are NaN throughout.
    """
    width = out.shape[2]
    for i in range(len(starts)):
        row = row0 + i
        swap = 0 if layout[i, KIND] else 7  # byte k of a value goes to byte k ^ swap
        for f in range(3):
            count = 0 if error[i] else layout[i, FIELD_COUNT + f]
            pos = starts[i] + layout[i, FIELD_START + f]
            target = out[f, row].view(np.uint8)
            for j in range(8 * count):
                target[j ^ swap] = data[pos + j]
            for j in range(count, width):
                out[f, row, j] = NAN_BITS


@njit
def fill_chunk(out: U8, pos: int, source: U8, starts: I64, ends: I64, channel: I64,
               log_time: I64, record: I64) -> int:
    """Write a message record per message ``source[starts[i]:ends[i]]`` into ``out`` at ``pos``.

    Each record is opcode 5, length, channel id, sequence 0, log time and publish time
    (both ``log_time[i]``) and the CDR bytes; ``record[i]`` gets its offset in ``out``.
    Returns the offset after the last record.
    """
    for i in range(len(starts)):
        size = ends[i] - starts[i]
        record[i] = pos
        out[pos] = 5
        length = size + MESSAGE_HEADER - 9
        for k in range(8):
            out[pos + 1 + k] = (length >> (8 * k)) & 0xFF
        out[pos + 9] = channel[i] & 0xFF
        out[pos + 10] = (channel[i] >> 8) & 0xFF
        for k in range(4):
            out[pos + 11 + k] = 0
        t = log_time[i]
        for k in range(8):
            byte = (t >> (8 * k)) & 0xFF
            out[pos + 15 + k] = byte
            out[pos + 23 + k] = byte
        out[pos + MESSAGE_HEADER:pos + MESSAGE_HEADER + size] = source[starts[i]:ends[i]]
        pos += MESSAGE_HEADER + size
    return pos


@njit
def tile_messages(template: U8, sec: I64, nanosec: I64, starts: I64,  # noqa: PLR0917 - numba's
                  first: NDArray[np.float64], second: NDArray[np.float64],
                  third: NDArray[np.float64], present: NDArray[np.bool_], out: U8) -> None:
    """T copies of a message template into out, each with its stamp and values.

    The template's stamp is the int32 sec at byte 4 and the uint32 nanosec at byte 8 (as
    the encoders lay it out, little-endian); field f (first, second, third: (T, N)
    float64, any strides) starts at byte ``starts[f]`` where ``present[f]``.
    """
    size = template.shape[0]
    value = np.empty(1, dtype=np.float64)
    value_bytes = value.view(np.uint8)
    for k in range(sec.shape[0]):
        base = k * size
        for b in range(size):
            out[base + b] = template[b]
        for b in range(4):
            out[base + 4 + b] = (sec[k] >> (8 * b)) & 0xFF
            out[base + 8 + b] = (nanosec[k] >> (8 * b)) & 0xFF
        for f in range(3):
            if not present[f]:
                continue
            field = first if f == 0 else (second if f == 1 else third)
            at = base + starts[f]
            for i in range(field.shape[1]):
                value[0] = field[k, i]
                for b in range(8):
                    out[at + 8 * i + b] = value_bytes[b]
