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
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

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
from joint_observer.core.stream.arrays import (
    MessageArrays,
    StreamEstimates,
    plain_messages,
)
from joint_observer.core.stream.messages import (
    LARGEST,
    JointStateLike,
    MessageReader,
    reads_effort,
)

Array = NDArray[np.float64]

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

    def __init__(self, config: ObserverConfig, *, prepared_periods: int = PREPARED_PERIODS
                 ) -> None:
        """Build the reader and estimator of an observer config.

        ``prepared_periods``: the multiples of the nominal period discretized (and their
        DAREs solved) at configure. A node's callback must not stall on a dt it has not
        seen; a replay of a bag (1: the nominal period only) builds any other dt where its
        stream first has it, the same floats (a steady-state filter: a DARE
        each, 0.5 ms, that a bag without drops never needs).
        """
        self.prepared_periods = prepared_periods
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
        self.estimator.prepare(k * period for k in range(1, self.prepared_periods + 1))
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
        clean, Y, U = self._clean_readings(stream) if kernel is not None else (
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

    def _clean_readings(self, stream: MessageArrays) -> tuple[NDArray[np.bool_], Array, Array]:
        """Which messages the reader takes as they are, and their positions and efforts.

        A message is clean when :meth:`MessageReader.read` returns its sample with no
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


def _finite_or_none(a: Array | None) -> bool:
    return a is None or all_finite(a)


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
