"""joint_observer.core.identification.noise: sigma, q (and d, b) of a joint from its own samples.

Simulated streams with known truth: the white-acceleration joint exactly discretized at
jittered stamps (dt = T (1 + U(-0.2, 0.2))), read by an encoder with noise sigma, optionally
quantized; every draw from a seeded Generator. Which cases the data cannot separate is
derived here from the Cramér-Rao bound of the Whittle (spectral) Fisher information of
the second differences at uniform sampling, independently of the module's likelihood.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from joint_observer.core.estimators import Kalman
from joint_observer.core.identification import noise as ident
from joint_observer.core.linear.design import white_acceleration_noise
from joint_observer.core.linear.system import discretize, discretize_process_noise
from joint_observer.core.models.white_acceleration import WhiteAcceleration
from joint_observer.core.plant.simulation import (
    damped_joint_path,
    jittered_stamps,
    quantize,
    white_acceleration_path,
)

SECONDS = 60.0
SEEDS = (0, 1, 2)
SIGMAS = (1e-4, 1e-3, 1e-2, 3e-2)
QS = (0.1, 10.0, 1000.0)
RATES = (100.0, 1000.0)


def stream(sigma, q, rate, seed, *, seconds=SECONDS, velocity0=0.0):
    """(stamps ns, encoder positions rad, true velocity rad/s) of one seeded case."""
    rng = np.random.default_rng([seed, round(rate), round(math.log10(q) * 10) + 100,
                                 round(math.log10(sigma) * 10) + 100])
    stamps = jittered_stamps(rate, seconds, rng)
    position, velocity = white_acceleration_path(stamps, q, rng, velocity0=velocity0)
    return stamps, position + sigma * rng.standard_normal(len(position)), velocity


def velocity_rmse(stamps, y, velocity, q, sigma):
    """RMSE of the kinematic filter's velocity with (q, sigma); the first 5 % left out."""
    v_hat = ident.filter_pass(np.diff(stamps) / 1e9, y, q, sigma ** 2)[2]
    skip = len(v_hat) // 20
    return float(np.sqrt(np.mean((v_hat[skip:] - velocity[2:][skip:]) ** 2)))


def whittle_standard_errors(sigma, q, rate, seconds=SECONDS):
    """(se ln sigma, se ln q): the Cramér-Rao bound of the Whittle likelihood, uniform T.

    The second differences of y have the spectrum ``S(w) = q T^3 (2/3 + cos(w) / 3) +
    sigma^2 (2 - 2 cos w)^2``; for theta = (ln q, ln sigma^2) the Fisher information is
    ``N / (4 pi) int d ln S / d theta_i  d ln S / d theta_j dw`` over (-pi, pi).
    """
    T = 1.0 / rate
    N = round(seconds * rate) - 2
    w = np.linspace(0.0, np.pi, 4001)
    A = q * T ** 3 * (2.0 / 3.0 + np.cos(w) / 3.0)
    B = sigma ** 2 * (2.0 - 2.0 * np.cos(w)) ** 2
    g = np.stack([A, B]) / (A + B)
    F = 0.5 * N * np.trapezoid(g[:, None] * g[None, :], w, axis=2) / np.pi
    C = np.linalg.inv(F)
    return 0.5 * math.sqrt(C[1, 1]), math.sqrt(C[0, 0])


def theory(sigma, q, rate):
    """'separable', 'not' or 'gray': the bound against the module's thresholds, x1.5 margin."""
    se_sigma, se_q = whittle_standard_errors(sigma, q, rate)
    ratio = max(se_sigma / ident.MAX_SE_LOG_SIGMA, se_q / ident.MAX_SE_LOG_Q)
    return 'separable' if ratio < 1 / 1.5 else 'not' if ratio > 1.5 else 'gray'


def assert_finite(tuning):
    """Every number of a JointTuning (and its Whiteness) is finite."""
    for field in dataclasses.fields(tuning):
        value = getattr(tuning, field.name)
        if dataclasses.is_dataclass(value):
            assert_finite(value)
            continue
        values = value if isinstance(value, tuple) else (value,)
        for v in values:
            if isinstance(v, tuple):
                assert all(math.isfinite(x) for x in v), f'{field.name} = {value}'
            elif isinstance(v, float):
                assert math.isfinite(v), f'{field.name} = {value}'


