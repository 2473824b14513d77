"""loop: sim_joint, observer and controller in one process, on one executor.

The closed loop as one process: the three nodes are the same classes as their own
executables (``sim_joint``, ``observer``, ``controller``), with their names, parameters,
topics and services, so a params file, remaps and every subscriber from outside see the
same graph. What changes is the cost: a message between two nodes of this process is
handed over inside Fast DDS's participant, without a transport, a second wake-up or a
context switch. At 1 kHz on a 2-core machine the three nodes took about a third of one core
in one process and about three quarters in three (docs/BENCHMARKS.md, ``bench/loop.py``),
with every callback on one thread: an estimate is computed and its torque sent before the
simulator takes its next sample.

Run it like the nodes: ``loop --ros-args --params-file config/default.yaml`` (or
``ros2 run joint_observer loop ...``, ``ros2 launch joint_observer demo.launch.py``). The
nodes run separately when one of them must be restarted, killed or moved on its own.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from joint_observer.nodes.controller import ControllerNode
from joint_observer.nodes.observer import ObserverNode
from joint_observer.nodes.params import LOOP, run
from joint_observer.nodes.sim_joint import SimJointNode

NODES = (SimJointNode, ObserverNode, ControllerNode)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the three nodes in this process; ``--help`` says how."""
    return run(NODES, LOOP, __doc__.splitlines()[0], argv)


if __name__ == '__main__':
    sys.exit(main())
