"""joint_observer.core.config: every refusal names the parameter, the value and what is allowed.

Also the params files (ROS 2 YAML: wildcard ``/**`` sections, namespaced node names), the
runtime ``updated()`` check, and the objects built from a config.
"""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path

import numpy as np
import pytest

from joint_observer.core import config as cfg
from joint_observer.core.errors import ConfigError
from joint_observer.core.estimators import FiniteDifference, Kalman, Luenberger
from joint_observer.core.models.base import JointNoise
from joint_observer.core.models.damped_joint import joint_model
from joint_observer.core.plant.control import Reference, StateFeedback
from joint_observer.core.plant.simulation import JointSimulator

NAN, INF = math.nan, math.inf
#: the range and unit of process_noise in a refusal
Q_RANGE = 'a list of numbers in [0, 1e+12] ((rad/s^2)^2 s; white_jerk: (rad/s^3)^2 s)'


def refusal(node, raw):
    """The ConfigError message parse(node, raw) raises."""
    with pytest.raises(ConfigError) as info:
        cfg.parse(node, raw)
    return str(info.value)


ROOT = Path(__file__).resolve().parents[1]


def assert_names(message, name, value, allowed):
    """The message names the parameter, the value given, and what is allowed."""
    assert f'parameter {name!r}: {value!r} is not allowed' in message, message
    assert f'expected {allowed}' in message, message


# -- single values ---------------------------------------------------------------------------
@pytest.mark.parametrize(('node', 'name', 'value', 'allowed'), [
    ('observer', 'encoder_noise', [NAN], 'a list of numbers in [0, 1000] (rad)'),
    ('observer', 'encoder_noise', [INF], 'a list of numbers in [0, 1000] (rad)'),
    ('observer', 'encoder_noise', [-0.01], 'a list of numbers in [0, 1000] (rad)'),
    ('observer', 'process_noise', [-1.0], Q_RANGE),
    ('observer', 'process_noise', [NAN], Q_RANGE),
    ('sim_joint', 'encoder_noise', [0.01, -0.01], 'a list of numbers in [0, 1000] (rad)'),
    ('sim_joint', 'process_noise', [INF], Q_RANGE),
    ('observer', 'rate', 0.0, 'a number in [1, 100000] (Hz)'),
    ('observer', 'rate', -100.0, 'a number in [1, 100000] (Hz)'),
    ('sim_joint', 'rate', 0, 'a number in [1, 100000] (Hz)'),
    ('controller', 'rate', -1.0, 'a number in [1, 100000] (Hz)'),
    ('observer', 'rate', NAN, 'a number in [1, 100000] (Hz)'),
    ('observer', 'rate', '1000', 'a number in [1, 100000] (Hz)'),
    ('observer', 'rate', True, 'a number in [1, 100000] (Hz)'),
    ('sim_joint', 'seed', 1.5, 'an integer in [0, 9.22337e+18]'),
    ('sim_joint', 'seed', -1, 'an integer in [0, 9.22337e+18]'),
    ('sim_joint', 'publish_truth', 1, 'true or false'),
    ('observer', 'estimator', 'kalmann',
     "one of 'kalman_bank', 'kalman', 'luenberger', 'finite_difference'"),
    ('observer', 'discretization', 'tustin', "one of 'zoh', 'euler'"),
    ('observer', 'counts_per_revolution', [4096.5],
     'a list of integers in [0, 1.09951e+12] (counts)'),
    ('observer', 'joints', 'joint1', 'a list of strings'),
    ('controller', 'reference', 'square', "one of 'constant', 'step', 'sine'"),
    ('observer', 'timeout', 0.0, 'a number in [1e-06, 3600] (s)'),
])
def test_bad_value_is_refused_with_name_value_and_range(node, name, value, allowed):
    assert_names(refusal(node, {name: value}), name, value, allowed)


@pytest.mark.parametrize(('node', 'raw', 'name', 'why'), [
    ('observer', {'observer_gain': [5.0, 6.0, 7.0]}, 'observer_gain',
     'give 2 values, or 2 for each of the 1 joints'),
    ('observer', {'joints': ['a', 'b'], 'observer_gain': [5.0, 6.0, 7.0]}, 'observer_gain',
     'give 2 values, or 2 for each of the 2 joints'),
    ('observer', {'observer_gain': [5.0]}, 'observer_gain', 'give 2 values'),
    ('controller', {'feedback_gain': [3.0]}, 'feedback_gain', 'give 2 values'),
    ('controller', {'joints': ['a', 'b', 'c'], 'feedback_gain': [3.0, 2.0] * 2}, 'feedback_gain',
     'give 2 values, or 2 for each of the 3 joints'),
])
def test_gain_matrix_of_the_wrong_length_is_refused(node, raw, name, why):
    message = refusal(node, raw)
    assert_names(message, name, raw[name], 'a list of numbers in [-1e+09, 1e+09]')
    assert why in message


