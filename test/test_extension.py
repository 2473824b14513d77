"""Models and estimators are units of extension: a new one is a file and a registry line.

A 3-state constant-acceleration model defined here, in the test, runs through the Kalman
filter, the Luenberger observer, the observer config and the pipeline with no edit to
joint_observer.core: its state layout sets the sizes, and the covariance rows take the
layout's field names. The registry dispatches by the classes' ``name`` and the covariance
output follows their ``has_covariance``.
"""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace
from typing import ClassVar

import numpy as np
import pytest

from joint_observer.core import config as cfg
from joint_observer.core.config import registry
from joint_observer.core.estimators import FiniteDifference, Kalman, Luenberger
from joint_observer.core.linear.design import observer_gain, white_acceleration_noise
from joint_observer.core.linear.system import LinearModel
from joint_observer.core.models import DampedJoint, JointModel, WhiteAcceleration, shared_layout
from joint_observer.core.models.white_jerk import WhiteJerk
from joint_observer.core.state import POSITION_VELOCITY, StateLayout, derivatives
from joint_observer.core.stream.messages import split_ns
from joint_observer.core.stream.pipeline import (
    ObserverPipeline,
    covariance_fields,
    covariance_rows,
)

MS = 1_000_000  # ns
T0 = 50 * 1_000_000_000
ACCELERATION = 2.0  # rad/s^2


class ConstantAcceleration(JointModel):
    """x = [q, qdot, qddot], qddot' = w (white jerk), no input, read by an encoder."""

    name: ClassVar[str] = 'constant_acceleration'
    layout: ClassVar[StateLayout] = derivatives(3)

    def __init__(self) -> None:
        super().__init__(A=np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]]),
                         B=np.zeros((3, 1)), C=np.array([[1.0, 0.0, 0.0]]))

    @classmethod
    def from_config(cls, config):
        return tuple(cls() for _ in config.joints)


def parabola(k, dt=1e-3):
    """Positions a t^2 / 2 of two joints (the second backward, at half that), sample k."""
    t = k * dt
    return np.array([0.5 * ACCELERATION * t * t, -0.25 * ACCELERATION * t * t])


def joint_state(stamp, names, position):
    sec, nanosec = split_ns(stamp)
    return SimpleNamespace(header=SimpleNamespace(stamp=SimpleNamespace(sec=sec, nanosec=nanosec)),
                           name=list(names), position=list(position), velocity=[], effort=[])


# -- the state layout ------------------------------------------------------------------------
def test_the_joint_layout_names_q_and_qdot_and_the_covariance_fields_of_the_node():
    assert POSITION_VELOCITY.names == ('q', 'qdot')
    assert POSITION_VELOCITY.n == 2
    assert covariance_fields(POSITION_VELOCITY) == ('P_qq', 'P_qv', 'P_vv', 'innovation')


def test_a_three_state_layout_names_the_acceleration_and_six_covariance_entries():
    layout = derivatives(3)
    assert layout.names == ('q', 'qdot', 'qddot')
    assert layout.index('qddot') == 2
    assert covariance_fields(layout) == ('P_qq', 'P_qv', 'P_qa', 'P_vv', 'P_va', 'P_aa',
                                         'innovation')


def test_covariance_rows_hold_the_upper_triangle_and_the_innovation():
    estimator = Kalman([DampedJoint(0.5, 1.0)] * 2, np.diag([0.0, 1.0]), [1e-4, 4e-4])
    estimator.update(T0, [0.1, 0.2])
    estimate = estimator.update(T0 + MS, [0.11, 0.19])
    rows = covariance_rows(estimate, estimator.layout)
    P = estimate.covariance
    np.testing.assert_array_equal(rows[:, 0], P[:, 0, 0])
    np.testing.assert_array_equal(rows[:, 1], P[:, 0, 1])
    np.testing.assert_array_equal(rows[:, 2], P[:, 1, 1])
    np.testing.assert_array_equal(rows[:, 3], estimate.innovation)


def test_a_layout_with_a_name_twice_is_refused():
    with pytest.raises(ValueError, match='unique'):
        StateLayout(('q', 'q'), ('q', 'v'), ('rad', 'rad/s'))


