"""Motion that is not white acceleration: candidates for the default filter, measured.

Seeded test signals of the shapes real joints have (core/plant/simulation.py's stamps and white
acceleration path, and smooth profiles built here), each read by a noisy (and quantized)
encoder:

- ``wheel``: a wheel at a constant 1.3 rad/s that turns (smooth speed changes), 30 Hz;
- ``move_stop``: a joint that moves (minimum-jerk strokes) and stops for long periods, 100 Hz;
- ``white``: the model's own white-acceleration path (q = 1), 100 Hz: the case a single q
  is right for, where a candidate must not lose.

The candidates, each on the q and sigma ``identify_joint`` (what ``joint-observer tune``
runs) finds on the stream itself:

- ``single``: today's filter, the compiled Kalman kernel at the tuned q (``batch``);
- ``adaptive``: the Kalman kernel's adaptive-q mode (``process_noise_adaptation``: q
  lowered while a windowed normalized innovation squared is consistent, raised back when
  not, see docs/TUNING.md);
- ``both ways``: the first rule tried, q also raised above the tuned one (within
  [q / 100, 100 q], NIS band [0.5, 2]; the ``both ways / single`` column);
- ``bank``: several q at once (q x {0.01, 0.1, 1}), the estimate of the member of highest
  log-likelihood over 20 samples, a member 2 below it restarted from its state (the
  package's bank, ``estimator: kalman_bank``, core/estimators/kalman_bank.py);
- ``fd``: finite differences over the stamps.

Each line is velocity RMSE against the truth (rad/s) and its ratio to finite differences',
and CPU per sample (best of 3, a 1-joint stream on a regular grid).
Run: ``python bench/modes.py [--quick] [--doc docs/TUNING.md]``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from _common import figure, header, machine, markdown_table, parser, write_marked
from numpy.typing import NDArray

from joint_observer.core.estimators import kalman_kernel
from joint_observer.core.estimators.kalman import Adaptation, Kalman
from joint_observer.core.estimators.kalman_bank import KalmanBank
from joint_observer.core.identification.noise import identify_joint
from joint_observer.core.models.base import continuous_process_noise
from joint_observer.core.models.white_acceleration import WhiteAcceleration
from joint_observer.core.plant.simulation import jittered_stamps, quantize, white_acceleration_path

Array = NDArray[np.float64]
BANK = (1e-2, 1e-1, 1.0)  # the bank's q, times the tuned q
WINDOW = 20  # samples of the bank's likelihood window
BEGIN, END = '<!-- bench/modes.py -->', '<!-- /bench/modes.py -->'
DOC_HEAD = ['## Motion that is not white acceleration, held samples', '']
DOC_TAIL = [
    ('What it shows and what was chosen. Real joints move and stop, hold a constant speed,'
     ' then turn: one q (what `identify_joint` finds by maximum likelihood over the whole '
     'bag) is a compromise between the still or constant-speed stretches, where a small q '
     'averages the noise longer, and the manoeuvres, where it must be large. Three '
     "candidates were measured on the signals above, each on the tuned q: the kernel's "
     'adaptive q, a bank of q and (not above) an interacting multiple model, left out '
     'because its mode probabilities need exp() in floats that reach the estimate (not '
     'bit-exact on every CPU).'),
    '',
    ('- An adaptive q that may rise above the tuned q (column `both ways`: NIS band [0.5, '
     '2], q within [q/100, 100 q]) is worse than the single q on the wheel and '
     'move-and-stop signals: raising q at a turn adds more noise than the lag it saves.'),
    ('- The shipped rule, `process_noise_adaptation`: q never above the tuned one, lowered'
     ' (/1.02 a sample) while the windowed (`adaptation_window`, 10 samples) normalized '
     'innovation squared is below 0.8, back up x10 a sample while it is above 1.5, down to'
     " q / `adaptation_range` (100). It is in the compiled kernel (the node's and replay's"
     ' one step, + - * / in a fixed order): column `adaptive / single`, better on the '
     'wheel and the noisy move-and-stop, even on the quantized one, within 0.5 % of it on '
     'the white-acceleration path (where one q is right).'),
    ('- The bank (q x {0.01, 0.1, 1}, likeliest over 20 samples, laggards restarted) does '
     "better still (column `bank / single`), at three filters per joint: the package's "
     '`kalman_bank` estimator (core/estimators/kalman_bank.py), the model-free default for '
     'white jerk.'),
    ('- CPU: the adaptive filter takes the exact (Joseph) step every sample, where the '
     'single q takes the steady-state gain; the bank takes the exact step in each of its '
     "members, in a compiled loop over the samples as the filter's (``KalmanBank.batch``, "
     "the loop replay runs). "
     'The machine was loaded (see its load average): the CPU column is an '
     'order of magnitude, not a ranking to the percent.'),
    '',
    ('`joint-observer tune` writes `process_noise_adaptation: true` (the model-free '
     'default of replay and smooth as well); configs without it (config/, bags/) replay as'
     ' before, bit for bit.'),
    '',
    ('On the bags of bags/ with truth (the table "Real robots\' bags with no config", '
     '`python scripts/truth_table.py`, run on this branch: both options on, as tune '
     'writes them): the wheels of diff_drive_30hz 0.594 and 0.607 of finite differences '
     '(0.707 and 0.714 with one q, the table as branch robotbags recorded it), '
     'wheel_base_50hz 0.724 and 0.674 (0.782, 0.730), the held servo 0.239, 0.038 and 0.355 '
     '(0.270, 0.045, 0.288). Its index_2 is not held (a slow quantized joint: its value '
     'changes by one step) and loses with both options on: held_samples is one switch for '
     'every joint, and the adaptation costs this quantized crawl a little. Those figures '
     'are of white_acceleration, the model-free model then; the model-free default now '
     'takes the likelier of white_acceleration and white_jerk (section "The floor of '
     'ros2_control_sim_10hz"), and the table is of that.'),
    '',
    ('Held samples: a driver slower than its topic republishes its last value. '
     '`identification.detect_holding` calls a joint held when at least 30 % of its '
     'readings repeat the one before exactly and its value, when it changes, changes by a '
     'median of 2 quantization steps or more (any change off a lattice): a quantized '
     'encoder repeats too, but only while the joint moves less than a step a sample, so '
     'its value then changes by one step; a sensor with noise never repeats. Run lengths '
     '(their mean and coefficient of variation) and the true update rate are reported, not'
     ' used: a quantized joint at a constant slow speed has periodic runs too. tune prints'
     ' the verdict per joint, identifies a held joint on its new values only and writes '
     '`held_samples: true` when any joint is held; the filter then predicts an exact '
     'repeat (no update), counts it (`held <joint>` in /diagnostics) and fuses the next '
     'new value.'),
]
GAP = 2.0  # a member this far below the best log-likelihood restarts from its state


def smooth_step(s: Array) -> Array:
    """Minimum-jerk 0 -> 1 over s in [0, 1]."""
    s = np.clip(s, 0.0, 1.0)
    return s ** 3 * (10 - 15 * s + 6 * s ** 2)


def wheel(seconds: float, rng: np.random.Generator) -> tuple[Array, Array, Array]:
    """Stamps (ns), true position and velocity of a wheel at 1.3 rad/s that turns, 30 Hz."""
    t_ns = jittered_stamps(30.0, seconds, rng, jitter=0.0)
    t = t_ns / 1e9
    v = np.full(len(t), 1.3045)
    start = 8.0
    while start < seconds - 4:
        dur, to = rng.uniform(0.5, 1.5), rng.uniform(-1.5, 2.0)
        hold = rng.uniform(2.0, 5.0)
        up = smooth_step((t - start) / dur)
        down = smooth_step((t - start - dur - hold) / dur)
        v = v + (to - 1.3045) * (up - down)
        start += 2 * dur + hold + rng.uniform(6.0, 12.0)
    p = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))])
    return t_ns, p, v


def move_stop(seconds: float, rng: np.random.Generator) -> tuple[Array, Array, Array]:
    """A joint that moves (minimum-jerk strokes) and stops for seconds at a time, 100 Hz."""
    t_ns = jittered_stamps(100.0, seconds, rng, jitter=0.0)
    t = t_ns / 1e9
    p, v = np.zeros(len(t)), np.zeros(len(t))
    start = 2.0
    while start < seconds - 3:
        dur, dist = rng.uniform(0.6, 2.0), rng.uniform(-1.5, 1.5)
        s = (t - start) / dur
        p = p + dist * smooth_step(s)
        inside = (s > 0) & (s < 1)
        v = v + np.where(inside, dist / dur * 30 * s ** 2 * (1 - s) ** 2, 0.0)
        start += dur + rng.uniform(3.0, 8.0)
    return t_ns, p, v


def white(seconds: float, rng: np.random.Generator) -> tuple[Array, Array, Array]:
    """The model's own path: white acceleration of q = 1 (rad/s^2)^2 s, 100 Hz."""
    t_ns = jittered_stamps(100.0, seconds, rng, jitter=0.0)
    p, v = white_acceleration_path(t_ns, 1.0, rng)
    return t_ns, p, v


