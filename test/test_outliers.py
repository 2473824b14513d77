"""The outlier gate (core/estimators/gate.py) and the faults that exercise it, ROS-free.

The streams come from the package's simulator with the very noise the observer assumes
(so the innovations are what the gate predicts), the faults from core/plant/faults.py's
FaultInjector as sim_joint injects them: a planted spike is rejected, counted and leaves
the estimate within a few sigma of the clean run's, while without the gate it does not; a
real step is taken after the run limit with an ``outlier_run`` reset and the estimate
converges to the new position; the other joints' estimates are unchanged; a clean stream
is rejected as often as the chi-square tail says; bad parameters are refused by name.
"""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from joint_observer.core import config as cfg
from joint_observer.core.errors import ConfigError, ModelError
from joint_observer.core.estimators import Kalman, Luenberger
from joint_observer.core.estimators.gate import GateSettings, OutlierGate
from joint_observer.core.plant.faults import FaultInjector, parse_faults
from joint_observer.core.plant.simulation import JointSimulator
from joint_observer.core.stream.messages import split_ns
from joint_observer.core.stream.pipeline import DROP_REASONS, RESET_REASONS, ObserverPipeline

REPO = Path(__file__).resolve().parent.parent
MS = 1_000_000  # ns
T0 = 100 * 1_000_000_000  # ns, the first stamp
RATE = 1000.0  # Hz
SIGMA = 0.01  # rad, the encoder noise of sim and observer
Q = 1.0  # (rad/s^2)^2 s, the process noise of sim and observer
RUN_LIMIT = 10
#: a fast Luenberger observer: the lesson's L = [5 6] moves its velocity by only 6e-3 rad/s
#: per rad of spike, 0.01 of its own error std (0.6 rad/s with q = 1); this one by 1.9 rad/s,
#: 11x its error std (0.17 rad/s)
LUENBERGER_POLES = [-40.0, -50.0]
#: a spike of ~30 (kalman: sqrt(S) = 0.0104 rad) or ~100 (luenberger: 0.0104 rad) predicted
#: innovation stds
SPIKE = {'kalman': 0.3, 'luenberger': 1.0}
ESTIMATORS = [('kalman', True), ('kalman', False), ('luenberger', True)]
IDS = ['kalman steady state', 'kalman time-varying', 'luenberger']


def observer_config(estimator, steady_state=True, joints=('joint1',), **overrides):
    raw = {'joints': list(joints), 'estimator': estimator, 'rate': RATE,
           'discretization': 'zoh', 'encoder_noise': [SIGMA], 'process_noise': [Q],
           'kalman_steady_state': steady_state, 'outlier_threshold': 5.0,
           'outlier_run_limit': RUN_LIMIT, 'input_source': 'joint_states'}
    if estimator == 'luenberger':
        raw['observer_poles'] = LUENBERGER_POLES
    raw |= overrides
    return cfg.parse_observer(raw)


def simulate(config, seconds, seed=3, faults=()):
    """Encoder stream of the observer's own model and noise: stamps, readings (T, N), truth."""
    sim = JointSimulator(config.models, dt=1.0 / RATE, encoder_noise=SIGMA, process_noise=Q,
                         x0=np.tile([0.5, 0.0], (config.n_joints, 1)), seed=seed)
    injector = FaultInjector(parse_faults(list(faults)))
    stamps, readings, truth = [], [], []
    for k in range(round(seconds * RATE)):
        stamp = T0 + k * MS
        for s, position in injector.apply(k / RATE, stamp, sim.measure()):
            stamps.append(s)
            readings.append(position)
            truth.append(sim.x.copy())
        sim.step(np.zeros(config.n_joints))
    return np.array(stamps), np.array(readings), np.array(truth)


def joint_state(stamp, names, position):
    sec, nanosec = split_ns(stamp)
    return SimpleNamespace(header=SimpleNamespace(stamp=SimpleNamespace(sec=sec, nanosec=nanosec)),
                           name=list(names), position=list(position), velocity=[], effort=[])


def run(config, stamps, readings):
    """The pipeline over the stream: the pipeline and the estimates (T, N, n)."""
    pipeline = ObserverPipeline(config)
    states = []
    for stamp, y in zip(stamps, readings, strict=True):
        estimate = pipeline.process(joint_state(int(stamp), config.joints, y))
        assert estimate is not None
        assert np.isfinite(estimate.state).all()
        states.append(estimate.state)
    return pipeline, np.array(states)


