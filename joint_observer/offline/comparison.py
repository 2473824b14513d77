"""A replay held against what the bag recorded: the node's own estimates, and the truth.

:func:`compare_recorded` compares the replayed estimates with those the live observer
published into the same bag (bit for bit where the bag came from this code);
:func:`truth_figures` the velocity error against the simulator's truth topic.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from joint_observer.bags import listed_topics
from joint_observer.bags.bulk import JointStateArrays, read_joint_state_arrays
from joint_observer.core.config import ObserverConfig
from joint_observer.offline.replay import ReplayResult

Array = NDArray[np.float64]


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
                      sigma=np.sqrt(config.noise.R),
                      Ts=1.0 / config.rate, transient=transient)
    except EvaluationError as exc:
        return f'no figures against ground truth: {exc}'
    return format_evaluation(ev)
