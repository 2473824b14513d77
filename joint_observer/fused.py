"""One compiled call per JointState message: CDR in, the Kalman step, CDR out.

The observer node and the velocity filler take every sample as serialized bytes. For the
common message (little-endian CDR, the frame_id and names of the last message the node
used, as many positions as names, finite readings within the bounds, a stamp 0 < dt <=
timeout after the last one, a dt whose DARE is ready where it is needed; a new dt's table
slot is built in the call), :class:`FusedStep` does in
one numba call what the node's Python path does in some thirty: it reads the stamp and
the floats from the bytes, applies :class:`~joint_observer.core.stream.messages.MessageReader`'s
checks, steps the Kalman filter's compiled kernel
(:func:`~joint_observer.core.estimators.kalman_kernel.kalman_run`, the very function the
pipeline and replay call, on the filter's own arrays), adds the innovation to the
diagnostics' statistics and writes the output message's CDR into a reused buffer.

Every other message is left as it came, nothing changed (the call returns
:data:`NOT_TAKEN`), to the node's own path (decode, ``ObserverPipeline.process``), which
judges it, counts its drop by reason and logs it as before: so the floats, the counts and
the logs are those of the Python path, message for message, and a bag replays to the bit.
A step whose gate rejected a reading returns :data:`OUTLIER`: committed by the kernel, its
counts and log lines are left to the caller (:meth:`FusedStep.estimate` gives the
``Estimate`` the Python path would have built).

Only for the Kalman filter, with inputs from the JointState (or none), and only where numba
compiles (:data:`joint_observer.core.compiled.COMPILED`); elsewhere :func:`fused_step`
returns None and the node keeps its Python path. The compiled function is cached on disk
under a key that holds the hash of the kernel's sources (a closure constant), so a change
of the kernel recompiles it instead of loading a stale copy.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from joint_observer.cdr import MAX_LENGTH, CdrError, prefix_end
from joint_observer.core.compiled import COMPILED, njit
from joint_observer.core.estimators import Estimate
from joint_observer.core.estimators import kalman_kernel as kk
from joint_observer.core.estimators.kalman import Kalman
from joint_observer.core.stream.pipeline import ObserverPipeline

try:
    from numba import carray, types
    from numba import njit as _numba_njit
    from numba.extending import intrinsic
except ImportError:  # the book is used only where numba compiles
    def intrinsic(f: Any) -> Any:  # noqa: ANN401, D103
        return f

    _numba_njit = None


def _uncached(f: Any) -> Any:  # noqa: ANN401 - a numba dispatcher
    """``numba.njit`` without an on-disk cache of its own: compiled into its cached caller.

    The step is cached only as part of the entry (:func:`_build`), whose cache key holds the
    kernel's hash; a cache of its own would be keyed by this file alone, and a change of
    the kernel would load a stale copy.
    """
    return f if _numba_njit is None else _numba_njit(cache=False)(f)

Array = NDArray[np.float64]
Ints = NDArray[np.int64]
Bools = NDArray[np.bool_]

#: the call's results: a step taken (no outlier), one taken with an outlier event (rejected
#: reading or re-initialized joint), a message not taken (nothing changed)
TAKEN, OUTLIER, NOT_TAKEN = 0, 1, -1
INT32_MAX = (1 << 31) - 1
_NS = 1_000_000_000
LARGEST = float(np.finfo(np.float64).max)


def _kernel_hash() -> str:
    """A hash of the sources the compiled step inlines (the kernel, its step, gate, dt_key)."""
    here = Path(kk.__file__).parent
    digest = hashlib.sha256()
    for name in ('kalman_kernel.py', 'kalman_step.py', 'gate.py', 'base.py'):
        digest.update((here / name).read_bytes())
    digest.update((here.parent / 'linear' / 'compiled_zoh.py').read_bytes())
    digest.update(Path(__file__).read_bytes())
    return digest.hexdigest()


@njit(inline='always')
def _u32(data: bytes, pos: int) -> int:
    """The little-endian uint32 at ``pos``."""
    return (np.int64(data[pos]) | np.int64(data[pos + 1]) << 8  # type: ignore[no-any-return]
            | np.int64(data[pos + 2]) << 16 | np.int64(data[pos + 3]) << 24)


@njit(inline='always')
def _f64(data: bytes, pos: int, raw: NDArray[np.uint8], value: Array) -> float:
    """The little-endian float64 at ``pos`` (any alignment), through ``raw``, ``value``'s bytes."""
    for b in range(8):
        raw[b] = data[pos + b]
    return float(value[0])