def error_std(states, truth, after):
    """The clean run's estimation error std per state (N, n) from sample ``after`` on."""
    return (states[after:] - truth[after:]).std(axis=0)


# -- a spike ------------------------------------------------------------------------------------
@pytest.mark.parametrize(('estimator', 'steady_state'), ESTIMATORS, ids=IDS)
def test_a_planted_spike_is_rejected_counted_and_the_estimate_stays_within_sigma(
        estimator, steady_state):
    config = observer_config(estimator, steady_state)
    stamps, clean, truth = simulate(config, 3.0)
    _, spiked, _ = simulate(config, 3.0, faults=[f'spike@2.0+{SPIKE[estimator]}'])
    assert np.count_nonzero(spiked != clean) == 1  # the fault: one reading, at 2 s
    base, reference = run(config, stamps, clean)
    gated, states = run(config, stamps, spiked)
    assert gated.drops == {'outlier': 1}
    assert list(gated.outliers) == [1]
    assert gated.used == len(stamps) - 1
    assert gated.last_event == 'dropped (outlier: joint1 predicted only)'
    assert not gated.resets
    assert not base.drops
    sigma = error_std(reference, truth, 1000)
    assert np.all(np.abs(states - reference) <= 3 * sigma)


@pytest.mark.parametrize(('estimator', 'steady_state'), ESTIMATORS, ids=IDS)
def test_the_same_spike_without_the_gate_corrupts_the_estimate(estimator, steady_state):
    config = observer_config(estimator, steady_state, outlier_threshold=0.0)
    stamps, clean, truth = simulate(config, 3.0)
    _, spiked, _ = simulate(config, 3.0, faults=[f'spike@2.0+{SPIKE[estimator]}'])
    _, reference = run(config, stamps, clean)
    ungated, states = run(config, stamps, spiked)
    assert not ungated.drops
    sigma = error_std(reference, truth, 1000)
    assert np.any(np.abs(states - reference) > 3 * sigma)


@pytest.mark.parametrize(('estimator', 'steady_state'), ESTIMATORS, ids=IDS)
def test_a_spike_on_one_joint_leaves_the_other_joints_estimate_as_without_it(
        estimator, steady_state):
    joints = ('shoulder', 'elbow', 'wrist')
    config = observer_config(estimator, steady_state, joints=joints)
    stamps, clean, _ = simulate(config, 2.0)
    spiked = clean.copy()
    spiked[1500, 1] += SPIKE[estimator]  # the elbow only
    _, reference = run(config, stamps, clean)
    gated, states = run(config, stamps, spiked)
    assert gated.drops == {'outlier': 1}
    assert list(gated.outliers) == [0, 1, 0]
    assert gated.last_event == 'dropped (outlier: elbow predicted only)'
    others = [0, 2]
    np.testing.assert_allclose(states[:, others], reference[:, others], rtol=0, atol=1e-9)
    assert not np.array_equal(states[1500:, 1], reference[1500:, 1])


def test_a_rejected_kalman_joint_is_predicted_only():
    config = observer_config('kalman', False)
    stamps, clean, _ = simulate(config, 0.2)
    spiked = clean.copy()
    spiked[-1] += 0.3
    estimator = cfg.make_estimator(config)
    for stamp, y in zip(stamps[:-1], clean[:-1], strict=True):
        estimator.update(int(stamp), y)
    predictor = cfg.make_estimator(config)
    for stamp, y in zip(stamps[:-1], clean[:-1], strict=True):
        predictor.update(int(stamp), y)
    estimate = estimator.update(int(stamps[-1]), spiked[-1])
    predicted = predictor.update(int(stamps[-1]), None)
    np.testing.assert_array_equal(estimate.rejected, [True])
    np.testing.assert_array_equal(estimate.state, predicted.state)
    np.testing.assert_allclose(estimate.covariance, predicted.covariance, rtol=1e-15, atol=0)
    assert estimate.innovation[0] == pytest.approx(spiked[-1, 0] - predicted.position[0])