def test_a_bare_linear_model_gets_the_layout_of_q_and_its_derivatives():
    A = np.diag(np.ones(4), 1)  # a chain of five integrators
    model = LinearModel(A, np.zeros((5, 1)), np.eye(1, 5))
    estimator = Kalman([model], white_acceleration_noise(1.0, 5), 1e-6)
    assert estimator.layout.names == ('q', 'qdot', 'qddot', 'qdddot', 'q_d4')
    estimator.update(T0, [0.0])
    estimate = estimator.update(T0 + MS, [1e-6])
    assert len(covariance_fields(estimator.layout)) == 5 * 6 // 2 + 1
    assert covariance_rows(estimate, estimator.layout).shape == (1, 16)


def test_a_layout_needs_a_symbol_and_a_unit_per_name():
    with pytest.raises(ValueError, match='one symbol and one unit per name'):
        StateLayout(('q', 'qdot'), ('q',), ('rad', 'rad/s'))


def test_joints_of_different_layouts_are_refused():
    with pytest.raises(ValueError, match='same states'):
        shared_layout([DampedJoint(0.5, 1.0), ConstantAcceleration()])


# -- the models ------------------------------------------------------------------------------
def test_the_damped_joint_is_the_lessons_model():
    m = DampedJoint(0.5, 2.0)
    np.testing.assert_array_equal(m.A, [[0.0, 1.0], [0.0, -0.5]])
    np.testing.assert_array_equal(m.B, [[0.0], [2.0]])
    np.testing.assert_array_equal(m.C, [[1.0, 0.0]])
    np.testing.assert_array_equal(m.process_noise(3.0), [[0.0, 0.0], [0.0, 3.0]])


def test_the_white_acceleration_model_has_no_input_and_tracks_a_ramp():
    m = WhiteAcceleration()
    np.testing.assert_array_equal(m.A, [[0.0, 1.0], [0.0, 0.0]])
    np.testing.assert_array_equal(m.B, [[0.0], [0.0]])
    estimator = Kalman([m], m.process_noise(10.0), 1e-6)
    stamps = T0 + MS * np.arange(2000)
    ramp = 0.3 * MS * np.arange(2000)[:, None] / 1e9  # 0.3 rad/s
    batch = estimator.batch(stamps, ramp, np.full_like(ramp, 5.0))  # the torque is ignored
    assert batch.velocity[-1, 0] == pytest.approx(0.3, rel=1e-6)


def test_the_registry_lists_the_models_by_their_names():
    assert dict(registry.MODELS) == {'damped_joint': DampedJoint,
                                     'white_acceleration': WhiteAcceleration,
                                     'white_jerk': WhiteJerk}
    assert registry.model_class(WhiteAcceleration.name) is WhiteAcceleration


# -- a three-state model, defined here ---------------------------------------------------------
def test_a_three_state_model_runs_through_the_kalman_filter():
    models = [ConstantAcceleration(), ConstantAcceleration()]
    Q = np.stack([m.process_noise(1.0) for m in models])
    estimator = Kalman(models, Q, [1e-8, 1e-8], steady_state=False)
    for k in range(3000):
        estimate = estimator.update(T0 + k * MS, parabola(k))
    assert estimate.state.shape == (2, 3)
    assert estimate.covariance.shape == (2, 3, 3)
    assert np.all(np.isfinite(estimate.state))
    assert np.all(np.isfinite(estimate.covariance))
    np.testing.assert_allclose(estimate.state[:, 2], [ACCELERATION, -0.5 * ACCELERATION],
                               rtol=1e-3)
    np.testing.assert_allclose(estimate.velocity, [ACCELERATION * 2.999,
                                                   -0.5 * ACCELERATION * 2.999], rtol=1e-4)


@pytest.mark.parametrize('discretization', ['zoh', 'euler'])
def test_a_three_state_model_runs_through_the_luenberger_observer(discretization):
    model = ConstantAcceleration()
    L = observer_gain(model.A, model.C, [-4.0, -5.0, -6.0])
    np.testing.assert_allclose(L[:, 0], [15.0, 74.0, 120.0])
    estimator = Luenberger([model, model], L, discretization=discretization)
    positions = np.stack([parabola(k) for k in range(3000)])
    batch = estimator.batch(T0 + MS * np.arange(3000), positions)
    assert batch.state.shape == (3000, 2, 3)
    assert np.all(np.isfinite(batch.state))
    np.testing.assert_allclose(batch.state[-1, :, 2], [ACCELERATION, -0.5 * ACCELERATION],
                               rtol=1e-2)


def test_finite_differences_of_a_three_state_model_difference_again_from_the_third_reading():
    estimator = FiniteDifference([ConstantAcceleration()])
    estimator.update(T0, [0.0])
    estimate = estimator.update(T0 + MS, [0.001])
    np.testing.assert_allclose(estimate.state, [[0.001, 1.0, 0.0]])  # qddot not defined yet
    estimate = estimator.update(T0 + 2 * MS, [0.003])
    np.testing.assert_allclose(estimate.state, [[0.003, 2.0, 1000.0]])


