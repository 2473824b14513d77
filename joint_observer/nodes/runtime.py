"""The one ``main`` the nodes share: signals, the executor, spinning and a bounded teardown.

:func:`run` parses ``--help``, initializes rclpy, builds the node (or the nodes of one
process), spins them and tears them down; a refused parameter, params file or ROS argument
is one line on stderr and exit code 2. SIGINT is a clean stop (:func:`remember_sigint`,
:func:`stopping`, :func:`quiet_at_stop`). :class:`Throttle` limits a log line per key.

The executor that spins a node is chosen by the environment variable
``JOINT_OBSERVER_EXECUTOR`` (:func:`spin`): ``events`` (rclpy's C++
``rclpy.experimental.EventsExecutor``, the default: less CPU per message than the other,
docs/BENCHMARKS.md) or ``single`` (rclpy's SingleThreadedExecutor, ``rclpy.spin``).
"""

from __future__ import annotations

import argparse
import gc
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence

import rclpy
from rclpy.clock import Clock
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.task import Future
from rclpy.timer import Timer
from rclpy.utilities import remove_ros_args

from joint_observer.core import config
from joint_observer.core.errors import ConfigError
from joint_observer.live.teardown import bounded_teardown
from joint_observer.nodes import diagnostics
from joint_observer.nodes.parameters import check_section, params_files

EXIT_CONFIG = 2
NODE_KINDS = ('sim_joint', 'observer', 'controller')
LOOP = 'loop'  # the three in one process (joint_observer.nodes.loop)
#: the environment variable that chooses the executor of :func:`run`, and its values
EXECUTOR_ENV = 'JOINT_OBSERVER_EXECUTOR'
EXECUTORS = ('events', 'single')
DEFAULT_EXECUTOR = 'events'
#: s the events executor runs between two checks of the context (a shutdown wakes it)
EVENTS_SLICE = 1.0
#: the SIGINTs this process has taken in Python (:func:`remember_sigint`)
_sigints: list[int] = []
#: :func:`run` has initialized rclpy (and not yet shut it down)
_started = False


def remember_sigint(signum: int, _frame: object) -> None:
    """A SIGINT remembered; a KeyboardInterrupt only where rclpy will not stop the node.

    rclpy's signal handler asks a thread of its own to shut the context down and chains to
    this one. With that handler installed the shutdown ends the spin loop, so no
    KeyboardInterrupt is raised: raised inside a callback, the events executor would log it
    as FATAL with a traceback on every Ctrl-C. Before ``rclpy.init``, or with rclpy's
    handlers uninstalled, it is Python's own behaviour, a KeyboardInterrupt. One raised
    while rclpy's C++ calls into Python (a message converted in ``take_message``) can come
    out as another exception, pybind11's RuntimeError "Unable to convert call argument",
    while the context is still ok: :func:`run` takes an exception after a SIGINT for the
    stop it is.
    """
    _sigints.append(signum)
    if _started and (_rclpy_handles_signals() or not rclpy.ok()):
        return  # rclpy's own handler shuts (or has shut) the context down: the spin ends
    raise KeyboardInterrupt


def _rclpy_handles_signals() -> bool:
    """Whether rclpy's signal handler is installed (it shuts the context down on SIGINT)."""
    from rclpy.signals import SignalHandlerOptions, get_current_signal_handlers_options

    return bool(get_current_signal_handlers_options() != SignalHandlerOptions.NO)


def stopping(node: Node) -> bool:
    """Whether ``node`` is being stopped: its context shut down, or a SIGINT taken."""
    return bool(_sigints) or not node.context.ok()


def quiet_at_stop(node: Node, callback: Callable[..., None]) -> Callable[..., None]:
    """``callback`` for ``node``'s entities, silent about an exception raised while stopping.

    A callback that runs while the node is being stopped (its context shut down by a SIGINT,
    a message still queued) fails to publish ("publisher's context is invalid"); the
    executor would log that as FATAL with a traceback. It is the stop, not a fault: such an
    exception is swallowed; any other goes on to the executor.
    """
    def guarded(*args: object) -> None:
        try:
            callback(*args)
        except KeyboardInterrupt:  # a SIGINT whose context is down already: the stop
            if node.context.ok():
                raise
        except Exception:
            if not stopping(node):
                raise

    guarded.__name__ = getattr(callback, '__name__', 'callback')
    return guarded