def bank_filter(q: float, sigma: float) -> KalmanBank:
    """The package's bank (core/estimators/kalman_bank.py) of white-acceleration filters.

    Members at q x BANK, the likeliest over WINDOW samples followed, a member GAP below it
    restarted from its state; each from P = diag(sigma^2, 1).
    """
    model = WhiteAcceleration()
    return KalmanBank([model], continuous_process_noise(model, q), sigma ** 2,
                      factors=BANK, window=WINDOW, gap=GAP, initial_velocity_std=1.0)


def run_kalman(t_ns: NDArray[np.int64], y: Array, q: float, sigma: float,
               adaptation: Adaptation | None, *, both_ways: bool = False) -> Array:
    """Velocity of the compiled Kalman kernel at q, sigma: today's, or adapting q.

    ``both_ways``: the first rule tried, q within [q / 100, 100 q], NIS band [0.5, 2],
    x1.25 a step either way, window 20 (the kernel's limits set by hand).
    """
    model = WhiteAcceleration()
    f = Kalman([model], continuous_process_noise(model, q), sigma ** 2,
               steady_state=adaptation is None, adaptation=adaptation)
    if both_ways:
        f._limits[  # noqa: SLF001 - the bench's variant of the kernel's limits
            [kalman_kernel.ALPHA, kalman_kernel.NIS_HIGH, kalman_kernel.NIS_LOW,
             kalman_kernel.SCALE_UP, kalman_kernel.SCALE_DOWN, kalman_kernel.SCALE_MIN,
             kalman_kernel.SCALE_MAX]] = (1 / 20, 2.0, 0.5, 1.25, 1.25, 0.01, 100.0)
    return f.batch(t_ns, y[:, None]).state[:, 0, 1]


