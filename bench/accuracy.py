"""Accuracy: velocity (and acceleration) RMSE of the estimators against theory, and filterpy.

The lesson's joint (d = 0.5 1/s, b = 1 rad/s^2 per N m) is simulated by
core.simulation.JointSimulator at 1 kHz (zoh) with white acceleration noise of intensity q
(the Kalman model's own: Qd from white_acceleration_noise(q)) and encoder noise sigma,
driven by a known torque u = 0.5 sin(pi t) N m. Each estimator runs on the samples through
Estimator.batch; the first ``--settle`` seconds are left out.

Figures (each is RMSE / theory, so 1 means "as predicted"):

- Kalman (steady state): RMSE over sqrt(P_vv), P the DARE's filtered covariance; the
  optimum a linear estimator can reach.
- Luenberger L = [5 6] (zoh): RMSE over the Lyapunov-predicted std
  (core.analysis: Sigma = F Sigma F' + Gy R Gy' + Qd).
- finite differences: RMSE over sqrt(2) sigma / Ts.
- filterpy.kalman.KalmanFilter (F = Ad, H = C, Q = Qd, R = sigma^2, B = Bd, same x0 and
  P0, predict/update per sample) on the same samples: largest per-sample state difference
  to our time-varying Kalman(steady_state=False), which runs the same recursion (the
  steady-state filter differs from it by design during the transient), and samples/s of
  filterpy and of ours (update loop and batch; each estimator's matrices computed before
  the clock starts, as filterpy is handed its matrices).

- White jerk: a joint of ``q''' = w`` simulated exactly (core.simulation.white_jerk_path,
  ``--jerk-q``, ``--jerk-sigma``) through the steady-state Kalman filter on the same
  model (core.models.WhiteJerk): acceleration RMSE over sqrt(P_aa) and velocity RMSE over
  sqrt(P_vv) of the DARE, pooled over seeds, with the ratio's sampling error from 100
  batch means of the squared errors (which are correlated over tens of samples).

``--plot PATH`` also sweeps sigma and writes RMSE against sigma for the three estimators
with their theory lines (docs/velocity_rmse_vs_sigma.png).
"""

from __future__ import annotations

import time

import numpy as np
from _common import best_time, figure, header, parser

from joint_observer.core.closed_loop.analysis import analyze
from joint_observer.core.config import parse_observer
from joint_observer.core.estimators import Estimator, FiniteDifference, Kalman, Luenberger
from joint_observer.core.linear.design import steady_state_kalman, white_acceleration_noise
from joint_observer.core.linear.system import discretize_process_noise
from joint_observer.core.models.damped_joint import joint_model
from joint_observer.core.models.white_jerk import WhiteJerk
from joint_observer.core.plant.simulation import JointSimulator, white_jerk_path

DT_NS = 1_000_000
DT = DT_NS / 1e9
MODEL = joint_model(0.5, 1.0)
L_LESSON = (5.0, 6.0)


