"""Offline replay: a bag's JointState stream through the observer's own pipeline.

The messages are taken in the order the recorder received them (log time), which is the
order the live observer node saw them; each is passed to
:meth:`joint_observer.core.stream.pipeline.ObserverPipeline.process` with its log time as the
receiver's clock, exactly as the node passes its own clock. So replaying a bag recorded
from the live graph gives the very floats the node published, and a bag from a real robot
gives the estimates the node would have published there. (Sorting by header stamp instead
would hide the out-of-order and duplicated stamps the node has to drop.)
"""

from __future__ import annotations

import dataclasses
import gc
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from joint_observer.bags import (
    BagMessage,
    ReadReport,
    find_topic,
    read_messages_tolerant,
)
from joint_observer.bags.bulk import (
    JointStateArrays,
    read_joint_state_arrays,
)
from joint_observer.core.config import ObserverConfig
from joint_observer.core.errors import BagError
from joint_observer.core.estimators import Estimate
from joint_observer.core.state import ACCELERATION, POSITION, VELOCITY
from joint_observer.core.stream.arrays import MessageArrays
from joint_observer.core.stream.pipeline import ObserverPipeline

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
    pipeline = ObserverPipeline(config, prepared_periods=1)  # no callback to stall offline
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


