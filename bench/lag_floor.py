"""The floor of a bag's velocity RMSE: the best of each filter, its q and sigma tuned on the truth.

For each joint of a bag with truth (default ``bags/ros2_control_sim_10hz``), the ratio of
velocity RMSE against the truth to finite differences' (what scripts/truth_table.py and
test/test_robot_bags.py bound), for:

- ``tuned``: the model-free filter as ``joint-observer replay BAG`` runs it with no config
  (white_acceleration, or ``--model``; adaptive q), at the q and sigma tune identifies;
- ``oracle <model>``: the plain Kalman filter (no adaptation) of each kinematic model with
  its q and sigma searched on the truth: q over QS times the tuned q, sigma over SIGMAS
  times the tuned sigma, per joint the pair of least velocity RMSE (an oracle: no causal
  filter of that model does better, whatever its tuning);
- ``oracle <model> adaptive``: the same search with the adaptive q of the default;
- ``smoother <model>``: the offline Rauch-Tung-Striebel smoother (``joint-observer
  smooth``) at the oracle filter's q and sigma: a non-causal reference, not a bound on
  causal filters;
- ``switched <model>``: a Kalman filter told by the truth when the joint moves: q_move on
  every step that ends at or after a sample where the true velocity is not 0, up to the
  first still sample after it, q_move x STILL_Q (far below) otherwise, q_move and sigma
  searched as above. Causal in the readings, with the mode an oracle: what a filter of
  still and moving modes (an interacting multiple model, a bank) could reach at best if
  it told the modes apart at once. A plain loop here (``switched_velocity``), not the
  kernel; ``switched white_jerk, 1 sample late``: told each change of mode a sample late;
- ``bank <model>``: a causal filter of still and moving modes from the readings alone (no
  oracle mode): BANK_MEMBERS Kalman filters of q_top x spread^k, the velocity of the one
  whose log-likelihood (averaged over ``window`` samples) is highest, a member ``gap`` below
  it restarted from its state (bench/modes.py's bank, any chain); q_top, spread, window,
  gap and sigma searched on the truth (BANK_GRID). A prototype here, not the kernel.

Every figure is ``replay``'s own against the truth (the 1 s transient left out,
:func:`joint_observer.offline.figures.evaluate`), as in the table of docs/TUNING.md.
Run: ``python bench/lag_floor.py [BAG]``.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from _common import machine, markdown_table, write_marked

from joint_observer.core.compiled import njit
from joint_observer.core.config import parse_observer, registry
from joint_observer.offline.figures import Series, evaluate, load_run
from joint_observer.offline.replay import replay
from joint_observer.offline.smooth_bag import smooth_stream
from joint_observer.offline.streams import joint_stream, read_joint_states
from joint_observer.offline.tuning import KINEMATIC_MODELS, observer_parameters, tune_stream

REPO_ROOT = Path(__file__).resolve().parent.parent
DEFAULT_BAG = REPO_ROOT / 'bags' / 'ros2_control_sim_10hz'
QS = tuple(10.0 ** (k / 2) for k in range(-6, 7))  # times the tuned q: 1e-3 ... 1e3
SIGMAS = (0.5, 1.0, 2.0, 4.0)  # times the tuned sigma
SWITCHED_QS = tuple(10.0 ** (k / 2) for k in range(-2, 9))  # q_move, times the tuned q
STILL_Q = (1e-4, 1e-8)  # q_still / q_move
BANK_MEMBERS = 3
#: the bank's grid: q_top (x tuned q), spread, window (samples), gap (nats), sigma (x tuned)
BANK_GRID = ((1.0, 10.0, 100.0, 1000.0), (1e-2, 1e-4), (2, 3, 5), (2.0, 5.0), (1.0, 2.0, 4.0))


class Bag:
    """One bag read once: its stream, arrays, truth and measured samples."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.topic, self.arrays, self.report = read_joint_states(path)
        self.stream = joint_stream(self.topic, self.arrays, self.report)
        self.data: Any = None

    def params(self, model: str) -> dict[str, Any]:
        """The no-config raw parameters for ``model`` (what replay runs with no config)."""
        return observer_parameters(self.stream, tune_stream(self.stream, model))

    def ratios(self, params: dict[str, Any]) -> np.ndarray:
        """Per joint of the stream: estimate / finite differences, velocity RMSE."""
        config = parse_observer(params)
        result = replay(self.path, config, topic=self.topic, read=(self.arrays, self.report))
        estimated = Series(result.stamps, result.position, result.velocity, result.effort)
        return self.estimate_ratios(config, result.joints, estimated)

    def smoothed_ratios(self, params: dict[str, Any]) -> np.ndarray:
        """Per joint: the smoother's velocity RMSE over finite differences' (same samples)."""
        config = parse_observer(params)
        s = smooth_stream(self.stream, config).smoothed
        estimated = Series(s.stamps, s.state[:, :, 0], s.velocity,
                           np.full(s.velocity.shape, np.nan))
        return self.estimate_ratios(config, config.joints, estimated)

    def estimate_ratios(self, config: Any, joints: tuple[str, ...],  # noqa: ANN401
                        estimated: Series) -> np.ndarray:
        """Per joint: ``estimated``'s velocity RMSE over finite differences' (same samples)."""
        if self.data is None:
            self.data = load_run(self.path, joints, topic=self.topic,
                                 by_index=config.joints_by_index)
        ev = evaluate(replace(self.data, estimated=estimated),
                      sigma=np.sqrt(config.measurement_variance), Ts=1.0 / config.rate)
        return np.array([f.velocity_rmse / f.fd_velocity_rmse for f in ev.joints])


