"""joint_observer.cdr against rclpy's own (de)serialization, in both byte orders, and its refusals.

- Agreement with rclpy on hypothesis-generated JointState and Float64MultiArray messages
  (any lengths, every float bit pattern, NaN payloads included, UTF-8 text, stamps over
  the whole int32 / uint32 range): decoding ``serialize_message`` bytes gives the message;
  the encoders' bytes are what ``serialize_message`` writes, byte for byte except the
  alignment padding (Fast CDR leaves it uninitialized, and ``serialize_message`` also
  returns a few bytes of slack after the message), and rclpy reads them back as the
  message and refuses them one byte shorter.
- :class:`Ref`, a plain CDR writer spelled out field by field in the tests, in either byte
  order: its little-endian bytes are the encoders' bytes exactly (zero padding), its
  big-endian bytes (which rclpy never writes here) decode to the right values.
- Refusals: every proper prefix of a message is ``cdr_truncated``; XCDR2 and other
  encapsulations are ``cdr_encoding``; broken strings and absurd lengths are
  ``cdr_malformed``; random or mutated bytes raise nothing but :class:`CdrError`.
"""

from __future__ import annotations

import pickle
import struct
import subprocess
import sys
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from joint_observer.cdr import (
    FIELDS,
    MAX_LENGTH,
    REASONS,
    CdrError,
    Float64MultiArrayEncoder,
    JointStateEncoder,
    JointStateView,
    JointTrajectoryPointEncoder,
    decode_float64_multi_array,
    decode_joint_state,
    decode_joint_trajectory_point,
    encode_clock,
)

try:
    from builtin_interfaces.msg import Time as RosTime
    from rclpy.serialization import deserialize_message, serialize_message
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension, MultiArrayLayout
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
except ImportError:
    HAVE_RCLPY = False
else:
    HAVE_RCLPY = True

needs_rclpy = pytest.mark.skipif(not HAVE_RCLPY, reason='rclpy / message packages missing')
# derandomized and without a database, as test_fuzz: the same examples on every run
SETTINGS = settings(deadline=None, derandomize=True, database=None, max_examples=150)
FEW = settings(deadline=None, derandomize=True, database=None, max_examples=40)


# -- content, strategies and the reference writer -------------------------------------------
def from_bits(bits: int) -> float:
    return struct.unpack('<d', struct.pack('<Q', bits))[0]


def bits(values) -> list[int]:
    """The float64 bit patterns of a list, array.array or numpy array (NaN payloads kept)."""
    return np.array(values, dtype=np.float64).view(np.uint64).tolist()


SIGNALING_NAN = from_bits(0x7FF0_0000_0000_0001)
NEGATIVE_NAN = from_bits(0xFFF8_0000_0000_0000)
FLOATS = (st.floats()
          | st.integers(0, 2 ** 64 - 1).map(from_bits)  # every pattern, NaN payloads included
          | st.sampled_from([SIGNALING_NAN, NEGATIVE_NAN, float('inf'), -float('inf'), -0.0,
                             5e-324]))
TEXT = st.text(st.characters(codec='utf-8', exclude_characters='\x00'), max_size=12)
SEC = st.integers(-2 ** 31, 2 ** 31 - 1)
NANOSEC = st.integers(0, 2 ** 32 - 1)
UINT32 = st.integers(0, 2 ** 32 - 1)


@dataclass
class Content:
    """What a JointState holds, as plain Python values."""

    sec: int
    nanosec: int
    frame_id: str
    names: list[str]
    position: list[float]
    velocity: list[float]
    effort: list[float]


@dataclass
class ArrayContent:
    """What a Float64MultiArray holds."""

    dims: list[tuple[str, int, int]]
    data_offset: int
    data: list[float]


@st.composite
def contents(draw) -> Content:
    """Any JointState: every list of its own length, 0 included."""
    values = st.lists(FLOATS, max_size=8)
    return Content(draw(SEC), draw(NANOSEC), draw(TEXT), draw(st.lists(TEXT, max_size=6)),
                   draw(values), draw(values), draw(values))


