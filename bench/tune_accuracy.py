"""Tuning accuracy: identify_joint on simulated white-acceleration joints over a grid.

Each case is one joint ``q'' = w`` (intensity q, (rad/s^2)^2 s) sampled at jittered stamps
(dt = T (1 + U(-0.2, 0.2)), core.simulation.jittered_stamps, exactly discretized) and read
by an encoder with noise sigma (rad), for ``--seconds`` per seed. For each case and seed the
table gives tuned sigma / true, tuned q / true, the standard errors of ln sigma and ln q
identify_joint reports, the velocity RMSE of the kinematic Kalman filter with the tuned
parameters over the one with the true parameters (the first 5 % left out), whether
identify_joint calls the case separable, and the time of one identify_joint. The grid is
the issue's (sigma 1e-4..3e-2, q 0.1..1000, 100 and 1000 Hz) and beyond (sigma 1e-5 and
1e-1, q 1e-2 and 1e4, 50 Hz); the figures are reported, not judged.

``--markdown PATH`` writes the table as markdown with the command that produced it.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
from _common import (
    REPO_ROOT,
    best_time,
    figure,
    header,
    machine,
    markdown_table,
    parser,
    write_doc,
)

from joint_observer.core import compiled
from joint_observer.core.identification.noise import JointTuning, filter_pass, identify_joint
from joint_observer.core.plant.simulation import jittered_stamps, white_acceleration_path

#: docs/TUNING.md from this heading on is written by hand: kept when the table is rewritten
KEPT = '## What the data cannot identify'
SIGMAS = (1e-5, 1e-4, 1e-3, 1e-2, 3e-2, 1e-1)
QS = (1e-2, 0.1, 10.0, 1000.0, 1e4)
RATES = (50.0, 100.0, 1000.0)
QUICK = ((1e-3, 10.0, 100.0), (1e-4, 1000.0, 100.0))


def velocity_rmse(stamps: np.ndarray, y: np.ndarray, v: np.ndarray, q: float,
                  sigma: float) -> float:
    """RMSE (rad/s) of the kinematic filter's velocity with q, sigma; the first 5 % left out."""
    dt = np.diff(stamps) / 1e9
    v_hat = filter_pass(dt, y, q, sigma ** 2)[2]
    skip = len(v_hat) // 20
    return float(np.sqrt(np.mean((v_hat[skip:] - v[2:][skip:]) ** 2)))


def run_case(sigma: float, q: float, rate: float, seed: int, seconds: float
             ) -> tuple[JointTuning, float, float]:
    """(tuning, RMSE ratio, identify time s) of one simulated case."""
    rng = np.random.default_rng([seed, round(rate), round(np.log10(q) * 10) + 100,
                                 round(np.log10(sigma) * 10) + 100])
    stamps = jittered_stamps(rate, seconds, rng)
    p, v = white_acceleration_path(stamps, q, rng)
    y = p + sigma * rng.standard_normal(len(p))
    t0 = time.perf_counter()
    tuning = identify_joint(stamps, y)
    elapsed = time.perf_counter() - t0
    ratio = (velocity_rmse(stamps, y, v, tuning.q, tuning.sigma)
             / velocity_rmse(stamps, y, v, q, sigma))
    return tuning, ratio, elapsed


def identify_time() -> float:
    """Best wall time (s) of identify_joint on 60 s at 1 kHz (sigma 1e-3 rad, q 10)."""
    rng = np.random.default_rng(99)
    stamps = jittered_stamps(1000.0, 60.0, rng)
    p, _ = white_acceleration_path(stamps, 10.0, rng)
    y = p + 1e-3 * rng.standard_normal(len(p))
    identify_joint(stamps[:100], y[:100])  # compiles (or loads) the loop outside the clock
    return best_time(lambda: identify_joint(stamps, y), repeats=3)


def _se(value: float | None) -> str:
    return 'inf' if value is None else f'{value:.3g}'


