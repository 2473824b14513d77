"""Offline replay: a bag's JointState stream through the observer's own pipeline.

The messages are taken in the order the recorder received them (log time), which is the
order the live observer node saw them; each is passed to
:meth:`joint_observer.core.pipeline.ObserverPipeline.process` with its log time as the
receiver's clock, exactly as the node passes its own clock. So replaying a bag recorded
from the live graph gives the very floats the node published, and a bag from a real robot
gives the estimates the node would have published there. (Sorting by header stamp instead
would hide the out-of-order and duplicated stamps the node has to drop.)
"""

from __future__ import annotations

import dataclasses
import gc
import sys
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from joint_observer.bags import (
    BagMessage,
    ReadReport,
    find_topic,
    listed_topics,
    read_messages_tolerant,
    refuse_existing,
)
from joint_observer.bags.bulk import (
    BulkBagWriter,
    JointStateArrays,
    RawMessages,
    encode_joint_states,
    encode_joint_trajectory_points,
    read_joint_state_arrays,
)
from joint_observer.core.config import ObserverConfig
from joint_observer.core.errors import BagError
from joint_observer.core.estimators import Estimate
from joint_observer.core.pipeline import MessageArrays, ObserverPipeline
from joint_observer.core.state import ACCELERATION, POSITION, VELOCITY

JOINT_STATE = 'sensor_msgs/msg/JointState'
JOINT_TRAJECTORY = 'trajectory_msgs/msg/JointTrajectory'
COMMANDS = 'std_msgs/msg/Float64MultiArray'
Array = NDArray[np.float64]


@dataclass(frozen=True)
class ReplayResult:
    """Estimates of a replay, one row per estimate, joints in the config's order."""

    topic: str
    joints: tuple[str, ...]
    log_times: NDArray[np.int64]  # receive time of the measurement (ns)
    stamps: NDArray[np.int64]  # measurement stamp (ns)
    position: Array  # (T, N) rad
    velocity: Array  # (T, N) rad/s
    effort: Array  # (T, N) N m, the input used for the prediction
    read: int  # JointState messages read
    drops: Counter[str]
    resets: Counter[str]
    report: ReadReport
    acceleration: Array | None = None  # (T, N) rad/s^2; None for a model without it


def _check_joints(name_sets: Iterable[Sequence[str]], joints: tuple[str, ...], topic: str) -> None:
    """Refuse a bag none of whose messages carries every joint of the config."""
    seen: set[str] = set()
    for names in name_sets:
        if set(joints) <= set(names):
            return
        seen |= set(names)
    missing = sorted(set(joints) - seen)
    msg = (f'{topic}: the bag has no sample with the joints {", ".join(missing)} of the config '
           f'(bag joints: {", ".join(sorted(seen)) or "none"})')
    raise BagError(msg)


@contextmanager
def _cyclic_gc_paused() -> Iterator[None]:
    """Pause the cyclic garbage collector for the block, restoring it after.

    A replay keeps every message and every estimate alive until it returns: hundreds of
    thousands of small objects, which each collection walks again to find nothing (a
    third of the replay's time). Reference counting still frees whatever is not kept,
    and what a collection would have found is found by the next one after the block.
    """
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


def replay(bag: str | Path, config: ObserverConfig, *, topic: str | None = None,
           command_topic: str = 'effort_commands',
           progress: Callable[[int, int], None] | None = None,
           read: tuple[JointStateArrays, ReadReport] | None = None) -> ReplayResult:
    """Run the observer pipeline over a bag's JointState topic; see the module docstring.

    The topic is read in bulk (:func:`~joint_observer.bags.bulk.read_joint_state_arrays`)
    and estimated by :meth:`ObserverPipeline.process_arrays`: the floats of the node's
    message-by-message path. A message whose CDR does not decode is counted as the node
    counts it (``cdr_truncated``, ...). ``read``: the topic's arrays and report as already
    read (by :func:`~joint_observer.offline.streams.read_joint_states`), not read again;
    not with ``input_source: effort_commands``, which replays message by message with the
    commands between them.
    """
    with _cyclic_gc_paused():
        return _replay(bag, config, topic=topic, command_topic=command_topic,
                       progress=progress, read=read)