@st.composite
def array_contents(draw) -> ArrayContent:
    dims = draw(st.lists(st.tuples(TEXT, UINT32, UINT32), max_size=3))
    return ArrayContent(dims, draw(UINT32), draw(st.lists(FLOATS, max_size=10)))


class Ref:
    """Plain CDR written field by field, in either byte order ('<' or '>'), for the tests.

    Every primitive is aligned to its size counted from the byte after the encapsulation
    header; ``padding`` lists the offsets of the bytes added for that.
    """

    def __init__(self, order: str) -> None:
        self.order = order
        self.out = bytearray(b'\x00\x01\x00\x00' if order == '<' else b'\x00\x00\x00\x00')
        self.padding: list[int] = []

    def put(self, code: str, value: Any) -> None:
        while (len(self.out) - 4) % struct.calcsize(code):
            self.padding.append(len(self.out))
            self.out.append(0)
        self.out += struct.pack(self.order + code, value)

    def string(self, text: str) -> None:
        raw = text.encode()
        self.put('I', len(raw) + 1)
        self.out += raw + b'\x00'

    def doubles(self, values: list[float]) -> None:
        self.put('I', len(values))
        for value in values:
            self.put('d', value)


def ref_header_and_names(c: Content, order: str = '<') -> Ref:
    """The stamp, frame_id and joint names every message here begins with."""
    ref = Ref(order)
    ref.put('i', c.sec)
    ref.put('I', c.nanosec)
    ref.string(c.frame_id)
    ref.put('I', len(c.names))
    for name in c.names:
        ref.string(name)
    return ref


def ref_joint_state(c: Content, order: str = '<') -> Ref:
    ref = ref_header_and_names(c, order)
    for values in (c.position, c.velocity, c.effort):
        ref.doubles(values)
    return ref


def ref_multi_array(a: ArrayContent, order: str = '<') -> Ref:
    ref = Ref(order)
    ref.put('I', len(a.dims))
    for label, size, stride in a.dims:
        ref.string(label)
        ref.put('I', size)
        ref.put('I', stride)
    ref.put('I', a.data_offset)
    ref.doubles(a.data)
    return ref


def assert_joint_state(msg, c: Content) -> None:
    """``msg`` (a JointStateView or an rclpy JointState) holds ``c``, floats bit for bit."""
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (c.sec, c.nanosec)
    assert msg.header.frame_id == c.frame_id
    assert tuple(msg.name) == tuple(c.names)
    for name in FIELDS:
        assert bits(getattr(msg, name)) == bits(getattr(c, name)), name
    if isinstance(msg, JointStateView):
        assert isinstance(msg.name, tuple)
        for name in FIELDS:
            values = getattr(msg, name)
            assert values.dtype == np.dtype(np.float64)
            assert values.dtype.isnative
            assert values.ndim == 1


def to_rclpy(c: Content) -> Any:
    msg = JointState(name=list(c.names), position=c.position, velocity=c.velocity,
                     effort=c.effort)
    msg.header.stamp.sec, msg.header.stamp.nanosec = c.sec, c.nanosec
    msg.header.frame_id = c.frame_id
    return msg


def to_rclpy_array(a: ArrayContent) -> Any:
    dims = [MultiArrayDimension(label=label, size=size, stride=stride)
            for label, size, stride in a.dims]
    return Float64MultiArray(layout=MultiArrayLayout(dim=dims, data_offset=a.data_offset),
                             data=a.data)


def assert_like_serialize_message(ours: bytes, ref: Ref, theirs: bytes) -> None:
    """Our bytes are the reference's exactly and rclpy's outside the padding."""
    assert ours == bytes(ref.out)
    assert len(theirs) >= len(ours)  # serialize_message leaves slack after the message
    pad = set(ref.padding)
    assert [b for i, b in enumerate(ours) if i not in pad] == [
        b for i, b in enumerate(theirs[:len(ours)]) if i not in pad]


