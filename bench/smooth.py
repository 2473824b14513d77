"""The RTS smoother: smoothed / filter velocity RMSE per scenario against theory, and speed.

Accuracy: per scenario of the tuning grid (bench/tune_accuracy.py: sigma, q, rate), one
joint at jittered stamps (dt = T (1 + U(-0.2, 0.2)), on whole microseconds) read with
noise sigma, smoothed by ``joint_observer.core.smoothing.rts.smooth`` with the true q and
sigma, for the 2-state model (white acceleration, a white-acceleration path) and the
3-state one (white jerk, a white-jerk path, q as the jerk intensity). Each row: the
velocity RMSE of the smoothed estimate over the forward filter's (the same pass), the
first and last 5 % left out, and the steady-state theory ``sqrt(Ps_vv / P_vv)`` at the
nominal period (``core.smoother.steady_state_smoothed``).

Speed: ``smooth`` on a 7-joint 1 kHz jittered log, messages (7 joints each) per second
and CPU time per message, against the package's time-varying Kalman filter
(``Kalman(steady_state=False).batch``) in the same process.

``--markdown PATH`` writes the accuracy table with the command that produced it.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
from _common import best_time, figure, header, machine, markdown_table, parser, write_doc
from tune_accuracy import QS, RATES, SIGMAS

from joint_observer.core import compiled
from joint_observer.core.estimators.kalman import Kalman
from joint_observer.core.models.white_acceleration import WhiteAcceleration
from joint_observer.core.models.white_jerk import WhiteJerk
from joint_observer.core.plant.simulation import (
    jittered_stamps,
    white_acceleration_path,
    white_jerk_path,
)
from joint_observer.core.smoothing.rts import smooth, steady_state_smoothed

QUICK = ((1e-3, 10.0, 100.0), (1e-4, 1000.0, 1000.0))
TIMEOUT_NS = 10**9


def kalman_of(n: int, q: float, sigma: float, joints: int = 1) -> Kalman:
    """The time-varying filter of the n-state kinematic model with noise q, sigma."""
    model = WhiteAcceleration() if n == 2 else WhiteJerk()
    return Kalman([model] * joints, model.process_noise(q), sigma ** 2, steady_state=False)


def run_case(n: int, sigma: float, q: float, rate: float, samples: int) -> tuple[float, float]:
    """(measured smoothed / filter velocity RMSE, steady-state theory) of one scenario."""
    rng = np.random.default_rng([n, round(rate), round(np.log10(q) * 10) + 100,
                                 round(np.log10(sigma) * 10) + 100])
    # on whole microseconds: the filters discretize at dt rounded to 1 us (dt_key), which
    # for the fast white-jerk paths (|qdot| ~ 1e3 rad/s) would act as an encoder error
    stamps = jittered_stamps(rate, samples / rate, rng) // 1000 * 1000
    if n == 2:
        position, velocity = white_acceleration_path(stamps, q, rng)
    else:
        x = white_jerk_path(stamps, q, rng)
        position, velocity = x[:, 0], x[:, 1]
    y = position + sigma * rng.standard_normal(len(position))
    kalman = kalman_of(n, q, sigma)
    result = smooth(kalman, stamps, y[:, None], timeout_ns=TIMEOUT_NS)
    keep = slice(len(y) // 20, len(y) - len(y) // 20)

    def rmse(v: np.ndarray) -> float:
        return float(np.sqrt(np.mean((v[keep] - velocity[keep]) ** 2)))

    measured = rmse(result.state[:, 0, 1]) / rmse(result.filtered_velocity[:, 0])
    Ad, _, Qd = kalman.matrices_at(round(1e9 / rate))
    P, Ps = steady_state_smoothed(Ad[0], Qd[0], sigma ** 2)
    return measured, float(np.sqrt(Ps[1, 1] / P[1, 1]))


def speed(seconds: float, joints: int = 7, rate: float = 1000.0) -> None:
    """Messages per second of smooth() on a jittered log, with its baselines."""
    rng = np.random.default_rng(5)
    stamps = jittered_stamps(rate, seconds, rng)
    y = np.column_stack([white_acceleration_path(stamps, 10.0, rng)[0] for _ in range(joints)])
    y += 1e-3 * rng.standard_normal(y.shape)
    T = len(stamps)
    for n in (2, 3):
        kalman = kalman_of(n, 10.0, 1e-3, joints)
        smooth(kalman, stamps[:200], y[:200], timeout_ns=TIMEOUT_NS)  # compile outside the clock
        cpu0 = time.process_time()
        wall = best_time(lambda k=kalman: smooth(k, stamps, y, timeout_ns=TIMEOUT_NS), repeats=3)
        cpu = (time.process_time() - cpu0) / 3
        figure(f'smooth {n} states, {joints} joints {rate:g} Hz', T / wall, 'msg/s',
               f'{T} messages, best of 3; CPU {1e6 * cpu / T:.3g} us per message')
        figure(f'smooth {n} states: 1 h at 1 kHz ({joints} joints)', 3.6e6 / (T / wall), 's',
               'extrapolated from the rate above')
        figure(f'smooth {n} states: working memory per joint', T * (n + n * n) * 8 / 1e6, 'MB',
               'filtered x and P of one joint, T (n + n^2) floats')
        m = min(T, 5000)
        baseline = kalman_of(n, 10.0, 1e-3, joints)
        base = best_time(lambda b=baseline, m=m: (b.reset(), b.batch(stamps[:m], y[:m])),
                         repeats=1)
        figure(f'smooth / Kalman.batch {n} states (time-varying)', (T / wall) / (m / base), 'x',
               f'messages/s ratio; Kalman.batch on the first {m} messages, same process')


def main() -> None:
    p = parser(__doc__.splitlines()[0])
    p.add_argument('--samples', type=int, default=20000, help='samples per scenario')
    p.add_argument('--seconds', type=float, default=300.0, help='length of the speed log (s)')
    p.add_argument('--markdown', type=Path, help='write the accuracy table here as markdown')
    args = p.parse_args()
    header('smooth')
    samples, seconds = (4000, 10.0) if args.quick else (args.samples, args.seconds)
    cases = QUICK if args.quick else [(s, q, r) for r in RATES for q in QS for s in SIGMAS]
    columns = ('sigma rad', 'q', 'rate Hz', '2: measured', '2: theory', '3: measured',
               '3: theory')
    rows = []
    print('  '.join(f'{c:>11}' for c in columns))
    for sigma, q, rate in cases:
        two, three = run_case(2, sigma, q, rate, samples), run_case(3, sigma, q, rate, samples)
        row = (f'{sigma:g}', f'{q:g}', f'{rate:g}', *(f'{v:.3f}' for v in (*two, *three)))
        rows.append(row)
        print('  '.join(f'{c:>11}' for c in row))
        sys.stdout.flush()
    for n, col in ((2, 3), (3, 5)):
        measured = [float(r[col]) for r in rows]
        theory = [float(r[col + 1]) for r in rows]
        figure(f'smoothed / filter RMSE {n} states: worst', max(measured), '',
               f'theory {min(theory):.3f}..{max(theory):.3f}')
        figure(f'smoothed / filter RMSE {n} states: measured / theory', max(
            m / t for m, t in zip(measured, theory, strict=True)), '', 'worst scenario')
    figure('smooth: compiled kernels', int(compiled.COMPILED), '', '1: numba, 0: Python')
    speed(seconds)
    if args.markdown:
        write_markdown(args.markdown, columns, rows, samples)


def write_markdown(path: Path, columns: tuple[str, ...], rows: list[tuple[str, ...]],
                   samples: int) -> None:
    """The accuracy table as markdown, headed by the command and the machine."""
    command = ' '.join(['python', *sys.argv])
    lines = [
        '# Smoother accuracy',
        '',
        f'Produced by `{command}` (bench/smooth.py; {samples} samples per scenario).',
        '',
        machine(),
        '',
        ('Each row: smoothed / filter velocity RMSE (the same forward pass; first and last '
         '5 % left out) on a simulated joint at jittered stamps with the true q and sigma, '
         "and the steady-state theory sqrt(Ps_vv / P_vv) at the nominal period. '2': white "
         "acceleration (q in (rad/s^2)^2 s); '3': white jerk (q in (rad/s^3)^2 s)."),
        '',
        *markdown_table(columns, rows),
        '',
    ]
    write_doc(path, lines)


if __name__ == '__main__':
    main()