def _replay(bag: str | Path, config: ObserverConfig, *, topic: str | None,
            command_topic: str, progress: Callable[[int, int], None] | None,
            read: tuple[JointStateArrays, ReadReport] | None) -> ReplayResult:
    topic = find_topic(bag, JOINT_STATE, preferred=topic)
    pipeline = ObserverPipeline(config)
    if config.input_source == 'effort_commands':
        wanted = [topic, find_topic(bag, COMMANDS, preferred=command_topic)]
        messages, report = read_messages_tolerant(bag, wanted)
        inputs = [m for m in messages if m.topic == topic]
        if not inputs:
            msg = f'{bag}: topic {topic} has no complete message ({report})'
            raise BagError(msg)
        if not config.joints_by_index:
            _check_joints({tuple(m.msg.name) for m in inputs[:1000]}, config.joints, topic)
        return _replay_with_commands(pipeline, messages, topic, len(inputs), report, progress)
    arrays, report = read if read is not None else read_joint_state_arrays(bag, topic)
    decoded = arrays.error == 0
    if not decoded.any():
        msg = f'{bag}: topic {topic} has no complete message ({report})'
        raise BagError(msg)
    if not config.joints_by_index:
        _check_joints(arrays.name_sets, config.joints, topic)
    for reason, count in arrays.reasons().items():  # as the node counts bytes it cannot read
        pipeline.drops[reason] += count
    stream: MessageArrays = arrays if decoded.all() else _rows(arrays, decoded)
    out = pipeline.process_arrays(stream, progress)
    return _result(pipeline, topic, stream.log_time[out.rows], stream.stamp[out.rows],
                   out.state, out.effort, len(arrays), report)


def _rows(arrays: MessageArrays, keep: NDArray[np.bool_]) -> MessageArrays:
    """The messages of ``arrays`` where ``keep``."""
    return MessageArrays(**{f.name: getattr(arrays, f.name) if f.name == 'name_sets'
                            else getattr(arrays, f.name)[keep]
                            for f in dataclasses.fields(MessageArrays)})


def _result(pipeline: ObserverPipeline, topic: str, log_times: NDArray[np.int64],
            stamps: NDArray[np.int64], states: Array, efforts: Array, read: int,
            report: ReadReport) -> ReplayResult:
    """The ReplayResult of a pipeline's estimates (T, N, n) and the efforts they used."""
    config = pipeline.config
    N, n = config.n_joints, pipeline.estimator.n_states
    states = states.reshape(-1, N, n)
    return ReplayResult(
        topic=topic, joints=config.joints, log_times=np.asarray(log_times, dtype=np.int64),
        stamps=np.asarray(stamps, dtype=np.int64),
        # views of the states, not copies: at a million estimates a copy costs more than the
        # estimates (the writers copy what they need)
        position=states[:, :, POSITION], velocity=states[:, :, VELOCITY],
        effort=np.asarray(efforts).reshape(-1, N), read=read, drops=pipeline.drops,
        resets=pipeline.resets, report=report,
        acceleration=states[:, :, ACCELERATION] if n > ACCELERATION else None)


def _replay_with_commands(pipeline: ObserverPipeline, messages: list[BagMessage], topic: str,
                          read: int, report: ReadReport,
                          progress: Callable[[int, int], None] | None) -> ReplayResult:
    """Message by message, each JointState with the latest effort command before it."""
    log_times: list[int] = []
    estimates: list[Estimate] = []
    command = None
    for i, m in enumerate(messages):
        if m.topic != topic:
            command = np.asarray(m.msg.data, dtype=np.float64)
            continue
        estimate = pipeline.process(m.msg, now=m.log_time, command=command)
        if estimate is not None:
            log_times.append(m.log_time)
            estimates.append(estimate)
        if progress is not None and i % 20000 == 0:
            progress(i, len(messages))
    N, n = pipeline.config.n_joints, pipeline.estimator.n_states
    return _result(pipeline, topic, np.array(log_times, dtype=np.int64),
                   np.fromiter((e.stamp for e in estimates), dtype=np.int64,
                               count=len(estimates)),
                   np.array([e.state for e in estimates]).reshape(-1, N, n),
                   np.array([e.effort for e in estimates]).reshape(-1, N), read, report)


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