@njit(inline='always')
def _put(out: NDArray[np.uint8], pos: int, v: float, raw: NDArray[np.uint8],
         value: Array) -> None:
    """Write ``v`` as a little-endian float64 at ``pos`` of ``out``."""
    value[0] = v
    for b in range(8):
        out[pos + b] = raw[b]


@_uncached
def _step(  # noqa: C901, PLR0911, PLR0912, PLR0915, PLR0917 - one flat kernel
        data: bytes, now: int, last_stamp: int, est_stamp: int, timeout: int,
        prefix: NDArray[np.uint8], where: Ints, width: int, use_effort: bool,
        bounds: Array, max_future: int, keep_velocity: bool,
        stamps: Ints, clean: Bools, has_y: Bools, Y: Array, U: Array, clock: Ints,
        dts: Ints, n_slots: int, Ad: Array, Bd: Array, Qd: Array, G: Array, P_ss: Array,
        S_ss: Array, design: Ints, model: Array, group: Ints, R: Array, P_reset: Array,
        options: Ints,
        limits: Array, x: Array, P: Array, flags: Ints, runs: Ints,
        work: tuple[Array, Array, Array, Bools, Bools, Ints, Ints, Array, Array],
        rows: Ints, states: Array, efforts: Array, innovations: Array, counts: Ints,
        outliers: Ints, mode: Array, total: Array, total_sq: Array,
        out: NDArray[np.uint8], at: Ints, shape: Ints, raw: NDArray[np.uint8],
        value: Array) -> int:
    """Take one message; see the module docstring. ``shape`` gets (output length,)."""
    size = len(data)
    L = prefix.shape[0]
    if L == 0 or size < 16 + L or data[0] != 0 or data[1] != 1:
        return NOT_TAKEN
    for i in range(L):  # the frame_id and names of the last message used, padding too
        if data[12 + i] != prefix[i]:
            return NOT_TAKEN
    # the three float64[]: where each starts, all within the bytes (else: the decoder's)
    pos = 12 + L
    starts = np.empty(3, dtype=np.int64)
    lengths = np.empty(3, dtype=np.int64)
    for f in range(3):
        if pos + 4 > size:
            return NOT_TAKEN
        count = _u32(data, pos)
        if count > MAX_LENGTH:
            return NOT_TAKEN
        lengths[f] = count
        start = ((pos + 7) & ~7) + 4 if count else pos + 4
        starts[f] = start
        pos = start + 8 * count
        if pos > size:
            return NOT_TAKEN
    N = where.shape[0]
    velocity_at = starts[0] + 8 * lengths[0]  # the velocity's count
    if lengths[0] != width or (lengths[1] != 0 and lengths[1] != width):
        return NOT_TAKEN
    with_effort = use_effort and lengths[2] > 0
    if use_effort and lengths[2] != 0 and lengths[2] != width:
        return NOT_TAKEN
    # MessageReader.read's checks, in its arithmetic
    for i in range(N):
        q = _f64(data, starts[0] + 8 * where[i], raw, value)
        if not abs(q) <= bounds[0]:  # NaN too
            return NOT_TAKEN
        Y[0, i] = q
        e = 0.0
        if with_effort:
            e = _f64(data, starts[2] + 8 * where[i], raw, value)
            if not abs(e) <= bounds[1]:
                return NOT_TAKEN
        U[0, i] = e
    sec = np.int64(_u32(data, 4))
    if sec > INT32_MAX:
        sec -= np.int64(1) << 32
    t = sec * _NS + _u32(data, 8)
    if t == 0 or t - now > max_future:
        return NOT_TAKEN
    if at[3] and velocity_at + 24 + 8 * (width + lengths[2]) > out.shape[0]:
        return NOT_TAKEN  # the filler's output would not fit: learned anew by Python
    out_sec = t // _NS
    if not -INT32_MAX - 1 <= out_sec <= INT32_MAX:  # the encoder refuses it: Python's
        return NOT_TAKEN
    # the kernel's step on the one-message stream (it refuses a time event itself)
    stamps[0] = t
    clean[0] = True
    has_y[0] = True
    clock[0], clock[1], clock[2] = last_stamp, est_stamp, timeout
    counts[:] = 0
    stop, _ = kk.kalman_run(0, stamps, clean, has_y, Y, U, clock, dts, n_slots, Ad, Bd,
                            Qd, G, P_ss, S_ss, design, model, group, R, P_reset, options,
                            limits, x, P,
                            flags, runs, work, rows, states, efforts, innovations,
                            counts, outliers, mode)
    if stop != 1:  # nothing committed: the Python path steps it, the same way
        return NOT_TAKEN
    nu = work[2]
    for i in range(N):  # InnovationStats.add
        v = nu[i]
        total[i] += v
        total_sq[i] += v * v
    nanosec = t - out_sec * _NS
    if at[3] == 0:  # the observer's estimate: JointStateEncoder's layout in ``out``
        s32 = out_sec & 0xFFFFFFFF
        for b in range(4):
            out[4 + b] = (s32 >> (8 * b)) & 0xFF
            out[8 + b] = (nanosec >> (8 * b)) & 0xFF
        for i in range(N):
            _put(out, at[0] + 8 * i, x[i, 0], raw, value)
            _put(out, at[1] + 8 * i, x[i, 1], raw, value)
            _put(out, at[2] + 8 * i, U[0, i], raw, value)
        shape[0] = out.shape[0]
    else:  # the filler's: the input up to its velocity, then velocity and effort
        for b in range(velocity_at):
            out[b] = data[b]
        p = velocity_at
        n = width
        for f in range(2):
            count = n if f == 0 else lengths[2]
            for b in range(4):
                out[p + b] = (count >> (8 * b)) & 0xFF
            p += 4
            if count:
                while (p - 4) % 8:
                    out[p] = 0
                    p += 1
            if f == 0:
                for i in range(N):
                    v = x[i, 1]
                    if keep_velocity and lengths[1] == n:
                        r = _f64(data, starts[1] + 8 * where[i], raw, value)
                        if abs(r) <= LARGEST:  # a finite reported one is kept
                            v = r
                    _put(out, p + 8 * where[i], v, raw, value)
                p += 8 * n
            else:
                for b in range(8 * count):
                    out[p + b] = data[starts[2] + b]
                p += 8 * count
        shape[0] = p
    if counts[kk.OUTLIER_SAMPLES] or counts[kk.OUTLIER_RUNS]:
        return OUTLIER
    return TAKEN