# -- a real step --------------------------------------------------------------------------------
@pytest.mark.parametrize(('estimator', 'steady_state'), ESTIMATORS, ids=IDS)
def test_a_real_step_is_taken_after_the_run_limit_and_the_estimate_converges(
        estimator, steady_state):
    config = observer_config(estimator, steady_state)
    height = SPIKE[estimator]
    stamps, clean, truth = simulate(config, 4.0)
    _, stepped, _ = simulate(config, 4.0, faults=[f'step@2.0+{height}'])
    np.testing.assert_array_equal(stepped[2000:], clean[2000:] + height)
    _, reference = run(config, stamps, clean)
    pipeline, states = run(config, stamps, stepped)
    assert pipeline.drops == {'outlier': RUN_LIMIT}  # rejected that long, then taken
    assert pipeline.resets == {'outlier_run': 1}
    assert pipeline.last_event.startswith('dropped') is False
    np.testing.assert_array_equal(states[2000 + RUN_LIMIT, :, 0], stepped[2000 + RUN_LIMIT])
    np.testing.assert_array_equal(states[2000 + RUN_LIMIT, :, 1], [0.0])
    sigma = error_std(reference, truth, 1000)
    shifted = truth.copy()
    shifted[:, :, 0] += height
    assert np.all(np.abs(states[-500:] - shifted[-500:]) <= 4 * sigma)


def test_an_outlier_run_reinitializes_the_jumped_joint_only():
    joints = ('shoulder', 'elbow')
    config = observer_config('kalman', joints=joints)
    stamps, clean, _ = simulate(config, 1.5)
    stepped = clean.copy()
    stepped[1000:, 0] += 0.5
    _, reference = run(config, stamps, clean)
    pipeline, states = run(config, stamps, stepped)
    assert pipeline.resets == {'outlier_run': 1}
    assert list(pipeline.outliers) == [RUN_LIMIT, 0]
    np.testing.assert_allclose(states[:, 1], reference[:, 1], rtol=0, atol=1e-9)


def test_a_run_broken_by_a_good_reading_starts_again():
    gate = OutlierGate(1, GateSettings(3.0, run_limit=2))
    far, near, S = np.array([10.0]), np.array([0.1]), np.array([1.0])
    verdicts = [gate.judge(nu, S) for nu in (far, far, near, far, far, far)]
    assert [v.rejected is not None for v in verdicts] == [True, True, False, True, True, False]
    assert [v.reinitialized is not None for v in verdicts] == [False] * 5 + [True]
    assert list(gate.runs) == [0]


# -- a clean stream -----------------------------------------------------------------------------
@pytest.mark.parametrize(('estimator', 'steady_state'), ESTIMATORS, ids=IDS)
def test_a_normal_stream_is_rejected_as_often_as_the_chi_square_tail_predicts(
        estimator, steady_state):
    threshold, seconds = 3.0, 40.0
    config = observer_config(estimator, steady_state, outlier_threshold=threshold,
                             outlier_run_limit=1_000_000)
    stamps, readings, _ = simulate(config, seconds, seed=11)
    est = cfg.make_estimator(config)
    rejected = sum(est.update(int(s), y).rejected is not None
                   for s, y in zip(stamps, readings, strict=True))
    n = len(stamps) - 1  # the first sample initializes
    p = math.erfc(threshold / math.sqrt(2.0))  # P(|nu| > 3 sqrt(S)) for nu ~ N(0, S): 2.7e-3
    spread = math.sqrt(n * p * (1.0 - p))  # binomial std: 10.4 of 108 expected
    assert abs(rejected - n * p) <= 4.0 * spread, f'{rejected} rejected, {n * p:.1f} expected'


def test_a_gated_luenberger_judges_each_joint_by_its_own_noise():
    # two joints of one model and gain, their noise apart: each gate has its own variance
    config = observer_config('luenberger', joints=('a', 'b'), process_noise=[Q, 100 * Q],
                             encoder_noise=[SIGMA, 3 * SIGMA])
    est = cfg.make_estimator(config)
    dt_ns = round(1e9 / RATE)  # the estimators' dt caches take the dt in ns
    _, S, Qd = est._noise_at(dt_ns)
    np.testing.assert_allclose(Qd[1], 100 * Qd[0], rtol=1e-9)
    assert not np.allclose(S[0], S[1])
    single = cfg.make_estimator(observer_config('luenberger', process_noise=[100 * Q],
                                                encoder_noise=[3 * SIGMA]))
    np.testing.assert_allclose(S[1], single._noise_at(dt_ns)[1][0], rtol=1e-9)


