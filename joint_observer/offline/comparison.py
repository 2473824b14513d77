"""A replay held against what the bag recorded: the node's own estimates, and the truth.

:func:`compare_recorded` compares the replayed estimates with those the live observer
published into the same bag (bit for bit where the bag came from this code);
:func:`truth_figures` the velocity error against the simulator's truth topic.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from joint_observer.bags import (
    read_messages_tolerant,
    readable_topics,
)
from joint_observer.core.config import ObserverConfig
from joint_observer.core.stream.messages import stamp_ns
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
    "Identical" is bit for bit: the same float64 bytes.
    """
    topic = recorded_estimates_topic(result)
    if topic not in readable_topics(bag):
        return None
    messages, _ = read_messages_tolerant(bag, [topic])
    recorded: dict[int, list[tuple[Array, Array, Array]]] = {}
    for m in messages:
        msg: Any = m.msg  # a rosbags JointState
        names = list(msg.name)
        if sorted(names) != sorted(result.joints) or len(set(names)) != len(names) or any(
                len(getattr(msg, f)) != len(names) for f in ('position', 'velocity', 'effort')):
            return None
        order = [names.index(j) for j in result.joints]
        recorded.setdefault(stamp_ns(msg.header.stamp), []).append((
            np.asarray(msg.position, dtype=np.float64)[order],
            np.asarray(msg.velocity, dtype=np.float64)[order],
            np.asarray(msg.effort, dtype=np.float64)[order]))
    stamps = result.stamps.tolist()
    taken: Counter[int] = Counter()
    same, dq, dv, common = [], [0.0], [0.0], 0
    for k, stamp in enumerate(stamps):
        twins = recorded.get(stamp, [])
        if taken[stamp] >= len(twins):  # no recorded twin left
            continue
        q, v, e = twins[taken[stamp]]
        taken[stamp] += 1
        common += 1
        same.append(q.tobytes() == result.position[k].tobytes()
                    and v.tobytes() == result.velocity[k].tobytes()
                    and e.tobytes() == result.effort[k].tobytes())
        dq.append(float(np.max(np.abs(q - result.position[k]), initial=0.0)))
        dv.append(float(np.max(np.abs(v - result.velocity[k]), initial=0.0)))
    head = (min(stamps) - min(recorded)) / 1e9 if stamps and recorded else 0.0
    return RecordedComparison(
        topic=topic, replayed=len(stamps), recorded=len(messages), common=common,
        identical=sum(same), first_different=next((i for i, ok in enumerate(same) if not ok),
                                                  len(same)),
        max_position=max(dq), max_velocity=max(dv), last_velocity=dv[-1],
        head_start=max(0.0, head))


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