def _build() -> Any:  # noqa: ANN401 - a numba dispatcher
    """The compiled entry, its cache key holding the kernel's hash (a closure constant).

    Only the entry is a closure: a closure over a dispatcher would pickle differently in
    every process (a new cache entry each time). The step it calls is compiled into the
    entry's cache and has none of its own (:func:`_uncached`).
    """
    source_hash = _kernel_hash()

    @njit
    def step_book(data: bytes, now: int, last_stamp: int, est_stamp: int, timeout: int,
                  ints: Ints, book: Ints) -> int:
        """``step`` on the arrays at the addresses of ``book`` (see :func:`_book`)."""
        b = book
        if not source_hash:  # the kernel's hash: in the cache key, never empty
            return NOT_TAKEN
        return _step(  # type: ignore[no-any-return]
            data, now, last_stamp, est_stamp, timeout, _u8(b, 0), _i1(b, 2), ints[0],
            ints[1] != 0, _f1(b, 4), ints[2], ints[3] != 0, _i1(b, 6), _b1(b, 8), _b1(b, 10),
            _f2(b, 12), _f2(b, 15), _i1(b, 18), _i1(b, 20), ints[4], _f4(b, 22), _f3(b, 27),
            _f4(b, 31), _f3(b, 36), _f4(b, 40), _f2(b, 45), _i1(b, 48), _f3(b, 50),
            _i1(b, 54), _f1(b, 56),
            _f3(b, 58), _i1(b, 62), _f1(b, 64), _f2(b, 66), _f3(b, 69), _i1(b, 73),
            _i1(b, 75),
            (_f2(b, 77), _f3(b, 80), _f1(b, 84), _b1(b, 86), _b1(b, 88), _i1(b, 90),
             _i1(b, 92), _f1(b, 94), _f3(b, 96)),
            _i1(b, 100), _f3(b, 102), _f2(b, 106), _f2(b, 109), _i1(b, 112), _i1(b, 114),
            _f2(b, 116), _f1(b, 119), _f1(b, 121), _u8(b, 123), _i1(b, 125), _i1(b, 127),
            _u8(b, 129), _f1(b, 131))

    return step_book


