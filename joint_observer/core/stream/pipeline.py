"""From a JointState message to an estimate: the one code path of the live node and the replay.

:class:`ObserverPipeline` reads any object shaped like ``sensor_msgs/JointState``
(``header.stamp.sec``, ``header.stamp.nanosec``, ``name``, ``position``, ``velocity``,
``effort``: an rclpy message or a rosbags one alike), matches the configured joints by
name, refuses what it cannot use with a counted reason, handles gaps and jumps in time,
and steps the estimator (whose outlier gate may reject single joints' readings: counted as
``outlier``, see :mod:`joint_observer.core.estimators.gate`). The observer node and
``joint-observer replay`` both call
:meth:`ObserverPipeline.process`, so a replayed bag gives the floats the node published.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import NamedTuple, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from joint_observer.core.compiled import njit
from joint_observer.core.config import ObserverConfig, make_estimator
from joint_observer.core.errors import JointObserverError
from joint_observer.core.estimators import NS_PER_S, Estimate, Estimator
from joint_observer.core.estimators.kalman_kernel import (
    N_COUNTS,
    NEED_DESIGN,
    NEED_DT,
    OUTLIER_RUNS,
    OUTLIER_SAMPLES,
    ROWS,
    USED,
)
from joint_observer.core.state import POSITION, StateLayout

Array = NDArray[np.float64]
LARGEST = float(np.finfo(np.float64).max)

#: why a sample was not used
DROP_REASONS: tuple[str, ...] = (
    'empty', 'length_mismatch', 'velocity_length', 'effort_length', 'duplicate_name',
    'other_joints', 'missing_joint', 'non_finite', 'out_of_range', 'non_finite_effort',
    'effort_out_of_range',
    'zero_stamp', 'stamp_in_future', 'stamp_not_increasing', 'non_finite_estimate',
    'estimator_error', 'outlier',
)
#: why the estimate was reset (the sample that follows initializes it; ``outlier_run``: the
#: joints whose run of outliers was too long are re-initialized from that very sample)
RESET_REASONS: tuple[str, ...] = ('gap', 'time_jump_backward', 'request', 'non_finite_estimate',
                                  'estimator_error', 'outlier_run')
#: multiples of the nominal sample period whose discretization is computed at configure
PREPARED_PERIODS = 4
#: the field after the covariance entries in each joint's covariance row
INNOVATION_FIELD = 'innovation'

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


def covariance_fields(layout: StateLayout) -> tuple[str, ...]:
    """The fields of a joint's covariance row: P's upper triangle, then the innovation.

    ``P_qq, P_qv, P_vv, innovation`` for [q, qdot] (rad^2, rad^2/s, rad^2/s^2, rad).
    """
    return (*layout.covariance_fields(), INNOVATION_FIELD)


def covariance_rows(estimate: Estimate, layout: StateLayout, out: Array | None = None) -> Array:
    """The covariance rows (N, len(covariance_fields(layout))) of an estimate with a P.

    Row i holds joint i's P entries in the order of :meth:`StateLayout.covariance_entries`
    and its innovation (0 when the estimate has none); written into ``out`` if given.
    """
    P = estimate.covariance
    if P is None:
        msg = 'covariance_rows needs an estimate with a covariance (has_covariance)'
        raise ValueError(msg)
    entries = layout.covariance_entries()
    rows = np.empty((P.shape[0], len(entries) + 1)) if out is None else out
    for k, (i, j) in enumerate(entries):
        rows[:, k] = P[:, i, j]
    rows[:, len(entries)] = 0.0 if estimate.innovation is None else estimate.innovation
    return rows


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


def _values(field: ArrayLike) -> Array:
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
        position = _values(msg.position)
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
            effort = _values(msg.effort)[idx]
            if not peak(effort) <= self.max_effort:
                finite = np.isfinite(effort).all()
                return 'effort_out_of_range' if finite else 'non_finite_effort'
        t = stamp_ns(msg.header.stamp)
        if t == 0:
            return 'zero_stamp'
        if now is not None and t - now > self.max_future_ns:
            return 'stamp_in_future'
        return Sample(t, q, effort)


class InnovationStats:
    """Running count, mean and mean square of the innovation per joint since the last take."""

    count: int
    total: Array
    total_sq: Array

    def __init__(self, n: int) -> None:
        """Statistics for n joints."""
        self.n = n
        self.take()

    def add(self, innovation: Array) -> None:
        """Add one innovation vector (N,), rad."""
        self.count += 1
        accumulate(self.total, self.total_sq, innovation)

    def take(self) -> tuple[int, Array, Array]:
        """Return (count, mean, rms) since the last take, and start again."""
        out = (0, np.zeros(self.n), np.zeros(self.n))
        if getattr(self, 'count', 0):
            out = (self.count, self.total / self.count, np.sqrt(self.total_sq / self.count))
        self.count = 0
        self.total = np.zeros(self.n)
        self.total_sq = np.zeros(self.n)
        return out


class ObserverPipeline:
    """Message in, estimate out, with every unused sample counted by reason."""

    def __init__(self, config: ObserverConfig) -> None:
        """Build the reader and estimator of an observer config."""
        self.used = 0
        self.drops: Counter[str] = Counter()
        self.resets: Counter[str] = Counter()
        #: readings the outlier gate rejected, per joint (joints order)
        self.outliers = np.zeros(len(config.joints), dtype=np.int64)
        self.last_stamp: int | None = None
        #: when the last used sample came, on the receiver's clock (ns): ``now`` of process
        self.last_arrival: int | None = None
        self.jump_stamp: int | None = None  # a dropped stamp from before last_stamp - timeout
        self.last_event: str | None = None
        # x_hat of the very first sample (initial_estimate), taken once: not after a reset
        self._first_estimate = config.initial_estimate
        self.configure(config)

    def configure(self, config: ObserverConfig) -> None:
        """Take a new config, keeping the current estimate as the new estimator's start."""
        self.config = config
        self.timeout_ns = int(config.timeout * NS_PER_S)
        self.input_source = config.input_source
        self.reader = MessageReader(config.joints, max_position=config.max_position,
                                    max_effort=config.max_effort,
                                    max_future=config.max_future,
                                    use_effort=reads_effort(self.input_source),
                                    by_index=config.joints_by_index)
        old: Estimator | None = getattr(self, 'estimator', None)
        self.estimator = make_estimator(config)
        # the nominal period and its first multiples (dropped samples) discretized now: a
        # miss in the stream stalls the callback, the queue overflows, the next dt is new
        period = round(NS_PER_S / config.rate)
        self.estimator.prepare(k * period for k in range(1, PREPARED_PERIODS + 1))
        self.innovations = InnovationStats(config.n_joints)
        if old is not None and old.x is not None and old.stamp is not None:
            P = getattr(old, 'P', None) if old.has_covariance else None
            self.estimator.reset(x0=old.x, P0=P if self.estimator.has_covariance else None)
            # initialize from the reading the old one holds (the Luenberger predictor has not
            # used it yet), the state itself coming from x0
            held = old._last_position  # noqa: SLF001 - the same class family
            self.estimator.update(old.stamp, old.x[:, POSITION] if held is None else held)

    @property
    def joints(self) -> tuple[str, ...]:
        """The estimated joints, in the order of every output."""
        return self.config.joints

    @property
    def layout(self) -> StateLayout:
        """The states of every estimate."""
        return self.estimator.layout

    @property
    def has_covariance(self) -> bool:
        """Whether the estimates carry a covariance (the covariance output has rows)."""
        return self.estimator.has_covariance

    @property
    def covariance_fields(self) -> tuple[str, ...]:
        """The fields of each joint's covariance row (see :func:`covariance_rows`)."""
        return covariance_fields(self.layout)

    def reset(self, reason: str = 'request') -> None:
        """Forget the estimate; the next good sample initializes it."""
        self.estimator.reset()
        self.last_stamp = self.last_arrival = self.jump_stamp = None
        self.resets[reason] += 1
        self.last_event = f'reset ({reason})'

    def count_drop(self, reason: str) -> None:
        """Count a sample dropped before :meth:`process` (the node's: bytes that do not decode)."""
        self._drop(reason)

    def _drop(self, reason: str) -> None:
        self.drops[reason] += 1
        self.last_event = f'dropped ({reason})'

    def process(self, msg: JointStateLike, now: int | None = None, command: Array | None = None
                ) -> Estimate | None:
        """Return the estimate for one JointState-like message, or None if it was dropped.

        A sample the outlier gate rejected (drop reason ``outlier``) still returns its
        estimate: the rejected joints predicted only, the other joints fused.

        Args:
            msg: the measurement.
            now: the receiver's clock (ns), for the stamp-in-the-future check; None skips it.
            command: the latest effort command (N,) in joint order, when input_source is
                'effort_commands'.

        """
        sample = self.reader.read(msg, now)
        if isinstance(sample, str):
            self._drop(sample)
            return None
        if self.last_stamp is not None:
            dt = sample.stamp - self.last_stamp
            if dt > self.timeout_ns:
                self.reset('gap')
            elif dt < -self.timeout_ns and self._confirms_jump(sample.stamp):
                self.reset('time_jump_backward')
            elif dt <= 0:  # a lone stamp from the past, far or not, is dropped
                self.jump_stamp = sample.stamp if dt < -self.timeout_ns else None
                self._drop('stamp_not_increasing')
                return None
        effort = sample.effort
        if self.input_source == 'effort_commands':
            usable = _usable(command, self.config.n_joints, self.reader.max_effort)
            effort = command if usable else None
        self._take_first_estimate()
        try:
            estimate = self.estimator.update(sample.stamp, sample.position, effort)
        except JointObserverError as error:  # no gain at this dt, an observer's error growing
            self._drop('estimator_error')
            self.reset('estimator_error')
            self.last_event = f'reset (estimator_error: {error})'
            return None
        if not (all_finite(estimate.state) and _finite_or_none(estimate.covariance)):
            self._drop('non_finite_estimate')
            self.reset('non_finite_estimate')
            return None
        self.last_stamp, self.jump_stamp = sample.stamp, None
        self.last_arrival = sample.stamp if now is None else now
        self._count_used(estimate)
        if estimate.innovation is not None:
            self.innovations.add(estimate.innovation)
        return estimate

    def _count_used(self, estimate: Estimate) -> None:
        """Count a sample the estimator took: used, or an outlier the gate rejected.

        A sample with a rejected reading counts as dropped (``outlier``), yet its estimate
        is returned: the prediction for the rejected joints, the others fused. A joint
        re-initialized after a run of outliers counts a reset ``outlier_run``; its sample is
        used.
        """
        if estimate.reinitialized is not None:
            self.resets['outlier_run'] += 1
            names = self._names(estimate.reinitialized)
            self.last_event = f'reset (outlier_run: {names} re-initialized from the reading)'
        if estimate.rejected is None:
            self.used += 1
            return
        self.outliers += estimate.rejected
        self.drops['outlier'] += 1
        self.last_event = f'dropped (outlier: {self._names(estimate.rejected)} predicted only)'

    def _names(self, mask: NDArray[np.bool_]) -> str:
        return ', '.join(j for j, m in zip(self.config.joints, mask, strict=True) if m)

    def _take_first_estimate(self) -> None:
        """Start the estimator at ``initial_estimate`` (once, before the very first sample)."""
        if self._first_estimate is None:
            return
        if not self.estimator.initialized:
            self.estimator.reset(x0=self._first_estimate)
        self._first_estimate = None

    def _confirms_jump(self, stamp: int) -> bool:
        """Whether ``stamp`` continues from the dropped far-past one: time did jump back.

        One stale message (a late delivery, a replayed one) must not reset the estimate, so
        a jump back in time is taken only when the next sample continues from it.
        """
        return self.jump_stamp is not None and 0 < stamp - self.jump_stamp <= self.timeout_ns

    def process_arrays(self, stream: MessageArrays,
                       progress: Callable[[int, int], None] | None = None) -> StreamEstimates:
        """:meth:`process` over every message of ``stream``, with its log time as ``now``.

        The very estimates and counts of calling :meth:`process` message by message (the
        observer node's path): messages the reader takes as they are, at a dt the filter
        knows, are stepped by the Kalman filter's compiled kernel
        (:meth:`~joint_observer.core.estimators.kalman.Kalman.run_kernel`), every other one
        by :meth:`process` itself; the kernel's step is the one ``process`` calls. Without
        the kernel (another estimator, inputs from effort_commands) every message goes
        through :meth:`process`. The innovation statistics of the diagnostics are not kept.
        """
        T, N = len(stream), self.config.n_joints
        kernel = getattr(self.estimator, 'run_kernel', None)
        if self.input_source == 'effort_commands':
            kernel = None
        clean, Y, U = self._plain(stream) if kernel is not None else (
            np.zeros(T, dtype=np.bool_), np.zeros((T, N)), np.zeros((T, N)))
        n = self.estimator.n_states
        rows, states = np.empty(T, dtype=np.int64), np.empty((T, N, n))
        innovations = np.empty((0, N))  # not kept (the diagnostics' statistics only)
        efforts = np.empty((T, N))
        counts, outliers = np.zeros(N_COUNTS, dtype=np.int64), np.zeros(N, dtype=np.int64)
        k = done = 0
        while k < T:
            ready = self.last_stamp is not None and self.estimator.x is not None
            if kernel is not None and ready:
                assert self.estimator.stamp is not None  # noqa: S101 - set with x
                clock = np.array([self.last_stamp, self.estimator.stamp, self.timeout_ns],
                                 dtype=np.int64)
                start = counts[ROWS]
                stop, why = kernel(k, stream.stamp, clean, clean, Y, U, clock, rows, states,
                                   efforts, innovations, counts, outliers)
                if counts[ROWS] > start:
                    self.last_stamp, self.jump_stamp = int(clock[0]), None
                    self.last_arrival = int(stream.log_time[rows[counts[ROWS] - 1]])
                    self.estimator.stamp = int(clock[1])
                k = stop
                if why in (NEED_DT, NEED_DESIGN) or k >= T:
                    continue
            estimate = self.process(stream.message(k), now=int(stream.log_time[k]))
            if estimate is not None:
                j = counts[ROWS]
                rows[j], states[j], efforts[j] = k, estimate.state, estimate.effort
                counts[ROWS] = j + 1
            k += 1
            if progress is not None and k - done >= 100_000:
                progress(k, T)
                done = k
        self.used += int(counts[USED])
        if counts[OUTLIER_SAMPLES]:
            self.drops['outlier'] += int(counts[OUTLIER_SAMPLES])
        if counts[OUTLIER_RUNS]:
            self.resets['outlier_run'] += int(counts[OUTLIER_RUNS])
        self.outliers += outliers
        m = int(counts[ROWS])
        return StreamEstimates(rows[:m], states[:m], efforts[:m])

    def _plain(self, stream: MessageArrays) -> tuple[NDArray[np.bool_], Array, Array]:
        """Which messages the reader takes as they are, and their positions and efforts.

        A message is plain when :meth:`MessageReader.read` returns its sample with no
        question asked: names that give every joint, lengths that fit, positions and
        efforts within their bounds, a stamp neither zero nor ahead of the log time by
        more than max_future. Y and U (T, N) hold its reading and the effort the filter
        takes (0 without one); anything else is left to :meth:`process`.
        """
        T, N = len(stream), self.config.n_joints
        reader = self.reader
        # per name set: where each joint sits (-1 everywhere for a set the reader refuses)
        # and the number of values its messages must carry
        where = np.full((max(len(stream.name_sets), 1), N), -1, dtype=np.int64)
        width = np.zeros(len(where), dtype=np.int64)
        for s, names in enumerate(stream.name_sets):
            width[s] = len(names) if names or not reader.index.by_index else N
            idx = reader.index.lookup(reader.index.names(names, int(width[s])))
            if not isinstance(idx, str):
                where[s] = idx
        clean = np.zeros(T, dtype=np.bool_)
        # every name set in the joints' order and no wider: the readings are the positions
        # as they are, not a copy (at a million messages a copy costs more than the filter)
        in_order = stream.position.shape[1] == N and bool(np.all(
            (where == np.arange(N)) | (where[:, :1] < 0)))
        Y = np.ascontiguousarray(stream.position) if in_order else np.zeros((T, N))
        U = np.zeros((T, N))
        limits = np.array([reader.max_position, reader.max_effort])
        plain_messages(stream.name_index, stream.position, stream.effort,
                       stream.position_length, stream.velocity_length, stream.effort_length,
                       stream.stamp, stream.log_time, where, width, limits,
                       reader.max_future_ns, reader.use_effort, not in_order, clean, Y, U)
        return clean, Y, U

    def age(self, now: int) -> float:
        """Seconds from the last used sample's arrival to ``now`` (ns); inf before any.

        Both on the receiver's clock (``now`` of :meth:`process`; the stamp where it had
        none), so a stream stamped in another clock (sim time from a bag, a robot's own
        clock) is timed as it comes, not by how far its stamps are from the receiver's.
        """
        return math.inf if self.last_arrival is None else (now - self.last_arrival) / NS_PER_S

    def lag(self) -> float:
        """Seconds from the last used sample's stamp to its arrival; nan before any.

        The latency where the stamps and the receiver share a clock, else the offset of
        the two clocks (1.8e9 s for sim-time stamps received on the system clock).
        """
        if self.last_arrival is None or self.last_stamp is None:
            return math.nan
        return (self.last_arrival - self.last_stamp) / NS_PER_S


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
    fields = [[_values(getattr(m, f)) for m in messages]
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


def _finite_or_none(a: Array | None) -> bool:
    return a is None or all_finite(a)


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


@njit
def accumulate(total: Array, total_sq: Array, values: Array) -> None:
    """``total += values; total_sq += values * values`` in one compiled pass, (N,) each."""
    for i in range(values.shape[0]):
        v = values[i]
        total[i] += v
        total_sq[i] += v * v


@njit
def all_finite(values: Array) -> bool:
    """Whether every value of ``values`` (any shape) is finite: ``np.isfinite(a).all()``."""
    for v in values.flat:  # noqa: SIM110 - a compiled loop, no generator
        if not abs(v) <= LARGEST:  # inf and NaN
            return False
    return True


def _usable(command: Array | None, n: int, limit: float) -> bool:
    """A command of n finite efforts within +-limit (N m); anything else predicts with zero."""
    return command is not None and command.shape == (n,) and bool(np.abs(command).max() <= limit)
