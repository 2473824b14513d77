"""Offline at every size: a bag's fixed cost in a fleet against a message's in a long bag.

Each command runs as a user runs it: ``joint-observer ...`` in a process of its own (the
interpreter, the imports, reading, the work, the outputs), its wall time and peak RSS
(``ru_maxrss`` of the process and the children it waited for, from ``os.wait4``) measured.

- **fleet** (this file's own rows): ``joint-observer replay FLEET -o OUT --jobs 1`` (the
  default, model-free: the noise identified from each bag, the truth figures and the
  comparison with the recorded estimates in each bag's report) on a fleet of 8 and of 32
  copies of bags/lesson_1dof (3001 JointState messages each, and its truth, recorded
  estimates, effort commands and diagnostics: 12007 messages). The fixed cost of a bag is
  the difference divided by 24. The same command on one long bag of 32 and of 320 lessons
  end to end (every topic of the lesson repeated, every stamp and log time shifted by the
  lesson's length: the very messages of the fleet in one bag), and on one long bag of
  the lesson's /joint_states only (a robot's long log, as issue 23 measured it), gives
  what a lesson's messages cost inside a long bag: the difference divided by 288. Their
  ratio: what a bag costs in a fleet against what its messages cost inside a long bag
  (issue 23 asks for at most 3). Each figure by CPU time (user + system, the command and
  its children: less disturbed by a shared machine's load) and by wall time; ``--fleet``,
  ``--long`` and ``--long-topics`` set the sizes and the long bags.
- **identification**: the largest part of a bag's fixed cost, the model-free tuning of
  the lesson alone, CPU best of 15 in one process (:func:`identification_section`).
- **hour** and **demo**: the sections of the hour's ``tune``/``replay``/``smooth`` with and
  without a config, and the demo's post-run time by length, are filled by their own
  engineers: a section is a function taking the parsed arguments and the scratch folder,
  added to :data:`SECTIONS`; :func:`command_row` runs and prints one command's row.

Every section prints the load average after it too (the header has the one before): the
machine is shared, and the load is part of the figure.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
from _common import REPO_ROOT, figure, header, parser

LESSON = REPO_ROOT / 'bags' / 'lesson_1dof'
#: the long bags: every topic of the lesson (the fleet's very messages), or only the robot's
#: own /joint_states (a robot's long log: no truth, no recorded estimates; the issue's)
LONG_BAGS: dict[str, tuple[str, ...] | None] = {'all topics': None,
                                                'joint_states': ('/joint_states',)}
#: a section: (the parsed arguments, its scratch folder) -> None; it prints its own rows
Section = Callable[[argparse.Namespace, Path], None]


def joint_observer() -> list[str]:
    """The command line that starts ``joint-observer`` with this interpreter."""
    return [sys.executable, '-m', 'joint_observer.cli']


def run_command(argv: Sequence[str], *, cwd: Path | None = None, source: Path | None = None
                ) -> tuple[float, float, float, int]:
    """Run ``argv`` as a process of its own: (wall s, CPU s, peak RSS MB, exit code).

    ``source``: the ``joint_observer`` of that source tree (``PYTHONPATH``; ``cwd`` should
    then be outside any checkout, or ``python -m`` finds the checkout's first).

    CPU: user + system time of the process and the children it waited for, from
    ``os.wait4`` (on a shared machine less disturbed than the wall time by others' load);
    the peak RSS is the largest of them (``ru_maxrss``; with ``--jobs N`` the largest
    worker's, not their sum).
    """
    env = None if source is None else dict(os.environ, PYTHONPATH=str(source))
    start = time.perf_counter()
    process = subprocess.Popen(list(argv), cwd=cwd, stdout=subprocess.DEVNULL,  # noqa: S603
                               stderr=subprocess.PIPE, env=env)
    err = process.stderr.read().decode(errors='replace') if process.stderr else ''
    _, status, usage = os.wait4(process.pid, 0)
    wall = time.perf_counter() - start
    process.returncode = os.waitstatus_to_exitcode(status)
    if process.stderr:
        process.stderr.close()
    if process.returncode not in (0, 1):
        msg = f'{" ".join(argv)} exited {process.returncode}:\n{err[-2000:]}'
        raise RuntimeError(msg)
    return wall, usage.ru_utime + usage.ru_stime, usage.ru_maxrss / 1024.0, process.returncode


def command_row(name: str, argv: Sequence[str], *, note: str = '') -> tuple[float, float]:
    """Run a command (:func:`run_command`), print its wall time and peak RSS; return them."""
    wall, cpu, rss, _ = run_command(argv)
    figure(f'{name}: wall', wall, 's', f'CPU {cpu:.2f} s{"; " + note if note else ""}')
    figure(f'{name}: peak RSS', rss, 'MB')
    return wall, rss


def load_average() -> str:
    """The 1, 5 and 15 minute load averages now."""
    return ' '.join(f'{v:.1f}' for v in os.getloadavg())


# -- the fleet and the long bag ---------------------------------------------------------------
def make_fleet(folder: Path, bags: int, lesson: Path = LESSON) -> Path:
    """``bags`` copies of ``lesson``, ``folder/run_000`` ...; the fleet folder."""
    folder.mkdir(parents=True)
    for i in range(bags):
        shutil.copytree(lesson, folder / f'run_{i:03d}')
    return folder


def make_long_bag(path: Path, repeats: int, lesson: Path = LESSON,
                  only: Sequence[str] | None = None) -> int:
    """``repeats`` lessons end to end as one bag at ``path``; its messages.

    Every message of the lesson's topics (``only`` these, if given), its log time and its
    header stamp (a message type with a header: the CDR's bytes 4..12, sec and nanosec)
    shifted by the lesson's length times the repeat; written with ``write_raw_bag``.
    """
    from joint_observer.bags import bag_topics, read_messages_tolerant
    from joint_observer.bags.bulk import RawMessages, write_raw_bag

    topics = {t: info for t, info in bag_topics(lesson).items() if only is None or t in only}
    messages, _ = read_messages_tolerant(lesson)
    times = np.array([m.log_time for m in messages], dtype=np.int64)
    span = int(times.max() - times.min()) + round(1e9 / 1000)  # one sample period past the end
    messages = [m for m in messages if m.topic in topics]
    out: dict[str, tuple[str, RawMessages]] = {}
    for topic, info in topics.items():
        mine = [m for m in messages if m.topic == topic]
        log = np.array([m.log_time for m in mine], dtype=np.int64)
        raw = np.frombuffer(b''.join(m.raw for m in mine), np.uint8)
        sizes = np.array([len(m.raw) for m in mine], dtype=np.int64)
        starts = np.concatenate(([0], np.cumsum(sizes)[:-1]))
        stamped = hasattr(mine[0].msg, 'header')
        if stamped:
            stamps = np.array([m.msg.header.stamp.sec * 10**9 + m.msg.header.stamp.nanosec
                               for m in mine], dtype=np.int64)
        buffers, logs = [], []
        at = starts[:, None] + np.arange(4, 12)  # each message's header stamp: sec, nanosec
        for k in range(repeats):
            tile = raw.copy()
            if stamped:
                shifted = stamps + k * span
                stamp = np.empty(len(mine), dtype=[('sec', '<i4'), ('nanosec', '<u4')])
                stamp['sec'], stamp['nanosec'] = shifted // 10**9, shifted % 10**9
                tile[at] = stamp.view(np.uint8).reshape(-1, 8)
            buffers.append(tile)
            logs.append(log + k * span)
        offsets = np.concatenate(([0], np.cumsum(np.tile(sizes, repeats))))
        out[topic] = (info.msgtype, RawMessages(np.concatenate(logs), np.concatenate(buffers),
                                                offsets))
    write_raw_bag(path, out)
    return len(messages) * repeats


def fleet_section(args: argparse.Namespace, scratch: Path) -> None:
    """The fixed cost of a bag, the cost of a message, their ratio (module docstring).

    With ``--before SRC`` every command runs with that source tree's code too, each run
    alternating with this checkout's (the rows prefixed ``before``/``after``).
    """
    from joint_observer.bags import bag_topics

    small, large = (2, 4) if args.quick else args.fleet
    short, long = (2, 4) if args.quick else args.long
    counts = {t: info.count for t, info in bag_topics(LESSON).items()}
    command = [*joint_observer(), 'replay']
    codes = {'after': REPO_ROOT} if args.before is None else {'before': args.before.resolve(),
                                                               'after': REPO_ROOT}
    label = {code: '' if args.before is None else f'{code} ' for code in codes}
    fleets: dict[str, dict[int, tuple[float, float, float]]] = {code: {} for code in codes}
    for n in (small, large):
        fleet = make_fleet(scratch / f'fleet_{n}', n)
        best = best_of(args.repeats, [*command, str(fleet), '-o', str(scratch / f'out_{n}'),
                                      '--jobs', '1'], scratch / f'out_{n}', codes, scratch)
        for code, row in best.items():
            fleets[code][n] = row
            figure(f'{label[code]}fleet of {n} lessons, --jobs 1: wall', row[0], 's',
                   f'CPU {row[1]:.2f} s; best of {args.repeats}; peak RSS {row[2]:.0f} MB; '
                   f'load {load_average()}')
    for variant, only in LONG_BAGS.items():
        if variant not in args.long_topics:
            continue
        longs: dict[str, dict[int, tuple[float, float, float]]] = {code: {} for code in codes}
        for n in (short, long):
            bag = scratch / f'long_{variant}_{n}'
            messages = make_long_bag(bag, n, only=only)
            best = best_of(args.repeats, [*command, str(bag), '-o',
                                          str(scratch / f'long_out_{n}')],
                           scratch / f'long_out_{n}', codes, scratch)
            for code, row in best.items():
                longs[code][n] = row
                figure(f'{label[code]}long bag ({variant}) of {n} lessons ({messages} '
                       f'messages): wall', row[0], 's', f'CPU {row[1]:.2f} s; best of '
                       f'{args.repeats}; peak RSS {row[2]:.0f} MB; load {load_average()}')
        lesson = sum(c for t, c in counts.items() if only is None or t in only)
        for code in codes:
            for i, what in ((1, 'CPU'), (0, 'wall')):
                per_bag = (fleets[code][large][i] - fleets[code][small][i]) / (large - small)
                per_lesson = (longs[code][long][i] - longs[code][short][i]) / (long - short)
                if variant == next(iter(args.long_topics)):
                    figure(f'{label[code]}fixed cost of a bag (fleet), {what}', per_bag * 1e3,
                           'ms', f'({large} - {small} lessons) / {large - small}')
                figure(f"{label[code]}a lesson's messages inside the long bag ({variant}), "
                       f'{what}', per_lesson * 1e3, 'ms', f'({long} - {short} lessons) / '
                       f'{long - short}: {lesson} messages, '
                       f'{per_lesson / lesson * 1e6:.3g} us each')
                figure(f'{label[code]}a bag in a fleet / its messages in a long bag '
                       f'({variant}), {what}', per_bag / per_lesson, 'x', 'issue 23: at most 3')
    print(f'load average after the fleet section: {load_average()}')


def best_of(repeats: int, argv: Sequence[str], out: Path, codes: dict[str, Path],
            cwd: Path) -> dict[str, tuple[float, float, float]]:
    """Per code: the shortest wall and CPU time of ``repeats`` runs of ``argv``, the largest RSS.

    ``codes``: name -> the source tree whose ``joint_observer`` runs (``PYTHONPATH``, in
    ``cwd``, outside the checkout); the codes alternate run by run. ``out`` (the command's
    output) is removed before each run.
    """
    best = {code: (float('inf'), float('inf'), 0.0) for code in codes}
    for _ in range(repeats):
        for code, source in codes.items():
            shutil.rmtree(out, ignore_errors=True)
            w, c, rss, _ = run_command(argv, cwd=cwd, source=source)
            wall, cpu, peak = best[code]
            best[code] = (min(wall, w), min(cpu, c), max(peak, rss))
    return best


#: a child's script: the model-free identification of a bag (``tuning.model_free``: both
#: models, the likeliest kept), CPU best of N in one process, each on the bag read afresh
IDENTIFY = """
import sys, time
from joint_observer.offline.streams import read_joint_stream
from joint_observer.offline.tuning import model_free
bag, runs = sys.argv[1], int(sys.argv[2])
model_free(read_joint_stream(bag, None))  # the kernels loaded, the caches warm
best = float('inf')
for _ in range(runs):
    stream = read_joint_stream(bag, None)
    start = time.process_time()
    model_free(stream)
    best = min(best, time.process_time() - start)
print(best)
"""


def identification_section(args: argparse.Namespace, scratch: Path) -> None:
    """The identification's share of a bag's fixed cost: model-free tuning of the lesson.

    ``tuning.model_free`` of bags/lesson_1dof (what ``replay`` without a config runs before
    it replays), CPU, best of 15 (3 with --quick) in one process; with ``--before`` that
    tree's code too, the codes alternating over ``--repeats`` rounds.
    """
    codes = {'after': REPO_ROOT} if args.before is None else {'before': args.before.resolve(),
                                                               'after': REPO_ROOT}
    runs = 3 if args.quick else 15
    for round_ in range(args.repeats):
        for code, source in codes.items():
            out = subprocess.run([sys.executable, '-c', IDENTIFY, str(LESSON), str(runs)],  # noqa: S603 - our own interpreter and script
                                 cwd=scratch, env=dict(os.environ, PYTHONPATH=str(source)),
                                 capture_output=True, text=True, check=True)
            figure(f'{code} model-free identification of the lesson, CPU',
                   float(out.stdout.split()[-1]) * 1e3, 'ms',
                   f'best of {runs}, round {round_ + 1}; load {load_average()}')


def hour_section(args: argparse.Namespace, scratch: Path) -> None:  # noqa: ARG001
    """The hour's tune/replay/smooth with and without a config: issue 23 points 1 and 2.

    Engineer ``onefilter``'s rows: generate the hour with ``bench/replay_scale.py``'s
    ``generate_log``/``write_log`` and print each command with :func:`command_row`.
    """
    print('hour: not measured by this script yet (bench/replay_scale.py has the hour log; '
          'issue 23 points 1 and 2 add their rows here)')


def demo_section(args: argparse.Namespace, scratch: Path) -> None:
    """The demo's post-run time and peak RSS by length (1, 10, 30 min): issue 23 point 5.

    The post-run (figures, PNG, verdict) alone, in a process of its own, on demo folders of
    exactly 1, 10 and 30 minutes at 1 kHz written from the lesson's lab loop
    (``bench/demo_length.py``: :func:`demo_length.synthetic`, :func:`demo_length.post_run_of`;
    --quick: 5 s). The live demo's rows, which take their duration in wall time:
    ``python bench/demo_length.py --durations 60 600 1800``.
    """
    from demo_length import post_run_of, synthetic

    for seconds in (5.0,) if args.quick else (60.0, 600.0, 1800.0):
        row = post_run_of(synthetic(seconds, scratch / 'demo'))
        name = f'demo post-run, {seconds:g} s at 1 kHz'
        figure(f'{name}: wall', float(row['post_run_s']), 's',
               f"CPU {row['cpu_s']:.2f} s, {row['samples']} estimates")
        figure(f'{name}: peak RSS', float(row['peak_rss_mb']), 'MB')


#: the sections by name, in the order they run
SECTIONS: dict[str, Section] = {'fleet': fleet_section, 'identification': identification_section,
                                'hour': hour_section, 'demo': demo_section}


def _pair(text: str) -> tuple[int, int]:
    """'8,32' -> (8, 32): two sizes, the first the smaller."""
    try:
        a, b = (int(v) for v in text.split(','))
    except ValueError:
        msg = f'expected two integers A,B with 0 < A < B, found {text!r}'
        raise argparse.ArgumentTypeError(msg) from None
    if not 0 < a < b:
        msg = f'expected 0 < A < B, found {text!r}'
        raise argparse.ArgumentTypeError(msg)
    return a, b


def main() -> None:
    """Run the sections asked for (default: all) in a scratch folder removed after."""
    p = parser(__doc__.splitlines()[0])
    p.add_argument('--sections', default=','.join(SECTIONS),
                   help=f'comma-separated, of {", ".join(SECTIONS)} (default: all)')
    p.add_argument('--repeats', type=int, default=3,
                   help='runs of each fleet command, the shortest taken (default: 3)')
    p.add_argument('--fleet', type=_pair, default=(8, 32), metavar='A,B',
                   help='the two fleets, in copies of bags/lesson_1dof (default: 8,32)')
    p.add_argument('--long', type=_pair, default=(32, 320), metavar='A,B',
                   help='the two long bags, in lessons end to end (default: 32,320)')
    p.add_argument('--before', type=Path, help='fleet: a source tree to compare with, run '
                   "alternately with this checkout's (e.g. a git archive of main)")
    p.add_argument('--long-topics', type=lambda text: [v.strip() for v in text.split(',')],
                   default=list(LONG_BAGS), metavar='LIST',
                   help=f'the long bags, of {", ".join(LONG_BAGS)} (default: both)')
    args = p.parse_args()
    if args.quick:
        args.repeats = 1
    if unknown := [v for v in args.long_topics if v not in LONG_BAGS]:
        p.error(f'--long-topics: unknown {", ".join(unknown)}; known: {", ".join(LONG_BAGS)}')
    chosen = [s.strip() for s in args.sections.split(',') if s.strip()]
    if unknown := [s for s in chosen if s not in SECTIONS]:
        p.error(f'--sections: unknown {", ".join(unknown)}; known: {", ".join(SECTIONS)}')
    header('offline at every size: a fleet of short bags, one long bag')
    with tempfile.TemporaryDirectory(prefix='fleet_scale_') as tmp:
        for name in chosen:
            folder = Path(tmp) / name
            folder.mkdir()
            SECTIONS[name](args, folder)


if __name__ == '__main__':
    main()