# -- known bytes, spelled out ----------------------------------------------------------------
KNOWN = bytes.fromhex(
    '00 01 00 00'  # 0: encapsulation CDR_LE, no options
    '01 00 00 00'  # 4: header.stamp.sec = 1
    '02 00 00 00'  # 8: header.stamp.nanosec = 2
    '07 00 00 00'  # 12: frame_id length 7, NUL included
    '61 62 63 64'  # 16: 'abcd'
    '65 66 00 00'  # 20: 'ef', NUL, 1 byte of padding
    '01 00 00 00'  # 24: name: 1 string
    '03 00 00 00'  # 28: length 3
    '6a 31 00 00'  # 32: 'j1', NUL, padding
    '01 00 00 00'  # 36: position: 1 float64
    '00 00 00 00'  # 40: padding to 8 (counted from byte 4)
    '00 00 00 00 00 00 f0 3f'  # 44: 1.0
    '00 00 00 00'  # 52: velocity: empty, so no alignment
    '01 00 00 00'  # 56: effort: 1 float64 (already aligned)
    '00 00 00 00 00 00 04 c0')  # 60: -2.5
KNOWN_CONTENT = Content(1, 2, 'abcdef', ['j1'], [1.0], [], [-2.5])
KNOWN_ARRAY = bytes.fromhex(
    '00 01 00 00'  # 0: encapsulation CDR_LE
    '01 00 00 00'  # 4: layout.dim: 1 dimension
    '03 00 00 00 61 62 00 00'  # 8: label 'ab', NUL, padding
    '02 00 00 00 02 00 00 00'  # 16: size 2, stride 2
    '00 00 00 00'  # 24: data_offset 0
    '02 00 00 00 00 00 00 00'  # 28: data: 2 float64, padding
    '00 00 00 00 00 00 f0 3f 00 00 00 00 00 00 00 40')  # 36: 1.0, 2.0


def test_known_joint_state_bytes():
    ours = JointStateEncoder(['j1'], 'abcdef').encode(1, 2, position=[1.0], effort=[-2.5])
    assert ours == KNOWN
    assert bytes(ref_joint_state(KNOWN_CONTENT).out) == KNOWN
    assert_joint_state(decode_joint_state(KNOWN), KNOWN_CONTENT)


def test_known_multi_array_bytes():
    assert Float64MultiArrayEncoder(2, [('ab', 2, 2)]).encode([1.0, 2.0]) == KNOWN_ARRAY
    assert bytes(ref_multi_array(ArrayContent([('ab', 2, 2)], 0, [1.0, 2.0])).out) == KNOWN_ARRAY
    assert decode_float64_multi_array(KNOWN_ARRAY).tolist() == [1.0, 2.0]


# -- agreement with rclpy --------------------------------------------------------------------
@needs_rclpy
@SETTINGS
@given(contents())
def test_decode_agrees_with_rclpy(c):
    data = serialize_message(to_rclpy(c))
    assert_joint_state(decode_joint_state(data), c)
    assert_joint_state(deserialize_message(data, JointState), c)  # the oracle itself


@st.composite
def encoder_cases(draw) -> tuple[Content, tuple[str, ...], dict[str, Any]]:
    """Names, the encoder's fields, and what encode() is given for each float field."""
    names = draw(st.lists(TEXT, max_size=6))
    fields = tuple(draw(st.lists(st.sampled_from(FIELDS), unique=True, max_size=3)))
    given_values: dict[str, Any] = {}
    sent: dict[str, list[float]] = {}
    for name in FIELDS:
        values = draw(st.none() | st.lists(FLOATS, min_size=len(names), max_size=len(names)))
        if values is not None and draw(st.booleans()):
            given_values[name] = np.array(values, dtype=np.float64)
        else:
            given_values[name] = values
        sent[name] = values if values is not None and name in fields else []
    c = Content(draw(SEC), draw(NANOSEC), draw(TEXT), names, sent['position'],
                sent['velocity'], sent['effort'])
    return c, fields, given_values


