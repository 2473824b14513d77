"""The QoS profiles of the package's topics, as plain data: every value in one place, no ROS.

A :class:`Profile` holds what the package sets of a profile (reliability, durability,
history, depth); everything else is the middleware's default. rclpy profiles are built
from these by :func:`joint_observer.live.rclpy_types.qos_profile` (the nodes, the recorder,
the player), and the ``offered_qos_profiles`` of a bag's metadata by
:mod:`joint_observer.bags.bag_writer`.

A topic whose last name starts with ``joint_states`` is a sensor-rate one
(:func:`is_sensor_topic`): best effort, as a driver publishes it; every other topic is
reliable (:func:`for_topic`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Literal


@dataclass(frozen=True)
class Profile:
    """Reliability, durability, history and depth of a QoS profile."""

    reliability: Literal['reliable', 'best_effort']
    durability: Literal['volatile', 'transient_local']
    history: Literal['keep_last', 'keep_all']
    depth: int

    def with_depth(self, depth: int) -> Profile:
        """The same profile with a history of ``depth`` messages."""
        return replace(self, depth=depth)


#: rclpy's default publisher profile (a bare depth of 10): keep last 10, reliable, volatile
RELIABLE = Profile('reliable', 'volatile', 'keep_last', 10)
#: rclpy's ``qos_profile_sensor_data``: keep last 5, best effort, volatile
SENSOR_DATA = Profile('best_effort', 'volatile', 'keep_last', 5)
#: /clock: best effort, keep last 1, as rclpy's time source subscribes it
CLOCK = Profile('best_effort', 'volatile', 'keep_last', 1)
#: the profiles a bag's topic may name (``BagWriter.add_topic(..., qos=NAME)``)
PRESETS = {'reliable': RELIABLE, 'sensor_data': SENSOR_DATA}


def is_sensor_topic(topic: str) -> bool:
    """Whether ``topic`` is a sensor-rate one (its last name starts with ``joint_states``)."""
    return topic.rstrip('/').rsplit('/', 1)[-1].startswith('joint_states')


#: messages a lockstep graph's publishers keep, and a reliable recorder's subscriptions
#: queue: a recorder that falls behind a loop running at several kHz is resent what it
#: missed, and holds it, rather than losing it
LOCKSTEP_DEPTH = 10_000


def for_topic(topic: str, depth: int, *, reliable: bool = False) -> Profile:
    """Sensor data for a sensor-rate ``topic``, reliable otherwise; a history of ``depth``.

    ``reliable``: reliable for every topic (a lockstep graph, whose publishers are reliable).
    """
    base = SENSOR_DATA if is_sensor_topic(topic) and not reliable else RELIABLE
    return base.with_depth(depth)


#: seconds of encoder samples the input queue holds, at the ``rate`` the node starts with
QUEUE_SECONDS = 1.0
QUEUE_DEPTHS = (100, 10_000)  # the queue's depth is clipped to this range


def encoder_qos(rate: float) -> Profile:
    """Sensor-data QoS (best effort, volatile) with a queue of :data:`QUEUE_SECONDS` at ``rate``.

    The ``joint_states`` subscription of the observer and the velocity filler. Every sample
    feeds the estimator, and a sample taken late still carries its stamp, so the estimate
    from it is exact: a stall of the node (a busy machine, a late simulator tick caught up in
    a burst) is worth queueing rather than losing. The controller's watchdog, which judges
    the estimates by their stamps, gives zero torque while they are late. The depth is
    clipped to :data:`QUEUE_DEPTHS` (why 1 s and not 100 samples: docs/BENCHMARKS.md,
    "Measurements behind the code's choices").
    """
    low, high = QUEUE_DEPTHS
    return SENSOR_DATA.with_depth(min(max(math.ceil(QUEUE_SECONDS * rate), low), high))