@pytest.mark.parametrize(('node', 'name', 'value'), [
    ('sim_joint', 'damping', [0.1, 0.2]),
    ('sim_joint', 'gain', [1.0, 1.0, 1.0, 1.0]),
    ('observer', 'encoder_noise', [0.01, 0.01]),
    ('observer', 'process_noise', [1.0, 2.0]),
    ('observer', 'counts_per_revolution', [0, 0]),
    ('sim_joint', 'initial_position', [0.0, 0.1]),
    ('sim_joint', 'initial_velocity', [0.0, 0.1]),
    ('sim_joint', 'counts_per_revolution', [1, 2]),
    ('controller', 'effort_max', [1.0, 2.0]),
    ('controller', 'effort_min', [-1.0, -2.0]),
    ('controller', 'reference_offset', [0.0, 0.0]),
    ('controller', 'reference_amplitude', [0.0, 0.0]),
])
def test_per_joint_array_of_the_wrong_length_is_refused(node, name, value):
    message = refusal(node, {'joints': ['a', 'b', 'c'], name: value})
    assert f'parameter {name!r}: {value!r} is not allowed' in message
    assert 'give 1 value, or 1 for each of the 3 joints' in message


def test_per_joint_arrays_broadcast_or_go_per_joint():
    config = cfg.parse('observer', {'joints': ['a', 'b'], 'model': 'damped_joint',
                                    'damping': [0.1, 0.2], 'gain': [3.0],
                                    'observer_gain': [5.0, 6.0, 7.0, 8.0]})
    np.testing.assert_array_equal(config.damping, [0.1, 0.2])
    np.testing.assert_array_equal(config.gain, [3.0, 3.0])
    np.testing.assert_array_equal(config.L, [[5.0, 6.0], [7.0, 8.0]])
    assert [m.A[1, 1] for m in config.models] == [-0.1, -0.2]


# -- cross-field checks -------------------------------------------------------------------------
@pytest.mark.parametrize(('gain', 'discretization', 'rate'), [
    ([100.0, 2500.0], 'euler', 10.0),  # poles near -50: 1 + dt s = -4 at 10 Hz
    ([100.0, 2500.0], 'euler', 18.0),  # still |1 + s / 18| > 1
])
def test_unstable_discrete_observer_is_refused(gain, discretization, rate):
    message = refusal('observer', {'estimator': 'luenberger', 'observer_gain': gain,
                                   'discretization': discretization, 'rate': rate})
    assert_names(message, 'observer_gain', gain, 'a list of numbers in [-1e+09, 1e+09]')
    radius = float(re.search(r'spectral radius ([0-9.]+) >= 1', message).group(1))
    assert radius >= 1.0
    assert f'the observer of joint1 is unstable at {rate:g} Hz' in message


@pytest.mark.parametrize(('gain', 'discretization', 'rate'), [
    ([-1.0, 0.0], 'zoh', 1000.0),  # A - L C has an eigenvalue at +1
    ([-1.0, 0.0], 'euler', 1000.0),
    ([0.0, -1.0], 'zoh', 100.0),  # s^2 + 0.5 s - 1
])
def test_unstable_continuous_observer_is_refused_at_any_rate(gain, discretization, rate):
    message = refusal('observer', {'estimator': 'luenberger', 'observer_gain': gain,
                                   'discretization': discretization, 'rate': rate})
    assert_names(message, 'observer_gain', gain, 'a list of numbers in [-1e+09, 1e+09]')
    assert 'is unstable: eig(A - L C)' in message
    assert 'must have real parts < 0' in message


def test_continuous_stable_gain_unstable_only_with_euler_at_a_low_rate():
    gain = [100.0, 2500.0]
    model = joint_model(0.5, 1.0)
    L = np.array([[100.0], [2500.0]])
    assert np.all(np.linalg.eigvals(model.A - L @ model.C).real < 0)  # continuous-stable
    base = {'estimator': 'luenberger', 'observer_gain': gain, 'rate': 10.0}
    with pytest.raises(ConfigError, match='spectral radius'):
        cfg.parse('observer', base | {'discretization': 'euler'})
    # Under zoh eig(F) = exp(eig(A - L C) dt): a continuous-stable L is stable at every rate,
    # so no such L exists for zoh; the same gain is accepted.
    cfg.parse('observer', base | {'discretization': 'zoh'})
    cfg.parse('observer', base | {'discretization': 'euler', 'rate': 1000.0})