@needs_rclpy
@SETTINGS
@given(encoder_cases())
def test_encoder_matches_serialize_message(case):
    c, fields, values = case
    ours = JointStateEncoder(c.names, c.frame_id, fields).encode(c.sec, c.nanosec, **values)
    assert type(ours) is bytes
    assert_like_serialize_message(ours, ref_joint_state(c), serialize_message(to_rclpy(c)))
    assert_joint_state(deserialize_message(ours, JointState), c)
    with pytest.raises(RuntimeError, match='deserialize'):  # nothing after the message
        deserialize_message(ours[:-1], JointState)
    assert_joint_state(decode_joint_state(ours), c)


@needs_rclpy
@SETTINGS
@given(array_contents())
def test_multi_array_decode_agrees_with_rclpy(a):
    data = serialize_message(to_rclpy_array(a))
    values = decode_float64_multi_array(data)
    assert bits(values) == bits(a.data)
    assert values.dtype == np.dtype(np.float64)
    assert bits(deserialize_message(data, Float64MultiArray).data) == bits(a.data)


@needs_rclpy
@SETTINGS
@given(st.lists(st.tuples(TEXT, UINT32, UINT32), max_size=3), st.lists(FLOATS, max_size=10),
       st.booleans())
def test_multi_array_encoder_matches_serialize_message(dims, data, as_array):
    a = ArrayContent(dims, 0, data)
    ours = Float64MultiArrayEncoder(len(data), dims).encode(np.array(data) if as_array else data)
    assert_like_serialize_message(ours, ref_multi_array(a), serialize_message(to_rclpy_array(a)))
    back = deserialize_message(ours, Float64MultiArray)
    assert [(d.label, d.size, d.stride) for d in back.layout.dim] == dims
    assert back.layout.data_offset == 0
    assert bits(back.data) == bits(data)
    with pytest.raises(RuntimeError, match='deserialize'):
        deserialize_message(ours[:-1], Float64MultiArray)


@needs_rclpy
@FEW
@given(SEC, NANOSEC)
def test_clock_is_serialize_message(sec, nanosec):
    assert encode_clock(sec, nanosec) == serialize_message(
        Clock(clock=RosTime(sec=sec, nanosec=nanosec)))


# -- big-endian, which rclpy does not write here ---------------------------------------------
@SETTINGS
@given(contents())
def test_big_endian_joint_state(c):
    data = bytes(ref_joint_state(c, '>').out)
    assert data[:2] == b'\x00\x00'
    assert_joint_state(decode_joint_state(data), c)


@SETTINGS
@given(array_contents())
def test_big_endian_multi_array(a):
    values = decode_float64_multi_array(bytes(ref_multi_array(a, '>').out))
    assert bits(values) == bits(a.data)
    assert values.dtype.isnative


def test_big_endian_known_values():
    data = bytes.fromhex(
        '00 00 00 00'  # CDR_BE
        'ff ff ff fe 3b 9a c9 ff'  # sec -2, nanosec 999999999
        '00 00 00 01 00 00 00 00'  # frame_id '' (NUL only), padding
        '00 00 00 02'  # 2 names
        '00 00 00 02 61 00 00 00'  # 'a', NUL, padding
        '00 00 00 06 62 63 64 65 66 00 00 00'  # 'bcdef', NUL, padding
        '00 00 00 01 00 00 00 00 3f f0 00 00 00 00 00 00'  # position [1.0]: count, pad, 1.0
        '00 00 00 00'  # velocity []
        '00 00 00 02 c0 00 00 00 00 00 00 00 7f f0 00 00 00 00 00 00')  # effort [-2, inf]
    c = Content(-2, 999_999_999, '', ['a', 'bcdef'], [1.0], [], [-2.0, float('inf')])
    assert data == bytes(ref_joint_state(c, '>').out)
    assert_joint_state(decode_joint_state(data), c)


# -- refusals --------------------------------------------------------------------------------
def reason_of(decode, data) -> str:
    with pytest.raises(CdrError) as info:
        decode(data)
    assert isinstance(info.value, ValueError)
    return info.value.reason


