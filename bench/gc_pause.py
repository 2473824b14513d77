"""The cycle collector's pauses in a node's process, before and after its start is frozen.

Two figures:

- **in one process**: the nodes' modules imported and the kernels warmed
  (:func:`joint_observer.core.stream.warm.warm`), as a node process is when it starts to
  spin: the objects alive, a full ``gc.collect()`` (best of 3), then the same after
  ``gc.freeze()`` (what :func:`joint_observer.nodes.runtime.settle_garbage` does before the
  spin);
- **in the demo** (``--demo S``): ``joint-observer demo --duration S`` with a probe on
  ``gc.callbacks`` in each of its processes (a ``sitecustomize`` on ``PYTHONPATH``), which
  logs every collection of the oldest generation and how long it took. The loop process's
  collections after its nodes were built are the pauses its 1 kHz callbacks waited for.
  ``--before SRC`` runs the demo with the joint_observer package of that source tree too
  (e.g. ``git archive <commit> joint_observer | tar -x -C SRC``).
"""

from __future__ import annotations

import gc
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from _common import REPO_ROOT, best_time, figure, header, parser

#: the probe each process of the demo loads at its start: one line per oldest-generation pass
PROBE = """
import gc, os, sys, time
_start = []
def _probe(phase, info):
    if phase == 'start':
        _start[:] = [time.perf_counter()]
    elif info.get('generation') == 2 and _start:
        ms = (time.perf_counter() - _start[0]) * 1e3
        with open(os.path.join(LOGS, f'gc.{os.getpid()}'), 'a') as log:
            log.write(f"{time.time():.6f} {ms:.3f} {' '.join(sys.argv[:1])}\\n")
gc.callbacks.append(_probe)
"""


def in_process() -> None:
    """A full collection of a started node's objects, before and after they are frozen."""
    import joint_observer.nodes.loop  # noqa: F401 - the loop's nodes, imported as they start
    from joint_observer.core.stream.warm import warm
    from joint_observer.nodes.runtime import settle_garbage

    warm()
    objects = len(gc.get_objects())
    before = best_time(gc.collect, 3) * 1e3
    settle_garbage()
    after = best_time(gc.collect, 3) * 1e3
    figure('objects alive once the nodes are imported and warm', objects, '')
    figure("full collection, the start's objects not frozen", before, 'ms', 'best of 3')
    figure("full collection, the start's objects frozen", after, 'ms', 'best of 3')


def demo_pauses(seconds: float, source: Path | None, label: str) -> None:
    """Run the demo with the probe; print the loop process's oldest-generation pauses."""
    with tempfile.TemporaryDirectory() as tmp:
        logs = Path(tmp) / 'logs'
        logs.mkdir()
        probe = Path(tmp) / 'probe'
        probe.mkdir()
        (probe / 'sitecustomize.py').write_text(f'LOGS = {str(logs)!r}\n{PROBE}',
                                                encoding='utf-8')
        path = [str(probe), str(source if source is not None else REPO_ROOT)]
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(path))
        result = subprocess.run([sys.executable, '-m', 'joint_observer.cli', 'demo',  # noqa: S603 - our own interpreter and code
                                 '--duration', f'{seconds:g}', '--out', str(Path(tmp) / 'out')],
                                env=env, capture_output=True, text=True, check=False, cwd=tmp)
        closed = 'loop closed' in result.stdout
        pauses: list[tuple[float, float]] = []
        for log in logs.glob('gc.*'):
            lines = [line.split() for line in log.read_text(encoding='utf-8').splitlines()]
            if any(Path(line[2]).parts[-2:] == ('nodes', 'loop.py') for line in lines):
                pauses += [(float(t), float(ms)) for t, ms, _ in lines]
        running = _feedback_active(Path(tmp) / 'out')
        run = [ms for at, ms in pauses if at >= running]
        figure(f'{label} loop process: oldest-generation passes while running', len(run), '',
               f'demo exit {result.returncode}, {"loop closed" if closed else "NOT closed"}')
        figure(f'{label} loop process: the longest pause while running',
               max(run, default=0.0), 'ms', f'all passes: {", ".join(f"{ms:.1f}" for ms in run)}')


def _feedback_active(out: Path) -> float:
    """The wall time (s since the epoch) the controller logged its state feedback active."""
    for log in out.glob('demo_*/logs/loop.log'):
        for line in log.read_text(encoding='utf-8').splitlines():
            if 'state feedback active' in line:  # [INFO] [<seconds>.<ns>] [controller]: ...
                return float(line.split('[')[2].rstrip('] '))
    msg = (f'no "state feedback active" line in {out}/demo_*/logs/loop.log (a tree without '
           "a numba cache compiles at the node's start: run its demo once first)")
    raise RuntimeError(msg)


def main() -> None:
    """Print the figures (module docstring)."""
    p = parser(__doc__.splitlines()[0])
    p.add_argument('--demo', type=float, default=0.0, metavar='S',
                   help='also run the demo for S s with the probe (0: not)')
    p.add_argument('--before', type=Path, help='a source tree to run the demo with too')
    args = p.parse_args()
    header("the cycle collector's pauses in a node's process")
    in_process()
    seconds = 3.0 if args.quick and args.demo else args.demo
    if seconds > 0:
        if args.before is not None:
            demo_pauses(seconds, args.before.resolve(), 'before')
        demo_pauses(seconds, None, 'after')


if __name__ == '__main__':
    main()