def test_unstable_placed_observer_names_observer_poles():
    message = refusal('observer', {'estimator': 'luenberger', 'observer_poles': [-50.0, -50.0],
                                   'discretization': 'euler', 'rate': 10.0})
    assert_names(message, 'observer_poles', [-50.0, -50.0], 'a list of numbers')
    assert 'unstable at 10 Hz' in message


@pytest.mark.parametrize(('poles', 'why'), [
    ([1.0, -2.0], 'poles must be < 0 for a stable loop'),
    ([0.0, -2.0], 'poles must be < 0'),
    ([-1.0, -2.0, -3.0], 'give the 2 poles of the joint'),
])
@pytest.mark.parametrize(('node', 'name'), [('observer', 'observer_poles'),
                                            ('controller', 'feedback_poles')])
def test_bad_poles_are_refused(node, name, poles, why):
    message = refusal(node, {name: poles})
    assert_names(message, name, poles, 'a list of numbers in [-1e+09, 1e+09] (1/s)')
    assert why in message


@pytest.mark.parametrize(('name', 'value'), [('damping', [0.1]), ('gain', [2.0, 3.0])])
def test_a_parameter_of_another_model_is_refused_where_it_would_do_nothing(name, value):
    message = refusal('observer', {'joints': ['a', 'b'], name: value})
    assert_names(message, name, value, 'a list of numbers')
    assert "model 'white_acceleration' has no " + name in message
    assert 'set model: damped_joint' in message
    config = cfg.parse('observer', {'joints': ['a', 'b'], 'model': 'damped_joint', name: value})
    assert config.model.name == 'damped_joint'


def test_the_observer_is_model_free_by_default_and_the_lessons_configs_name_their_model():
    config = cfg.parse('observer', {})
    assert config.model.name == 'white_acceleration'
    assert config.input_source == 'none'
    np.testing.assert_array_equal(config.models[0].B, [[0.0], [0.0]])
    assert cfg.parse('sim_joint', {}).model.name == 'damped_joint'  # the simulated plant
    for path in sorted((ROOT / 'config').rglob('*.yaml')):
        for node in ('sim_joint', 'observer'):
            assert cfg.load(path, node).model.name == 'damped_joint', (path, node)
        assert cfg.load(path, 'observer').input_source != 'none', path


def test_placed_poles_give_the_closed_form_gains():
    observer = cfg.parse('observer', {'model': 'damped_joint', 'observer_poles': [-2.0, -4.0],
                                      'damping': [0.5]})
    # s^2 + (l1 + d) s + (l1 d + l2) = s^2 + 6 s + 8
    np.testing.assert_allclose(observer.L, [[5.5, 8.0 - 5.5 * 0.5]], rtol=1e-12)
    controller = cfg.parse('controller', {'feedback_poles': [-2.0, -4.0], 'gain': [2.0]})
    # s^2 + (d + b k2) s + b k1 = s^2 + 6 s + 8
    np.testing.assert_allclose(controller.K, [[4.0, (6.0 - 0.5) / 2.0]], rtol=1e-12)


def test_unobservable_output_matrix_is_refused_with_the_direction():
    message = refusal('observer', {'output_matrix': [0.0, 1.0]})
    assert_names(message, 'output_matrix', [0.0, 1.0], 'a list of numbers in [-1e+09, 1e+09]')
    assert 'not observable' in message
    assert 'the state direction [1.0, 0.0] gives no output' in message


@pytest.mark.parametrize(('C', 'why'), [
    ([1.0, 0.0, 0.0], 'expected 2 values (shape (1, 2)), found 3'),
    ([2.0, 0.0], 'the estimators take an encoder reading: C = [1, 0]'),
])
def test_output_matrix_must_be_the_encoder(C, why):
    message = refusal('observer', {'output_matrix': C})
    assert_names(message, 'output_matrix', C, 'a list of numbers')
    assert why in message