def print_progress(done: int, total: int, *, label: str = 'replay', unit: str = 'messages'
                   ) -> None:
    """A progress line on stderr, redrawn in place on a terminal."""
    if sys.stderr.isatty():
        sys.stderr.write(f'\r{label} {done}/{total} {unit} ({100 * done / max(total, 1):.0f}%)')
        sys.stderr.flush()


def end_progress() -> None:
    """End the line :func:`print_progress` redraws, on a terminal."""
    if sys.stderr.isatty():
        sys.stderr.write('\n')


@dataclass(frozen=True)
class RecordedComparison:
    """A replay's estimates against the estimates a live observer recorded in the same bag.

    Compared by stamp, joints by name. ``identical``: equal bit for bit in position,
    velocity and effort. The maxima are over the stamps both have.
    """

    topic: str  # the recorded estimates' topic
    replayed: int
    recorded: int
    common: int
    identical: int
    first_different: int  # common stamps, in order, identical before the first that is not
    max_position: float  # rad
    max_velocity: float  # rad/s
    last_velocity: float  # rad/s, at the last common stamp
    head_start: float  # s of stamps the recorded estimates begin before the replayed ones

    @property
    def bit_for_bit(self) -> bool:
        """Every estimate of each side has its twin on the other, equal bit for bit."""
        return self.replayed == self.recorded == self.common == self.identical


def recorded_estimates_topic(result: ReplayResult) -> str:
    """The topic of the live estimates of ``result.topic``: ``<topic>_estimated``."""
    return f'{result.topic}_estimated'


def compare_recorded(bag: str | Path, result: ReplayResult) -> RecordedComparison | None:
    """Compare ``result`` with the bag's recorded estimates; None if it has none to compare.

    Paired by stamp, the k-th estimate of a stamp with the k-th (a stream that jumped back
    in time repeats stamps). None too when a recorded estimate does not carry exactly the
    replayed joints, each with a position, velocity and effort (another observer
    configuration, or not an observer's estimate: nothing to compare joint for joint).
    "Identical" is bit for bit: the same float64 bytes. The recorded estimates are read
    in bulk; one whose CDR does not decode is not counted.
    """
    topic = recorded_estimates_topic(result)
    if topic not in listed_topics(bag):
        return None
    arrays, _ = read_joint_state_arrays(bag, topic)
    recorded = _recorded_in_order(arrays, result.joints)
    if recorded is None:
        return None
    rec_stamp, q, v, e = recorded
    stamps = result.stamps
    # the k-th replayed estimate of a stamp against the k-th recorded one of that stamp
    by_stamp = np.argsort(rec_stamp, kind='stable')
    sorted_stamps = rec_stamp[by_stamp]
    first = np.searchsorted(sorted_stamps, stamps, side='left')
    twins = np.searchsorted(sorted_stamps, stamps, side='right') - first
    rank = _occurrence(stamps)
    paired = np.flatnonzero(rank < twins)
    twin = by_stamp[first[paired] + rank[paired]]
    same = np.ones(len(paired), dtype=bool)
    for mine, theirs in ((result.position, q), (result.velocity, v), (result.effort, e)):
        same &= np.all(mine[paired].view(np.int64) == theirs[twin].view(np.int64), axis=1)
    dq = np.max(np.abs(q[twin] - result.position[paired]), axis=1, initial=0.0)
    dv = np.max(np.abs(v[twin] - result.velocity[paired]), axis=1, initial=0.0)
    head = ((int(stamps.min()) - int(rec_stamp.min())) / 1e9
            if len(stamps) and len(rec_stamp) else 0.0)
    different = np.flatnonzero(~same)
    return RecordedComparison(
        topic=topic, replayed=len(stamps), recorded=len(rec_stamp), common=len(paired),
        identical=int(same.sum()),
        first_different=int(different[0]) if len(different) else len(paired),
        max_position=_largest(dq), max_velocity=_largest(dv),
        last_velocity=float(dv[-1]) if len(dv) else 0.0, head_start=max(0.0, head))