@intrinsic  # type: ignore[misc]
def _pointer(_typingctx: Any, address: Any, like: Any) -> Any:  # noqa: ANN401 - numba's
    """The int64 ``address`` as a pointer to ``like``'s type."""
    pointer = types.CPointer(like)

    def codegen(context: Any, builder: Any, _signature: Any, args: Any) -> Any:  # noqa: ANN401
        return builder.inttoptr(args[0], context.get_value_type(pointer))

    return pointer(address, like), codegen


@njit(inline='always')
def _f1(b: Ints, i: int) -> Array:
    return carray(_pointer(b[i], 0.0), (b[i + 1],))  # type: ignore[no-any-return]


@njit(inline='always')
def _f2(b: Ints, i: int) -> Array:
    return carray(_pointer(b[i], 0.0), (b[i + 1], b[i + 2]))  # type: ignore[no-any-return]


@njit(inline='always')
def _f3(b: Ints, i: int) -> Array:
    return carray(_pointer(b[i], 0.0),  # type: ignore[no-any-return]
                  (b[i + 1], b[i + 2], b[i + 3]))


@njit(inline='always')
def _f4(b: Ints, i: int) -> Array:
    return carray(_pointer(b[i], 0.0),  # type: ignore[no-any-return]
                  (b[i + 1], b[i + 2], b[i + 3], b[i + 4]))


@njit(inline='always')
def _i1(b: Ints, i: int) -> Ints:
    return carray(_pointer(b[i], np.int64(0)), (b[i + 1],))  # type: ignore[no-any-return]


@njit(inline='always')
def _b1(b: Ints, i: int) -> Bools:
    return carray(_pointer(b[i], False), (b[i + 1],))  # type: ignore[no-any-return]


@njit(inline='always')
def _u8(b: Ints, i: int) -> NDArray[np.uint8]:
    return carray(_pointer(b[i], np.uint8(0)), (b[i + 1],))  # type: ignore[no-any-return]


#: the dtypes and dimensions of step_book's arrays, in the order of its book
_BOOK = ((np.uint8, 1), (np.int64, 1), (np.float64, 1), (np.int64, 1), (np.bool_, 1),
         (np.bool_, 1), (np.float64, 2), (np.float64, 2), (np.int64, 1), (np.int64, 1),
         (np.float64, 4), (np.float64, 3), (np.float64, 4), (np.float64, 3), (np.float64, 4),
         (np.float64, 2), (np.int64, 1), (np.float64, 3), (np.int64, 1),
         (np.float64, 1), (np.float64, 3), (np.int64, 1),
         (np.float64, 1), (np.float64, 2), (np.float64, 3), (np.int64, 1), (np.int64, 1),
         (np.float64, 2), (np.float64, 3), (np.float64, 1), (np.bool_, 1), (np.bool_, 1),
         (np.int64, 1), (np.int64, 1), (np.float64, 1), (np.float64, 3),
         (np.int64, 1), (np.float64, 3), (np.float64, 2), (np.float64, 2), (np.int64, 1),
         (np.int64, 1), (np.float64, 2), (np.float64, 1), (np.float64, 1), (np.uint8, 1),
         (np.int64, 1), (np.int64, 1), (np.uint8, 1), (np.float64, 1))


def _book(arrays: list[NDArray[Any]]) -> Ints | None:
    """[address, dims...] of each array, in :data:`_BOOK`'s order; None if one does not fit.

    A call with the book passes two arrays instead of fifty (numba checks the type of each
    argument of every call: 0.2-0.3 us an array). The arrays must stay alive and in place
    while the book is used: the caller keeps them and builds a new book when one changes.
    """
    book: list[int] = []
    for a, (dtype, ndim) in zip(arrays, _BOOK, strict=True):
        if a.dtype != dtype or a.ndim != ndim or not a.flags.c_contiguous:
            return None
        book += [a.ctypes.data, *a.shape]
    return np.array(book, dtype=np.int64)