@pytest.mark.parametrize(('node', 'key', 'hint'), [
    ('observer', 'encoder_nosie', 'encoder_noise'),
    ('observer', 'observer_gains', 'observer_gain'),
    ('sim_joint', 'procces_noise', 'process_noise'),
    ('controller', 'efort_max', 'effort_max'),
    ('controller', 'estimate_timout', 'estimate_timeout'),
])
def test_unknown_parameter_names_the_nearest_valid_one(node, key, hint):
    message = refusal(node, {key: 1.0})
    assert f'unknown parameter {key!r}; did you mean {hint!r}?' in message
    assert 'known: joints, ' in message


def test_unknown_parameter_far_from_every_name_lists_the_known_ones():
    message = refusal('observer', {'zzzz': 1})
    assert "unknown parameter 'zzzz' (known: joints, estimator, rate," in message
    assert 'did you mean' not in message


@pytest.mark.parametrize(('joints', 'why'), [
    (['a', 'b', 'a'], 'listed twice: a'),
    (['a', 'b', 'b', 'a'], 'listed twice: a, b'),
    ([], 'at least one joint is needed'),
    (['a', ''], 'empty joint name'),
])
@pytest.mark.parametrize('node', ['sim_joint', 'observer', 'controller'])
def test_bad_joint_lists_are_refused(node, joints, why):
    message = refusal(node, {'joints': joints})
    assert_names(message, 'joints', joints, 'a list of strings')
    assert why in message


@pytest.mark.parametrize(('lo', 'hi'), [([5.0], [1.0]), ([0.0, 3.0], [1.0, 2.0])])
def test_effort_min_above_effort_max_is_refused(lo, hi):
    message = refusal('controller', {'joints': ['a', 'b'], 'effort_min': lo, 'effort_max': hi})
    assert_names(message, 'effort_min', lo, 'a list of numbers in [-1e+09, 1e+09] (N m)')
    assert f'effort_min must be <= effort_max {hi}' in message


@pytest.mark.parametrize(('timeout', 'rate'), [(0.0005, 1000.0), (0.009, 100.0)])
def test_estimate_timeout_shorter_than_the_period_is_refused(timeout, rate):
    message = refusal('controller', {'estimate_timeout': timeout, 'rate': rate})
    assert_names(message, 'estimate_timeout', timeout, 'a number in [1e-06, 3600] (s)')
    assert f'shorter than the estimate period 1 / rate = {1 / rate:g} s' in message


def test_estimate_timeout_of_one_period_is_accepted():
    assert cfg.parse('controller', {'estimate_timeout': 0.01, 'rate': 100.0})


def test_kalman_needs_encoder_noise_or_quantization():
    message = refusal('observer', {'estimator': 'kalman', 'encoder_noise': [0.0]})
    assert_names(message, 'encoder_noise', [0.0], 'a list of numbers in [0, 1000] (rad)')
    assert 'the Kalman filter needs sigma > 0 or a quantized encoder' in message
    cfg.parse('observer', {'estimator': 'kalman', 'encoder_noise': [0.0],
                           'counts_per_revolution': [4096]})
    cfg.parse('observer', {'estimator': 'luenberger', 'encoder_noise': [0.0]})


@pytest.mark.parametrize(('sigma', 'counts'), [(0.01, 0), (0.0, 4096), (0.002, 1000)])
def test_encoder_variance_adds_the_quantization_variance(sigma, counts):
    config = cfg.parse('observer', {'encoder_noise': [sigma], 'counts_per_revolution': [counts]})
    delta = 2 * np.pi / counts if counts else 0.0
    np.testing.assert_allclose(config.noise.R, [sigma ** 2 + delta ** 2 / 12],
                               rtol=1e-14)


def test_unknown_node_is_refused():
    with pytest.raises(ConfigError,
                       match="unknown node 'planner'; expected one of sim_joint, observer, contr"):
        cfg.parse('planner', {})


@pytest.mark.parametrize('node', ['sim_joint', 'observer', 'controller'])
def test_defaults_parse(node):
    config = cfg.parse(node, {})
    assert config.joints == ('joint1',)
    assert config.values == {p.name: p.default for p in cfg.SCHEMAS[node]}


# -- params files ----------------------------------------------------------------------------
def write(tmp_path, text, name='params.yaml'):
    path = tmp_path / name
    path.write_text(text, encoding='utf-8')
    return path


