"""No degenerate tuning: what the data cannot tell from 0 never reaches a filter as it is.

A wheel at one constant speed has no acceleration to identify: the likelihood is largest at
q -> 0 (q = 2e-23 on a TurtleBot3's wheels), and a filter with that q cannot follow the first
turn. A joint whose encoder noise is hidden under its acceleration noise has sigma -> 0.
The identification keeps its estimates and reports them, and gives the filter and the params
file the rule's values instead (core.identification._used_noise, docs/TUNING.md).
"""

from __future__ import annotations

import math

import numpy as np

from joint_observer.core.identification import noise as ident
from joint_observer.core.plant.simulation import jittered_stamps, white_acceleration_path
from joint_observer.offline.tune_report import format_report, white
from joint_observer.offline.tuning import observer_parameters

RATE = 29.0  # Hz: the TurtleBot3's wheels
SPEED = 1.3045  # rad/s
SIGMA = 1e-4  # rad


def _wheel(samples: int = 1800) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(21)
    stamps = (np.arange(samples) * (1e9 / RATE)).astype(np.int64)
    return stamps, SPEED * stamps / 1e9 + SIGMA * rng.standard_normal(samples)


def _rho(tuning: ident.JointTuning) -> float:
    """The filter's rho = q T^3 / sigma^2 (white acceleration), from q_used and sigma_used."""
    return tuning.q_used / (tuning.rate ** 3 * tuning.sigma_used ** 2)


def test_a_constant_speed_wheel_gets_the_rules_q_not_the_likelihoods_zero():
    stamps, y = _wheel()
    tuning = ident.identify_joint(stamps, y, name='wheel_left_joint')
    assert tuning.q < 1e-12  # the estimate, reported as it is
    assert 'q is not identifiable' in tuning.note
    assert 'q not identified' in tuning.used_note
    assert 'sigma not identified' not in tuning.used_note
    assert abs(tuning.sigma_used / SIGMA - 1) < 0.1  # sigma is identified
    # the floor: a bandwidth of 1 / FOLLOW_SAMPLES rad per sample, rho = FOLLOW_SAMPLES^-4
    assert math.isclose(_rho(tuning), ident.FOLLOW_SAMPLES ** -4, rel_tol=1e-9)
    params = observer_parameters(_stream(stamps, y), [tuning])
    assert params['process_noise'] == [tuning.q_used]
    assert params['encoder_noise'] == [tuning.sigma_used]


def test_the_rules_q_follows_a_turn_within_a_few_dozen_samples():
    # tuned on the constant speed, run on a turn: the velocity steps from +1.3 to -1.3 rad/s
    stamps, y = _wheel()
    tuning = ident.identify_joint(stamps, y)
    turn = np.concatenate([y, y[-1] - (y[1:601] - y[0])])
    t = np.arange(len(turn)) / RATE
    dt = np.diff(t)
    velocity = ident.filter_pass(dt, turn, tuning.q_used, tuning.sigma_used ** 2)[2]
    after = velocity[len(y) - 2:]  # filter_pass starts at sample 2: row k is sample k + 2
    error = np.abs(after + SPEED)
    assert error[0] > SPEED  # at the turn: the old velocity
    followed = int(np.argmax(error < 0.05 * 2 * SPEED))  # within 5 % of the change
    assert error[followed:].max() < 0.05 * 2 * SPEED
    assert followed <= 6 * ident.FOLLOW_SAMPLES, followed
    # with the estimate's own q it takes ten times as long
    slow = ident.filter_pass(dt, turn, tuning.q, tuning.sigma ** 2)[2][len(y) - 2:]
    assert int(np.argmax(np.abs(slow + SPEED) < 0.05 * 2 * SPEED)) > 10 * followed


def test_a_sigma_hidden_under_the_acceleration_noise_gets_its_95_percent_bound():
    rng = np.random.default_rng(5)
    stamps = jittered_stamps(100.0, 60.0, rng)
    position, velocity = white_acceleration_path(stamps, 1e3, rng)
    y = position + 1e-6 * rng.standard_normal(len(stamps))
    tuning = ident.identify_joint(stamps, y)
    assert 'sigma is not identifiable' in tuning.note
    assert 'sigma not identified: uses sigma' in tuning.used_note
    assert tuning.sigma_used > tuning.sigma
    # the data do not refuse it: within the 95 % deviance of the best
    profile = ident._Profile(ident._usable(stamps, y)[0])
    best = ident._search(profile, 0.0)
    used = math.log(tuning.q_used / tuning.sigma_used ** 2 * profile.stream.scale)
    deviance = 2 * (profile.objective(used) - profile.objective(best))
    assert 0 <= deviance <= 3.85
    # and it costs the velocity nothing
    dt = np.diff(stamps) / 1e9

    def rmse(q: float, sigma: float) -> float:
        v = ident.filter_pass(dt, y, q, sigma ** 2)[2]
        return float(np.sqrt(np.mean((v - velocity[2:]) ** 2)))
    assert rmse(tuning.q_used, tuning.sigma_used) < 1.01 * rmse(tuning.q, tuning.sigma)


def test_identified_joints_keep_their_estimates():
    rng = np.random.default_rng(6)
    stamps = jittered_stamps(100.0, 60.0, rng)
    position, _ = white_acceleration_path(stamps, 10.0, rng)
    tuning = ident.identify_joint(stamps, position + 1e-3 * rng.standard_normal(len(stamps)))
    assert tuning.used_note == ''
    assert (tuning.q_used, tuning.sigma_used) == (tuning.q, tuning.sigma)


def test_the_report_says_what_was_not_identified_and_what_the_filter_takes():
    stamps, y = _wheel()
    tuning = ident.identify_joint(stamps, y, name='wheel_left_joint')
    report = format_report('/joint_states', [tuning])
    assert 'NOT IDENTIFIED: q not identified: uses q' in report
    takes = f'the params file and the filter take sigma {tuning.sigma_used:.3g} rad, q '
    assert f'{takes}{tuning.q_used:.3g}' in report


def test_the_report_claims_nothing_against_finite_differences_when_not_white():
    # a servo read at 3.8 Hz, republished at 25 Hz: each value held for 6-7 samples
    rng = np.random.default_rng(7)
    stamps = jittered_stamps(25.0, 60.0, rng, jitter=0.0)
    position, _ = white_acceleration_path(stamps, 0.5, rng)
    held = position[(np.arange(len(position)) * 38 // 250) * 250 // 38]
    tuning = ident.identify_joint(stamps, held + 1e-4 * rng.standard_normal(len(held)))
    assert white(tuning) == 'not white'
    report = format_report('/joint_states', [tuning])
    assert 'no comparison: the innovations are not white' in report
    assert 'x)' not in report
    stamps = jittered_stamps(100.0, 60.0, rng)
    position, _ = white_acceleration_path(stamps, 10.0, rng)
    white_one = ident.identify_joint(stamps, position + 1e-3 * rng.standard_normal(len(stamps)))
    assert white(white_one) == 'white'
    assert 'x)' in format_report('/joint_states', [white_one])


def _stream(stamps: np.ndarray, y: np.ndarray):
    from joint_observer.offline.streams import JointStream

    return JointStream(topic='/joint_states', joints=('wheel_left_joint',), by_index=False,
                       messages=len(stamps), other_name_sets=(), stamps=stamps,
                       log_times=stamps, position=y[:, None], velocity=None, effort=None,
                       report=None)  # type: ignore[arg-type]
