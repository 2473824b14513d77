"""Who publishes a node's input: more than one publisher is logged, reported, and can be refused.

Any process on the domain can publish on a node's input (a second observer launched by
mistake, a stray ``ros2 topic pub``, a bag played into a live graph); its messages would
be mixed in with the real ones. :class:`PublisherWatch` counts the publishers of one topic
in the ROS graph (``count_publishers``: the middleware's graph cache, no message touched)
every :data:`CHECK_PERIOD` s of steady time (so also with ``use_sim_time`` and no
``/clock``), and asks for their nodes (``get_publishers_info_by_topic``) only when the count
changes. More than one is logged once as an ERROR naming the publishers' nodes (and INFO
when one is left), and reported on ``/diagnostics`` as the status ``<node name>:
publishers of <topic>`` (ERROR with more than one, else OK; values: the count and the
nodes) at each change and every :data:`DIAGNOSTICS_PERIOD` s. The node decides what else
to do (``on_change``): the controller sends zero torque while its estimates come from two
sources (``allow_multiple_estimators`` allows it).

The graph, not the subscription, is asked: the one-process ``loop`` hands its hot path over
without a subscription (:func:`joint_observer.nodes.loop.hand_over`) and must still notice a
publisher outside the process.
"""

from __future__ import annotations

from collections.abc import Callable

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from joint_observer.nodes.runtime import quiet_at_stop

#: s (steady) between two counts of the publishers
CHECK_PERIOD = 0.1
#: s (steady) between two reports on /diagnostics when nothing changed
DIAGNOSTICS_PERIOD = 1.0


def describe(node_namespace: str, node_name: str) -> str:
    """The fully qualified name of a node."""
    return f'{node_namespace.rstrip("/")}/{node_name}'


class PublisherWatch:
    """The publishers of ``topic`` (a resolved name) as seen from ``node``."""

    def __init__(self, node: Node, topic: str, *, what: str, note: str = '',
                 on_change: Callable[[bool], None] | None = None) -> None:
        """Watch ``topic``, the node's input of ``what`` (words for the log line).

        ``note`` ends the ERROR line (what it means for this node); ``on_change(multiple)``
        is called whenever the count goes above one or back to one or none.
        """
        self.node, self.topic, self.what, self.note = node, topic, what, note
        self.on_change = on_change
        self.count = 0
        self.publishers: list[str] = []  # their nodes' names, sorted
        self.multiple = False
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._diagnostics = node.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self._check_timer = node.create_timer(CHECK_PERIOD, quiet_at_stop(node, self.check),
                                              clock=steady)
        self._report_timer = node.create_timer(DIAGNOSTICS_PERIOD,
                                               quiet_at_stop(node, self.report), clock=steady)

    def check(self) -> bool:
        """Count the publishers now; on a change, log, report and call ``on_change``.

        Returns whether more than one publishes.
        """
        count = self.node.count_publishers(self.topic)
        if count == self.count:
            return self.multiple
        self.count = count
        infos = self.node.get_publishers_info_by_topic(self.topic)
        self.publishers = sorted(describe(i.node_namespace, i.node_name) for i in infos)
        multiple = count > 1
        if multiple:
            self.node.get_logger().error(
                f'{count} publishers on {self.topic} ({self.what}), from the nodes '
                f'{", ".join(self.publishers)}: their messages are mixed; stop all but one'
                + (f' ({self.note})' if self.note else ''))
        elif self.multiple:
            self.node.get_logger().info(
                f'one publisher on {self.topic} again ({", ".join(self.publishers) or "none"})')
        changed = multiple != self.multiple
        self.multiple = multiple
        self.report()
        if changed and self.on_change is not None:
            self.on_change(multiple)
        return multiple

    def status(self) -> DiagnosticStatus:
        """The diagnostic status of the topic's publishers."""
        out = DiagnosticStatus(name=f'{self.node.get_name()}: publishers of {self.topic}',
                               hardware_id=self.topic)
        if self.multiple:
            out.level = DiagnosticStatus.ERROR
            out.message = f'{self.count} publishers of {self.what}: ' + ', '.join(self.publishers)
        else:
            out.level = DiagnosticStatus.OK
            out.message = 'one publisher' if self.count else 'no publisher yet'
        out.values = [KeyValue(key='publishers', value=str(self.count)),
                      KeyValue(key='nodes', value=', '.join(self.publishers))]
        return out

    def report(self) -> None:
        """Publish :meth:`status` on ``/diagnostics``, stamped with the node's clock."""
        array = DiagnosticArray(status=[self.status()])
        array.header.stamp = self.node.get_clock().now().to_msg()
        self._diagnostics.publish(array)