@pytest.mark.parametrize(('text', 'line'), [
    ('observer:\n  ros__parameters:\n    rate: 100.0\n   joints: [a]\n', 4),
    ('observer:\n  ros__parameters:\n    joints: [a, b\n    rate: 10.0\n', 4),
    ('observer:\n  ros__parameters:\n    rate: "100\n', 4),  # found at the end of the stream
    ('observer:\n\tros__parameters: {}\n', 2),
])
def test_yaml_that_does_not_parse_names_the_line(tmp_path, text, line):
    path = write(tmp_path, text)
    with pytest.raises(ConfigError,
                       match=rf'params file .*params\.yaml is not valid YAML at line {line},'):
        cfg.node_params(path, 'observer')


def test_file_for_another_node_names_the_sections_found(tmp_path):
    path = write(tmp_path, 'sim_joint:\n  ros__parameters:\n    rate: 100.0\n'
                           'controller:\n  ros__parameters: {}\n')
    with pytest.raises(ConfigError,
                       match=r"no section for node 'observer' \(found: sim_joint, controller\)"):
        cfg.node_params(path, 'observer')
    with pytest.raises(ConfigError, match=r'params\.yaml \[observer\]: .*found: sim_joint, contr'):
        cfg.load(path, 'observer')


def test_wildcard_section_is_merged_under_the_nodes_own(tmp_path):
    path = write(tmp_path, 'observer:\n  ros__parameters:\n    rate: 500.0\n'
                           '/**:\n  ros__parameters:\n    joints: [a, b]\n    rate: 200.0\n')
    assert cfg.node_params(path, 'observer') == {'joints': ['a', 'b'], 'rate': 500.0}
    assert cfg.node_params(path, 'controller') == {'joints': ['a', 'b'], 'rate': 200.0}
    config = cfg.load(path, 'observer')
    assert config.joints == ('a', 'b')
    assert config.values['rate'] == 500.0


@pytest.mark.parametrize('section', ['robot/observer', '/robot/observer', '/**/observer',
                                     '/observer'])
def test_namespaced_section_matches_the_node(tmp_path, section):
    path = write(tmp_path, f'{section}:\n  ros__parameters:\n    rate: 250.0\n'
                           'robot/observer_extra:\n  ros__parameters:\n    rate: 1.0\n')
    assert cfg.node_params(path, 'observer') == {'rate': 250.0}
    assert cfg.load(path, 'observer').values['rate'] == 250.0


def test_load_names_the_file_and_node_of_a_bad_value(tmp_path):
    path = write(tmp_path, 'controller:\n  ros__parameters:\n    effort_min: [5.0]\n'
                           '    effort_max: [1.0]\n')
    with pytest.raises(ConfigError,
                       match=r"params\.yaml \[controller\]: parameter 'effort_min': \[5\.0\]"):
        cfg.load(path, 'controller')


@pytest.mark.parametrize(('text', 'match'), [
    ('- 1\n- 2\n', 'expected a mapping of node names to ros__parameters'),
    ('', 'expected a mapping of node names to ros__parameters'),
    ('observer:\n  rate: 1\n', "section 'observer' has no ros__parameters mapping"),
    ('observer:\n  ros__parameters: [1, 2]\n',
     "section 'observer' has no ros__parameters mapping"),
])
def test_params_file_of_the_wrong_shape_is_refused(tmp_path, text, match):
    with pytest.raises(ConfigError, match=match):
        cfg.node_params(write(tmp_path, text), 'observer')


def test_missing_params_file_is_refused(tmp_path):
    with pytest.raises(ConfigError, match=r'cannot read params file .*absent\.yaml: No such file'):
        cfg.node_params(tmp_path / 'absent.yaml', 'observer')


# -- runtime changes ---------------------------------------------------------------------------
def test_updated_refuses_changing_a_read_only_parameter():
    config = cfg.parse('observer', {'joints': ['a', 'b']})
    with pytest.raises(ConfigError, match=r"parameter 'joints' cannot change while the node runs"):
        cfg.updated(config, 'observer', {'joints': ['a', 'c']})
    same = cfg.updated(config, 'observer', {'joints': ['a', 'b'], 'rate': 500.0})
    assert same.joints == ('a', 'b')


@pytest.mark.parametrize(('node', 'changes', 'name'), [
    ('observer', {'rate': 0.0}, 'rate'),
    ('observer', {'estimator': 'luenberger', 'observer_gain': [-1.0, 0.0]}, 'observer_gain'),
    ('controller', {'effort_min': [20.0]}, 'effort_min'),
    ('controller', {'estimate_timeout': 1e-5}, 'estimate_timeout'),
])
def test_updated_refuses_a_bad_change(node, changes, name):
    config = cfg.parse(node, {})
    with pytest.raises(ConfigError, match=rf"parameter '{name}'"):
        cfg.updated(config, node, changes)