@SETTINGS
@given(contents(), st.sampled_from('<>'))
def test_every_prefix_is_truncated(c, order):
    data = bytes(ref_joint_state(c, order).out)
    for cut in range(len(data)):
        assert reason_of(decode_joint_state, data[:cut]) == 'cdr_truncated', cut
        # a refused prefix leaves nothing behind that the whole message would be read with
        assert_joint_state(decode_joint_state(data), c)


@SETTINGS
@given(array_contents(), st.sampled_from('<>'))
def test_every_multi_array_prefix_is_truncated(a, order):
    data = bytes(ref_multi_array(a, order).out)
    for cut in range(len(data)):
        assert reason_of(decode_float64_multi_array, data[:cut]) == 'cdr_truncated', cut
        assert bits(decode_float64_multi_array(data)) == bits(a.data)


@pytest.mark.parametrize('kind', [
    *range(0x0006, 0x000C),  # XCDR2: PLAIN_CDR2, D_CDR2, PL_CDR2, each BE and LE
    0x0002, 0x0003,  # PL_CDR (XCDR1 parameter lists)
    0x0100, 0x0101, 0xFFFF])
def test_other_encapsulations_are_refused(kind):
    header = kind.to_bytes(2, 'big')
    assert reason_of(decode_joint_state, header + KNOWN[2:]) == 'cdr_encoding'
    assert reason_of(decode_float64_multi_array, header + KNOWN_ARRAY[2:]) == 'cdr_encoding'


def test_options_are_ignored():
    assert_joint_state(decode_joint_state(KNOWN[:2] + b'\xab\xcd' + KNOWN[4:]), KNOWN_CONTENT)
    assert decode_float64_multi_array(KNOWN_ARRAY[:2] + b'\x00\x03' + KNOWN_ARRAY[4:]).tolist() \
        == [1.0, 2.0]


def u32(value: int) -> bytes:
    return struct.pack('<I', value)


def patched(data: bytes, offset: int, new: bytes) -> bytes:
    return data[:offset] + new + data[offset + len(new):]


@pytest.mark.parametrize(('offset', 'new', 'reason'), [
    (12, u32(200), 'cdr_truncated'),  # frame_id length past the end
    (12, u32(0), 'cdr_malformed'),  # a string has at least its NUL
    (12, u32(MAX_LENGTH + 1), 'cdr_malformed'),
    (12, u32(6), 'cdr_malformed'),  # NUL not where the length says
    (22, b'g', 'cdr_malformed'),  # frame_id without NUL
    (16, b'\xff', 'cdr_malformed'),  # not UTF-8
    (16, b'\xed\xa0\x80', 'cdr_malformed'),  # a surrogate, which UTF-8 does not encode
    (33, b'\xc3', 'cdr_malformed'),  # name: a cut multi-byte character
    (34, b'x', 'cdr_malformed'),  # name without NUL
    (28, u32(0), 'cdr_malformed'),
    (28, u32(40), 'cdr_truncated'),  # name length past the end
    (24, u32(2 ** 32 - 1), 'cdr_malformed'),  # absurd name count
    (36, u32(2 ** 32 - 1), 'cdr_malformed'),  # absurd position count
    (36, u32(MAX_LENGTH + 1), 'cdr_malformed'),
    (36, u32(1000), 'cdr_truncated'),  # position count past the end
    (56, u32(2), 'cdr_truncated'),  # effort count past the end
])
def test_bad_joint_state_is_refused(offset, new, reason):
    decode_joint_state(KNOWN)  # the names of the good message are cached
    assert reason_of(decode_joint_state, patched(KNOWN, offset, new)) == reason
    assert reason_of(decode_joint_state, memoryview(patched(KNOWN, offset, new))) == reason