def retime(node: Node, timer: Timer, callback: Callable[[], None], period: float, *,
           was: float) -> Timer:
    """``timer`` if its ``period`` (s) is the one it ``was`` created with, else its successor.

    The successor calls ``callback`` every ``period`` s (:func:`quiet_at_stop`); ``timer`` is
    destroyed. A node's diagnostics timer after a change of ``diagnostics_period``.
    """
    if period == was:
        return timer
    node.destroy_timer(timer)
    return node.create_timer(period, quiet_at_stop(node, callback))


def clock_reader(clock: Clock) -> Callable[[], int]:
    """A function that reads ``clock`` (its ROS time when overridden) in integer ns.

    ``clock.now().nanoseconds`` builds two rclpy Time objects per call (5 us, a tenth of a
    node's callback); this reads the rcl clock underneath directly (1 us).
    """
    get_now = clock.handle.get_now

    def now() -> int:
        return int(get_now().nanoseconds)

    return now


class Throttle:
    """Lets a log line through at most once per ``period`` (s) per key.

    rclpy's ``throttle_duration_sec`` inspects the caller's frame on every call, even
    when it then logs nothing: a millisecond per call, too slow for a 1 kHz callback.
    """

    def __init__(self, period: float = 1.0) -> None:
        """Throttle to one line per ``period`` seconds per key."""
        self.period = period
        self._next: dict[str, float] = {}

    def __call__(self, key: str) -> bool:
        """True when a line for ``key`` may be logged now."""
        now = time.monotonic()
        if now < self._next.get(key, 0.0):
            return False
        self._next[key] = now + self.period
        return True


def _epilog(kind: str) -> str:
    if kind == LOOP:  # a process of several nodes: each node's own --help
        return (f'Runs {", ".join(NODE_KINDS)} in one process on one executor; their '
                'parameters are those of each node (sim_joint --help, ...), given per node in '
                'a params file (sections /**/sim_joint, /**/observer, /**/controller).')
    lines = [('ROS arguments follow --ros-args: -p NAME:=VALUE, --params-file FILE, '
              '-r FROM:=TO.'),
             (f'Environment: {EXECUTOR_ENV}={"|".join(EXECUTORS)} chooses the executor '
              f'(default {DEFAULT_EXECUTOR}).'), '', 'parameters:']
    for p in config.SCHEMAS[kind]:
        ro = ', read-only' if p.read_only else ''
        lines.append(f'  {p.name} (default {p.default!r}{ro}): {p.description}; '
                     f'{p.allowed()}')
    return '\n'.join(lines)


def executor_kind(value: str | None = None) -> str:
    """The executor named by ``value`` (default: ``$JOINT_OBSERVER_EXECUTOR``, else 'events').

    Raises:
        ConfigError: it names no executor of :data:`EXECUTORS`.

    """
    kind = os.environ.get(EXECUTOR_ENV, '') if value is None else value
    kind = kind.strip().lower() or DEFAULT_EXECUTOR
    if kind not in EXECUTORS:
        msg = (f'{EXECUTOR_ENV}={kind!r} is not an executor; expected one of '
               f'{", ".join(repr(k) for k in EXECUTORS)}')
        raise ConfigError(msg)
    return kind


def spin(node: Node | Sequence[Node], kind: str | None = None) -> None:
    """Spin ``node`` (or nodes, on one executor) until the context shuts down.

    The executor is ``kind`` (:func:`executor_kind`). The objects alive are frozen first
    (:func:`settle_garbage`): whatever the process spins, a node or the benches' relay.

    'single' is ``rclpy.spin``. 'events' runs rclpy's C++ EventsExecutor in slices of
    :data:`EVENTS_SLICE` s (``spin_until_future_complete`` on a future that never completes),
    not its ``spin()``: the Jazzy wheels' ``spin()`` without a timeout never runs a callback
    and takes a whole core (its wait until ``time_point::max()`` overflows in the wheels'
    libstdc++, which has no ``pthread_cond_clockwait``, and turns into a busy loop).
    """
    nodes = [node] if isinstance(node, Node) else list(node)
    context = nodes[0].context
    settle_garbage()
    if executor_kind(kind) == 'single':
        if len(nodes) == 1:
            rclpy.spin(nodes[0])
            return
        single = SingleThreadedExecutor(context=context)
        for each in nodes:
            single.add_node(each)
        try:
            single.spin()
        finally:
            with bounded_teardown():
                single.shutdown()
        return
    from rclpy.experimental import EventsExecutor

    executor = EventsExecutor(context=context)
    for each in nodes:
        executor.add_node(each)
    never = Future()
    try:
        while context.ok():
            executor.spin_until_future_complete(never, timeout_sec=EVENTS_SLICE)
    finally:
        with bounded_teardown():
            for each in nodes:
                executor.remove_node(each)
            executor.shutdown()  # unhooks its callbacks from the node's entities now


