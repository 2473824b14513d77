"""ROS 2 nodes: thin adapters between messages and joint_observer.core, one main each.

Importing this package before numpy (as every node's entry point does: ``observer``,
``python -m joint_observer.nodes.observer``) sets ``OPENBLAS_NUM_THREADS`` and
``OMP_NUM_THREADS`` to 1 unless they are set: the estimators' matrices are 2x2 to 4x4, and
a BLAS thread pool only contends with the node's own thread (a new dt's discretization
costs many times more with it: docs/BENCHMARKS.md, "Measurements behind the code's
choices"). A process that has imported numpy already keeps its environment as it is (it
would no longer change numpy's threads).
"""

import os as _os
import sys as _sys

if 'numpy' not in _sys.modules:
    for _name in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS'):
        _os.environ.setdefault(_name, '1')