def main() -> None:
    p = parser(__doc__.splitlines()[0])
    p.add_argument('--seconds', type=float, default=60.0, help='length of each stream (s)')
    p.add_argument('--seeds', type=int, default=3)
    p.add_argument('--markdown', type=Path, help='write the table here as markdown')
    args = p.parse_args()
    header('tune accuracy')
    seconds, seeds = (10.0, 1) if args.quick else (args.seconds, args.seeds)
    cases = QUICK if args.quick else [(s, q, r) for r in RATES for q in QS for s in SIGMAS]
    columns = ('sigma rad', 'q', 'rate Hz', 'seed', 'sigma/true', 'q/true', 'se ln sigma',
               'se ln q', 'RMSE ratio', 'separable', 'time s')
    rows = []
    print('  '.join(f'{c:>11}' for c in columns))
    for sigma, q, rate in cases:
        for seed in range(seeds):
            tuning, ratio, elapsed = run_case(sigma, q, rate, seed, seconds)
            row = (f'{sigma:g}', f'{q:g}', f'{rate:g}', str(seed), f'{tuning.sigma / sigma:.3f}',
                   f'{tuning.q / q:.3f}', _se(tuning.se_log_sigma), _se(tuning.se_log_q),
                   f'{ratio:.4f}', 'yes' if tuning.separable else 'no', f'{elapsed:.3f}')
            rows.append((row, f'sigma {sigma:g}, q {q:g}, {rate:g} Hz, seed {seed}: '
                         f'{tuning.note}' if tuning.note else ''))
            print('  '.join(f'{c:>11}' for c in row))
            sys.stdout.flush()
    ratios = [float(r[0][8]) for r in rows]
    figure('tune accuracy: cases', len(rows))
    figure('tune accuracy: not separable', sum(r[0][9] == 'no' for r in rows))
    figure('tune accuracy: worst RMSE ratio', max(ratios), '', 'tuned / true parameters')
    figure('tune accuracy: compiled loop', int(compiled.COMPILED), '', '1: numba, 0: Python')
    speed = identify_time()
    figure('identify_joint 60 s at 1 kHz', speed, 's',
           f'best of 3, {"numba" if compiled.COMPILED else "Python loop (NUMBA_DISABLE_JIT=1)"}')
    if args.markdown:
        write_markdown(args.markdown, columns, rows, seconds, seeds, speed)


def summary(rows: list[tuple[tuple[str, ...], str]]) -> list[str]:
    """Markdown: seeds called separable per case, rate and q down, sigma across."""
    sigmas = list(dict.fromkeys(row[0] for row, _ in rows))
    cells: dict[tuple[str, str, str], list[bool]] = {}
    for row, _ in rows:
        cells.setdefault((row[2], row[1], row[0]), []).append(row[9] == 'yes')
    keys = list(dict.fromkeys((row[2], row[1]) for row, _ in rows))
    lines = ['## Separable seeds per case', '',
             '| rate Hz | q | ' + ' | '.join(f'sigma {s}' for s in sigmas) + ' |',
             '|' + '---|' * (len(sigmas) + 2)]
    for rate, q in keys:
        marks = [cells.get((rate, q, s), []) for s in sigmas]
        lines.append(f'| {rate} | {q} | ' + ' | '.join(f'{sum(m)}/{len(m)}' for m in marks)
                     + ' |')
    return [*lines, '']


def write_markdown(path: Path, columns: tuple[str, ...], rows: list[tuple[tuple[str, ...], str]],
                   seconds: float, seeds: int, speed: float) -> None:
    """The table as markdown, headed by the command and the machine."""
    command = ' '.join(['python', *sys.argv])
    notes = [note for _, note in rows if note]
    lines = [
        '# Tuning accuracy',
        '',
        (f'Produced by `{command}` (bench/tune_accuracy.py; {seconds:g} s per stream, '
        f'{seeds} seed(s) per case).'),
        '',
        f'{machine()}',
        '',
        ('Each row: a white-acceleration joint at jittered stamps (dt = T (1 + U(-0.2, 0.2))), '
        'encoder noise sigma, identified by '
        '`joint_observer.core.identification.noise.identify_joint`. '
        'RMSE ratio: velocity RMSE of the kinematic Kalman filter with the tuned (q, sigma) '
        "over the one with the true (q, sigma). separable: identify_joint's own verdict "
        '(sigma within 20 % and q within a factor 1.5 at three of its standard errors).'),
        '',
        *summary(rows),
        '## Every case',
        '',
        *markdown_table(columns, (row for row, _ in rows)),
        '',
        (f'One identify_joint on 60 s at 1 kHz: {speed:.3g} s (best of 3, '
        f'{"numba" if compiled.COMPILED else "Python loop"}).'),
        '',
        '## Notes of the cases not separable',
        '',
        *(f'- {note}' for note in notes),
        '',
    ]
    # the sections written by hand after the table (with their own commands) are kept
    old = path if path.is_absolute() else REPO_ROOT / path
    text = old.read_text(encoding='utf-8') if old.exists() else ''
    if KEPT in text:
        lines.append(text[text.index(KEPT):].rstrip('\n') + '\n')
    write_doc(path, lines)


if __name__ == '__main__':
    main()