# -- the compiled loop is the package's Kalman filter ------------------------------------
def test_compiled_filter_equals_the_packages_kalman_on_a_jittered_stream():
    rng = np.random.default_rng(7)
    stamps = jittered_stamps(500.0, 4.0, rng) // 1_000 * 1_000  # whole us: Kalman's dt
    q, sigma, v0 = 20.0, 2e-3, 0.5
    position, _ = white_acceleration_path(stamps, q, rng, velocity0=1.0)
    y = position + sigma * rng.standard_normal(len(stamps))
    kalman = Kalman([WhiteAcceleration()], white_acceleration_noise(q), sigma ** 2,
                    steady_state=False, initial_velocity_std=v0)
    model = WhiteAcceleration()
    first = kalman.update(int(stamps[0]), [y[0]])
    P = first.covariance[0]
    e, S, v, pvv = [], [], [], []
    for k in range(1, len(stamps)):
        dt = (stamps[k] - stamps[k - 1]) / 1e9
        Ad = discretize(model, dt).Ad
        P_pred = Ad @ P @ Ad.T + discretize_process_noise(model.A, white_acceleration_noise(q), dt)
        est = kalman.update(int(stamps[k]), [y[k]])
        P = est.covariance[0]
        e.append(est.innovation[0])
        S.append(P_pred[0, 0] + sigma ** 2)
        v.append(est.velocity[0])
        pvv.append(P[1, 1])
    ours = ident.kinematic_scan(np.diff(stamps) / 1e9, y[1:], np.array([y[0], 0.0]),
                                np.array([sigma ** 2, 0.0, v0 ** 2]), q, sigma ** 2)
    for name, mine, theirs in zip(('innovation', 'S', 'velocity', 'P11'), ours, (e, S, v, pvv),
                                  strict=True):
        np.testing.assert_allclose(mine, theirs, rtol=1e-9, atol=1e-12 * np.max(np.abs(theirs)),
                                   err_msg=name)


@pytest.mark.parametrize('dt_steps', [[1_000_000], [1_000_000, 2_000_000, 1_000_000]],
                         ids=['one dt', 'dt changes'])