def oracle(bag: Bag, model: str, *, adaptive: bool) -> tuple[np.ndarray, dict[str, Any]]:
    """Per joint the least ratio over the q x sigma grid, and the params that reach it."""
    base = bag.params(model) | {'process_noise_adaptation': adaptive}
    q0, s0 = np.array(base['process_noise']), np.array(base['encoder_noise'])
    best = np.full(len(q0), np.inf)
    q_best, s_best = q0.copy(), s0.copy()
    for qm in QS:
        for sm in SIGMAS:
            ratios = bag.ratios(base | {'process_noise': list(q0 * qm),
                                        'encoder_noise': list(s0 * sm)})
            better = ratios < best
            best[better] = ratios[better]
            q_best[better], s_best[better] = (q0 * qm)[better], (s0 * sm)[better]
    return best, base | {'process_noise': list(q_best), 'encoder_noise': list(s_best)}


def switched_velocity(t: np.ndarray, y: np.ndarray, q: np.ndarray, R: float, n: int
                      ) -> np.ndarray:
    """The filtered velocity of the n-integrator chain with q[k] on the step into sample k.

    From x = [y0, 0, ...], P = diag(R, 1e2, ...) (rad/s, rad/s^2 ... std 10); Ad and Qd of
    the chain in closed form (as core/identification.py's chain_scan).
    """
    from math import factorial

    x = np.zeros(n)
    x[0] = y[0]
    P = np.diag([R] + [1e2] * (n - 1))
    v = np.zeros(len(y))
    for k in range(1, len(y)):
        h = t[k] - t[k - 1]
        A = np.array([[h ** (c - r) / factorial(c - r) if c >= r else 0.0 for c in range(n)]
                      for r in range(n)])
        Q = np.array([[q[k] * h ** (2 * n - 1 - r - c)
                       / (factorial(n - 1 - r) * factorial(n - 1 - c) * (2 * n - 1 - r - c))
                       for c in range(n)] for r in range(n)])
        x, P = A @ x, A @ P @ A.T + Q
        S = P[0, 0] + R
        G = P[:, 0] / S
        x = x + G * (y[k] - x[0])
        P = P - np.outer(G, G) * S
        v[k] = x[1]
    return v