def _booked(args: tuple[object, ...]) -> tuple[Ints, Ints] | None:
    """(ints, book) of the step's arguments after its five scalars, or None: not booked."""
    flat: list[object] = []
    for a in args:
        flat.extend(a if isinstance(a, tuple) else (a,))
    ints = [int(a) for a in flat if isinstance(a, (bool, int, np.integer))]
    arrays = [a for a in flat if isinstance(a, np.ndarray)]
    if len(ints) != 5 or len(ints) + len(arrays) != len(flat):
        return None
    book = _book(arrays)
    return None if book is None else (np.array(ints, dtype=np.int64), book)


_STEP_BOOK: Any = _build() if COMPILED else None


class FusedStep:
    """The compiled step of one pipeline (a Kalman filter fed from the JointState).

    ``encoder_template`` (the observer): ``(message bytes, (position, velocity, effort)
    offsets)`` of :meth:`~joint_observer.cdr.JointStateEncoder.template`, its output the
    estimate; None (the filler): the output is the input with the estimated velocity
    (:func:`~joint_observer.cdr.replace_velocity`'s bytes), ``keep_velocity`` keeping the
    finite reported ones.
    """

    def __init__(self, pipeline: ObserverPipeline,
                 encoder_template: tuple[bytes, tuple[int, int, int]] | None = None, *,
                 keep_velocity: bool = False) -> None:
        """A step with nothing learned yet: every message goes to the Python path first."""
        self.pipeline = pipeline
        self.keep_velocity = keep_velocity
        N = pipeline.config.n_joints
        if encoder_template is None:
            self._out = np.zeros(0, dtype=np.uint8)
            self._at = np.array([0, 0, 0, 1], dtype=np.int64)
        else:
            template, offsets = encoder_template
            self._out = np.frombuffer(bytearray(template), dtype=np.uint8)
            self._at = np.array([*offsets, 0], dtype=np.int64)
        self._shape = np.zeros(1, dtype=np.int64)
        self._value = np.zeros(1)
        self._raw = self._value.view(np.uint8)
        self._prefix = np.zeros(0, dtype=np.uint8)
        self._known = b''  # the prefix as bytes
        self._where = np.zeros(N, dtype=np.int64)
        self._width = 0
        self._outliers = np.zeros(N, dtype=np.int64)  # the kernel's; the pipeline counts
        self._key: tuple[object, ...] = ()
        self._args: tuple[object, ...] = ()
        self._booked: tuple[Ints, Ints] | None = None  # the call's ints and book
        self._load()

    def _load(self) -> None:
        """Load (or compile) the compiled step now, not in the first message's callback.

        numba loads a cached function on its first call (a second or more on a loaded
        machine, for this one with the kernel inlined): a call on no bytes, which it
        refuses at once, with arguments of the real calls' types, loads it ahead.
        """
        est = self.pipeline.estimator
        if _STEP_BOOK is not None and isinstance(est, Kalman):
            x, P = est._work[0], est._work[1]  # noqa: SLF001 - stand-ins of the state's types
            booked = _booked(self._tuple(est, x, P))
            if booked is not None:
                _STEP_BOOK(b'', 0, 0, 0, 0, *booked)

    def learn(self, data: bytes) -> None:
        """Take the frame_id and names of ``data``, a message the Python path just used."""
        if type(data) is not bytes or len(data) < 16 or data[:2] != b'\x00\x01':
            return
        if self._known and data[12:12 + len(self._known)] == self._known:
            return  # the names it knows (the sample went to Python for another reason)
        try:
            end, names, n_values = prefix_end(data)
        except CdrError:
            return
        index = self.pipeline.reader.index
        idx = index.lookup(index.names(names, n_values))
        if isinstance(idx, str):
            return
        self._known = data[12:end]
        self._prefix = np.frombuffer(data, dtype=np.uint8, count=end - 12, offset=12).copy()
        self._where = np.asarray(idx, dtype=np.int64)
        self._width = len(names) if names else len(self._where)
        if self._at[3]:
            self._out = np.zeros(len(data) + 8 * self._width + 24, dtype=np.uint8)
        self._key = ()

    def _arguments(self) -> tuple[object, ...]:
        """The call's arrays after the scalars, rebuilt whenever one of them changed."""
        p = self.pipeline
        est = p.estimator
        if not isinstance(est, Kalman) or p.input_source == 'effort_commands':
            return ()
        key = (est, p.reader, est.tables.version, est.x, est.P, p.innovations.total,
               self._prefix, self._out)
        if len(key) == len(self._key) and all(a is b for a, b in zip(key, self._key,
                                                                     strict=True)):
            return self._args
        self._args = self._tuple(est, est.x, est.P)
        self._key = key
        self._booked = _booked(self._args)
        return self._args

    def _tuple(self, est: Kalman, x: Array | None, P: Array | None) -> tuple[object, ...]:
        """The call's arrays after the scalars, on the filter's state ``x``, ``P``."""
        reader = self.pipeline.reader
        innovations = self.pipeline.innovations
        one = est._one  # noqa: SLF001 - the filter's one-message stream, reused here
        return (
            self._prefix, self._where, self._width, reader.use_effort,
            np.array([reader.max_position, reader.max_effort]), reader.max_future_ns,
            self.keep_velocity, one.stamps, one.clean, one.has_y, one.Y, one.U, one.clock,
            *est.kernel_arrays(x, P),
            one.rows, one.states, one.efforts, one.innovations, one.counts, self._outliers,
            est.mode, innovations.total, innovations.total_sq, self._out, self._at,
            self._shape, self._raw, self._value)

    def __call__(self, data: bytes, now: int) -> int:
        """Step on ``data`` (received at ``now``, ns): :data:`TAKEN`, :data:`OUTLIER` or not.

        A taken message is counted as :meth:`ObserverPipeline.process` counts it (its
        stamps, ``used``, the innovation statistics); an :data:`OUTLIER` leaves its counts
        to the caller (``pipeline._count_used(step.estimate())``).
        """
        p = self.pipeline
        est = p.estimator
        if p.last_stamp is None or est.x is None or not len(self._prefix):
            return NOT_TAKEN
        args = self._arguments()
        if not args:
            return NOT_TAKEN
        booked = self._booked
        if booked is None:  # arrays the book cannot describe: every message to Python
            return NOT_TAKEN
        code: int = _STEP_BOOK(data, now, p.last_stamp, est.stamp, p.timeout_ns, *booked)
        if code < 0:
            return code
        t = int(est._one.stamps[0])  # noqa: SLF001
        p.last_stamp, p.jump_stamp, p.last_arrival = t, None, now
        est.stamp = t
        p.innovations.count += 1
        if code == TAKEN:
            p.used += 1
        return code

    @property
    def output(self) -> bytes:
        """The output message of the last step taken (the estimate, or the filled input)."""
        return self._out[:self._shape[0]].tobytes()

    def estimate(self) -> Estimate:
        """The ``Estimate`` of the last step taken, as the Kalman filter's ``update`` gives it."""
        est = self.pipeline.estimator
        assert isinstance(est, Kalman)  # noqa: S101 - a step is taken for a Kalman only
        assert est.x is not None  # noqa: S101
        assert est.P is not None  # noqa: S101
        one = est._one  # noqa: SLF001
        nu, rejected, reinitialized = est._work[2:5]  # noqa: SLF001
        counts = one.counts
        return Estimate(int(one.stamps[0]), est.x.copy(), one.U[0].copy(), est.P.copy(),
                        nu.copy(), rejected.copy() if counts[kk.OUTLIER_SAMPLES] else None,
                        reinitialized.copy() if counts[kk.OUTLIER_RUNS] else None)


def fused_step(pipeline: ObserverPipeline,
               encoder_template: tuple[bytes, tuple[int, int, int]] | None = None, *,
               keep_velocity: bool = False) -> FusedStep | None:
    """A :class:`FusedStep` for ``pipeline``, or None where numba does not compile."""
    if _STEP_BOOK is None:
        return None
    return FusedStep(pipeline, encoder_template, keep_velocity=keep_velocity)


def warm_fused() -> None:
    """Load (or compile into the on-disk cache) the compiled step, on a one-joint filter."""
    from joint_observer.core.config import parse_observer

    if _STEP_BOOK is not None:
        fused_step(ObserverPipeline(parse_observer({'joints': ['warm']})))
