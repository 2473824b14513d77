"""Loop parts: where the one-process loop's CPU goes, per sample, at 1 kHz.

Runs the ``loop`` executable's three nodes (sim_joint, observer, controller in one process,
:mod:`joint_observer.nodes.loop`) in this process on a params file of ``--configs``, with a
timer around each part of the sample's path: the thread's CPU time
(``time.thread_time_ns``) spent inside each wrapped call, nested parts included in their
callers. No profiler (cProfile's own cost hides these figures: with it the loop falls
behind its clock). After ``--warmup`` s, a window of ``--seconds`` s gives per part its
calls and CPU per published sample, and the whole process's CPU (user + system, every
thread: the executor, Fast DDS) per sample and as % of one core.

The parts, outermost first: the simulator's timer callback (all of a sample's work in this
process: the plant, the readings, their publishing and the handoff to the observer, the
observer's handoff to the controller and the controller's command); inside it, the plant's
step and its encoder reading (``JointSimulator.step``, ``measure``), the handoff of a sample to
the observer (its estimate and the controller's answer within), and within that the
controller's part (``ControllerNode.take``: the law, its reference and the publishing of
the command); the controller's watchdog timer beside them. ``--busy N`` runs N busy loops
beside it all.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import threading
import time
from typing import Any

import psutil
from _common import REPO_ROOT, figure, header, parser, private_ros_graph


class Part:
    """The thread CPU time and calls of one wrapped method (its nested parts included)."""

    def __init__(self, name: str) -> None:
        """A part named ``name``, with nothing counted."""
        self.name, self.calls, self.ns = name, 0, 0

    def wrap(self, owner: type, attribute: str) -> None:
        """Replace ``owner.attribute`` by a call that counts into this part."""
        inner = getattr(owner, attribute)
        clock = time.thread_time_ns

        def timed(*args: Any, **kwargs: Any) -> Any:  # noqa: ANN401 - any method
            t0 = clock()
            try:
                return inner(*args, **kwargs)
            finally:
                self.ns += clock() - t0
                self.calls += 1

        setattr(owner, attribute, timed)

    def reset(self) -> None:
        """Count from zero."""
        self.calls, self.ns = 0, 0


def _parts() -> list[Part]:
    """The parts of the loop's sample path, wrapped (see the module docstring)."""
    from joint_observer.core.plant.simulation import JointSimulator
    from joint_observer.nodes.controller import ControllerNode
    from joint_observer.nodes.observer import ObserverNode
    from joint_observer.nodes.sim_joint import SimJointNode

    wrapped: list[tuple[str, type, str]] = [
        ('sim_joint timer: a sample, all of it', SimJointNode, '_on_timer'),
        ('  the plant: step', JointSimulator, 'step'),
        ('  the plant: encoder reading', JointSimulator, 'measure'),
        ('  publish joint_states, truth + handoff', SimJointNode, '_publish'),
        ('    handoff to the observer', SimJointNode, '_hand_over'),
        ('      observer: bytes in (fused step)', ObserverNode, '_on_joint_state'),
        ('      observer: decoded sample in', ObserverNode, 'take'),
        ('        controller: estimate in, command out', ControllerNode, 'take'),
        ('          controller: publish the command', ControllerNode, '_send'),
        ('controller watchdog timer', ControllerNode, '_on_watchdog'),
    ]
    parts = []
    for name, owner, attribute in wrapped:
        part = Part(name)
        part.wrap(owner, attribute)
        parts.append(part)
    return parts


def run_one(config: str, seconds: float, warmup: float) -> None:
    """Run the loop on ``config`` for warmup + seconds and print its parts."""
    import rclpy

    from joint_observer.nodes import loop, sim_joint

    parts = _parts()
    process = psutil.Process()
    built: list[Any] = []
    original_init = sim_joint.SimJointNode.__init__

    def remember(self: Any, *args: Any, **kwargs: Any) -> None:  # noqa: ANN401
        original_init(self, *args, **kwargs)
        built.append(self)

    sim_joint.SimJointNode.__init__ = remember  # type: ignore[method-assign]
    marks: dict[str, Any] = {}

    def measure() -> None:
        time.sleep(warmup)  # the loop runs on its own: this thread only marks the window
        for part in parts:
            part.reset()
        marks['k0'] = built[0].k if built else 0
        marks['cpu0'] = sum(process.cpu_times()[:2])
        marks['t0'] = time.monotonic()
        time.sleep(seconds)
        marks['k1'] = built[0].k if built else 0
        marks['cpu1'] = sum(process.cpu_times()[:2])
        marks['t1'] = time.monotonic()
        marks['parts'] = [(p.name, p.calls, p.ns) for p in parts]
        rclpy.try_shutdown()

    threading.Thread(target=measure, daemon=True).start()
    code = loop.main(['--ros-args', '--params-file', str(REPO_ROOT / config)])
    sim_joint.SimJointNode.__init__ = original_init  # type: ignore[method-assign]
    if 'parts' not in marks:
        print(f'{config}: the loop stopped before the window ended (exit {code})')
        return
    n = max(1, marks['k1'] - marks['k0'])
    wall = marks['t1'] - marks['t0']
    cpu = marks['cpu1'] - marks['cpu0']
    print(f'-- {config}: {n} samples in {wall:.1f} s ({n / wall:.0f} /s), load '
          f'{" ".join(f"{v:.1f}" for v in os.getloadavg())}')
    figure('the process, all threads, per sample', cpu / n * 1e6, 'us')
    figure('the process, % of one core', 100 * cpu / wall, '%')
    for name, calls, ns in marks['parts']:
        figure(name, ns / n / 1e3, 'us', f'{calls} calls')


def main() -> None:
    """Parse the arguments, run each config in a process of its own, print."""
    p = parser(__doc__.splitlines()[0])
    p.add_argument('--configs', nargs='+', default=['config/kalman.yaml', 'config/default.yaml'])
    p.add_argument('--seconds', type=float, help='measurement window (default 10, quick 1)')
    p.add_argument('--warmup', type=float, help='s before the window (default 3, quick 1)')
    p.add_argument('--busy', type=int, default=0, help='busy loops beside it (default 0)')
    p.add_argument('--child', help=argparse.SUPPRESS)
    args = p.parse_args()
    seconds = args.seconds or (1.0 if args.quick else 10.0)
    warmup = args.warmup or (1.0 if args.quick else 3.0)
    if args.child:
        run_one(args.child, seconds, warmup)
        return
    header(__doc__.splitlines()[0])
    busy = [subprocess.Popen([sys.executable, '-c', 'while True: pass'])
            for _ in range(args.busy)]
    try:
        private_ros_graph()
        for config in args.configs:
            subprocess.run([sys.executable, __file__, '--child', config,  # noqa: S603 - ours
                            '--seconds', str(seconds), '--warmup', str(warmup)],
                           check=False, cwd=REPO_ROOT)
    finally:
        for each in busy:
            each.kill()
            each.wait()


if __name__ == '__main__':
    main()
