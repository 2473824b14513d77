"""The ``/diagnostics`` status of a node that estimates from a sample stream.

The observer and the velocity filler publish one ``DiagnosticStatus`` every
``diagnostics_period``: ERROR when no usable sample came for longer than ``timeout`` (or
ever), WARN when samples were dropped in the period (messages with only other joints are no
fault), else OK; the values hold the input rate, the used, dropped and reset counts by
reason, the time since the last usable sample (s) and its stamp's lag: :func:`report`.

The time since the last usable sample is the node's clock now less the node's clock when
that sample came (both ROS time: sim time under ``use_sim_time``), never less its stamp:
a bag's sim-time stamps played to a node on the system clock (1.8e9 s apart) are timed as
they come, OK while they are used and ERROR ``timeout`` after they stop. What the stamps
say is the separate ``stamp lag (s)``: the node's clock when the sample came less its stamp
(the latency in one clock, the clocks' offset in two).

:func:`log_topics`: the one line every node logs at start, its topics as resolved (the
namespace and remaps applied), in and out.
"""

from __future__ import annotations

import math
from collections import Counter
from typing import Protocol

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock
from rclpy.node import Node
from rclpy.publisher import Publisher

from joint_observer.cdr import REASONS as CDR_REASONS
from joint_observer.core.stream.pipeline import DROP_REASONS, RESET_REASONS
from joint_observer.core.units import NS_PER_S


class Source(Protocol):
    """What a report reads of the node's estimator (an ObserverPipeline, a VelocityFiller)."""

    @property
    def used(self) -> int:
        """Samples used so far."""

    @property
    def drops(self) -> Counter[str]:
        """Samples dropped so far, by reason."""

    @property
    def resets(self) -> Counter[str]:
        """Estimate resets so far, by reason."""

    def age(self, now: int) -> float:
        """Seconds from the last used sample's arrival to ``now`` (ns); inf before any."""

    def lag(self) -> float:
        """Seconds from the last used sample's stamp to its arrival; nan before any."""


def _faults(drops: Counter[str]) -> int:
    """Dropped samples that are faults: all but the messages with only other joints."""
    return drops.total() - drops['other_joints']


class Period:
    """One diagnostics period: samples received in it, and the faults counted before it."""

    def __init__(self, now: int) -> None:
        """A period starting at ``now`` (ns)."""
        self.received = 0
        self.start = now
        self.faults_at_start = 0

    def take(self, now: int, drops: Counter[str]) -> tuple[float, float, int]:
        """End the period at ``now`` (ns); (its length (s), input rate (Hz), new faults)."""
        elapsed = max(now - self.start, 1) / NS_PER_S
        rate = self.received / elapsed
        total = _faults(drops)
        new = total - self.faults_at_start
        self.received, self.start, self.faults_at_start = 0, now, total
        return elapsed, rate, new


def _status(name: str, hardware_id: str, *, age: float, timeout: float, new_faults: int,
           elapsed: float) -> DiagnosticStatus:
    """The status's level and message from the sample age (s) and the period's faults."""
    out = DiagnosticStatus(name=name, hardware_id=hardware_id)
    if age > timeout:
        out.level = DiagnosticStatus.ERROR
        out.message = ('no usable sample yet' if math.isinf(age)
                       else f'no usable sample for {age:.3f} s')
    elif new_faults:
        out.level = DiagnosticStatus.WARN
        out.message = f'{new_faults} samples dropped in the last {elapsed:.2f} s'
    else:
        out.level, out.message = DiagnosticStatus.OK, 'estimating'
    return out


def _counts(rate: float, used: int, drops: Counter[str], resets: Counter[str]) -> dict[str, str]:
    """The input rate (Hz), the used samples, the drops and the resets by reason."""
    values = {'input rate (Hz)': f'{rate:.1f}', 'used': str(used),
              'dropped': str(drops.total())}
    values.update({f'dropped {r}': str(drops[r]) for r in (*DROP_REASONS, *CDR_REASONS)})
    values.update({f'resets {r}': str(resets[r]) for r in RESET_REASONS})
    return values


def _seconds(value: float) -> str:
    """A time (s) as a value: 'inf' or 'nan' as such (none yet)."""
    return f'{value:.3f}' if math.isfinite(value) else str(value)


def _publish(publisher: Publisher, clock: Clock, diagnostic: DiagnosticStatus,
            values: dict[str, str]) -> None:
    """Publish ``diagnostic`` with ``values``, stamped now."""
    diagnostic.values = [KeyValue(key=k, value=v) for k, v in values.items()]
    array = DiagnosticArray(status=[diagnostic])
    array.header.stamp = clock.now().to_msg()
    publisher.publish(array)


def report(publisher: Publisher, clock: Clock, period: Period, source: Source, *, name: str,
           hardware_id: str, timeout: float, head: dict[str, str],
           tail: dict[str, str] | None = None) -> None:
    """End ``period`` now and publish the status of ``source`` on ``publisher``.

    The values, in this order: ``head``, the input rate, the used samples, the drops and the
    resets by reason, ``tail``, the time since the last usable sample (s, the node's clock
    at its arrival to the node's clock now) and that sample's stamp lag (s).
    """
    now = clock.now().nanoseconds
    drops = source.drops
    elapsed, rate, new_faults = period.take(now, drops)
    age = source.age(now)
    diagnostic = _status(name, hardware_id, age=age, timeout=timeout, new_faults=new_faults,
                         elapsed=elapsed)
    values = {**head, **_counts(rate, source.used, drops, source.resets), **(tail or {}),
              'time since last sample (s)': _seconds(age),
              'stamp lag (s)': _seconds(source.lag())}
    _publish(publisher, clock, diagnostic, values)


#: the topics rclpy gives every node, not logged as the node's own
ROS_OWN_TOPICS = ('/parameter_events',)


def _type_name(cls: type) -> str:
    """``pkg/msg/Name`` of an rclpy message class."""
    return f'{cls.__module__.split(".", 1)[0]}/msg/{cls.__name__}'


def log_topics(node: Node) -> str:
    """Log (info) the topics ``node`` subscribes and publishes, as resolved; the line logged.

    Called once per node by :func:`~joint_observer.nodes.runtime.run` once it is built and
    its params file checked: what a user checks first when nothing arrives (a namespace or
    a remap that sent a topic elsewhere). A topic two publishers share (``/diagnostics``:
    the node's and its publisher watch's) is listed once.
    """
    def listed(endpoints: object) -> str:
        names = [f'{e.topic_name} ({_type_name(e.msg_type)})' for e in endpoints  # type: ignore[attr-defined]
                 if e.topic_name not in ROS_OWN_TOPICS]
        return ', '.join(dict.fromkeys(names)) or 'none'

    line = f'topics: in {listed(node.subscriptions)}; out {listed(node.publishers)}'
    node.get_logger().info(line)
    return line
