"""loop: sim_joint, observer and controller in one process, on one executor.

The closed loop as one process: the three nodes are the same classes as their own
executables (``sim_joint``, ``observer``, ``controller``), with their names, parameters,
topics and services, so a params file, remaps and every subscriber from outside see the
same graph. What changes is the cost: a message between two nodes of this process is
handed over inside Fast DDS's participant, without a transport, a second wake-up or a
context switch; and :func:`hand_over` calls the hot path directly. So the three take less
CPU in one process than in three (docs/BENCHMARKS.md, ``bench/loop_cpu.py``), with every
callback on one thread: an estimate is computed and its torque sent before the simulator
takes its next sample.

A publisher outside the process on one of these topics (a second observer) is still
noticed: each node counts its input's publishers in the ROS graph, not on its subscription
(:mod:`joint_observer.nodes.publishers`), and the controller answers with zero torque.

Run it like the nodes: ``loop --ros-args --params-file config/default.yaml`` (or
``ros2 run joint_observer loop ...``, ``ros2 launch joint_observer demo.launch.py``). The
nodes run separately when one of them must be restarted, killed or moved on its own.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import NDArray
from rclpy.node import Node

from joint_observer.core.estimators import Estimate
from joint_observer.nodes.controller import ControllerNode
from joint_observer.nodes.observer import ObserverNode
from joint_observer.nodes.runtime import LOOP, run
from joint_observer.nodes.sim_joint import SimJointNode

NODES = (SimJointNode, ObserverNode, ControllerNode)


def hand_over(nodes: Sequence[Node]) -> list[str]:
    """Wire the nodes' hot path directly: sample -> observer -> controller -> simulator.

    Each edge whose publisher and subscription are on the same topic (so a remap that
    separates them keeps them separate) is handed over in the publishing callback, and the
    receiving node's own subscription to it is destroyed: one callback per sample instead
    of four, the torque of sample k applied from sample k + 1 as in the lesson's lab. An
    observer with a fused step (:mod:`joint_observer.fused`, the Kalman filter) gets each
    sample's bytes as published, one compiled call each; another gets the decoded sample
    (no decoding). Every topic is still published for everyone else. Lockstep keeps its
    topics (its simulator steps on the answers it receives). Returns the edges wired.
    """
    sim, observer, controller = nodes
    if not (isinstance(sim, SimJointNode) and isinstance(observer, ObserverNode)
            and isinstance(controller, ControllerNode)) or sim.lockstep:
        return []
    wired = []
    if sim.states.topic_name == observer.samples.topic_name:
        observer.destroy_subscription(observer.samples)
        if observer.fused is not None:  # the bytes as published: one compiled call each
            sim.on_sample_data = observer.receive
        else:
            sim.on_sample = observer.take
        wired.append(sim.states.topic_name)
    if observer.estimates.topic_name == controller.estimates.topic_name:
        order = controller.index.lookup(tuple(observer.names))
        if not isinstance(order, str):  # the controller's joints among the observer's
            controller.destroy_subscription(controller.estimates)
            observer.on_estimate = _estimates_to(controller, order, len(observer.names))
            wired.append(observer.estimates.topic_name)
    same_order = tuple(controller.config.joints) == tuple(sim.names)  # effort_commands'
    if controller.efforts.topic_name == sim.commands.topic_name and same_order:
        sim.destroy_subscription(sim.commands)
        controller.on_command = sim.take_command
        wired.append(controller.efforts.topic_name)
    sim.get_logger().info(f'in one process: {", ".join(wired) or "nothing"} handed over '
                          'directly')
    return wired


def _estimates_to(controller: ControllerNode, order: NDArray[np.intp], n: int
                  ) -> Callable[[Estimate], None]:
    """The handoff of each estimate to ``controller``: (q_hat, qdot_hat) of its joints.

    The controller's joints are at ``order`` among the observer's ``n``; a slice, not a
    copy, when they are all of them in the same order (each estimate's state is its own
    array, never written after).
    """
    take = controller.take
    if len(order) == n and bool(np.all(order == np.arange(n))):
        return lambda e: take(e.stamp, e.state[:, :2])
    return lambda e: take(e.stamp, e.state[order, :2])


def main(argv: Sequence[str] | None = None) -> int:
    """Run the three nodes in this process; ``--help`` says how."""
    return run(NODES, LOOP, __doc__.splitlines()[0], argv, wire=hand_over)


if __name__ == '__main__':
    sys.exit(main())