@pytest.mark.parametrize(('q', 'n'), [(1e3, 2), (4e9, 2), (1e5, 3)])
def test_the_scan_that_stops_stepping_a_repeating_covariance_gives_the_full_scans_floats(
        dt_steps, q, n):
    # at a constant dt the covariance settles on a fixed point or a short cycle in its last
    # bits; the scan then steps the state alone: no float may change by it (cycle = T + 1
    # never sees a repeat, so that scan steps the covariance every time)
    rng = np.random.default_rng([5, n])
    T = 3000
    dt = np.repeat(np.array(dt_steps) / 1e9, T // len(dt_steps))
    y = np.cumsum(np.cumsum(rng.standard_normal(len(dt)))) * 1e-6
    x0, P0 = np.zeros(n), np.eye(n)

    def scan(cycle):
        e, s, X, Pd = (np.empty(len(y)), np.empty(len(y)), np.empty((len(y), n)),
                       np.empty((len(y), n)))
        sums = ident._chain_filter(dt, y, x0, P0, q, 1.0, e, s, X, Pd, cycle)
        return sums, e, s, X, Pd

    for short, full in zip(scan(ident.CYCLE), scan(len(y) + 1), strict=True):
        np.testing.assert_array_equal(short, full)
    e, s, _, _ = ident.chain_scan(dt, y, x0, P0, q, 1.0)
    L, M = ident.chain_sums(dt, y, x0, P0, q, 1.0)
    np.testing.assert_allclose([L, M], [np.sum(np.log(s)), np.sum(e * e / s)], rtol=1e-12)


@pytest.mark.parametrize(('sigma', 'q', 'jitter', 'fallback'), [
    (1e-3, 10.0, False, False), (1e-4, 10.0, True, False), (1e-4, 1000.0, True, True)])
def test_a_long_stream_searched_from_a_subset_gets_the_whole_searchs_answer(
        monkeypatch, sigma, q, jitter, fallback):
    # the long-stream path (a subset's search, then Newton's method on the whole profile),
    # made to run on 30 000 samples; the whole search is the reference. Where the subset
    # does not separate q from sigma (se of ln sigma 0.08 on its 5 000 samples, the third
    # case), the whole stream is searched after it
    rng = np.random.default_rng([23, int(jitter)])
    stamps = (jittered_stamps(1000.0, 30.0, rng) if jitter
              else np.arange(30_000, dtype=np.int64) * 1_000_000)
    position, _ = white_acceleration_path(stamps, q, rng)
    y = position + sigma * rng.standard_normal(len(position))
    whole = ident.identify_joint(stamps, y)
    monkeypatch.setattr(ident, 'SUBSET_FROM', 20_000)
    monkeypatch.setattr(ident, 'SUBSET_SAMPLES', 5_000)
    searched = []  # the subset's search from its starts, and the whole search if it falls back
    monkeypatch.setattr(ident, '_search_near', lambda profile, starts: searched.append(profile.N)
                        or _search_near(profile, starts))
    monkeypatch.setattr(ident, '_search', lambda profile, u0: searched.append(profile.N)
                        or _search(profile, u0))
    long = ident.identify_joint(stamps, y)
    subset = 5_000 - 2 * ident.SUBSET_BLOCKS
    assert searched == ([subset, len(y) - 2] if fallback else [subset])
    assert abs(math.log(long.q / whole.q)) <= 0.01 * whole.se_log_q
    assert abs(math.log(long.sigma / whole.sigma)) <= 0.01 * whole.se_log_sigma


_search = ident._search
_search_near = ident._search_near


# -- the accuracy grid -------------------------------------------------------------------
def test_the_bound_calls_the_issues_example_inseparable_and_a_plain_case_separable():
    assert theory(1e-4, 1e3, 100.0) == 'not'  # noise 1e-4 of the second-difference variance
    assert theory(1e-3, 10.0, 1000.0) == 'separable'
    se_sigma, se_q = whittle_standard_errors(1e-2, 10.0, 1000.0)
    assert 0.001 < se_sigma < 0.01
    assert 0.01 < se_q < 0.1


@pytest.mark.parametrize('rate', RATES)
@pytest.mark.parametrize('q', QS)
@pytest.mark.parametrize('sigma', SIGMAS)
def test_tuned_parameters_match_the_truth_or_the_case_is_flagged_inseparable(sigma, q, rate):
    expected = theory(sigma, q, rate)
    for seed in SEEDS:
        stamps, y, velocity = stream(sigma, q, rate, seed)
        tuning = ident.identify_joint(stamps, y, name='j')
        case = f'sigma {sigma:g} rad, q {q:g}, {rate:g} Hz, seed {seed}: {tuning}'
        ratio = (velocity_rmse(stamps, y, velocity, tuning.q, tuning.sigma)
                 / velocity_rmse(stamps, y, velocity, q, sigma))
        assert ratio < 1.05, f'velocity RMSE tuned / true = {ratio:.4f}; {case}'
        assert_finite(tuning)
        if tuning.separable:
            assert expected != 'not', f'the bound says inseparable; {case}'
            assert abs(tuning.sigma / sigma - 1) < 0.2, case
            assert 1 / 1.5 < tuning.q / q < 1.5, case
            assert tuning.note == ''
        else:
            assert expected != 'separable', f'flagged, the bound says separable; {case}'
            assert 'not identifiable' in tuning.note, case
            assert ' < ' in tuning.note, case  # the bound that holds instead


def test_quantized_encoder_reports_its_step_and_the_effective_sigma():
    D = 2 * np.pi / 4096
    stamps, y, _ = stream(1e-5, 10.0, 1000.0, 3, seconds=20.0, velocity0=2.0)
    y = quantize(y, np.array([4096]))
    tuning = ident.identify_joint(stamps, y)
    assert tuning.quantization == pytest.approx(D, rel=1e-9)
    effective = math.sqrt(1e-5 ** 2 + D ** 2 / 12)
    assert abs(tuning.sigma / effective - 1) < 0.2, tuning
    assert tuning.sigma_beyond_quantization is not None
    assert tuning.sigma_beyond_quantization < 0.5 * effective


def test_an_unquantized_encoder_has_no_step():
    stamps, y, _ = stream(1e-3, 10.0, 100.0, 0, seconds=10.0)
    tuning = ident.identify_joint(stamps, y)
    assert tuning.quantization is None
    assert tuning.sigma_beyond_quantization is None


@pytest.mark.parametrize('positions', [np.full(2000, 0.3), np.tile([0.3, 0.3 + 2 * np.pi / 4096],
                                                                  1000)])
def test_a_still_joint_gets_a_report_not_an_exception(positions):
    stamps = jittered_stamps(100.0, 20.0, np.random.default_rng(0))
    tuning = ident.identify_joint(stamps, positions, np.zeros(len(stamps)), name='wrist')
    assert not tuning.moves
    assert not tuning.separable
    assert 'does not move' in tuning.note
    assert tuning.name == 'wrist'
    assert tuning.q == 0.0
    assert tuning.dynamics_note == 'the joint does not move enough'
    assert_finite(tuning)


def test_a_still_joint_with_noise_is_still_and_its_q_is_not_identified():
    rng = np.random.default_rng(4)
    stamps = jittered_stamps(200.0, 30.0, rng)
    tuning = ident.identify_joint(stamps, 1e-3 * rng.standard_normal(len(stamps)))
    assert not tuning.moves
    assert not tuning.separable
    assert 'q is not identifiable' in tuning.note
    assert abs(tuning.sigma / 1e-3 - 1) < 0.05


@pytest.mark.parametrize('n', [0, 1, 2])
def test_a_stream_of_two_samples_or_fewer_is_reported(n):
    tuning = ident.identify_joint(np.arange(n, dtype=np.int64) * 1_000_000, np.arange(n) * 0.1)
    assert tuning.samples == n
    assert not tuning.separable
    assert f'too few samples: {n}' in tuning.note
    assert_finite(tuning)


def test_non_finite_and_repeated_samples_are_left_out():
    stamps, y, _ = stream(1e-3, 10.0, 100.0, 1, seconds=10.0)
    y[::50] = np.nan
    stamps = np.concatenate([stamps, stamps[-1:]])
    y = np.concatenate([y, y[-1:]])
    tuning = ident.identify_joint(stamps, y)
    assert tuning.dropped == len(y[:-1:50]) + 1
    assert tuning.separable
    assert abs(tuning.sigma / 1e-3 - 1) < 0.2
    assert_finite(tuning)


def test_mismatched_arrays_are_refused_by_name():
    with pytest.raises(ident.IdentificationError, match=r'found shapes \(3,\) and \(4,\)'):
        ident.identify_joint(np.arange(3), np.zeros(4))
    with pytest.raises(ident.IdentificationError, match='integer nanoseconds; found dtype float'):
        ident.identify_joint(np.arange(3.0), np.zeros(3))
    with pytest.raises(ident.IdentificationError, match=r'effort .* found \(2,\)'):
        ident.identify_joint(np.arange(3), np.zeros(3), np.zeros(2))


# -- whiteness, predicted velocity, the moment seed --------------------------------------
def test_the_true_parameters_give_white_unit_innovations_and_the_predicted_velocity_std():
    sigma, q, rate = 2e-3, 50.0, 500.0
    stamps, y, velocity = stream(sigma, q, rate, 5, seconds=30.0)
    nu = ident.innovations(stamps, y, q, sigma)
    white = ident.whiteness(nu)
    assert white.nis_band[0] < white.nis_mean < white.nis_band[1]
    assert white.outside <= 0.15
    assert all(abs(r) < 2 * white.band for r in white.autocorrelation)
    predicted = ident.predicted_velocity_std(q, sigma, 1 / rate)
    assert abs(velocity_rmse(stamps, y, velocity, q, sigma) / predicted - 1) < 0.1
    # a wrong q makes them coloured: the filter lags, its innovations correlate
    assert ident.whiteness(ident.innovations(stamps, y, q / 100, sigma)).outside > 0.5


def test_the_moment_estimate_seeds_near_the_truth_despite_the_jitter():
    # q T^3 = sigma^2: both terms weigh in the second differences' moments
    stamps, y, _ = stream(1e-3, 1000.0, 1000.0, 2)
    usable, _ = ident._usable(stamps, y)
    q, sigma2 = ident.moment_estimate(usable)
    assert 0.8 < q / 1000.0 < 1.25
    assert abs(math.sqrt(sigma2) / 1e-3 - 1) < 0.1
    # the velocity jitter (dt varies +-20 % at speeds up to sqrt(q 60 s) = 245 rad/s) is
    # not in them: plain second differences would read it as noise
    plain = np.diff(y, 2)
    assert np.var(plain) > 10 * (2 / 3 * 1000.0 * 1e-9 + 6e-6)


# -- damping and gain ----------------------------------------------------------------------
def damped_stream(seed, *, damping=2.0, gain=5.0, sigma=1e-3, still=False):
    rng = np.random.default_rng(seed)
    stamps = jittered_stamps(500.0, 30.0, rng)
    hold = 25  # a new random torque every 25 samples (50 ms)
    effort = np.repeat(rng.standard_normal(len(stamps) // hold + 1), hold)[:len(stamps)]
    position = (np.zeros(len(stamps)) if still
                else damped_joint_path(stamps, damping, gain, effort, 0.01, rng)[0])
    return stamps, position + sigma * rng.standard_normal(len(stamps)), effort


def test_damping_and_gain_are_recovered_from_a_torque_driven_joint():
    stamps, y, effort = damped_stream(11)
    tuning = ident.identify_joint(stamps, y, effort)
    assert tuning.damping is not None, tuning.dynamics_note
    assert tuning.gain is not None
    assert abs(tuning.damping / 2.0 - 1) < 0.2, tuning
    assert abs(tuning.gain / 5.0 - 1) < 0.2, tuning
    assert tuning.se_gain is not None
    assert tuning.se_gain < 0.1 * 5.0
    assert abs(tuning.gain - 5.0) < 4 * tuning.se_gain


def test_without_effort_there_are_no_dynamics_and_it_says_so():
    stamps, y, _ = damped_stream(11)
    tuning = ident.identify_joint(stamps, y)
    assert tuning.damping is None
    assert tuning.dynamics_note == 'no effort in the bag'


def test_a_still_joint_with_effort_does_not_move_enough():
    stamps, y, effort = damped_stream(12, still=True)
    tuning = ident.identify_joint(stamps, y, effort)
    assert tuning.damping is None
    assert tuning.gain is None
    assert tuning.dynamics_note == 'the joint does not move enough'


def test_effort_unrelated_to_the_motion_is_reported_with_its_r2():
    stamps, y, _ = stream(1e-3, 10.0, 500.0, 6, seconds=30.0)
    effort = np.random.default_rng(13).standard_normal(len(stamps))
    tuning = ident.identify_joint(stamps, y, effort)
    assert tuning.gain is None
    assert tuning.dynamics_note.startswith('effort does not explain the acceleration: R^2 = ')


# -- the report (offline layer) -------------------------------------------------------------
def test_observer_params_take_the_counts_and_leave_the_quantization_to_the_observer():
    from joint_observer.offline.streams import JointStream
    from joint_observer.offline.tuning import observer_parameters

    stamps, y, _ = stream(1e-5, 10.0, 1000.0, 3, seconds=10.0, velocity0=2.0)
    quantized = ident.identify_joint(stamps, quantize(y, np.array([4096])), name='a')
    _, y2, _ = stream(1e-3, 10.0, 1000.0, 0, seconds=10.0)
    plain = ident.identify_joint(stamps, y2[:len(stamps)], name='b')
    joints = JointStream(topic='/joint_states', joints=('a', 'b'), by_index=False,
                         messages=len(stamps), other_name_sets=(),
                         stamps=stamps, log_times=stamps,
                         position=np.column_stack([y, y2[:len(stamps)]]),
                         velocity=None, effort=None, report=None)  # type: ignore[arg-type]
    params = observer_parameters(joints, [quantized, plain])
    assert params['joints'] == ['a', 'b']
    assert params['counts_per_revolution'] == [4096, 0]
    assert params['encoder_noise'] == [quantized.sigma_beyond_quantization, plain.sigma]
    assert params['process_noise'] == [quantized.q, plain.q]
    assert params['rate'] == pytest.approx(1000.0, rel=0.05)
    assert (params['model'], params['estimator'], params['input_source']) == (
        'white_acceleration', 'kalman', 'none')


def test_the_report_has_a_block_per_joint_and_a_figure(tmp_path):
    from joint_observer.offline.tune_report import format_report, plot_report

    stamps, y, _ = stream(1e-3, 10.0, 500.0, 0, seconds=10.0)
    moving = ident.identify_joint(stamps, y, name='elbow')
    still = ident.identify_joint(stamps, np.zeros(len(stamps)), name='wrist')
    text = format_report('/joint_states', [moving, still])
    assert '\nelbow: ' in text
    assert '\nwrist: ' in text
    assert 'the joint does not move' in text
    assert 'no effort in the bag' in text
    nus = [ident.innovations(stamps, y, moving.q, moving.sigma), np.zeros(0)]
    path = tmp_path / 'tune.png'
    plot_report([moving, still], nus, path)
    assert path.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


def test_log_likelihood_is_the_exact_gaussian_density_of_the_readings_given_the_first():
    """At q = 0, the constant-velocity line y = a + b t + v, (a, b) fixed by the first readings.

    Given y[:2] the rest is Gaussian with mean H2 H1^-1 y[:2] and covariance
    R (I + H2 H1^-1 H1^-T H2^T): the filter's log-likelihood is that density's, to rounding;
    given 3 readings it is the density of y[3:] given y[:3].
    """
    from scipy.stats import multivariate_normal

    from joint_observer.core.models.white_jerk import WhiteJerk

    log_likelihood = ident.log_likelihood
    rng = np.random.default_rng(5)
    stamps = np.cumsum(rng.integers(8_000_000, 12_000_000, 40)).astype(np.int64)
    t = (stamps - stamps[0]) / 1e9
    sigma = 2e-3
    y = 0.3 + 1.5 * t + sigma * rng.standard_normal(len(t))
    H = np.stack([np.ones_like(t), t], axis=1)
    for given in (2, 3):
        H1, H2 = H[:given], H[given:]
        K = H2 @ np.linalg.pinv(H1)  # H1 has full column rank: the least-squares fit
        cov_fit = np.linalg.inv(H1.T @ H1) * sigma ** 2
        cov = H2 @ cov_fit @ H2.T + sigma ** 2 * np.eye(len(t) - given)
        expected = multivariate_normal(K @ y[:given], cov).logpdf(y[given:])
        got = log_likelihood(stamps, y, 0.0, sigma, given=given)
        assert got == pytest.approx(expected, rel=1e-9)
    assert log_likelihood(stamps, y, 10.0, sigma) < log_likelihood(stamps, y, 0.0, sigma)
    with pytest.raises(ident.IdentificationError, match='given must be at least'):
        log_likelihood(stamps, y, 0.0, sigma, model=WhiteJerk, given=2)
    assert math.isnan(log_likelihood(stamps, y, 0.0, 0.0))


def test_both_models_identified_at_once_are_each_ones_own_with_the_likelihood_of_its_sums():
    # identify_joint_models shares the samples, the quantization step and d, b between the
    # models; report=False leaves the whiteness to judge_whiteness; the log-likelihood comes
    # from the search's sums, not from a pass
    from joint_observer.core.models.white_jerk import WhiteJerk

    stamps, y, _ = stream(1e-3, 10.0, 1000.0, 0, seconds=10.0)
    models = (WhiteAcceleration, WhiteJerk)
    both = ident.identify_joint_models(stamps, y, models=models, given=3, report=False)
    for tuning, model in zip(both, models, strict=True):
        alone = ident.identify_joint(stamps, y, model=model)
        assert tuning.whiteness is None
        judged, nu = ident.judge_whiteness(tuning, stamps, y, model=model)
        assert dataclasses.replace(judged, log_likelihood=None) == alone
        np.testing.assert_array_equal(
            nu, ident.innovations(stamps, y, alone.q_used, alone.sigma_used, model=model))
        by_pass = ident.log_likelihood(stamps, y, tuning.q, tuning.sigma, model=model, given=3)
        assert tuning.log_likelihood is not None
        assert abs(tuning.log_likelihood - by_pass) < 1e-9 * abs(by_pass)