def moving_steps(bag: Bag, late: int = 0) -> np.ndarray:
    """(samples, joints): the steps into each sample that the joint moves on (by the truth).

    A sample whose true velocity is not 0, and the one after it (its step moves too); with
    ``late``, each moving stretch starts and ends that many samples later (told late).
    """
    if bag.data is None:  # the truth is loaded with the first ratios
        bag.ratios(bag.params('white_acceleration'))
    true = bag.data.true
    at = np.clip(np.searchsorted(true.stamp, bag.stream.stamps), 0, len(true.stamp) - 1)
    moving = np.abs(true.velocity[at]) > 1e-9
    moving[1:] |= moving[:-1]
    if late:
        moving = np.concatenate([np.zeros((late, moving.shape[1]), dtype=bool),
                                 moving[:-late]])
    return moving


def fd_in_moves(bag: Bag) -> tuple[np.ndarray, np.ndarray]:
    """Per joint: the share of samples that move, and of finite differences' squared error there.

    Finite differences over the stamps against the truth, after the 1 s transient.
    """
    stamps, y = bag.stream.stamps, bag.stream.position
    true = bag.data.true
    at = np.clip(np.searchsorted(true.stamp, stamps), 0, len(true.stamp) - 1)
    error = np.diff(y, axis=0) / (np.diff(stamps) / 1e9)[:, None] - true.velocity[at][1:]
    keep = stamps[1:] >= stamps[0] + 1_000_000_000
    moving = moving_steps(bag)[1:][keep]
    square = error[keep] ** 2
    return moving.mean(axis=0), (square * moving).sum(axis=0) / square.sum(axis=0)


def switched(bag: Bag, model: str, late: int = 0) -> np.ndarray:
    """Per joint the least ratio of the mode-told filter over q_move x q_still x sigma.

    ``late``: the filter is told each move (and its end) that many samples late.
    """
    n = registry.model_class(model).layout.n
    base = bag.params(model)
    q0, s0 = np.array(base['process_noise']), np.array(base['encoder_noise'])
    config = parse_observer(base)
    stamps = bag.stream.stamps
    t = (stamps - stamps[0]) / 1e9
    moving = moving_steps(bag, late)
    best = np.full(len(q0), np.inf)
    for qm in SWITCHED_QS:
        for still in STILL_Q:
            for sm in SIGMAS:
                velocity = np.stack([switched_velocity(
                    t, bag.stream.position[:, j],
                    np.where(moving[:, j], q0[j] * qm, q0[j] * qm * still),
                    float((s0[j] * sm) ** 2), n) for j in range(len(q0))], axis=1)
                estimated = Series(stamps, bag.stream.position, velocity,
                                   np.full(velocity.shape, np.nan))
                best = np.minimum(best, bag.estimate_ratios(config, config.joints, estimated))
    return best


BEGIN, END = '<!-- bench/lag_floor.py -->', '<!-- /bench/lag_floor.py -->'
HEADING = '## The floor of ros2_control_sim_10hz'


@njit
def bank_velocity(t_ns: np.ndarray, y: np.ndarray, qs: np.ndarray, R: float, window: float,  # noqa: C901 - one compiled loop
                  gap: float, n: int, out: np.ndarray) -> None:
    """The bank of n-integrator chains of noise ``qs``: each sample the likeliest's velocity.

    Each member from x = [y0, 0, ...], P = diag(R, 1, ...); its log-likelihood
    -(ln S + e^2 / S) averaged over ``window`` samples (a running mean of weight 1 / window);
    a member more than ``gap`` below the best takes the best one's state (it does not lag on).
    """
    M = qs.shape[0]
    fact = np.ones(2 * n)
    for i in range(1, 2 * n):
        fact[i] = fact[i - 1] * i
    x = np.zeros((M, n))
    P = np.zeros((M, n, n))
    L = np.zeros(M)
    for m in range(M):
        x[m, 0] = y[0]
        P[m, 0, 0] = R
        for i in range(1, n):
            P[m, i, i] = 1.0
    A = np.zeros((n, n))
    Q = np.zeros((n, n))
    out[0] = 0.0
    for k in range(1, t_ns.shape[0]):
        h = (t_ns[k] - t_ns[k - 1]) * 1e-9
        for r in range(n):
            for c in range(n):
                A[r, c] = h ** (c - r) / fact[c - r] if c >= r else 0.0
                e = 2 * n - 1 - r - c
                Q[r, c] = h ** e / (fact[n - 1 - r] * fact[n - 1 - c] * e)
        best, best_m = -1e300, 0
        for m in range(M):
            xp = A @ x[m]
            Pp = A @ P[m] @ A.T + qs[m] * Q
            S = Pp[0, 0] + R
            nu = y[k] - xp[0]
            G = Pp[:, 0] / S
            x[m] = xp + G * nu
            P[m] = Pp - np.outer(G, G) * S
            L[m] += (-(np.log(S) + nu * nu / S) - L[m]) / window
            if L[m] > best:
                best, best_m = L[m], m
        out[k] = x[best_m, 1]
        for m in range(M):
            if L[m] < best - gap:
                x[m] = x[best_m]
                L[m] = best - gap