# -- parameters ---------------------------------------------------------------------------------
@pytest.mark.parametrize(('overrides', 'match'), [
    ({'outlier_threshold': -1.0}, r"'outlier_threshold': -1.0 is not allowed \(out of range\)"),
    ({'outlier_threshold': 0.5}, r"'outlier_threshold': 0.5 is not allowed \(a gate below 1"),
    ({'outlier_threshold': math.nan}, r"'outlier_threshold': nan is not allowed \(not finite"),
    ({'outlier_threshold': 'high'}, r"'outlier_threshold': 'high' is not allowed"),
    ({'outlier_threshold': 2e6}, r"'outlier_threshold': 2000000.0 is not allowed"),
    ({'outlier_run_limit': 0}, (r"'outlier_run_limit': 0 is not allowed \(out of range\); "
                                r'expected an integer in \[1, 1e\+06\] \(samples\)')),
    ({'outlier_run_limit': 2.5}, r"'outlier_run_limit': 2.5 is not allowed"),
    ({'estimator': 'luenberger', 'encoder_noise': [0.0]},
     (r"'outlier_threshold': 5.0 is not allowed \(the gate measures innovations against the "
      r'encoder noise')),
])
def test_bad_gate_parameters_are_refused_by_name(overrides, match):
    overrides = dict(overrides)
    with pytest.raises(ConfigError, match=match):
        observer_config(overrides.pop('estimator', 'kalman'), **overrides)


def test_the_gate_off_needs_no_encoder_noise_for_luenberger():
    config = observer_config('luenberger', encoder_noise=[0.0], outlier_threshold=0.0)
    assert not cfg.make_estimator(config).gate.on


@pytest.mark.parametrize('settings', [GateSettings(-1.0), GateSettings(math.inf),
                                      GateSettings(3.0, run_limit=0)])
def test_the_estimators_refuse_a_bad_gate(settings):
    models = observer_config('kalman').models
    with pytest.raises(ModelError, match='outlier'):
        Kalman(models, np.zeros((2, 2)), 1e-4, gate=settings)
    with pytest.raises(ModelError, match='outlier'):
        Luenberger(models, [5.0, 6.0], gate=settings, Q=np.zeros((2, 2)), R=1e-4)


def test_a_gated_luenberger_needs_its_noise():
    models = observer_config('kalman').models
    with pytest.raises(ModelError, match='needs the noise Q and R'):
        Luenberger(models, [5.0, 6.0], gate=GateSettings(5.0))
    with pytest.raises(ModelError, match='R'):
        Luenberger(models, [5.0, 6.0], gate=GateSettings(5.0), Q=np.zeros((2, 2)), R=0.0)


def test_the_reasons_are_listed():
    assert 'outlier' in DROP_REASONS
    assert 'outlier_run' in RESET_REASONS


@pytest.mark.parametrize('path', sorted((REPO / 'config').rglob('*.yaml')), ids=lambda p: p.name)
def test_the_shipped_configs_turn_the_gate_off(path):
    raw = cfg.node_params(path, 'observer')
    assert raw['outlier_threshold'] == 0.0
    config = cfg.load(path, 'observer')
    assert not cfg.make_estimator(config).gate.on


def test_a_gated_batch_is_the_stepped_estimate():
    config = observer_config('kalman')
    stamps, readings, _ = simulate(config, 0.5, faults=['spike@0.3+0.3'])
    stepped = cfg.make_estimator(config)
    states = np.array([stepped.update(int(s), y).state for s, y in zip(stamps, readings,
                                                                        strict=True)])
    batch = cfg.make_estimator(config).batch(stamps, readings)
    np.testing.assert_array_equal(batch.state, states)


# -- the faults ---------------------------------------------------------------------------------
def test_a_spike_reads_more_once_and_a_step_from_then_on():
    injector = FaultInjector(parse_faults(['spike@0.002+0.5', 'step@0.004+-1.0']))
    q = np.array([0.1, 0.2])
    out = [injector.apply(k * 1e-3, T0 + k * MS, q) for k in range(6)]
    assert [s for batch in out for s, _ in batch] == [T0 + k * MS for k in range(6)]
    positions = [batch[0][1].tolist() for batch in out]
    assert positions == [[0.1, 0.2], [0.1, 0.2], [0.6, 0.7], [0.1, 0.2],
                         [-0.9, -0.8], [-0.9, -0.8]]
    np.testing.assert_array_equal(q, [0.1, 0.2])  # the reading itself is not changed


@pytest.mark.parametrize('spec', ['spike@1', 'step@1', 'spike@1+0', 'step@-1+0.5'])
def test_spike_and_step_need_a_height(spec):
    with pytest.raises(ConfigError, match=r"parameter 'faults'.*spike and step ARG \(rad\)"):
        parse_faults([spec])
