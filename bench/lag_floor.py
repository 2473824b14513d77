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
  oracle mode): the package's bank (``estimator: kalman_bank``,
  core/estimators/kalman_bank.py, as replay runs it) of BANK_MEMBERS Kalman filters of
  q_top x spread^k, the velocity of the one whose log-likelihood (averaged over ``window``
  samples) is highest, a member ``gap`` below it restarted from its state; q_top, spread,
  window, gap and sigma searched on the truth (BANK_GRID).

``--rules``: the bank's parameters set from the tuning alone (no truth), on every bag of
bags/ with truth (scripts/truth_table.py's): per rule of RULE_GRID (q_top = the tuned q x a
factor, the spread, window and gap fixed; R the no-config filter's measurement variance,
the tuned sigma^2 plus the quantization's D^2 / 12; the model the no-config default's), per
bag the worst ratio over its bound (at most 1 on every joint: within test/test_robot_bags.py's
bounds), and per joint the no-config replay's ratio beside the bank's at RULE.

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

from joint_observer.core.config import parse_observer, registry
from joint_observer.core.estimators.kalman_bank import KalmanBank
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
#: the rules from the tuning alone: q_top (x tuned q), spread, window (samples), gap (nats)
RULE_GRID = BANK_GRID[:4]
RULE = (10.0, 1e-2, 5, 5.0)  # the rule whose neighbours (window 3-5, gap 2-5) all keep the bounds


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
                      sigma=np.sqrt(config.noise.R), Ts=1.0 / config.rate)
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


def bank_params(params: dict[str, Any], top: float, spread: float, window: float,
                gap: float) -> dict[str, Any]:
    """``params`` with the package's bank (core.estimators.kalman_bank) of BANK_MEMBERS members.

    The members' process noises: the joint's process_noise times top, top x spread, ...,
    top x spread^(BANK_MEMBERS - 1) (the order of the bank's default factors).
    """
    factors = [top * spread ** k for k in range(BANK_MEMBERS)]
    return params | {'estimator': KalmanBank.name, 'bank_factors': factors,
                     'bank_window': float(window), 'bank_gap': float(gap),
                     'outlier_threshold': 0.0}


def bank(bag: Bag, model: str) -> np.ndarray:
    """Per joint the least ratio of the bank over BANK_GRID."""
    from itertools import product

    base = bag.params(model)
    s0 = np.array(base['encoder_noise'])
    best = np.full(len(s0), np.inf)
    for top, spread, window, gap, sm in product(*BANK_GRID):
        params = bank_params(base | {'encoder_noise': list(s0 * sm)}, top, spread, window, gap)
        best = np.minimum(best, bag.ratios(params))
    return best


def rule_search() -> tuple[list[str], list[str]]:
    """The tables of ``--rules``: per rule the worst ratio / bound per bag; per joint at RULE."""
    from itertools import product

    sys.path.insert(0, str(REPO_ROOT / 'scripts'))
    import truth_table

    from joint_observer.offline.tuning import tune_model

    rules = list(product(*RULE_GRID))
    worst: dict[str, list[float]] = {}
    grip: list[float] = []
    joint_rows: list[list[str]] = []
    for path in truth_table.bags_with_truth():
        bag = Bag(path)
        params = observer_parameters(bag.stream, tune_model(bag.stream).tunings)
        config = parse_observer(params)
        now = bag.ratios(params)
        bound = np.where(truth_table.above_quantization(path, config.joints), 0.5, 1.0)
        gripper = np.array(['knuckle' in j for j in config.joints])
        worst[path.name] = []
        for i, (top, spread, window, gap) in enumerate(rules):
            ratios = bag.ratios(bank_params(params, top, spread, window, gap))
            worst[path.name].append(float((ratios / bound).max()))
            if gripper.any():
                grip.append(float(ratios[gripper].max()))
            if rules[i] == RULE:
                joint_rows += [[f'`{path.name}`', config.model.name, f'`{config.joints[j]}`',
                                f'{bound[j]:g}', f'{now[j]:.3g}', f'{ratios[j]:.3g}']
                               for j in np.argsort(config.joints)]
        print(path.name, 'done', file=sys.stderr)
    rows = [[f'{top:g}', f'{spread:g}', f'{window}', f'{gap:g}',
             *(f'{w[i]:.2f}' for w in worst.values()),
             f'{grip[i]:.2f}' if grip else '', 'yes' if max(w[i] for w in worst.values()) <= 1
             else 'no'] for i, (top, spread, window, gap) in enumerate(rules)]
    search = markdown_table(['q_top / tuned q', 'spread', 'window', 'gap', *worst,
                             'gripper (max ratio)', 'every joint within'], rows)
    per_joint = markdown_table(['bag', 'model', 'joint', 'bound', 'no-config replay',
                                f'bank at {RULE}'], joint_rows)
    return search, per_joint


RULES_BEGIN = '<!-- bench/lag_floor.py --rules -->'
RULES_END = '<!-- /bench/lag_floor.py --rules -->'
RULES_HEADING = '### A rule for the bank from the tuning alone'


def main(argv: list[str] | None = None) -> int:
    """Print the table of floors per joint (markdown); ``--doc FILE`` writes it there too."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('bag', nargs='?', type=Path, default=DEFAULT_BAG)
    parser.add_argument('--doc', type=Path, metavar='FILE',
                        help=f'write the table into FILE (section "{HEADING}", its markers)')
    parser.add_argument('--rules', action='store_true',
                        help='the rule search on every bag with truth (section '
                        f'"{RULES_HEADING}")')
    args = parser.parse_args(argv)
    if args.rules:
        search, per_joint = rule_search()
        command = 'python bench/lag_floor.py --rules' + (f' --doc {args.doc}' if args.doc
                                                         else '')
        intro = (f'Produced by `{command}`: per rule, per bag of bags/ with truth, the worst '
                 "over its joints of the bank's ratio (velocity RMSE over finite differences', "
                 "against the truth) over the joint's bound (1.0, or 0.5 above quantization): "
                 'at most 1 keeps every joint within it; `gripper`: the worst of the four '
                 "knuckles of ros2_control_sim_10hz (bound 0.5). Then per joint the no-config "
                 f'replay beside the bank at the rule {RULE} (q_top, spread, window, gap).')
        print(intro, *search, '', *per_joint, sep='\n')
        if args.doc is not None:
            write_marked(args.doc, RULES_BEGIN, RULES_END,
                         [intro, '', machine(), '', *search, '', *per_joint, ''],
                         heading=[RULES_HEADING, ''])
        return 0
    bag = Bag(args.bag)
    columns: dict[str, np.ndarray] = {
        'tuned white_acceleration': bag.ratios(bag.params('white_acceleration')),
        'tuned white_jerk': bag.ratios(bag.params('white_jerk')),
    }
    for model in KINEMATIC_MODELS:
        ratios, params = oracle(bag, model, adaptive=False)
        columns[f'oracle {model}'] = ratios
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
