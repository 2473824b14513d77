"""The no-config default of a long log, and the memory offline commands keep (issue 23, 2).

offline/long_default.py identifies a stream of more than SUBSET_FROM rows on blocks spread
over it and checks it on the whole; here SUBSET_FROM and BLOCK_ROWS are made small, so a
stream of 60 000 rows is "long" and its subset 10 blocks of 1000.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import REPO_ROOT

from joint_observer.bags.bulk import read_joint_state_arrays
from joint_observer.offline import long_default
from joint_observer.offline.long_default import model_free_default, subset, whole_nis
from joint_observer.offline.smooth_bag import _bins, _envelope, smoothed_columns
from joint_observer.offline.streams import JointStream, joint_stream
from joint_observer.offline.tuning import holdings, model_free

BAGS = REPO_ROOT / 'bags'
RATE = 1000.0
Q, SIGMA = 4e-3, 1e-4  # white acceleration (rad/s^2)^2 s, encoder noise rad


def _stream(position: np.ndarray) -> JointStream:
    t = (np.arange(len(position)) * (1e9 / RATE)).astype(np.int64) + 10**9
    position = position.reshape(len(t), -1)
    return JointStream(topic='/joint_states',
                       joints=tuple(f'j{i}' for i in range(position.shape[1])), by_index=False,
                       messages=len(t), other_name_sets=(), stamps=t, log_times=t,
                       position=position, velocity=None, effort=None,
                       report=None)  # type: ignore[arg-type]


def _white_acceleration(rows: int, seed: int, q: float | np.ndarray = Q,
                        sigma: float | np.ndarray = SIGMA) -> np.ndarray:
    rng = np.random.default_rng(seed)
    dt = 1.0 / RATE
    v = np.cumsum(rng.normal(0.0, 1.0, rows) * np.sqrt(q / dt) * dt)
    return np.cumsum(v * dt) + rng.normal(0.0, 1.0, rows) * sigma


@pytest.fixture
def small_long(monkeypatch):
    """A "long" stream is one of more than 20 000 rows; its subset 10 blocks of 1000."""
    monkeypatch.setattr(long_default, 'SUBSET_FROM', 20_000)
    monkeypatch.setattr(long_default, 'BLOCK_ROWS', 1_000)


def test_a_short_stream_is_tuned_whole_as_before():
    stream = _stream(_white_acceleration(5_000, seed=1))
    default = model_free_default(stream, 'auto')
    config, choice = model_free(stream, 'auto')
    assert default.how == ''
    assert default.identified_on is stream
    assert default.config.values == config.values
    assert [t.q for t in default.choice.tunings] == [t.q for t in choice.tunings]


@pytest.mark.usefixtures('small_long')
def test_a_long_stream_is_identified_on_its_blocks_and_runs_the_steady_state_filter():
    stream = _stream(_white_acceleration(60_000, seed=2))
    default = model_free_default(stream, 'white_acceleration')
    assert default.identified_on.rows == 10_000
    assert 'identified on 10000 of its 60000 rows' in default.how
    (t,) = default.choice.tunings
    assert abs(np.log(t.q_used / Q)) < 3 * t.se_log_q
    assert abs(np.log(t.sigma_used / SIGMA)) < 3 * t.se_log_sigma
    # the motion is the model's: one filter, no adaptation (the steady state's kernel)
    assert default.config.estimator == 'kalman'
    assert default.config.values['process_noise_adaptation'] is False
    assert 'steady-state' in default.how
    nis = whole_nis(stream, default.choice.tunings, holdings(default.identified_on))
    assert abs(nis[0] - 1.0) <= long_default.NIS_TOLERANCE


@pytest.mark.usefixtures('small_long')
def test_blocks_unlike_the_rest_of_the_log_fall_back_to_the_whole_log():
    # the blocks' rows quiet (sigma 1e-4), every other row 3x the encoder noise
    rows = 60_000
    position = _white_acceleration(rows, seed=3)
    in_blocks = np.zeros(rows, dtype=bool)  # the subset's rows: of a stream of row numbers
    in_blocks[subset(_stream(np.arange(rows, dtype=np.float64))).position[:, 0].astype(int)] = True
    assert in_blocks.sum() == 10_000
    loud = np.random.default_rng(4).normal(0.0, 3 * SIGMA, rows)
    position = position + np.where(in_blocks, 0.0, loud)
    stream = _stream(position)
    default = model_free_default(stream, 'white_acceleration')
    assert 'identified on the whole log' in default.how
    assert default.identified_on is stream
    assert default.choice.tunings[0].samples == rows


@pytest.mark.usefixtures('small_long')
def test_moves_and_stops_keep_the_adaptation():
    # still for 2 s, moving for 2 s, over and over: q that changes over the log
    rows = 60_000
    moving = (np.arange(rows) // 2000) % 2 == 1
    q = np.where(moving, 40.0, 4e-6)
    stream = _stream(_white_acceleration(rows, seed=5, q=q))
    default = model_free_default(stream, 'white_acceleration')
    assert default.config.values['process_noise_adaptation'] is True
    assert 'process_noise_adaptation for j0' in default.how


def test_the_stream_shares_the_bulk_columns_when_every_message_is_in_order():
    bag = BAGS / 'lesson_1dof'
    arrays, report = read_joint_state_arrays(bag, '/joint_states')
    stream = joint_stream('/joint_states', arrays, report)
    assert np.shares_memory(stream.position, arrays.position)
    assert np.array_equal(stream.stamps, arrays.stamp)


def test_the_smoothing_keeps_a_copy_of_its_columns_off_the_bulk_block():
    bag = BAGS / 'lesson_1dof'
    arrays, report = read_joint_state_arrays(bag, '/joint_states')
    stream = joint_stream('/joint_states', arrays, report)
    config = model_free(stream, 'white_acceleration')[0]
    kept = smoothed_columns(stream, config)
    assert kept.velocity is None
    assert kept.effort is None  # input_source none
    assert not np.shares_memory(kept.position, arrays.position)
    assert np.array_equal(kept.position, stream.position, equal_nan=True)


def test_the_png_envelope_keeps_each_bins_extremes_and_a_short_curve_whole():
    t = np.arange(100_000) / RATE
    y = np.sin(t) + np.random.default_rng(6).normal(0.0, 0.1, len(t))
    y[500] = 9.0  # one spike: drawn
    y[70_000:70_100] = np.nan
    bins = _bins(len(t))
    tb, yb = _envelope(t, y, bins)
    assert len(tb) == len(yb) == 2 * len(bins) < len(t)
    assert np.nanmax(yb) == 9.0
    assert np.nanmin(yb) == np.nanmin(y)
    assert np.isnan(yb).sum() == 4  # the two bins of NaN only: a gap in the curve
    assert np.array_equal(_envelope(t, y, bins, np.fmin)[1], yb[0::2], equal_nan=True)
    assert np.array_equal(_envelope(t, y, bins, np.fmax)[1], yb[1::2], equal_nan=True)
    short_t, short_y = t[:100], y[:100]
    drawn = _envelope(short_t, short_y, _bins(100))
    assert drawn[0] is short_t
    assert drawn[1] is short_y
