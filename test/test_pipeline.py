"""joint_observer.core.stream.pipeline with JointState-shaped messages (types.SimpleNamespace).

Joints are matched by name in any order; every drop reason is produced by a message built
for it and counted; gaps and backward jumps reset; a stamp that does not increase is
dropped; after bad messages the next good one is used as if the bad ones never came;
configure() keeps the estimate.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from joint_observer.core import config as cfg
from joint_observer.core.stream.messages import peak, split_ns, stamp_ns
from joint_observer.core.stream.pipeline import (
    DROP_REASONS,
    InnovationStats,
    ObserverPipeline,
    accumulate,
    all_finite,
)

MS = 1_000_000  # ns
T0 = 100 * 1_000_000_000 + 250 * MS  # 100.25 s
JOINTS = ['shoulder', 'elbow']


def joint_state(stamp, names=JOINTS, position=(0.1, -0.2), velocity=(), effort=()):
    """A sensor_msgs/JointState look-alike."""
    sec, nanosec = split_ns(stamp)
    return SimpleNamespace(header=SimpleNamespace(stamp=SimpleNamespace(sec=sec, nanosec=nanosec)),
                           name=list(names), position=list(position), velocity=list(velocity),
                           effort=list(effort))


def observer_config(**overrides):
    raw = {'joints': JOINTS, 'estimator': 'luenberger', 'timeout': 0.1, 'max_position': 100.0,
           'max_future': 0.5, 'input_source': 'joint_states', 'model': 'damped_joint'} | overrides
    return cfg.parse_observer(raw)


def good(k, q=None):
    """The k-th good sample: stamp T0 + k ms, positions of a smooth motion, effort."""
    t = k * 1e-3
    position = (0.1 + np.sin(t), -0.2 + 0.5 * t) if q is None else q
    return joint_state(T0 + k * MS, position=position, velocity=(0.0, 0.0), effort=(0.3, -0.1))


def reference_estimates(config, samples):
    """The estimator of ``config`` fed (stamp, position, effort) directly."""
    est = cfg.make_estimator(config)
    return [est.update(s, p, u).state for s, p, u in samples]


# -- joint matching ----------------------------------------------------------------------------
@pytest.mark.parametrize('order', [['shoulder', 'elbow'], ['elbow', 'shoulder'],
                                   ['gripper', 'elbow', 'wrist', 'shoulder']])
@pytest.mark.parametrize('estimator', ['luenberger', 'kalman', 'finite_difference'])
def test_joints_are_matched_by_name_in_any_order_and_others_ignored(order, estimator):
    config = observer_config(estimator=estimator)
    pipeline = ObserverPipeline(config)
    samples, got = [], []
    for k in range(20):
        q = {'shoulder': 0.1 + 0.01 * k, 'elbow': -0.2 - 0.02 * k, 'gripper': np.nan,
             'wrist': 1e9}  # unconfigured joints: non-finite or out of range is no concern
        u = {'shoulder': 0.5, 'elbow': -1.0, 'gripper': np.inf, 'wrist': 0.0}
        msg = joint_state(T0 + k * MS, names=order, position=[q[n] for n in order],
                          effort=[u[n] for n in order])
        got.append(pipeline.process(msg).state)
        samples.append((T0 + k * MS, [q['shoulder'], q['elbow']], [0.5, -1.0]))
    np.testing.assert_array_equal(got, reference_estimates(config, samples))
    assert pipeline.used == 20
    assert not pipeline.drops


# -- drop reasons ------------------------------------------------------------------------------
def bad_messages(last):
    """Messages built for each drop reason, given the last good stamp; the clock is last + 1 ms."""
    nxt = last + MS  # the stamp a good message would have
    return {
        'empty': [joint_state(nxt, names=[], position=[]),
                  joint_state(nxt, names=[], position=[0.1])],
        'length_mismatch': [joint_state(nxt, position=[0.1]),
                            joint_state(nxt, position=[0.1, 0.2, 0.3])],
        'velocity_length': [joint_state(nxt, velocity=[0.0])],
        'effort_length': [joint_state(nxt, effort=[0.0, 0.0, 0.0])],
        'duplicate_name': [joint_state(nxt, names=['shoulder', 'shoulder', 'elbow'],
                                       position=[0.1, 0.1, 0.2])],
        'other_joints': [joint_state(nxt, names=['wrist', 'gripper'])],
        'missing_joint': [joint_state(nxt, names=['shoulder', 'wrist'])],
        'non_finite': [joint_state(nxt, position=[np.nan, 0.0]),
                       joint_state(nxt, position=[0.0, np.inf]),
                       joint_state(nxt, position=[-np.inf, 0.0])],
        'out_of_range': [joint_state(nxt, position=[100.5, 0.0]),
                         joint_state(nxt, position=[0.0, -1e5])],
        'non_finite_effort': [joint_state(nxt, effort=[np.nan, 0.0]),
                              joint_state(nxt, effort=[0.0, -np.inf])],
        'effort_out_of_range': [joint_state(nxt, effort=[1e300, 0.0]),
                                joint_state(nxt, effort=[0.0, -2e6])],
        'zero_stamp': [joint_state(0)],
        'stamp_in_future': [joint_state(nxt + 500 * MS + 1), joint_state(nxt + 3600 * 10 ** 9)],
        'stamp_not_increasing': [joint_state(last), joint_state(last - MS),
                                 joint_state(last - 1)],
        'non_finite_estimate': [joint_state(nxt, effort=[1e308, 0.0])],
    }


#: estimator_error needs an estimator that refuses a step (see the test after the next
#: one); outlier a gate, and it still gives an estimate (test_outliers.py)
MESSAGE_REASONS = tuple(r for r in DROP_REASONS if r not in ('estimator_error', 'outlier'))


def test_every_drop_reason_has_a_message_built_for_it():
    assert set(bad_messages(T0)) == set(MESSAGE_REASONS)


@pytest.mark.parametrize('estimator', ['luenberger', 'kalman'])
@pytest.mark.parametrize('reason', MESSAGE_REASONS)
def test_each_bad_message_is_dropped_and_counted_by_its_reason(reason, estimator):
    # within a max_effort this wide, 1e308 N m overflows the state: the estimate is non-finite
    wide = {'max_effort': 1e308} if reason == 'non_finite_estimate' else {}
    config = observer_config(estimator=estimator, gain=[1e9], **wide)
    pipeline = ObserverPipeline(config)
    for k in range(5):
        assert pipeline.process(good(k)) is not None
    state, stamp = pipeline.estimator.x.copy(), pipeline.estimator.stamp
    messages = bad_messages(stamp)[reason]
    for i, msg in enumerate(messages, start=1):
        with np.errstate(over='ignore', invalid='ignore'):
            assert pipeline.process(msg, now=stamp + MS) is None
        assert pipeline.drops == {reason: i}
        event = 'reset' if reason == 'non_finite_estimate' else 'dropped'
        assert pipeline.last_event == f'{event} ({reason})'
        if reason != 'non_finite_estimate':  # that one resets the estimate
            np.testing.assert_array_equal(pipeline.estimator.x, state)
            assert pipeline.estimator.stamp == stamp
    assert pipeline.used == 5
    if reason == 'non_finite_estimate':
        assert pipeline.resets == {'non_finite_estimate': len(messages)}
        assert not pipeline.estimator.initialized
        estimate = pipeline.process(good(6))  # the next good sample starts afresh: [y, 0]
        np.testing.assert_array_equal(estimate.velocity, [0.0, 0.0])
    else:
        assert not pipeline.resets


def test_a_step_the_estimator_refuses_is_dropped_and_resets_with_its_reason():
    # a euler Kalman filter of a stiff joint refuses dt > 2 / damping (here 1 ms, 0.1 s)
    config = observer_config(estimator='kalman', discretization='euler', rate=1000.0,
                             damping=[735.0, 735.0], timeout=0.5)
    pipeline = ObserverPipeline(config)
    for k in range(3):
        assert pipeline.process(good(k)) is not None
    assert pipeline.process(good(103)) is None
    assert pipeline.drops == {'estimator_error': 1}
    assert pipeline.resets == {'estimator_error': 1}
    assert pipeline.last_event.startswith('reset (estimator_error: the euler model')
    assert not pipeline.estimator.initialized
    assert pipeline.process(good(104)) is not None  # the next sample starts afresh
    assert pipeline.used == 4


def test_future_check_needs_a_clock_and_allows_max_future():
    pipeline = ObserverPipeline(observer_config())
    assert pipeline.process(joint_state(T0 + 3600 * 10 ** 9)) is not None  # no clock: no check
    pipeline = ObserverPipeline(observer_config())
    assert pipeline.process(joint_state(T0 + 500 * MS), now=T0) is not None  # exactly 0.5 s ahead


def test_effort_is_not_read_unless_the_input_source_is_joint_states():
    pipeline = ObserverPipeline(observer_config(input_source='none'))
    pipeline.process(good(0))
    estimate = pipeline.process(joint_state(T0 + MS, effort=[np.nan, 0.0]))
    assert estimate is not None
    np.testing.assert_array_equal(estimate.effort, [0.0, 0.0])


# -- time ---------------------------------------------------------------------------------------
def test_a_gap_longer_than_the_timeout_resets_and_the_sample_initializes():
    pipeline = ObserverPipeline(observer_config())
    for k in range(5):
        pipeline.process(good(k))
    late = T0 + 4 * MS + 100 * MS + 1  # 1 ns beyond the 0.1 s timeout
    estimate = pipeline.process(joint_state(late, position=[0.7, 0.8]))
    assert pipeline.resets == {'gap': 1}
    np.testing.assert_array_equal(estimate.state, [[0.7, 0.0], [0.8, 0.0]])
    assert estimate.stamp == late == pipeline.last_stamp
    assert pipeline.used == 6


def test_a_gap_of_exactly_the_timeout_does_not_reset():
    pipeline = ObserverPipeline(observer_config())
    for k in range(5):
        pipeline.process(good(k))
    estimate = pipeline.process(joint_state(T0 + 104 * MS, position=[0.7, 0.8]))
    assert not pipeline.resets
    assert np.all(estimate.velocity != 0.0)


@pytest.mark.parametrize('back', [101 * MS + 1, 10 ** 9, 50 * 10 ** 9])
def test_a_backward_jump_beyond_the_timeout_resets_once_the_next_sample_confirms_it(back):
    pipeline = ObserverPipeline(observer_config())
    for k in range(5):
        pipeline.process(good(k))
    jumped = T0 + 4 * MS - back
    assert pipeline.process(joint_state(jumped)) is None  # alone it may be a stale message
    assert pipeline.drops == {'stamp_not_increasing': 1}
    assert not pipeline.resets
    estimate = pipeline.process(joint_state(jumped + MS, position=[0.7, 0.8]))  # time goes on
    assert pipeline.resets == {'time_jump_backward': 1}
    np.testing.assert_array_equal(estimate.state, [[0.7, 0.0], [0.8, 0.0]])
    assert pipeline.last_stamp == jumped + MS
    assert pipeline.process(joint_state(jumped + 2 * MS)) is not None


@pytest.mark.parametrize('back', [100 * MS + 1, 10 ** 9])
def test_a_lone_stale_message_from_the_far_past_does_not_reset(back):
    config = observer_config()
    pipeline = ObserverPipeline(config)
    for k in range(5):
        pipeline.process(good(k))
    assert pipeline.process(joint_state(T0 + 4 * MS - back)) is None
    for k in range(5, 10):
        assert pipeline.process(good(k)) is not None
    assert not pipeline.resets
    assert pipeline.drops == {'stamp_not_increasing': 1}
    expected = reference_estimates(config, [(T0 + k * MS, good(k).position, good(k).effort)
                                            for k in range(10)])[-1]
    np.testing.assert_array_equal(pipeline.estimator.x, expected)


@pytest.mark.parametrize('back', [0, 1, 2 * MS, 100 * MS])
def test_a_stamp_equal_or_slightly_older_is_dropped(back):
    pipeline = ObserverPipeline(observer_config())
    for k in range(5):
        pipeline.process(good(k))
    assert pipeline.process(joint_state(T0 + 4 * MS - back)) is None
    assert pipeline.drops == {'stamp_not_increasing': 1}
    assert not pipeline.resets
    assert pipeline.last_stamp == T0 + 4 * MS


def test_reset_on_request_counts_and_the_next_sample_initializes():
    pipeline = ObserverPipeline(observer_config())
    pipeline.process(good(0))
    pipeline.process(good(1))
    pipeline.reset()
    assert pipeline.resets == {'request': 1}
    assert pipeline.last_event == 'reset (request)'
    assert pipeline.last_stamp is None
    estimate = pipeline.process(good(0))  # even an older stamp: the estimate was forgotten
    np.testing.assert_array_equal(estimate.velocity, [0.0, 0.0])


# -- recovery -----------------------------------------------------------------------------------
@pytest.mark.parametrize('estimator', ['luenberger', 'kalman', 'finite_difference'])
def test_after_bad_messages_the_next_good_one_is_used(estimator):
    config = observer_config(estimator=estimator)
    pipeline = ObserverPipeline(config)
    samples, got, n_bad = [], [], 0
    for k in range(30):
        if k % 5 == 4:  # a burst of every kind of bad message between good ones
            for reason, messages in bad_messages(T0 + (k - 1) * MS).items():
                for msg in messages if reason != 'non_finite_estimate' else ():
                    assert pipeline.process(msg, now=T0 + k * MS) is None
                    n_bad += 1
        msg = good(k)
        got.append(pipeline.process(msg, now=T0 + k * MS).state)
        samples.append((T0 + k * MS, msg.position, msg.effort))
    np.testing.assert_allclose(got, reference_estimates(config, samples), rtol=0, atol=0)
    assert pipeline.used == 30
    assert not pipeline.resets
    assert sum(pipeline.drops.values()) == n_bad > 0


# -- input from effort commands ----------------------------------------------------------------
@pytest.mark.parametrize(('command', 'used'), [
    (np.array([1.0, -2.0]), [1.0, -2.0]),
    (None, [0.0, 0.0]),
    (np.array([1.0, np.nan]), [0.0, 0.0]),
    (np.array([1.0, 2.0, 3.0]), [0.0, 0.0]),
])
def test_effort_commands_are_the_input_when_usable(command, used):
    pipeline = ObserverPipeline(observer_config(input_source='effort_commands'))
    pipeline.process(good(0), command=command)
    estimate = pipeline.process(good(1), command=command)  # its own effort (0.3, -0.1) ignored
    np.testing.assert_array_equal(estimate.effort, used)


# -- reconfiguration --------------------------------------------------------------------------
@pytest.mark.parametrize(('before', 'after'), [
    ('luenberger', 'luenberger'), ('kalman', 'kalman'), ('luenberger', 'kalman'),
    ('kalman', 'finite_difference'), ('finite_difference', 'luenberger'),
])
def test_configure_keeps_the_estimate(before, after):
    pipeline = ObserverPipeline(observer_config(estimator=before, kalman_steady_state=False))
    for k in range(50):
        pipeline.process(good(k))
    x, stamp = pipeline.estimator.x.copy(), pipeline.estimator.stamp
    P = getattr(pipeline.estimator, 'P', None)
    new = observer_config(estimator=after, kalman_steady_state=False, observer_gain=[8.0, 16.0])
    pipeline.configure(new)
    assert pipeline.estimator.initialized
    np.testing.assert_array_equal(pipeline.estimator.x, x)
    assert pipeline.estimator.stamp == stamp == pipeline.last_stamp
    if after == 'kalman':
        expected_P = P if P is not None else pipeline.estimator.P  # carried, or the default
        np.testing.assert_array_equal(pipeline.estimator.P, expected_P)
    estimate = pipeline.process(good(50))
    assert estimate is not None
    assert np.all(estimate.velocity != 0.0)  # went on from the estimate, no re-initialization
    assert pipeline.used == 51
    assert not pipeline.resets


@pytest.mark.parametrize('estimator', ['luenberger', 'kalman', 'finite_difference'])
def test_configure_with_the_same_config_changes_nothing(estimator):
    config = observer_config(estimator=estimator, kalman_steady_state=False)
    stream = [good(k) for k in range(60)]
    kept = ObserverPipeline(config)
    moved = ObserverPipeline(config)
    for k, msg in enumerate(stream):
        if k == 30:
            moved.configure(cfg.updated(config, 'observer', {'diagnostics_period': 5.0}))
        np.testing.assert_allclose(moved.process(msg).state, kept.process(msg).state,
                                   rtol=1e-12, atol=1e-12)


def test_configure_refuses_nothing_and_keeps_the_counters():
    pipeline = ObserverPipeline(observer_config())
    pipeline.process(good(0))
    pipeline.process(joint_state(0))
    pipeline.configure(observer_config(timeout=0.5))
    assert pipeline.drops == {'zero_stamp': 1}
    assert pipeline.used == 1
    assert pipeline.timeout_ns == 500 * MS


# -- small pieces ----------------------------------------------------------------------------
@pytest.mark.parametrize('t', [0, 1, 999_999_999, 10 ** 9, T0, 2 ** 62])
def test_stamp_round_trip(t):
    sec, nanosec = split_ns(t)
    assert 0 <= nanosec < 10 ** 9
    assert stamp_ns(SimpleNamespace(sec=sec, nanosec=nanosec)) == t


def test_innovation_statistics_are_count_mean_and_rms_since_the_last_take():
    stats = InnovationStats(2)
    assert stats.take()[0] == 0
    for v in ([1.0, -2.0], [3.0, 2.0], [-1.0, 0.0]):
        stats.add(np.array(v))
    count, mean, rms = stats.take()
    assert count == 3
    np.testing.assert_allclose(mean, [1.0, 0.0])
    np.testing.assert_allclose(rms, [np.sqrt(11 / 3), np.sqrt(8 / 3)])
    assert stats.take()[0] == 0


def test_pipeline_innovations_are_collected_for_luenberger():
    pipeline = ObserverPipeline(observer_config())
    estimates = [pipeline.process(good(k)) for k in range(10)]
    count, mean, _ = pipeline.innovations.take()
    assert count == 9  # the first sample initializes, it has no innovation
    np.testing.assert_allclose(mean, np.mean([e.innovation for e in estimates[1:]], axis=0))


def test_age_is_infinite_before_any_sample_then_seconds_since_the_last():
    pipeline = ObserverPipeline(observer_config())
    assert pipeline.age(T0) == math.inf
    pipeline.process(good(0))
    assert pipeline.age(T0 + 250 * MS) == pytest.approx(0.25, abs=1e-12)
    assert pipeline.joints == tuple(JOINTS)


@pytest.mark.parametrize('estimator', ['luenberger', 'kalman'])
def test_initial_estimate_starts_the_first_sample_only(estimator):
    """initial_estimate is x_hat at the very first sample; after a reset the reading starts it."""
    config = observer_config(estimator=estimator, initial_estimate=[0.0, 0.0])
    pipeline = ObserverPipeline(config)
    first = pipeline.process(joint_state(1000 * MS, position=(0.5, -0.3)))
    np.testing.assert_array_equal(first.state, np.zeros((2, 2)))  # not the reading
    pipeline.reset('request')
    again = pipeline.process(joint_state(2000 * MS, position=(0.5, -0.3)))
    np.testing.assert_array_equal(again.state[:, 0], [0.5, -0.3])  # from the reading now
    plain = ObserverPipeline(observer_config(estimator=estimator))
    np.testing.assert_array_equal(
        plain.process(joint_state(1000 * MS, position=(0.5, -0.3))).state[:, 0], [0.5, -0.3])


def test_initial_estimate_of_the_wrong_length_is_refused():
    with pytest.raises(cfg.ConfigError, match=r"parameter 'initial_estimate'.*give 2 values"):
        observer_config(initial_estimate=[0.0, 0.0, 0.0])


def test_joints_by_index_reads_a_stream_without_names_and_refuses_another_length():
    pipeline = ObserverPipeline(observer_config(joints_by_index=True))
    for k in range(5):  # no names: entry i is joint i
        estimate = pipeline.process(joint_state(T0 + k * MS, names=()))
        assert estimate is not None
    np.testing.assert_allclose(estimate.position, [0.1, -0.2], atol=1e-9)
    swapped = joint_state(T0 + 5 * MS, names=('elbow', 'shoulder'), position=(0.1, -0.2))
    assert pipeline.process(swapped) is not None  # by index, whatever the names say
    np.testing.assert_allclose(pipeline.estimator.x[:, 0], [0.1, -0.2], atol=1e-6)
    assert pipeline.process(joint_state(T0 + 6 * MS, names=(), position=(0.1,))) is None
    assert pipeline.drops == {'length_mismatch': 1}
    named = ObserverPipeline(observer_config())
    assert named.process(joint_state(T0, names=())) is None
    assert named.drops == {'empty': 1}


@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf, None])
@pytest.mark.parametrize('where', [0, 3, 6])
def test_compiled_checks_agree_with_numpy_wherever_the_bad_value_sits(bad, where):
    """The compiled peak and all_finite give what numpy does, NaN and inf anywhere."""
    rng = np.random.default_rng(22)
    values = rng.normal(0.0, 2.0, 7)
    if bad is not None:
        values[where] = bad
    expected = np.abs(values).max()
    got = peak(values)
    assert (math.isnan(got) and math.isnan(expected)) or got == expected
    assert all_finite(values) == bool(np.isfinite(values).all())
    P = rng.normal(size=(7, 2, 2))
    if bad is not None:
        P[where, 1, 0] = bad
    assert all_finite(P) == bool(np.isfinite(P).all())
    assert peak(np.empty(0)) == 0.0


def test_accumulate_adds_the_values_and_their_squares():
    """The compiled accumulate is total += v, total_sq += v * v."""
    v = np.array([0.5, -2.0, 3.0])
    total, total_sq = np.ones(3), np.full(3, 2.0)
    accumulate(total, total_sq, v)
    assert total.tolist() == (1.0 + v).tolist()
    assert total_sq.tolist() == (2.0 + v * v).tolist()