@pytest.mark.parametrize(('offset', 'new', 'reason'), [
    (12, b'\xff', 'cdr_malformed'),  # label not UTF-8
    (14, b'c', 'cdr_malformed'),  # label without NUL
    (8, u32(0), 'cdr_malformed'),
    (8, u32(100), 'cdr_truncated'),
    (4, u32(2 ** 32 - 1), 'cdr_malformed'),  # absurd dimension count
    (28, u32(2 ** 32 - 1), 'cdr_malformed'),  # absurd data count
    (28, u32(3), 'cdr_truncated'),
])
def test_bad_multi_array_is_refused(offset, new, reason):
    decode_float64_multi_array(KNOWN_ARRAY)  # the layout of the good message is cached
    assert reason_of(decode_float64_multi_array, patched(KNOWN_ARRAY, offset, new)) == reason


HEADERS = st.sampled_from([b'', b'\x00\x01\x00\x00', b'\x00\x00\x00\x00'])


def decodes_or_refuses(decode, data: bytes) -> Any:
    """decode(data), or None when it raises a CdrError with one of the REASONS."""
    try:
        return decode(data)
    except CdrError as exc:
        if exc.reason not in REASONS:
            raise
        return None


@settings(deadline=None, derandomize=True, database=None, max_examples=400)
@given(HEADERS, st.binary(max_size=120))
def test_random_bytes_raise_only_cdr_error(header, body):
    decodes_or_refuses(decode_joint_state, header + body)
    decodes_or_refuses(decode_float64_multi_array, header + body)


@SETTINGS
@given(contents(), st.sampled_from('<>'), st.data())
def test_mutated_messages_raise_only_cdr_error(c, order, data):
    message = bytearray(ref_joint_state(c, order).out)
    for _ in range(data.draw(st.integers(1, 4))):
        message[data.draw(st.integers(0, len(message) - 1))] = data.draw(st.integers(0, 255))
    msg = decodes_or_refuses(decode_joint_state, bytes(message))
    if msg is not None:
        assert all(isinstance(name, str) for name in msg.name)
        assert all(getattr(msg, f).dtype == np.dtype(np.float64) for f in FIELDS)
    decodes_or_refuses(decode_float64_multi_array, bytes(message))


# -- the name cache, views, the encoders' contracts ------------------------------------------
def test_name_cache_follows_the_bytes():
    one = Content(5, 6, 'f', ['a', 'b'], [1.0, 2.0], [], [])
    other = Content(5, 6, 'f', ['a', 'c'], [3.0, 4.0], [], [])
    longer = Content(5, 6, 'f', ['a', 'b', 'c'], [], [], [1.0])
    for c in (one, other, one, longer, one, longer):
        for order in '<>':
            assert_joint_state(decode_joint_state(bytes(ref_joint_state(c, order).out)), c)
    # a prefix cut in the padding after the last name is refused, and caches nothing
    data = JointStateEncoder(['j1'], 'abcdef').encode(1, 2, position=[1.0], effort=[-2.5])
    assert reason_of(decode_joint_state, data[:35]) == 'cdr_truncated'
    assert_joint_state(decode_joint_state(data), KNOWN_CONTENT)


def test_views_are_read_only_and_independent_of_the_callers_buffer():
    buffer = bytearray(KNOWN)
    msg = decode_joint_state(buffer)
    buffer[44:52] = struct.pack('<d', 7.0)  # the caller reuses its buffer
    assert msg.position.tolist() == [1.0]
    assert not msg.position.flags.writeable
    with pytest.raises(ValueError, match='read-only'):
        msg.effort[0] = 0.0
    assert decode_float64_multi_array(memoryview(KNOWN_ARRAY)).tolist() == [1.0, 2.0]
    assert 'abcdef' in repr(msg)


