"""A bag's fixed cost (issue 23 point 3): work shared or skipped gives the very same floats.

- steady_state_kalman solves a design once per (Ad, C, Qd, R), bit for bit, and hands
  out copies;
- a replay prepares the nominal period alone, and a stream with drops still gives the
  estimates of a pipeline that prepared four;
- choose_model makes the tunings of the model it does not keep only when asked, and they
  are those an eager tune_streams makes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from joint_observer.core.config import parse_observer
from joint_observer.core.linear import design
from joint_observer.core.models.white_acceleration import WhiteAcceleration
from joint_observer.core.stream.pipeline import PREPARED_PERIODS, ObserverPipeline
from joint_observer.offline import tuning
from joint_observer.offline.streams import read_joint_stream

LESSON = Path(__file__).resolve().parents[1] / 'bags' / 'lesson_1dof'


def test_a_design_is_solved_once_and_handed_out_as_copies(monkeypatch):
    solved = []
    solve = design._solve_design

    def counted(*args):
        solved.append(1)
        return solve(*args)

    monkeypatch.setattr(design, '_solve_design', counted)
    monkeypatch.setattr(design, '_designs', {})
    model = WhiteAcceleration()
    dmodel, Qd = model.discretize(0.001), model.discrete_process_noise(123.0, 0.001)
    first = design.steady_state_kalman(dmodel, Qd, [[1e-4]])
    first.P[0, 0] = -1.0  # the caller's copy: the kept design is not touched
    again = design.steady_state_kalman(dmodel, Qd, [[1e-4]])
    assert len(solved) == 1
    fresh = solve(dmodel, design.as_matrix(Qd, 'Qd', (2, 2)), np.array([[1e-4]]))
    for name in ('gain', 'P_pred', 'P'):
        assert getattr(again, name).tobytes() == getattr(fresh, name).tobytes()
    design.steady_state_kalman(dmodel, Qd, [[np.nextafter(1e-4, 1.0)]])  # another R
    assert len(solved) == 2


def test_a_pipeline_preparing_one_period_gives_the_estimates_of_one_preparing_four():
    config = parse_observer({'joints': ['j'], 'rate': 1000.0})
    rng = np.random.default_rng(3)
    steps = np.where(rng.random(400) < 0.05, 3_000_000, 1_000_000)  # drops: 3 ms gaps
    stamps = 1_000_000_000 + np.cumsum(steps)
    positions = np.cumsum(rng.normal(0.0, 1e-3, (400, 1)), axis=0)
    runs = []
    for periods in (1, PREPARED_PERIODS):
        pipeline = ObserverPipeline(config, prepared_periods=periods)
        estimator = pipeline.estimator
        assert len(estimator.tables.slots) == periods
        runs.append(estimator.batch(stamps, positions))
    assert runs[0].state.tobytes() == runs[1].state.tobytes()
    assert runs[0].stamps.tolist() == runs[1].stamps.tolist()


def test_the_model_not_kept_is_tuned_when_asked_as_tune_streams_tunes_it():
    stream = read_joint_stream(LESSON, None)
    choice = tuning.choose_model(stream)
    other = next(m for m in tuning.KINEMATIC_MODELS if m != choice.model)
    assert other in choice.candidates._searched
    eager = tuning.tune_streams(stream, tuning.KINEMATIC_MODELS, report=False)
    assert choice.candidates[other] == eager[other]
    assert list(choice.candidates) == list(tuning.KINEMATIC_MODELS)
    assert choice.tunings[0].q_used == eager[choice.model][0].q_used