def held_servo(seconds: float, rng: np.random.Generator) -> tuple[Array, Array, Array]:
    """Stamps, readings (sigma 1e-3 rad), true velocity: a servo at 3.8 Hz on 25 Hz."""
    t_ns = jittered_stamps(25.0, seconds, rng, jitter=0.0)
    t = t_ns / 1e9
    p, v = 0.8 * np.sin(0.4 * t), 0.32 * np.cos(0.4 * t)
    fresh = np.concatenate([[True], np.diff(np.floor(t * 3.8)) > 0])
    y = p + 1e-3 * rng.standard_normal(len(p))
    return t_ns, y[np.maximum.accumulate(np.where(fresh, np.arange(len(p)), 0))], v


def held_rows(seconds: float) -> list[tuple[str, ...]]:
    """The held servo: each sample fused (today) against held_samples, tuned as tune does."""
    from joint_observer.core.identification.noise import detect_holding

    t_ns, y, v = held_servo(seconds, np.random.default_rng(11))
    holding = detect_holding(t_ns, y)
    new = np.concatenate([[True], np.diff(y) != 0])
    tuned = identify_joint(t_ns[new], y[new])  # tune identifies a held joint on its new values
    model = WhiteAcceleration()
    fd = rmse(np.concatenate([[0.0], np.diff(y) / (np.diff(t_ns) / 1e9)]), v, 30)
    rows = []
    for label, hold in (('every sample fused', False), ('held_samples', True)):
        f = Kalman([model], continuous_process_noise(model, tuned.q), tuned.sigma ** 2,
                   held_samples=hold)
        e = rmse(f.batch(t_ns, y[:, None]).state[:, 0, 1], v, 30)
        figure(f'held/{label.split()[0]}', e / fd, 'x fd', f'velocity RMSE {e:.4g} rad/s, '
               f'held {int(f.held[0])}')
        rows.append((label, f'{holding.repeats:.1%}', f'{holding.update_rate:.3g}',
                     f'{fd:.4g}', f'{e:.4g}', f'{e / fd:.3f}', str(int(f.held[0]))))
    return rows


def write_section(path: Path, lines: list[str]) -> None:
    """Replace this bench's section of ``path`` (between its markers), or append it."""
    write_marked(path, BEGIN, END, lines)


def rmse(a: Array, b: Array, skip: int) -> float:
    return float(np.sqrt(np.mean((a[skip:] - b[skip:]) ** 2)))


def best_of(fn: Callable[[], object], n: int, before: Callable[[], object] = lambda: None
            ) -> float:
    """Best seconds per sample of fn over n samples (3 runs, ``before`` untimed each)."""
    times = []
    for _ in range(3):
        before()
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times) / n


