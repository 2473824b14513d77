"""The offline commands at scale, each a process: tune, replay, smooth, with and without a config.

On the log of :mod:`replay_scale` (1 h, 1 kHz, 7 joints, 3.6 M messages, 1.2 GB; generated
and written here, or ``--log DIR`` an existing one with its ``observer.yaml`` beside it),
each command runs as a user runs it, ``python -m joint_observer.cli ...`` in a process of
its own, and its wall time, CPU time (user + system, the process and its children) and
peak RSS (``ru_maxrss`` from ``wait4``) are printed, with their ratio to ``replay
--config -o``'s of the same round:

- ``replay LOG --config observer.yaml -o OUT``, the baseline;
- ``replay LOG -o OUT``: no config, the model-free default (tuned from the log itself);
- ``smooth LOG --config observer.yaml`` and ``smooth LOG`` (the PNG, no -o);
- ``tune LOG -o tuned.yaml`` (the params file and the PNG).

``--before SRC`` (a source tree holding a ``joint_observer`` package, e.g. ``git archive``
of main) runs every command with that code too (``PYTHONPATH=SRC``), in alternation with
this checkout's in the same round; ``--rounds`` repeats the rounds (the machine is shared:
the load average is printed before each command). The commands' outputs go to a temporary
directory. ``--only`` runs a subset of the commands by name, ``--after-only`` some of
them with this checkout's code alone.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _common import REPO_ROOT, figure, header, parser

#: name -> the command's arguments after ``joint-observer`` ({log}, {config}, {out})
COMMANDS: dict[str, list[str]] = {
    'replay --config -o': ['replay', '{log}', '--config', '{config}', '-o', '{out}/estimates',
                           '--force'],
    'replay -o (no config)': ['replay', '{log}', '-o', '{out}/estimates', '--force'],
    'smooth --config': ['smooth', '{log}', '--config', '{config}', '--png', '{out}/s.png',
                        '--force'],
    'smooth (no config)': ['smooth', '{log}', '--png', '{out}/s.png', '--force'],
    'tune -o': ['tune', '{log}', '-o', '{out}/tuned.yaml', '--force'],
}
BASELINE = 'replay --config -o'


def run(args: list[str], source: Path | None, cwd: Path) -> tuple[float, float, float, int]:
    """(wall s, CPU s, peak RSS MB, exit code) of ``python -m joint_observer.cli ARGS``.

    Run in ``cwd``, outside any checkout: ``python -m`` puts its working directory first on
    the path, and from the checkout's root the checkout's package would run, not SRC's.
    """
    env = dict(os.environ)
    env['PYTHONPATH'] = str(source if source is not None else REPO_ROOT)
    t0 = time.perf_counter()
    process = subprocess.Popen([sys.executable, '-m', 'joint_observer.cli', *args],  # noqa: S603 - our own interpreter and code
                               env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                               cwd=cwd)
    _, status, usage = os.wait4(process.pid, 0)
    wall = time.perf_counter() - t0
    process.returncode = os.waitstatus_to_exitcode(status)
    return wall, usage.ru_utime + usage.ru_stime, usage.ru_maxrss / 1024, process.returncode


def make_log(directory: Path, seconds: float) -> tuple[Path, Path]:
    """Write replay_scale's log of ``seconds`` and its observer.yaml under ``directory``."""
    import yaml
    from replay_scale import PARAMS, generate_log, write_log

    log = directory / 'log'
    write_log(log, *generate_log(seconds))
    joints = [f'joint{i + 1}' for i in range(7)]
    config = directory / 'observer.yaml'
    config.write_text(yaml.safe_dump({'/**/observer': {'ros__parameters': {
        'joints': joints, **PARAMS}}}), encoding='utf-8')
    os.sync()  # on disk before the timings, as a robot's bag is
    return log, config


def main() -> None:
    """Run the rounds and print a figure line per command and code."""
    p = parser(__doc__.splitlines()[0])
    p.add_argument('--seconds', type=float, default=3600.0, help='log length (s), default 1 h')
    p.add_argument('--log', type=Path, help='an existing log (its observer.yaml beside it)')
    p.add_argument('--before', type=Path, help='a source tree to compare with (PYTHONPATH)')
    p.add_argument('--rounds', type=int, default=1)
    p.add_argument('--only', nargs='+', choices=list(COMMANDS), help='these commands only')
    p.add_argument('--after-only', nargs='+', default=[], choices=list(COMMANDS),
                   help="these commands with this checkout's code only (not --before's)")
    args = p.parse_args()
    header('offline commands at scale: tune, replay, smooth with and without a config')
    names = [BASELINE, *(n for n in (args.only or COMMANDS) if n != BASELINE)]
    codes: list[tuple[str, Path | None]] = [('after', None)]
    if args.before is not None:
        codes.insert(0, ('before', args.before.resolve()))
    with tempfile.TemporaryDirectory() as tmp:
        if args.log is not None:
            log, config = args.log, args.log.parent / 'observer.yaml'
        else:
            log, config = make_log(Path(tmp), 20.0 if args.quick else args.seconds)
        base: dict[str, tuple[float, float, float]] = {}  # replay --config's, this round
        for round_ in range(args.rounds):
            for name in names:
                for code, source in codes:
                    if code == 'before' and name in args.after_only:
                        continue
                    out = Path(tmp) / f'out_{code}'
                    out.mkdir(exist_ok=True)
                    command = [a.format(log=log, config=config, out=out) for a in COMMANDS[name]]
                    load = os.getloadavg()[0]
                    wall, cpu, rss, rc = run(command, source, Path(tmp))
                    if name == BASELINE:
                        base[code] = (wall, cpu, rss)
                    b_wall, _, b_rss = base[code]
                    figure(f'{code} {name}', wall, 's wall',
                           f'round {round_ + 1}, CPU {cpu:.1f} s, peak RSS {rss:.0f} MB, '
                           f'{wall / b_wall:.2f}x wall and {rss / b_rss:.2f}x RSS of '
                           f'replay --config; load {load:.1f}; exit {rc}')


if __name__ == '__main__':
    main()