def bank(bag: Bag, model: str) -> np.ndarray:
    """Per joint the least ratio of the bank over BANK_GRID."""
    from itertools import product

    n = registry.model_class(model).layout.n
    base = bag.params(model)
    q0, s0 = np.array(base['process_noise']), np.array(base['encoder_noise'])
    config = parse_observer(base)
    stamps, y = bag.stream.stamps, bag.stream.position
    best = np.full(len(q0), np.inf)
    for top, spread, window, gap, sm in product(*BANK_GRID):
        velocity = np.zeros_like(y)
        for j in range(len(q0)):
            qs = q0[j] * top * spread ** np.arange(BANK_MEMBERS - 1, -1, -1.0)
            bank_velocity(stamps, np.ascontiguousarray(y[:, j]), qs, float((s0[j] * sm) ** 2),
                          float(window), gap, n, velocity[:, j])
        estimated = Series(stamps, y, velocity, np.full(velocity.shape, np.nan))
        best = np.minimum(best, bag.estimate_ratios(config, config.joints, estimated))
    return best


def main(argv: list[str] | None = None) -> int:
    """Print the table of floors per joint (markdown); ``--doc FILE`` writes it there too."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('bag', nargs='?', type=Path, default=DEFAULT_BAG)
    parser.add_argument('--doc', type=Path, metavar='FILE',
                        help=f'write the table into FILE (section "{HEADING}", its markers)')
    args = parser.parse_args(argv)
    bag = Bag(args.bag)
    columns: dict[str, np.ndarray] = {
        'tuned white_acceleration': bag.ratios(bag.params('white_acceleration')),
        'tuned white_jerk': bag.ratios(bag.params('white_jerk')),
    }
    for model in KINEMATIC_MODELS:
        plain, params = oracle(bag, model, adaptive=False)
        columns[f'oracle {model}'] = plain
        columns[f'oracle {model} adaptive'] = oracle(bag, model, adaptive=True)[0]
        columns[f'smoother {model}'] = bag.smoothed_ratios(params)
        columns[f'switched {model}'] = switched(bag, model)
    columns['switched white_jerk, 1 sample late'] = switched(bag, 'white_jerk', late=1)
    for model in KINEMATIC_MODELS:
        columns[f'bank {model}'] = bank(bag, model)
    time_moving, fd_moving = fd_in_moves(bag)
    order = np.argsort(bag.stream.joints)
    rows = [[f'`{bag.stream.joints[j]}`', f'{time_moving[j]:.1%}', f'{fd_moving[j]:.1%}',
             *(f'{c[j]:.3g}' for c in columns.values())] for j in order]
    lines = markdown_table(['joint', 'samples moving', "fd's squared error there", *columns],
                           rows)
    command = 'python bench/lag_floor.py' + (f' --doc {args.doc}' if args.doc else '')
    intro = (f'Produced by `{command}` on `{bag.path.name}`: velocity RMSE against the '
             f"truth over finite differences' (the ratio of the table above), per joint; q "
             f'over {QS[0]:g} to '
             f'{QS[-1]:g} times the tuned q, sigma over {", ".join(f"{m:g}" for m in SIGMAS)} '
             'times the tuned sigma (the columns are named in the docstring of '
             'bench/lag_floor.py).')
    print(intro, *lines, sep='\n')
    if args.doc is not None:
        write_marked(args.doc, BEGIN, END, [intro, '', machine(), '', *lines, ''],
                     heading=[HEADING, ''])
        print(f'written to {args.doc}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