def test_joint_state_encoder_fields_and_refusals():
    enc = JointStateEncoder(['a', 'b'], fields=('effort', 'position'))
    assert enc.fields == ('position', 'effort')
    first = enc.encode(1, 2, position=[1.0, 2.0], velocity=[3.0, 4.0], effort=np.ones(2))
    second = enc.encode(3, 4, position=[5.0, 6.0])  # effort None: sent empty
    msg = decode_joint_state(first)
    assert msg.position.tolist() == [1.0, 2.0]
    assert msg.velocity.tolist() == []  # not in fields: empty although given
    assert msg.effort.tolist() == [1.0, 1.0]
    msg = decode_joint_state(second)
    assert (msg.header.stamp.sec, msg.position.tolist(), msg.effort.tolist()) == (3, [5.0, 6.0],
                                                                                  [])
    assert decode_joint_state(first).position.tolist() == [1.0, 2.0]  # not overwritten
    assert decode_joint_state(enc.encode(0, 0)).name == ('a', 'b')
    for bad in ([1.0], [1.0, 2.0, 3.0], np.zeros((2, 2))):
        with pytest.raises(ValueError, match=r'position|broadcast'):
            enc.encode(0, 0, position=bad)
    for sec, nanosec in ((2 ** 31, 0), (-2 ** 31 - 1, 0), (0, -1), (0, 2 ** 32)):
        with pytest.raises(ValueError, match='stamp'):
            enc.encode(sec, nanosec)
    with pytest.raises(ValueError, match='NUL'):
        JointStateEncoder(['a\x00b'])
    with pytest.raises(ValueError, match='NUL'):
        JointStateEncoder(['a'], frame_id='\x00')
    with pytest.raises(ValueError, match='unknown JointState fields'):
        JointStateEncoder(['a'], fields=('positions',))
    with pytest.raises(TypeError, match='sequence of str'):
        JointStateEncoder('ab')


def test_multi_array_encoder_and_clock_refusals():
    enc = Float64MultiArrayEncoder(3)
    assert decode_float64_multi_array(enc.encode(np.arange(3.0))).tolist() == [0.0, 1.0, 2.0]
    assert decode_float64_multi_array(Float64MultiArrayEncoder(0).encode([])).tolist() == []
    with pytest.raises(ValueError, match='data has 2 values'):
        enc.encode([1.0, 2.0])
    with pytest.raises(ValueError, match='uint32'):
        Float64MultiArrayEncoder(1, [('x', -1, 1)])
    with pytest.raises(ValueError, match='size'):
        Float64MultiArrayEncoder(-1)
    with pytest.raises(ValueError, match='clock'):
        encode_clock(0, 2 ** 32)


def test_cdr_error():
    error = CdrError('cdr_truncated', 'at byte 3')
    assert isinstance(error, ValueError)
    assert (error.reason, error.detail, str(error)) == ('cdr_truncated', 'at byte 3', 'at byte 3')
    assert str(CdrError('cdr_encoding')) == 'cdr_encoding'
    copy = pickle.loads(pickle.dumps(error))  # noqa: S301 - our own bytes
    assert (type(copy), copy.reason, str(copy)) == (CdrError, error.reason, str(error))


def test_imports_no_ros():
    code = ('import sys, joint_observer.cdr; print(" ".join(sorted(m for m in sys.modules '
            'if m.split(".")[0] in ("rclpy", "rosidl_parser", "builtin_interfaces") '
            'or m.split(".")[0].endswith("_msgs"))))')
    result = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                            check=True, timeout=60)
    assert result.stdout.split() == []


# -- trajectory_msgs/JointTrajectory of one point (the acceleration topic) ---------------------
@st.composite
def point_contents(draw) -> Content:
    """A one-point trajectory: names, and positions, velocities, accelerations, one per name."""
    names = draw(st.lists(TEXT, max_size=6))
    values = st.lists(FLOATS, min_size=len(names), max_size=len(names))
    return Content(draw(SEC), draw(NANOSEC), draw(TEXT), names, draw(values), draw(values),
                   draw(values))


def ref_trajectory_point(c: Content, order: str = '<') -> Ref:
    """Header, joint_names, one point (velocity -> velocities, effort -> accelerations)."""
    ref = ref_header_and_names(c, order)
    ref.put('I', 1)
    for values in (c.position, c.velocity, c.effort, []):
        ref.doubles(values)
    ref.put('i', 0)  # time_from_start
    ref.put('I', 0)
    return ref