def _build(classes: Sequence[Callable[[], Node]], args: Sequence[str], nodes: list[Node]
           ) -> None:
    """Build a node of each class into ``nodes``; refuse a params file for none of them.

    Each node then logs its resolved topics once (:func:`diagnostics.log_topics`): after
    the checks, so that a refused start prints its one line and nothing else.
    """
    nodes.extend(cls() for cls in classes)
    for path in params_files(args):
        for node in nodes:
            check_section(path, node)  # a file for other nodes only is a mistake
    for node in nodes:
        diagnostics.log_topics(node)


def settle_garbage() -> None:
    """Collect once, then freeze every object alive: no later collection walks them again.

    A node's process holds some 10^5 objects once built (rclpy, numpy, scipy, numba and its
    kernels). A full collection walks them all while no callback runs, and the collector
    starts one on its own soon after the start, when enough objects have been allocated: at
    1 kHz the loop misses samples for as long, and the plant runs on the last command
    (docs/BENCHMARKS.md, "The cycle collector's pauses"). Frozen (``gc.freeze``), the
    start's objects are left out of every later collection, which walks only what the
    callbacks allocated since.
    """
    gc.collect()
    gc.freeze()


def run(node_class: Callable[[], Node] | Sequence[Callable[[], Node]], kind: str,
        description: str, argv: Sequence[str] | None = None,
        wire: Callable[[Sequence[Node]], object] | None = None) -> int:
    """Parse ``--help``, then init rclpy, build the node (or nodes) and spin until shutdown.

    Several node classes are built in one process and spun on one executor (``kind`` then
    names the process, and a params file must apply to each node); ``wire(nodes)`` is
    called once they are built, before they spin.

    Returns the exit code: 0 after a clean stop (SIGINT included), 2 after a refused
    parameter, params file or ROS argument, reported as one line on stderr. A params file
    must parse and have a section that applies to this node (see :func:`applies`). The
    teardown runs under :func:`~joint_observer.live.teardown.bounded_teardown`: one stuck in the
    middleware ends the process with its stacks on stderr and exit code 1.
    """
    global _started  # noqa: PLW0603 - the process-wide state the signal handler reads
    args = list(sys.argv[1:] if argv is None else argv)
    classes = [node_class] if callable(node_class) else list(node_class)
    nodes: list[Node] = []
    _sigints.clear()
    previous = None  # the SIGINT handler before run's own, put back at the end
    started = False  # rclpy.init done: from then on a shut-down context is a stop, not a bug
    try:
        for path in params_files(args):
            config.read_params_file(path)  # rcl's own message gives neither line nor cause
        user_args = remove_ros_args([kind, *args])[1:]
        parser = argparse.ArgumentParser(
            prog=kind, description=description, epilog=_epilog(kind),
            formatter_class=argparse.RawDescriptionHelpFormatter)
        parser.parse_args(user_args)  # --help exits 0 here, before rclpy.init
        executor = executor_kind()
        if (threading.current_thread() is threading.main_thread()
                and signal.getsignal(signal.SIGINT) is signal.default_int_handler):  # not ignored
            previous = signal.signal(signal.SIGINT, remember_sigint)
        rclpy.init(args=[kind, *args])
        started = _started = True
        _build(classes, args, nodes)
        if wire is not None:
            wire(nodes)
        spin(nodes, executor)
    except (ConfigError, _rclpy.RCLInvalidROSArgsError) as exc:
        sys.stderr.write(f'{kind}: error: {exc}\n')
        return EXIT_CONFIG
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as exc:
        if not started or (rclpy.ok() and not _sigints):
            raise
        # a SIGINT, or a context shut down while a callback was publishing (ros2/rclpy#1077)
        sys.stderr.write(f'{kind}: stopping on {type(exc).__name__}: {exc}\n')
    finally:
        with bounded_teardown():
            for node in nodes:
                node.destroy_node()
            rclpy.try_shutdown()
        _started = False
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
    return 0
