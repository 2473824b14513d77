"""Velocity for every joint of any robot's JointState stream: the velocity filler's core.

:class:`VelocityFiller` takes JointState-like messages (:class:`~.pipeline.JointStateLike`)
and returns the velocity of each (rad/s), one entry per ``name`` in the message's order,
or None for a message it drops (the reason in ``last_event``, counted in ``drops``).

The joints are learned from the messages: each distinct *set* of names gets an
:class:`~.pipeline.ObserverPipeline` of its own (its joints in the order of the first message
with that set; a white-acceleration Kalman filter, ``x = [q, qdot]``, ``q'' = w``), which
matches every later message of the set by name, whatever its order. Why a pipeline per set
and not an estimator per joint: one vectorized Kalman step per message, as the observer
node takes, instead of one Python-level step per joint (14 of them per message at 1 kHz);
and publishers that share a topic with disjoint joints (an arm and a gripper on
``/joint_states``) each get their stamps checked on their own. The price: when the set
changes (a joint appears), the joints of the new set start from their reading again
(velocity 0 rad/s with ``initial_velocity_std``) and converge within a few samples. At most
:data:`MAX_NAME_SETS` sets are kept; the least recently used one is forgotten, its counts
kept in the totals.

Messages without names are estimated by index (entry i is joint i), a pipeline per length.
A message is dropped, never given a non-finite velocity, when its names repeat
(``duplicate_name``), it has no positions (``empty``), or its pipeline drops it (NaN
position, wrong lengths, a stamp not after the last one, ...: :data:`.pipeline.DROP_REASONS`).

With ``keep_reported_velocity`` a finite velocity the message reports is kept as it is and
only the missing or non-finite entries are filled.
"""

from __future__ import annotations

from collections import Counter, OrderedDict

import numpy as np
from numpy.typing import NDArray

from joint_observer.core.config import VelocityFillerConfig
from joint_observer.core.stream.messages import INDEX_NAME, JointStateLike
from joint_observer.core.stream.pipeline import ObserverPipeline

Array = NDArray[np.float64]
#: name sets (with their pipelines) remembered at once
MAX_NAME_SETS = 16
SetKey = frozenset[str] | int  # the names of a named message, the length of a name-less one


class _Counts:
    """Used messages, drops and resets by reason: a running total of pipelines' counts."""

    def __init__(self) -> None:
        self.used = 0
        self.drops: Counter[str] = Counter()
        self.resets: Counter[str] = Counter()

    def add(self, pipeline: ObserverPipeline) -> None:
        """Add the counts of ``pipeline``."""
        self.used += pipeline.used
        self.drops.update(pipeline.drops)
        self.resets.update(pipeline.resets)


class VelocityFiller:
    """JointState-like messages in, the velocity of each of their joints out (rad/s)."""

    def __init__(self, config: VelocityFillerConfig) -> None:
        """A filler with no joints learned yet."""
        self.config = config
        self.pipelines: OrderedDict[SetKey, ObserverPipeline] = OrderedDict()
        #: the counts of the pipelines forgotten so far (and the filler's own drops)
        self._forgotten = _Counts()
        self.last_event: str | None = None

    # -- counts ------------------------------------------------------------------------------
    @property
    def drops(self) -> Counter[str]:
        """Messages dropped so far, by reason."""
        total = Counter(self._forgotten.drops)
        for pipeline in self.pipelines.values():
            total.update(pipeline.drops)
        return total

    @property
    def resets(self) -> Counter[str]:
        """Estimate resets so far, by reason."""
        total = Counter(self._forgotten.resets)
        for pipeline in self.pipelines.values():
            total.update(pipeline.resets)
        return total

    @property
    def used(self) -> int:
        """Messages filled so far."""
        return self._forgotten.used + sum(p.used for p in self.pipelines.values())

    def count_drop(self, reason: str) -> None:
        """Count a message dropped before :meth:`fill` (bytes that do not decode)."""
        self._forgotten.drops[reason] += 1
        self.last_event = f'dropped ({reason})'

    def age(self, now: int) -> float:
        """Seconds from the newest filled message's arrival to ``now`` (ns); inf before any."""
        return min((p.age(now) for p in self.pipelines.values()), default=float('inf'))

    def lag(self) -> float:
        """Seconds from the newest filled message's stamp to its arrival; nan before any."""
        came = [p for p in self.pipelines.values() if p.last_arrival is not None]
        return max(came, key=lambda p: p.last_arrival or 0).lag() if came else float('nan')

    # -- filling -----------------------------------------------------------------------------
    def fill(self, msg: JointStateLike, now: int | None = None) -> Array | None:
        """The velocity (len(name),) of ``msg`` in its name order (rad/s), or None: dropped.

        ``now`` is the receiver's clock (ns), for the stamp-in-the-future check.
        """
        names = msg.name if isinstance(msg.name, tuple) else tuple(msg.name)
        n_values = len(msg.position)
        key: SetKey
        if names:
            key = named = frozenset(names)
            if len(named) != len(names):
                self.count_drop('duplicate_name')
                return None
        elif n_values:
            key = n_values
        else:
            self.count_drop('empty')
            return None
        pipeline = self.pipelines.get(key)
        if pipeline is None:
            pipeline = self._new_pipeline(key, names)
        else:
            self.pipelines.move_to_end(key)  # the least recently used set is forgotten first
        estimate = pipeline.process(msg, now)
        self.last_event = pipeline.last_event
        if estimate is None:
            return None
        # for each joint of the pipeline, the message entry holding it: what the pipeline's
        # reader took (its index caches it per name list)
        idx = pipeline.reader.index
        where = idx.lookup(idx.names(names, n_values))
        assert not isinstance(where, str)  # noqa: S101 - the reader took this name list
        velocity = np.empty(len(where))
        velocity[where] = estimate.velocity
        if self.config.keep_reported_velocity and len(msg.velocity) == len(where):
            reported = np.asarray(msg.velocity, dtype=np.float64)
            velocity = np.where(np.isfinite(reported), reported, velocity)
        return velocity

    def _new_pipeline(self, key: SetKey, names: tuple[str, ...]) -> ObserverPipeline:
        if len(self.pipelines) >= MAX_NAME_SETS:
            _, old = self.pipelines.popitem(last=False)
            self._forgotten.add(old)
        if isinstance(key, int):
            joints = tuple(INDEX_NAME.format(i) for i in range(key))  # the by-index joints
            config = self.config.observer(joints, by_index=True)
        else:
            config = self.config.observer(names)
        pipeline = ObserverPipeline(config)
        self.pipelines[key] = pipeline
        return pipeline

    def configure(self, config: VelocityFillerConfig) -> None:
        """Take new parameters; every pipeline keeps its estimate (:meth:`.configure`)."""
        self.config = config
        for key, pipeline in self.pipelines.items():
            pipeline.configure(config.observer(pipeline.joints, by_index=isinstance(key, int)))

    def reset(self) -> None:
        """Forget every estimate; the next message of each set starts it again."""
        for pipeline in self.pipelines.values():
            pipeline.reset('request')