def kernel_cost(t_ns: NDArray[np.int64], y: Array, q: float, sigma: float,
                adaptation: Adaptation | None) -> float:
    """Seconds per sample of the kernel's batch, its tables built (a warm run first)."""
    model = WhiteAcceleration()
    return filter_cost(Kalman([model], continuous_process_noise(model, q), sigma ** 2,
                              steady_state=adaptation is None, adaptation=adaptation), t_ns, y)


def filter_cost(f: Kalman | KalmanBank, t_ns: NDArray[np.int64], y: Array) -> float:
    """Seconds per sample of ``f``'s batch, its tables built (a warm run first)."""
    f.batch(t_ns, y[:, None])
    return best_of(lambda: f.batch(t_ns, y[:, None]), len(y), f.reset)


def main() -> None:
    p = parser(__doc__.split('\n', 1)[0])
    p.add_argument('--doc', type=Path, help='write the tables into this markdown file '
                   '(docs/TUNING.md) between its markers')
    args = p.parse_args()
    header('modes: motion that is not white acceleration')
    seconds = 60.0 if args.quick else 600.0
    shapes = {'wheel': wheel, 'move_stop': move_stop, 'white': white}
    encoders = {'noise 2e-3': (2e-3, 0), 'quantized 4096': (1e-5, 4096)}
    rows = []
    for shape, make in shapes.items():
        for enc, (sigma, counts) in encoders.items():
            rng = np.random.default_rng(7)
            t_ns, p, v = make(seconds, rng)
            y = p + sigma * rng.standard_normal(len(p))
            if counts:
                y = quantize(y[:, None], np.array([float(counts)]))[:, 0]
            tuning = identify_joint(t_ns, y)
            q, s = max(tuning.q, 1e-12), max(tuning.sigma, 1e-9)
            skip = 30
            fd = np.concatenate([[0.0], np.diff(y) / (np.diff(t_ns) / 1e9)])
            single = run_kalman(t_ns, y, q, s, adaptation=None)
            adaptive = run_kalman(t_ns, y, q, s, adaptation=Adaptation())
            both = run_kalman(t_ns, y, q, s, adaptation=Adaptation(), both_ways=True)
            bank = bank_filter(q, s).batch(t_ns, y[:, None]).state[:, 0, 1]
            e = {name: rmse(est, v, skip) for name, est in
                 (('fd', fd), ('single', single), ('adaptive', adaptive), ('both', both),
                  ('bank', bank))}
            label = f'{shape}, {enc}'
            for name in ('single', 'adaptive', 'both', 'bank'):
                figure(f'{shape}/{enc.split()[0]}/{name}', e[name] / e['fd'], 'x fd',
                       f'velocity RMSE {e[name]:.4g} rad/s; x single {e[name] / e["single"]:.3f}')
            rows.append((label, f'{q:.3g}', f'{e["fd"]:.4g}',
                         *(f'{e[k] / e["fd"]:.3f}' for k in ('single', 'adaptive', 'bank')),
                         *(f'{e[k] / e["single"]:.3f}' for k in ('adaptive', 'both', 'bank'))))
    cpu = {'single': kernel_cost(t_ns, y, q, s, None),
           'adaptive': kernel_cost(t_ns, y, q, s, Adaptation()),
           'bank': filter_cost(bank_filter(q, s), t_ns, y)}
    for name, sec in cpu.items():
        figure(f'cpu/{name}', sec * 1e9, 'ns/sample', 'one joint, best of 3')
    held = held_rows(seconds)
    tables = ['', *markdown_table(
        ('signal', 'tuned q', 'fd RMSE (rad/s)', 'single / fd', 'adaptive / fd', 'bank / fd',
         'adaptive / single', 'both ways / single', 'bank / single'), rows), '',
        *markdown_table(('candidate', 'CPU (ns/sample, one joint)'),
                        [(k, f'{v * 1e9:.0f}') for k, v in cpu.items()]), '',
        *markdown_table(('held servo (3.8 Hz on 25 Hz)', 'exact repeats', 'update rate (Hz)',
                         'fd RMSE (rad/s)', 'RMSE (rad/s)', '/ fd', 'held counted'), held), '']
    print('\n'.join(tables))
    if args.doc is not None:
        produced = (f'Produced by `python bench/modes.py --doc {args.doc}` ({seconds:g} s per '
                    'signal).')
        write_section(args.doc, [*DOC_HEAD, produced, '', machine(),
                                 *tables, *DOC_TAIL])
        print(f'written to {args.doc}')


if __name__ == '__main__':
    main()