def to_rclpy_trajectory(c: Content) -> Any:
    msg = JointTrajectory(joint_names=list(c.names), points=[JointTrajectoryPoint(
        positions=c.position, velocities=c.velocity, accelerations=c.effort)])
    msg.header.stamp.sec, msg.header.stamp.nanosec = c.sec, c.nanosec
    msg.header.frame_id = c.frame_id
    return msg


def assert_trajectory_point(msg, c: Content) -> None:
    """A decoded point or an rclpy / rosbags JointTrajectory holds ``c``, bit for bit."""
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (c.sec, c.nanosec)
    assert msg.header.frame_id == c.frame_id
    assert tuple(msg.joint_names) == tuple(c.names)
    point = msg if hasattr(msg, 'time_from_start') and not hasattr(msg, 'points') else (
        msg.points[0])
    if hasattr(msg, 'points'):
        assert len(msg.points) == 1
    assert bits(point.positions) == bits(c.position)
    assert bits(point.velocities) == bits(c.velocity)
    assert bits(point.accelerations) == bits(c.effort)
    assert len(point.effort) == 0


def encode_point(c: Content) -> bytes:
    return JointTrajectoryPointEncoder(c.names, c.frame_id).encode(
        c.sec, c.nanosec, c.position, np.array(c.velocity, dtype=np.float64), c.effort)


@needs_rclpy
@SETTINGS
@given(point_contents())
def test_trajectory_point_encoder_matches_serialize_message(c):
    ours = encode_point(c)
    assert_like_serialize_message(ours, ref_trajectory_point(c),
                                  serialize_message(to_rclpy_trajectory(c)))
    assert_trajectory_point(deserialize_message(ours, JointTrajectory), c)
    with pytest.raises(RuntimeError, match='deserialize'):  # nothing after the message
        deserialize_message(ours[:-1], JointTrajectory)
    assert_trajectory_point(decode_joint_trajectory_point(ours), c)
    assert decode_joint_trajectory_point(ours).time_from_start == (0, 0)


@FEW
@given(point_contents())
def test_trajectory_point_rosbags_reads_the_encoders_bytes(c):
    from rosbags.typesys import Stores, get_typestore

    typestore = get_typestore(Stores.ROS2_JAZZY)
    msg = typestore.deserialize_cdr(encode_point(c), 'trajectory_msgs/msg/JointTrajectory')
    assert_trajectory_point(msg, c)
    assert (msg.points[0].time_from_start.sec, msg.points[0].time_from_start.nanosec) == (0, 0)


@FEW
@given(point_contents(), st.sampled_from('<>'))
def test_trajectory_point_both_orders_and_every_prefix(c, order):
    data = bytes(ref_trajectory_point(c, order).out)
    assert_trajectory_point(decode_joint_trajectory_point(data), c)
    for end in range(len(data)):
        with pytest.raises(CdrError) as info:
            decode_joint_trajectory_point(data[:end])
        assert info.value.reason == 'cdr_truncated', end


def test_trajectory_point_refusals():
    encoder = JointTrajectoryPointEncoder(['a', 'b'])
    with pytest.raises(ValueError, match='accelerations has 1 values, expected 2'):
        encoder.encode(0, 0, [1.0, 2.0], [1.0, 2.0], [1.0])
    with pytest.raises(ValueError, match='not \\(int32, uint32\\)'):
        encoder.encode(2 ** 31, 0, [1.0, 2.0], [1.0, 2.0], [1.0, 2.0])
    with pytest.raises(TypeError, match='not one str'):
        JointTrajectoryPointEncoder('ab')
    two = bytes(ref_trajectory_point(Content(0, 0, '', [], [], [], [])).out)
    two = two[:24] + struct.pack('<I', 2) + two[28:]  # the point count, after no names
    with pytest.raises(CdrError, match='2 trajectory points, expected 1'):
        decode_joint_trajectory_point(two)