def simulate(seed: int, seconds: float, sigma: np.ndarray, q: float
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Stamps (T,) ns, encoder Y, true velocity V, effort U (T, J): one joint per sigma.

    U[k] is the torque held during the period that ends at sample k (U[0] = 0).
    """
    J, T = len(sigma), round(seconds / DT)
    sim = JointSimulator([MODEL] * J, dt=DT, encoder_noise=sigma, process_noise=q, seed=seed)
    Y, V, U = np.empty((T, J)), np.empty((T, J)), np.zeros((T, J))
    for k in range(T):
        Y[k], V[k] = sim.measure(), sim.velocity
        if k + 1 < T:
            U[k + 1] = 0.5 * np.sin(np.pi * k * DT)
            sim.step(U[k + 1])
    return (np.arange(1, T + 1, dtype=np.int64) * DT_NS), Y, V, U


def estimators(sigma: np.ndarray, q: float) -> dict[str, Estimator]:
    """The three estimators for one joint per sigma, discretized zoh like the plant."""
    J = len(sigma)
    return {
        'kalman': Kalman([MODEL] * J, white_acceleration_noise(q), sigma ** 2),
        'luenberger': Luenberger([MODEL] * J, L_LESSON),
        'finite_difference': FiniteDifference([MODEL] * J),
    }


def theory(sigma: np.ndarray, q: float) -> dict[str, np.ndarray]:
    """Predicted velocity std (rad/s) per sigma, from core.analysis.

    One single-joint analysis per sigma: analyze() on N joints discretizes all N for each
    joint (N^2 Riccati solutions), which at 60 joints takes seconds.
    """
    joints = [analyze(parse_observer({
        'joints': ['joint1'], 'model': 'damped_joint', 'estimator': 'luenberger',
        'discretization': 'zoh',
        'rate': 1.0 / DT, 'encoder_noise': [float(s)], 'process_noise': [float(q)],
        'observer_gain': list(L_LESSON)}))[0] for s in sigma]
    return {'kalman': np.array([j.kalman_velocity_std for j in joints]),
            'luenberger': np.array([j.luenberger_velocity_std for j in joints]),
            'finite_difference': np.array([j.fd_velocity_std for j in joints])}


def rmse(stamps: np.ndarray, Y: np.ndarray, V: np.ndarray, U: np.ndarray, estimator: Estimator,
         settle: int) -> np.ndarray:
    """Velocity RMSE per joint (rad/s) after ``settle`` samples."""
    est = estimator.batch(stamps, Y, U)
    return np.sqrt(np.mean((est.velocity[settle:] - V[settle:]) ** 2, axis=0))


def accuracy(seeds: int, seconds: float, settle: float, sigma: float, q: float) -> None:
    """The headline ratios, pooled over seeds (mean square over all seeds' samples)."""
    s = np.array([sigma])
    predicted = theory(s, q)
    k0 = round(settle / DT)
    squares: dict[str, list[float]] = {name: [] for name in predicted}
    for seed in range(seeds):
        stamps, Y, V, U = simulate(seed, seconds, s, q)
        for name, est in estimators(s, q).items():
            squares[name].append(float(rmse(stamps, Y, V, U, est, k0)[0] ** 2))
    print(f'{seeds} seeds x {seconds:g} s at 1 kHz, sigma {sigma:g} rad, q {q:g} (rad/s^2)^2 s, '
          f'first {settle:g} s left out')
    what = {'kalman': 'sqrt(P_vv) of the DARE', 'luenberger': 'Lyapunov std of L = [5 6]',
            'finite_difference': 'sqrt(2) sigma / Ts'}
    for name, values in squares.items():
        value = float(np.sqrt(np.mean(values)))
        per_seed = np.sqrt(values) / predicted[name][0]
        figure(f'{name} velocity RMSE', value, 'rad/s', f'theory {predicted[name][0]:.5g}')
        figure(f'{name} RMSE / theory', value / predicted[name][0], '',
               f'{what[name]}; per seed {per_seed.min():.3f}..{per_seed.max():.3f}, '
               f'seed spread (std/sqrt(n)) {per_seed.std(ddof=1) / np.sqrt(seeds):.3f}')


def jerk_accuracy(seeds: int, seconds: float, settle: float, sigma: float, q: float, *,
                  blocks: int = 100) -> None:
    """White-jerk Kalman filter: acceleration and velocity RMSE / sqrt(diag P) of the DARE."""
    model = WhiteJerk()
    design = steady_state_kalman(model.discretize(DT), model.discrete_process_noise(q, DT),
                                 [[sigma ** 2]])
    k0 = round(settle / DT)
    squares: dict[int, list[np.ndarray]] = {1: [], 2: []}
    for seed in range(seeds):
        rng = np.random.default_rng([seed, 3])
        stamps = np.arange(round(seconds / DT), dtype=np.int64) * DT_NS
        x = white_jerk_path(stamps, q, rng)
        y = x[:, 0] + sigma * rng.standard_normal(len(stamps))
        est = Kalman([model], model.process_noise(q), sigma ** 2).batch(
            stamps, y[:, None], np.zeros((len(y), 1)))
        for column, values in squares.items():
            values.append((est.state[k0:, 0, column] - x[k0:, column]) ** 2)
    print(f'white jerk: {seeds} seeds x {seconds:g} s at 1 kHz, sigma {sigma:g} rad, '
          f'q {q:g} (rad/s^3)^2 s, first {settle:g} s left out')
    for column, (name, unit, label) in {1: ('velocity', 'rad/s', 'P_vv'),
                                        2: ('acceleration', 'rad/s^2', 'P_aa')}.items():
        e2 = np.concatenate(squares[column])
        mean = float(np.mean(e2))
        means = e2[:len(e2) // blocks * blocks].reshape(blocks, -1).mean(axis=1)
        error = 0.5 * float(np.std(means, ddof=1)) / np.sqrt(blocks) / mean
        theory_std = float(np.sqrt(design.P[column, column]))
        figure(f'white_jerk kalman {name} RMSE', np.sqrt(mean), unit,
               f'theory sqrt({label}) {theory_std:.5g}')
        figure(f'white_jerk kalman {name} RMSE / theory', np.sqrt(mean) / theory_std, '',
               f'sqrt({label}) of the DARE; sampling error ({blocks} batch means) {error:.4f}')


def filterpy_comparison(seconds: float, sigma: float, q: float) -> None:
    """Same samples through filterpy and ours: largest state difference and speed ratios."""
    from filterpy.kalman import KalmanFilter

    s = np.array([sigma])
    stamps, Y, _, U = simulate(0, seconds, s, q)
    T = len(stamps)
    model = Kalman([MODEL], white_acceleration_noise(q), s ** 2, steady_state=False)
    dmodel = model.discrete_models(DT)[0]
    Qd = discretize_process_noise(MODEL.A, white_acceleration_noise(q), DT)

    def run_filterpy() -> np.ndarray:
        kf = KalmanFilter(dim_x=2, dim_z=1, dim_u=1)
        kf.F, kf.H, kf.Q, kf.B = dmodel.Ad, dmodel.C, Qd, dmodel.Bd
        kf.R = np.array([[sigma ** 2]])
        kf.x = np.array([[Y[0, 0]], [0.0]])  # ours: x0 = [y0, 0] at the first sample
        kf.P = np.diag([sigma ** 2, model.initial_velocity_std ** 2])
        out = np.empty((T, 2))
        out[0] = kf.x[:, 0]
        for k in range(1, T):
            kf.predict(u=U[k:k + 1, :1])
            kf.update(Y[k, 0])
            out[k] = kf.x[:, 0]
        return out

    def run_ours(steady_state: bool, *, batch: bool) -> tuple[np.ndarray, float]:
        """Our estimates and the seconds they took (matrices computed before the clock)."""
        est = Kalman([MODEL], white_acceleration_noise(q), s ** 2, steady_state=steady_state)
        est.prepare([DT_NS])  # as filterpy is handed its matrices
        t0 = time.perf_counter()
        if batch:
            out = est.batch(stamps, Y, U).state[:, 0]
        else:
            out = np.empty((T, 2))
            for k in range(T):
                out[k] = est.update(int(stamps[k]), Y[k], U[k]).state[0]
        return out, time.perf_counter() - t0

    theirs = run_filterpy()
    ours_tv = run_ours(steady_state=False, batch=False)[0]
    ours_tv_batch = run_ours(steady_state=False, batch=True)[0]
    ours_ss = run_ours(steady_state=True, batch=True)[0]
    late = T // 2
    print(f'filterpy KalmanFilter against ours, {T} samples (sigma {sigma:g}, q {q:g})')
    figure('max |x_ours - x_filterpy|, time-varying', float(np.max(np.abs(ours_tv - theirs))),
           'rad, rad/s', 'Kalman(steady_state=False): the same recursion, Joseph form')
    figure('max |x_ours - x_filterpy|, time-varying batch',
           float(np.max(np.abs(ours_tv_batch - theirs))), 'rad, rad/s',
           'Kalman(steady_state=False).batch: stepped until P settles, then scanned')
    figure('max |x_ours - x_filterpy|, steady state 2nd half',
           float(np.max(np.abs(ours_ss[late:] - theirs[late:]))), 'rad, rad/s',
           'Kalman(steady_state=True) batch: fixed gain, equal once P has converged')
    repeats = 3 if T < 10_000 else 5
    t_fp = best_time(run_filterpy, repeats)
    rates = {'filterpy predict+update': T / t_fp}
    for label, steady_state, batch in (('time-varying, update loop', False, False),
                                       ('time-varying, batch', False, True),
                                       ('steady state, update loop', True, False),
                                       ('steady state, batch', True, True)):
        seconds = min(run_ours(steady_state, batch=batch)[1] for _ in range(repeats))
        rates[f'ours {label}'] = T / seconds
    for name, rate in rates.items():
        figure(f'{name}', rate, 'samples/s', f'best of {repeats}')
    for name, rate in list(rates.items())[1:]:
        figure(f'speed ratio: {name} / filterpy', rate / rates['filterpy predict+update'])


def sweep(path: str, seconds: float, settle: float, q: float, sigmas: np.ndarray, *,
          lines: int = 40) -> None:
    """RMSE against sigma for the three estimators with their theory lines, as a PNG."""
    import matplotlib as mpl

    mpl.use('Agg')
    import matplotlib.pyplot as plt

    stamps, Y, V, U = simulate(0, seconds, sigmas, q)
    k0 = round(settle / DT)
    measured = {name: rmse(stamps, Y, V, U, est, k0)
                for name, est in estimators(sigmas, q).items()}
    predicted = theory(sigmas, q)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    fine = np.geomspace(sigmas[0], sigmas[-1], lines)
    fine_theory = theory(fine, q)
    labels = {'finite_difference': ('finite differences', r'$\sqrt{2}\,\sigma / T_s$', 'C0'),
              'luenberger': ('Luenberger L = [5 6]', 'Lyapunov', 'C1'),
              'kalman': ('Kalman (steady state)', r'$\sqrt{P_{vv}}$ (DARE)', 'C2')}
    for name, (label, line, color) in labels.items():
        ax.loglog(fine, fine_theory[name], color=color, lw=1.2, label=f'theory: {line}')
        ax.loglog(sigmas, measured[name], 'o', color=color, label=f'{label}, simulated')
    ax.set_xlabel('encoder noise sigma (rad)')
    ax.set_ylabel('velocity RMSE (rad/s)')
    ax.set_title(f'velocity RMSE at 1 kHz, q = {q:g} (rad/s$^2$)$^2$ s, {seconds:g} s per point')
    ax.grid(visible=True, which='both', alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    print(f'sigma sweep ({len(sigmas)} values, {seconds:g} s each) -> {path}')
    for name in labels:
        ratio = measured[name] / predicted[name]
        figure(f'{name} RMSE / theory over the sweep', float(np.max(np.abs(ratio - 1)) + 1), '',
               'largest deviation from 1: ' + ' '.join(f'{r:.3f}' for r in ratio))


def main() -> None:
    """Run the accuracy figures (and the sigma sweep with --plot)."""
    p = parser(__doc__.splitlines()[0])
    p.add_argument('--seeds', type=int, help='seeds of the headline figures (default 8)')
    p.add_argument('--seconds', type=float, help='simulated seconds per seed (default 60)')
    p.add_argument('--settle', type=float, default=2.0, help='transient left out (s)')
    p.add_argument('--sigma', type=float, default=0.01, help='encoder noise (rad)')
    p.add_argument('--q', type=float, default=1.0, help='process noise ((rad/s^2)^2 s)')
    p.add_argument('--plot', metavar='PATH', help='also write the sigma sweep plot (PNG)')
    p.add_argument('--jerk-sigma', type=float, default=1e-3, help='white jerk: encoder noise')
    p.add_argument('--jerk-q', type=float, default=1e3,
                   help='white jerk: jerk noise ((rad/s^3)^2 s)')
    args = p.parse_args()
    seeds = args.seeds or (2 if args.quick else 8)
    seconds = args.seconds or (6.0 if args.quick else 60.0)
    header('accuracy: velocity and acceleration RMSE against theory, filterpy')
    t0 = time.perf_counter()
    accuracy(seeds, seconds, args.settle, args.sigma, args.q)
    jerk_accuracy(seeds, seconds, args.settle, args.jerk_sigma, args.jerk_q)
    filterpy_comparison(2.0 if args.quick else 20.0, args.sigma, args.q)
    if args.plot:
        sigmas = np.geomspace(1e-3, 1e-1, 3 if args.quick else 9)
        sweep(args.plot, 4.0 if args.quick else 30.0, args.settle, args.q, sigmas,
              lines=5 if args.quick else 40)
    print(f'elapsed {time.perf_counter() - t0:.1f} s')


if __name__ == '__main__':
    main()