def three_state_observer(estimator):
    raw = {'joints': ['a', 'b'], 'estimator': estimator, 'output_matrix': [1.0, 0.0, 0.0],
           'observer_gain': [15.0, 74.0, 120.0], 'encoder_noise': [1e-4],
           'process_noise': [1.0], 'initial_estimate': [0.0, 0.0, 0.0]}
    return cfg.parse_observer(raw, model=ConstantAcceleration)


@pytest.mark.parametrize('estimator', [Kalman.name, Luenberger.name])
def test_a_three_state_model_runs_through_the_config_and_the_pipeline(estimator):
    config = three_state_observer(estimator)
    assert config.layout.n == 3
    assert config.L.shape == (2, 3)
    pipeline = ObserverPipeline(config)
    assert pipeline.estimator.name == estimator
    assert pipeline.has_covariance is registry.ESTIMATORS[estimator].has_covariance
    for k in range(3000):
        estimate = pipeline.process(joint_state(T0 + k * MS, ['b', 'a'], parabola(k)[::-1]))
        assert estimate is not None
    assert pipeline.used == 3000
    assert not pipeline.drops
    assert estimate.state.shape == (2, 3)
    assert np.all(np.isfinite(estimate.state))
    np.testing.assert_allclose(estimate.state[:, 2], [ACCELERATION, -0.5 * ACCELERATION],
                               rtol=0.05)
    if pipeline.has_covariance:
        assert pipeline.covariance_fields == ('P_qq', 'P_qv', 'P_qa', 'P_vv', 'P_va', 'P_aa',
                                              'innovation')
        rows = covariance_rows(estimate, pipeline.layout)
        assert rows.shape == (2, 7)
        assert np.all(np.isfinite(rows))
    else:
        assert estimate.covariance is None


def test_a_three_state_config_refuses_a_two_value_gain():
    with pytest.raises(cfg.ConfigError, match=r"'observer_gain'.*give 3 values"):
        cfg.parse_observer({'joints': ['a'], 'output_matrix': [1.0, 0.0, 0.0],
                            'observer_gain': [15.0, 74.0]}, model=ConstantAcceleration)
    with pytest.raises(cfg.ConfigError, match=r"'observer_gain'.*need 3 values"):
        cfg.parse_observer({'joints': ['a'], 'estimator': 'luenberger'},
                           model=ConstantAcceleration)


def test_a_model_registered_by_name_is_found_by_it(monkeypatch):
    monkeypatch.setitem(registry.MODELS, ConstantAcceleration.name, ConstantAcceleration)
    model = registry.model_class('constant_acceleration')
    config = cfg.parse_observer({'joints': ['a'], 'output_matrix': [1.0, 0.0, 0.0],
                                 'observer_gain': [15.0, 74.0, 120.0]}, model=model)
    assert cfg.make_estimator(config).layout.names == ('q', 'qdot', 'qddot')


# -- the registry ------------------------------------------------------------------------------
def test_the_estimator_choices_are_the_registered_names():
    param = next(p for p in cfg.OBSERVER if p.name == 'estimator')
    assert set(param.choices) == set(registry.ESTIMATORS)
    assert param.default == registry.DEFAULT_ESTIMATOR
    names = [p.name for p in cfg.OBSERVER]
    for cls in registry.ESTIMATORS.values():
        assert all(p.name in names for p in cls.params), cls.name


@pytest.mark.parametrize('name', list(registry.ESTIMATORS))
def test_the_registry_builds_each_estimator_by_its_name(name):
    config = cfg.parse_observer({'joints': ['a'], 'estimator': name})
    estimator = cfg.make_estimator(config)
    assert type(estimator) is registry.ESTIMATORS[name]
    assert estimator.name == name


def test_an_estimator_registered_by_name_is_dispatched_to(monkeypatch):
    class Held(FiniteDifference):
        name: ClassVar[str] = 'held'

    monkeypatch.setitem(registry.ESTIMATORS, Held.name, Held)
    config = dataclasses.replace(cfg.parse_observer({'joints': ['a']}), estimator=Held.name)
    assert type(cfg.make_estimator(config)) is Held


def test_an_unknown_estimator_name_is_refused_with_the_known_ones():
    with pytest.raises(cfg.ConfigError, match="unknown estimator 'ekf'; expected one of"):
        registry.estimator_class('ekf')
