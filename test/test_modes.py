"""Motion that is not white acceleration, held samples, the filler's outlier gate (issue 20.4).

The Kalman kernel's two options of the model-free default: ``process_noise_adaptation``
(q lowered while the innovations are consistent, raised back when not) and
``held_samples`` (an exact repeat predicted only, counted); ``detect_holding`` telling held
samples from a quantized encoder's repeats, and what tune writes; the velocity filler's
outlier gate on a repeating glitch value.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from joint_observer.core import config as cfg
from joint_observer.core.errors import ConfigError
from joint_observer.core.estimators import kalman_kernel
from joint_observer.core.estimators.kalman import Adaptation, Kalman
from joint_observer.core.identification.noise import (
    HELD_MIN_FRACTION,
    detect_holding,
    identify_joint,
)
from joint_observer.core.models.base import continuous_process_noise
from joint_observer.core.models.white_acceleration import WhiteAcceleration
from joint_observer.core.plant.simulation import jittered_stamps, quantize
from joint_observer.core.stream.filler import VelocityFiller
from joint_observer.core.stream.pipeline import ObserverPipeline

GLITCH = 1.43274


def smooth_step(s):
    s = np.clip(s, 0.0, 1.0)
    return s ** 3 * (10 - 15 * s + 6 * s ** 2)


def wheel(seconds=120.0, seed=7, rate=30.0):
    """A wheel at 1.3 rad/s that turns to other speeds and back (stamps ns, p, v)."""
    rng = np.random.default_rng(seed)
    t_ns = jittered_stamps(rate, seconds, rng, jitter=0.0)
    t = t_ns / 1e9
    v = np.full(len(t), 1.3045)
    start = 8.0
    while start < seconds - 4:
        dur, to, hold = rng.uniform(0.5, 1.5), rng.uniform(-1.5, 2.0), rng.uniform(2.0, 5.0)
        v = v + (to - 1.3045) * (smooth_step((t - start) / dur)
                                 - smooth_step((t - start - dur - hold) / dur))
        start += 2 * dur + hold + rng.uniform(6.0, 12.0)
    p = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))])
    return t_ns, p, v, rng


def held(t_ns, p, update_hz, rng, sigma):
    """The readings of a driver updating at update_hz, republished at every stamp."""
    t = t_ns / 1e9
    updates = np.floor(t * update_hz)
    fresh = np.concatenate([[True], np.diff(updates) > 0])
    y = p + sigma * rng.standard_normal(len(p))
    idx = np.maximum.accumulate(np.where(fresh, np.arange(len(p)), 0))
    return y[idx]


def kalman(q, sigma, **kw):
    model = WhiteAcceleration()
    return Kalman([model], continuous_process_noise(model, q), sigma ** 2, **kw)


def rmse(a, b, skip=30):
    return float(np.sqrt(np.mean((a[skip:] - b[skip:]) ** 2)))


# -- process_noise_adaptation ---------------------------------------------------------------
def test_the_adaptation_follows_a_wheel_better_than_the_single_q_it_was_tuned_with():
    t, p, v, rng = wheel()
    y = p + 2e-3 * rng.standard_normal(len(p))
    tuning = identify_joint(t, y)
    single = kalman(tuning.q, tuning.sigma).batch(t, y[:, None]).state[:, 0, 1]
    f = kalman(tuning.q, tuning.sigma, steady_state=False, adaptation=Adaptation())
    adaptive = f.batch(t, y[:, None]).state[:, 0, 1]
    fd = np.concatenate([[0.0], np.diff(y) / (np.diff(t) / 1e9)])
    assert np.all(np.isfinite(adaptive))
    assert rmse(adaptive, v) < 0.97 * rmse(single, v)
    assert rmse(adaptive, v) < 0.5 * rmse(fd, v)
    # the scale stays within [1 / range, 1], and it did go down (a constant speed)
    assert 1.0 / Adaptation().range <= f.q_scale[0] <= 1.0


def test_the_scale_goes_down_while_still_and_back_to_one_when_the_joint_moves():
    rng = np.random.default_rng(3)
    t = np.arange(2000, dtype=np.int64) * 10_000_000  # 100 Hz
    p = np.where(t < 10_000_000_000, 0.0, 2.0 * (t / 1e9 - 10.0))  # still, then 2 rad/s
    y = p + 1e-3 * rng.standard_normal(len(p))
    f = kalman(1.0, 1e-3, steady_state=False, adaptation=Adaptation(range=100.0))
    f.update(int(t[0]), [y[0]])
    scale = []
    for k in range(1, 1010):
        f.update(int(t[k]), [y[k]])
        scale.append(f.q_scale[0])
    still = np.asarray(scale[100:998])
    assert still.mean() < 0.5  # consistent innovations: q mostly well below its tuning
    assert still.min() >= 0.01  # never below q / adaptation_range
    assert scale[-1] == 1.0  # the joint moves: the NIS rises, q is back within 10 samples


def test_the_node_and_replay_paths_give_the_same_floats_with_both_options():
    t, p, _, rng = wheel(seconds=30.0)
    y = held(t, p, 3.8 * 30 / 25, rng, 1e-3)
    kw = {'steady_state': True, 'adaptation': Adaptation(), 'held_samples': True}
    batch = kalman(0.05, 1e-3, **kw)
    whole = batch.batch(t, y[:, None]).state
    one = kalman(0.05, 1e-3, **kw)
    steps = np.stack([one.update(int(s), [q]).state for s, q in zip(t, y, strict=True)])
    assert np.array_equal(whole, steps)
    assert np.array_equal(batch.held, one.held)
    assert batch.held[0] > 0


def test_without_the_options_the_estimate_is_todays():
    t, p, _, rng = wheel(seconds=30.0)
    y = p + 2e-3 * rng.standard_normal(len(p))
    plain = kalman(0.05, 2e-3).batch(t, y[:, None]).state
    off = kalman(0.05, 2e-3, adaptation=None, held_samples=False)
    assert np.array_equal(off.batch(t, y[:, None]).state, plain)
    assert off.held[0] == 0


@pytest.mark.parametrize(('name', 'value'), [('adaptation_window', 1.0),
                                             ('adaptation_range', 0.5),
                                             ('process_noise_adaptation', 'yes'),
                                             ('held_samples', 1)])
def test_a_bad_option_is_refused_with_its_name_value_and_what_is_allowed(name, value):
    with pytest.raises(ConfigError) as err:
        cfg.parse_observer({name: value})
    text = str(err.value)
    assert name in text
    assert repr(value) in text
    assert 'expected' in text


def test_the_options_default_off_and_build_the_filter_they_name():
    assert Kalman.settings_of(cfg.parse_observer({})).adaptation is None
    config = cfg.parse_observer({'process_noise_adaptation': True, 'adaptation_window': 5.0,
                                 'adaptation_range': 10.0, 'held_samples': True})
    f = Kalman.from_config(config)
    assert f.adaptation == Adaptation(5.0, 10.0)
    assert f.held_samples
    assert f._limits[kalman_kernel.ALPHA] == 0.2
    assert f._limits[kalman_kernel.SCALE_MIN] == 0.1


# -- held samples --------------------------------------------------------------------------
def servo(seconds=60.0, seed=1, sigma=1e-3, glitch=False):
    """A servo read at 3.8 Hz, republished at 25 Hz (stamps, readings, true velocity)."""
    rng = np.random.default_rng(seed)
    t = jittered_stamps(25.0, seconds, rng, jitter=0.0)
    s = t / 1e9
    p, v = 0.8 * np.sin(0.4 * s), 0.32 * np.cos(0.4 * s)
    y = held(t, p, 3.8, rng, sigma)
    if glitch:
        y[500:516] = GLITCH
    return t, y, v


def test_held_samples_are_predicted_only_counted_and_follow_better():
    t, y, v = servo()
    repeats = int(np.sum(np.diff(y) == 0))
    tuning = identify_joint(t[np.concatenate([[True], np.diff(y) != 0])],
                            y[np.concatenate([[True], np.diff(y) != 0])])
    fused = kalman(tuning.q, tuning.sigma).batch(t, y[:, None]).state[:, 0, 1]
    f = kalman(tuning.q, tuning.sigma, held_samples=True)
    predicted = f.batch(t, y[:, None]).state[:, 0, 1]
    assert f.held[0] == repeats
    assert np.all(np.isfinite(predicted))
    assert rmse(predicted, v) < 0.8 * rmse(fused, v)


def test_the_pipeline_counts_held_messages():
    t, y, _ = servo(seconds=10.0)
    pipeline = ObserverPipeline(cfg.parse_observer({'encoder_noise': [1e-3],
                                                    'held_samples': True}))
    for s, q in zip(t, y, strict=True):
        pipeline.process(SimpleNamespace(
            header=SimpleNamespace(stamp=SimpleNamespace(sec=int(s) // 10 ** 9 + 1,
                                                         nanosec=int(s) % 10 ** 9)),
            name=['joint1'], position=[float(q)], velocity=[], effort=[]), now=None)
    assert pipeline.estimator.held[0] == int(np.sum(np.diff(y) == 0))


def test_detect_holding_finds_the_servo_and_its_true_rate():
    t, y, _ = servo()
    h = detect_holding(t, y)
    assert h.held
    assert h.update_rate == pytest.approx(3.8, rel=0.05)
    assert h.repeats == pytest.approx(1 - 3.8 / 25, abs=0.03)
    q = quantize(y[:, None], np.array([4096.0]))[:, 0]  # a quantized held servo too
    assert detect_holding(t, q, 2 * np.pi / 4096).held


def test_a_quantized_encoders_repeats_are_not_held_samples():
    rng = np.random.default_rng(5)
    t = jittered_stamps(100.0, 60.0, rng, jitter=0.0)
    step = 2 * np.pi / 4096
    still = quantize((0.3 + 0.4 * step * rng.standard_normal(len(t)))[:, None],
                     np.array([4096.0]))[:, 0]
    crawl = quantize((0.2 * step * np.arange(len(t)))[:, None], np.array([4096.0]))[:, 0]
    for y in (still, crawl):
        h = detect_holding(t, y, step)
        assert h.repeats > HELD_MIN_FRACTION  # it repeats enough to be held ...
        assert not h.held  # ... but it changes by one step at a time
        assert h.change_steps < 2
    noisy = 0.3 + 1e-3 * rng.standard_normal(len(t))  # noise never repeats
    assert not detect_holding(t, noisy).held


def test_tune_writes_the_options_where_it_finds_holding():
    from joint_observer.offline.streams import JointStream
    from joint_observer.offline.tuning import holding_report, observer_parameters, tune_stream

    t, y, _ = servo()
    rng = np.random.default_rng(2)
    free = 0.5 * np.sin(t / 1e9) + 1e-3 * rng.standard_normal(len(t))

    def stream(*columns):
        names = tuple(f'j{i}' for i in range(len(columns)))
        return JointStream(topic='/joint_states', joints=names, by_index=False,
                           messages=len(t), other_name_sets=(), stamps=t, log_times=t,
                           position=np.column_stack(columns), velocity=None, effort=None,
                           report=None)  # type: ignore[arg-type]

    with_held = stream(free, y)
    params = observer_parameters(with_held, tune_stream(with_held))
    assert params['held_samples'] is True
    assert params['process_noise_adaptation'] is True
    cfg.parse_observer(params)  # what tune writes, the observer takes
    report = holding_report(with_held)
    assert 'j1: HELD' in report
    assert 'j0: not held' in report
    plain = stream(free)
    assert observer_parameters(plain, tune_stream(plain))['held_samples'] is False


# -- the filler's outlier gate ---------------------------------------------------------------
def test_the_filler_takes_the_observers_gate_default_and_counts_outliers():
    assert cfg.parse_velocity_filler({}).values['outlier_threshold'] == (
        cfg.by_name(cfg.OBSERVER, 'outlier_threshold').default)
    with pytest.raises(ConfigError, match='outlier_threshold'):
        cfg.parse_velocity_filler({'outlier_threshold': -1.0})
    t, y, _ = servo(glitch=True)

    def run(**raw):
        f = VelocityFiller(cfg.parse_velocity_filler({'encoder_noise': [1e-3],
                                                      'held_samples': True, **raw}))
        out = []
        for s, q in zip(t, y, strict=True):
            vel = f.fill(SimpleNamespace(
                header=SimpleNamespace(stamp=SimpleNamespace(sec=int(s) // 10 ** 9 + 1,
                                                             nanosec=int(s) % 10 ** 9)),
                name=['joint1'], position=[float(q)], velocity=[], effort=[]))
            out.append(np.nan if vel is None else vel[0])
        return f, np.asarray(out)

    open_filler, open_velocity = run()
    gated, gated_velocity = run(outlier_threshold=5.0)
    assert open_filler.drops['outlier'] == 0
    assert gated.drops['outlier'] >= 1
    assert np.nanmax(np.abs(open_velocity[490:560])) > 2.0  # the glitch, followed
    assert np.nanmax(np.abs(gated_velocity[490:560])) < 1.0  # the glitch, not fused