def _recorded_in_order(arrays: JointStateArrays, joints: tuple[str, ...]
                       ) -> tuple[NDArray[np.int64], Array, Array, Array] | None:
    """The recorded estimates' stamps and position, velocity, effort in ``joints``' order.

    None if a decoded message does not name exactly ``joints`` (once each) with a
    position, velocity and effort per name.
    """
    ok = np.flatnonzero(arrays.error == 0)
    order = np.empty((len(ok), len(joints)), dtype=np.intp)
    for s, names in enumerate(arrays.name_sets):
        members = np.flatnonzero(arrays.name_index[ok] == s)
        if not len(members):
            continue
        if sorted(names) != sorted(joints) or len(set(names)) != len(names):
            return None
        order[members] = [names.index(j) for j in joints]
    n = len(joints)
    if any(np.any(getattr(arrays, f'{f}_length')[ok] != n)
           for f in ('position', 'velocity', 'effort')):
        return None
    rows = ok[:, None]
    return (arrays.stamp[ok], arrays.position[rows, order], arrays.velocity[rows, order],
            arrays.effort[rows, order])


def _occurrence(stamps: NDArray[np.int64]) -> NDArray[np.intp]:
    """For each stamp, how many equal stamps come before it."""
    order = np.argsort(stamps, kind='stable')
    ordered = stamps[order]
    starts = np.flatnonzero(np.concatenate(([True], ordered[1:] != ordered[:-1])))
    counts = np.diff(np.concatenate((starts, [len(stamps)])))
    rank = np.empty(len(stamps), dtype=np.intp)
    rank[order] = np.arange(len(stamps)) - np.repeat(starts, counts)
    return rank


def _largest(per_row: Array) -> float:
    """The largest of the rows' differences, 0 for none; a row with a NaN is passed over."""
    return float(np.max(per_row[~np.isnan(per_row)], initial=0.0))


def format_comparison(c: RecordedComparison) -> str:
    """How the replay agrees with the recorded estimates; when not exactly, by how much and why."""
    line = (f'against the recorded {c.topic}: {c.common} of {c.replayed} replayed stamps '
            f'recorded ({c.recorded} recorded), {c.identical} identical bit for bit')
    if c.bit_for_bit:
        return line + ': the replay reproduces the live observer exactly'
    lines = [line, (f'  max |difference| position {c.max_position:.2e} rad, velocity '
                    f'{c.max_velocity:.2e} rad/s; at the last common stamp '
                    f'{c.last_velocity:.2e} rad/s')]
    if c.head_start > 0:
        lines.append(f'  the recorded estimates begin {c.head_start:.3f} s of stamps before the '
                     "replayed ones: the live observer ran before the bag's first sample")
    if c.replayed > c.common:
        lines.append(f'  {c.replayed - c.common} replayed estimates were not recorded (the '
                     'recording of the estimates began later, or lost them)')
    if c.recorded > c.common and not c.head_start:
        lines.append(f'  {c.recorded - c.common} recorded estimates have no replayed twin '
                     '(samples the live observer used and this replay did not: lost from the '
                     'bag, or dropped here)')
    if c.first_different == 0 and c.common and not c.head_start:
        lines.append('  the first estimate differs already: the live observer had samples '
                     'before the bag has any, or other parameters than these (--config)')
    return '\n'.join(lines)


def truth_figures(bag: str | Path, result: ReplayResult, config: ObserverConfig, *,
                  transient: float = 1.0) -> str:
    """The evaluation of the replayed estimates against the bag's ground truth, as text.

    Empty if the bag has no ``joint_states_true``: a real robot's bag has none.
    """
    from dataclasses import replace

    from joint_observer.offline.figures import (
        EvaluationError,
        Series,
        evaluate,
        format_evaluation,
        has_truth,
        load_run,
    )

    if not has_truth(bag, result.topic):  # the bag is not read just to find none
        return ''
    data = load_run(bag, result.joints, topic=result.topic, by_index=config.joints_by_index)
    if len(data.true) < 2:
        return ''
    estimated = Series(result.stamps, result.position, result.velocity, result.effort)
    try:
        ev = evaluate(replace(data, estimated=estimated),
                      sigma=np.sqrt(config.measurement_variance),
                      Ts=1.0 / config.rate, transient=transient)
    except EvaluationError as exc:
        return f'no figures against ground truth: {exc}'
    return format_evaluation(ev)