def test_updated_accepts_a_good_change_and_leaves_the_old_config():
    config = cfg.parse('observer', {'estimator': 'luenberger', 'joints': ['a', 'b']})
    new = cfg.updated(config, 'observer', {'observer_gain': [8.0, 16.0], 'timeout': 0.5})
    np.testing.assert_array_equal(new.L, [[8.0, 16.0], [8.0, 16.0]])
    assert new.values['timeout'] == 0.5
    assert new.joints == ('a', 'b')
    np.testing.assert_array_equal(config.L, [[5.0, 6.0], [5.0, 6.0]])
    assert config.values['timeout'] == 0.1


def test_updated_refuses_an_unknown_name():
    with pytest.raises(ConfigError, match="unknown parameter 'rat'; did you mean 'rate'"):
        cfg.updated(cfg.parse('observer', {}), 'observer', {'rat': 10.0})


# -- what a config builds -----------------------------------------------------------------------
@pytest.mark.parametrize(('estimator', 'cls'), [('kalman', Kalman), ('luenberger', Luenberger),
                                                ('finite_difference', FiniteDifference)])
def test_make_estimator_builds_the_configured_estimator(estimator, cls):
    config = cfg.parse('observer', {'estimator': estimator, 'joints': ['a', 'b'],
                                    'discretization': 'euler', 'process_noise': [2.0, 3.0]})
    est = cfg.make_estimator(config)
    assert type(est) is cls
    assert (est.n_joints, est.discretization) == (2, 'euler')
    if cls is Kalman:
        np.testing.assert_array_equal(est.Q, [np.diag([0.0, 2.0]), np.diag([0.0, 3.0])])
        np.testing.assert_array_equal(est.R, config.noise.R)
        assert est.steady_state
    if cls is Luenberger:
        np.testing.assert_array_equal(est.L[:, :, 0], config.L)


@pytest.mark.parametrize('estimator', ['kalman', 'kalman_bank', 'luenberger'])
def test_the_estimators_take_the_noise_the_config_computed(estimator):
    """Q and R go from the parse to the estimator once: it reads config.noise, nothing else."""
    gate = {'outlier_threshold': 0.0 if estimator == 'kalman_bank' else 5.0}
    config = cfg.parse('observer', {'estimator': estimator, 'joints': ['a', 'b'],
                                    'process_noise': [2.0, 3.0], 'encoder_noise': [0.01, 0.02],
                                    'counts_per_revolution': [0, 4096], **gate})
    np.testing.assert_array_equal(config.noise.Q, [np.diag([0.0, 2.0]), np.diag([0.0, 3.0])])
    np.testing.assert_array_equal(config.noise.R, [0.01 ** 2, 0.02 ** 2 + (2 * np.pi / 4096) ** 2
                                                   / 12])
    other = JointNoise(config.noise.Q * 4.0, config.noise.R * 9.0)
    est = cfg.make_estimator(dataclasses.replace(config, noise=other))
    np.testing.assert_array_equal(est.Q, other.Q)
    np.testing.assert_array_equal(est.R, other.R)


def test_make_simulator_feedback_and_reference():
    sim = cfg.make_simulator(cfg.parse('sim_joint', {
        'joints': ['a', 'b'], 'rate': 500.0, 'initial_position': [0.1, 0.2],
        'initial_velocity': [0.0], 'counts_per_revolution': [4096]}))
    assert isinstance(sim, JointSimulator)
    assert sim.dt == 1 / 500.0
    np.testing.assert_array_equal(sim.x, [[0.1, 0.0], [0.2, 0.0]])
    np.testing.assert_array_equal(sim.counts, [4096, 4096])
    controller = cfg.parse('controller', {'effort_min': [-3.0], 'effort_max': [4.0],
                                          'reference': 'sine', 'reference_amplitude': [0.5],
                                          'reference_frequency': 2.0})
    feedback = cfg.make_feedback(controller)
    assert isinstance(feedback, StateFeedback)
    assert feedback.timeout_ns == 50_000_000
    np.testing.assert_array_equal([feedback.effort_min, feedback.effort_max], [[-3.0], [4.0]])
    reference = cfg.make_reference(controller)
    assert isinstance(reference, Reference)
    assert (reference.kind, reference.frequency) == ('sine', 2.0)
    np.testing.assert_array_equal(reference.amplitude, [0.5])
