"""A time limit on the teardown of a ROS process: its stack on stderr, then exit code 1.

Fast DDS 2.14, as the Jazzy wheels ship it, can livelock while it deletes a participant
(rclpy's ``destroy_node`` of a context's last node): ``DomainParticipant::set_listener``
waits for the participant listener's callbacks to end on a condition variable whose
deadline, ``time_point::max()``, the library's libstdc++ turns into one already past, so
the deleting thread spins on the listener's mutex while a discovery callback waits for that
same mutex (our reading, after eProsima/Fast-DDS#6513, of py-spy and gdb stacks of a
controller still spinning minutes after SIGINT, when the three nodes were stopped
together). Nothing in the process can end that wait, and the spinning thread holds the
GIL, so no Python thread can either. Python's fault handler can: its watchdog is a C
thread of its own.

The nodes, and ``joint-observer record`` once its bag is closed, tear down inside
:func:`bounded_teardown`. A teardown still running :data:`TEARDOWN_LIMIT` s later writes
``Timeout (0:00:05)!`` and every thread's stack to stderr, and the process ends with exit
code 1: the node has stopped its work by then (no callback runs during teardown), and the
other participants drop it when its lease runs out, as after a crash. ``ros2 launch``
would send SIGTERM at 5 s and SIGKILL at 10 s to such a process; under ``ros2 run`` it
would spin until killed. The limit is Python's one fault-handler timer: for the main of a
process, not re-entrant, and never in a process that must outlive a slow teardown.
"""

from __future__ import annotations

import contextlib
import faulthandler
import sys
from collections.abc import Iterator

#: s a teardown may take before the process writes its stacks and ends with exit code 1
TEARDOWN_LIMIT = 5.0


@contextlib.contextmanager
def bounded_teardown(limit: float | None = None) -> Iterator[None]:
    """Run the block under a limit of ``limit`` s (default :data:`TEARDOWN_LIMIT`).

    It replaces any other ``faulthandler.dump_traceback_later`` timer and cancels it at
    the end.
    """
    faulthandler.dump_traceback_later(TEARDOWN_LIMIT if limit is None else limit,
                                      exit=True, file=sys.stderr)
    try:
        yield
    finally:
        faulthandler.cancel_dump_traceback_later()
