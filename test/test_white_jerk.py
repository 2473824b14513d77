"""The white-jerk model [q, qdot, qddot]: model, config, simulator, estimators, accuracy, outputs.

The accuracy check is the velocity's (bench/accuracy.py) one state further: on a simulated
white-jerk path (core.simulation.white_jerk_path) the steady-state Kalman filter on the
same model, with the true sigma and q, has an acceleration RMSE of sqrt(P_aa) of the DARE
(and a velocity RMSE of sqrt(P_vv)), over enough samples that the ratio's sampling error
(from batch means) is well below the 2 % allowed.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from ros_fixtures import wait_for

from joint_observer.bags import BagWriter, msg_class, read_messages
from joint_observer.cli import main
from joint_observer.cli.tune import MODELS
from joint_observer.core.closed_loop.band import loop_noise_std
from joint_observer.core.config import OBSERVER, make_estimator, parse, parse_observer, registry
from joint_observer.core.errors import ConfigError, ModelError
from joint_observer.core.estimators import FiniteDifference, Kalman
from joint_observer.core.identification import noise
from joint_observer.core.identification.noise import (
    IdentificationError,
    chain_scan,
    diffuse_start,
    identify_joint,
    identify_joint_models,
    log_likelihood,
)
from joint_observer.core.linear.design import steady_state_kalman
from joint_observer.core.linear.system import discretize_process_noise, require_observable
from joint_observer.core.models import DampedJoint, WhiteAcceleration
from joint_observer.core.models.white_jerk import WhiteJerk
from joint_observer.core.plant.simulation import (
    jittered_stamps,
    white_acceleration_path,
    white_jerk_path,
)
from joint_observer.core.schema import by_name
from joint_observer.core.stream.pipeline import (
    ObserverPipeline,
    covariance_fields,
    covariance_rows,
)
from joint_observer.offline import tuning
from joint_observer.offline.estimate_files import write_bag, write_csv
from joint_observer.offline.replay import replay
from joint_observer.offline.streams import JointStream, read_joint_stream
from joint_observer.offline.tuning import KINEMATIC_MODELS, choose_model, model_free_config

REPO = Path(__file__).resolve().parents[1]
RATE = 1000.0
DT = 1.0 / RATE
DT_NS = 1_000_000
T0 = 1_767_225_600 * 1_000_000_000  # ns
JERK = {'joints': ['joint1'], 'model': 'white_jerk', 'rate': RATE}


def noisy_path(seed: int, seconds: float, q: float, sigma: float, *, jitter: float = 0.0):
    """(stamps ns, true states (T, 3), encoder readings (T,)) of a seeded white-jerk joint."""
    rng = np.random.default_rng([seed, 77])
    stamps = (jittered_stamps(RATE, seconds, rng, jitter=jitter) if jitter
              else np.arange(round(seconds * RATE), dtype=np.int64) * DT_NS)
    x = white_jerk_path(stamps, q, rng)
    return stamps, x, x[:, 0] + sigma * rng.standard_normal(len(stamps))


# -- the model and its config ------------------------------------------------------------
def test_the_model_is_the_chain_of_three_integrators_with_the_closed_form_qd():
    model = WhiteJerk()
    assert registry.model_class('white_jerk') is WhiteJerk
    assert 'white_jerk' in by_name(OBSERVER, 'model').choices
    assert model.layout.names == ('q', 'qdot', 'qddot')
    assert model.layout.has_acceleration
    assert not WhiteAcceleration.layout.has_acceleration
    np.testing.assert_array_equal(model.A, [[0, 1, 0], [0, 0, 1], [0, 0, 0]])
    np.testing.assert_array_equal(model.B, np.zeros((3, 1)))
    np.testing.assert_array_equal(model.C, [[1, 0, 0]])
    require_observable(model.A, model.C, 'white_jerk')
    q, h = 3.0, 0.002
    closed = q * np.array([[h ** 5 / 20, h ** 4 / 8, h ** 3 / 6],
                           [h ** 4 / 8, h ** 3 / 3, h ** 2 / 2],
                           [h ** 3 / 6, h ** 2 / 2, h]])
    np.testing.assert_allclose(model.discrete_process_noise(q, h), closed, rtol=1e-9)
    np.testing.assert_allclose(model.discretize(h).Ad,
                               [[1, h, h * h / 2], [0, 1, h], [0, 0, 1]], rtol=1e-12)


def test_a_white_jerk_config_takes_the_encoder_c_and_refuses_a_two_state_gain():
    config = parse_observer(JERK)
    assert config.layout.n == 3
    assert make_estimator(config).n_states == 3
    assert covariance_fields(config.layout) == (
        'P_qq', 'P_qv', 'P_qa', 'P_vv', 'P_va', 'P_aa', 'innovation')
    with pytest.raises(ConfigError, match=r"'observer_gain'.*need 3 values of observer_gain "
                                          r'or 3 observer_poles'):
        parse_observer({**JERK, 'estimator': 'luenberger'})
    with pytest.raises(ConfigError, match='observer_gain'):
        _ = config.L  # the analysis needs L too: the same refusal
    with pytest.raises(ConfigError, match='give 3 values'):
        parse_observer({**JERK, 'observer_gain': [5.0, 6.0, 7.0, 8.0]})
    with pytest.raises(ConfigError, match='give the 3 poles'):
        parse_observer({**JERK, 'estimator': 'luenberger', 'observer_poles': [-10.0, -20.0]})
    with pytest.raises(ConfigError, match=r'output_matrix.*expected 3 values'):
        parse_observer({**JERK, 'output_matrix': [1.0, 0.0]})
    placed = parse_observer({**JERK, 'estimator': 'luenberger',
                             'observer_poles': [-10.0, -20.0, -30.0]})
    A, C = WhiteJerk().A, WhiteJerk().C
    poles = np.linalg.eigvals(A - placed.L[0][:, None] @ C)
    np.testing.assert_allclose(np.sort(poles.real), [-30.0, -20.0, -10.0], rtol=1e-9)
    assert parse_observer({**JERK, 'estimator': 'luenberger',
                           'observer_gain': [60.0, 1100.0, 6000.0]}).L.shape == (1, 3)
    assert parse_observer({'joints': ['j']}).layout.n == 2  # the default output_matrix still


# -- the simulator ---------------------------------------------------------------------------
def test_the_simulated_increments_have_the_van_loan_qd_at_every_jittered_dt():
    q = 50.0
    stamps, x, _ = noisy_path(3, 100.0, q, 0.0, jitter=0.3)
    model = WhiteJerk()
    white = []
    for k in range(1, len(stamps), 7):  # a sample of steps, each whitened by its own Qd
        h = (stamps[k] - stamps[k - 1]) / 1e9
        w = x[k] - model.discretize(h).Ad @ x[k - 1]
        white.append(np.linalg.solve(np.linalg.cholesky(
            discretize_process_noise(model.A, model.process_noise(q), h)), w))
    cov = np.cov(np.array(white).T)
    assert np.max(np.abs(cov - np.eye(3))) < 0.05, cov  # ~14000 draws: 1.2 % per entry
    again = white_jerk_path(stamps, q, np.random.default_rng([3, 77]), state0=[1.0, 2.0, 3.0])
    np.testing.assert_array_equal(again[0], [1.0, 2.0, 3.0])


# -- the estimators on three states ----------------------------------------------------------
def test_finite_differences_give_a_parabolas_acceleration_in_batch_and_step_by_step():
    t = np.arange(50) * DT
    y = (0.5 * 4.0 * t ** 2)[:, None]  # qddot = 4 rad/s^2
    stamps = np.arange(50, dtype=np.int64) * DT_NS
    batch = FiniteDifference([WhiteJerk()]).batch(stamps, y, np.zeros((50, 1)))
    stepper = FiniteDifference([WhiteJerk()])
    stepped = np.array([stepper.update(int(s), v).state[0] for s, v in zip(stamps, y,
                                                                            strict=True)])
    np.testing.assert_allclose(batch.state[:, 0], stepped, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(batch.acceleration[2:, 0], 4.0, rtol=1e-6)
    assert batch.acceleration is not None
    assert FiniteDifference([WhiteAcceleration()]).batch(
        stamps, y, np.zeros((50, 1))).acceleration is None


def test_kalman_acceleration_rmse_is_the_dare_optimum():
    sigma, q = 1e-3, 1e3
    seconds, settle, blocks = 400.0, 2000, 100
    stamps, x, y = noisy_path(11, seconds, q, sigma)
    model = WhiteJerk()
    design = steady_state_kalman(model.discretize(DT), model.discrete_process_noise(q, DT),
                                 [[sigma ** 2]])
    est = Kalman([model], model.process_noise(q), sigma ** 2).batch(
        stamps, y[:, None], np.zeros((len(y), 1)))
    for column in (1, 2):  # qdot, qddot
        squared = (est.state[settle:, 0, column] - x[settle:, column]) ** 2
        ratio = math.sqrt(float(np.mean(squared)) / design.P[column, column])
        means = squared[:len(squared) // blocks * blocks].reshape(blocks, -1).mean(axis=1)
        sampling_error = 0.5 * means.std(ddof=1) / math.sqrt(blocks) / float(np.mean(squared))
        assert sampling_error < 0.007, (column, sampling_error)  # well below the 2 %
        assert 0.98 <= ratio <= 1.02, (column, ratio, sampling_error)


# -- the identification --------------------------------------------------------------------
def test_the_chain_kernel_is_the_core_kalman_filter_on_three_states():
    sigma, q = 1e-3, 1e3
    stamps, _, y = noisy_path(5, 2.0, q, sigma, jitter=0.2)
    stamps = stamps // 1000 * 1000  # whole microseconds: the core discretizes at these dts
    model = WhiteJerk()
    kalman = Kalman([model], model.process_noise(q), sigma ** 2, steady_state=False)
    first = kalman.update(int(stamps[0]), [y[0]])
    ours = [kalman.update(int(s), [v]) for s, v in zip(stamps[1:], y[1:], strict=True)]
    e, _, X, Pd = chain_scan(np.diff(stamps) / 1e9, y[1:], first.state[0].copy(),
                             first.covariance[0].copy(), q, sigma ** 2)
    np.testing.assert_allclose(X, [o.state[0] for o in ours], rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(e, [o.innovation[0] for o in ours], rtol=1e-7, atol=1e-12)
    np.testing.assert_allclose(Pd, [np.diag(o.covariance[0]) for o in ours], rtol=1e-7)


def test_the_diffuse_start_is_the_exact_two_state_one_and_fits_three_readings():
    dt, y, q, R = np.array([0.002, 0.001]), np.array([0.1, 0.3, 0.2]), 5.0, 1e-4
    x, P = diffuse_start(dt, y, q, R, n=2)
    np.testing.assert_allclose(x, [0.3, 0.2 / 0.002])
    np.testing.assert_allclose(P, [[R, R / 0.002],
                                   [R / 0.002, (2 * R + q * 0.002 ** 3 / 3) / 0.002 ** 2]],
                               rtol=1e-12)
    x3, P3 = diffuse_start(dt, y, q, R, n=3)
    t = np.array([-0.003, -0.001, 0.0])
    np.testing.assert_allclose(x3[0] + x3[1] * t + 0.5 * x3[2] * t ** 2, y, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(P3) > 0)


def test_the_jerk_noise_and_sigma_are_identified():
    sigma, q = 1e-3, 1e3
    stamps, _, y = noisy_path(21, 30.0, q, sigma, jitter=0.2)
    tuning = identify_joint(stamps, y, model=WhiteJerk, name='j')
    assert tuning.model == 'white_jerk'
    assert tuning.separable, tuning.note
    assert tuning.sigma == pytest.approx(sigma, rel=0.03)
    assert tuning.q == pytest.approx(q, rel=0.25)
    assert tuning.predicted_acceleration_std is not None
    assert tuning.whiteness is not None
    assert tuning.whiteness.nis_mean == pytest.approx(1.0, rel=1e-6)
    with pytest.raises(IdentificationError, match='chain of integrators'):
        identify_joint(stamps, y, model=DampedJoint)


def test_the_tune_cli_models_are_the_kinematic_ones_of_the_registry():
    assert MODELS == KINEMATIC_MODELS == ('white_acceleration', 'white_jerk')


# -- pipeline, replay, tune ------------------------------------------------------------------
def jerk_bag(path: Path, seconds: float = 6.0) -> tuple[Path, np.ndarray]:
    """A 1 kHz bag of one white-jerk joint on /joint_states; returns it and the true states."""
    stamps, x, y = noisy_path(31, seconds, 1e3, 1e-3)
    return one_joint_bag(path, stamps, y), x


def one_joint_bag(path: Path, stamps: np.ndarray, y: np.ndarray) -> Path:
    """A bag of the readings ``y`` (rad) of one joint at ``stamps`` (ns from T0)."""
    JointState = msg_class('sensor_msgs/msg/JointState')
    Header, Time = msg_class('std_msgs/msg/Header'), msg_class('builtin_interfaces/msg/Time')
    with BagWriter(path) as writer:
        writer.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
        for k, s in enumerate(stamps):
            t = T0 + int(s)
            writer.write('/joint_states', t, JointState(
                header=Header(stamp=Time(sec=t // 10**9, nanosec=t % 10**9), frame_id=''),
                name=['joint1'], position=y[k:k + 1], velocity=np.zeros(0),
                effort=np.zeros(0)))
    return path


def test_the_pipeline_gives_three_states_and_the_3_state_covariance_rows(tmp_path):
    bag, _ = jerk_bag(tmp_path / 'bag', seconds=0.2)
    pipeline = ObserverPipeline(parse_observer({**JERK, 'process_noise': [1e3],
                                                'encoder_noise': [1e-3]}))
    estimates = [pipeline.process(m.msg, now=m.log_time)
                 for m in read_messages(bag, ['/joint_states'])]
    assert all(e is not None for e in estimates)
    last = estimates[-1]
    assert last.state.shape == (1, 3)
    assert last.acceleration is not None
    rows = covariance_rows(last, pipeline.layout)
    assert rows.shape == (1, 7)
    P = last.covariance[0]
    np.testing.assert_array_equal(rows[0, :6], [P[0, 0], P[0, 1], P[0, 2], P[1, 1], P[1, 2],
                                                P[2, 2]])


def test_replay_and_tune_with_white_jerk_write_the_acceleration(tmp_path, capsys):
    bag, x = jerk_bag(tmp_path / 'bag')
    config, tunings = model_free_config(read_joint_stream(bag), 'white_jerk')
    assert config.model is WhiteJerk
    assert tunings[0].model == 'white_jerk'
    result = replay(bag, config)
    assert result.acceleration is not None
    assert result.acceleration.shape == (len(x), 1)
    late = slice(2000, None)  # past the transient: within a few sqrt(P_aa) of the truth
    rmse = float(np.sqrt(np.mean((result.acceleration[late, 0] - x[late, 2]) ** 2)))
    assert rmse < 2.0 * tunings[0].predicted_acceleration_std, rmse
    named, _ = model_free_config(read_joint_stream(bag), 'white_acceleration')
    assert replay(bag, named).acceleration is None
    default, _ = model_free_config(read_joint_stream(bag))  # the likeliest: white_jerk
    assert default.model is WhiteJerk

    out = tmp_path / 'estimates'
    write_bag(result, out)
    points = list(read_messages(out, ['joint_states_estimated/acceleration']))
    assert len(points) == len(result.stamps)
    assert list(points[5].msg.joint_names) == ['joint1']
    np.testing.assert_array_equal(points[5].msg.points[0].accelerations,
                                  result.acceleration[5])
    csv = tmp_path / 'estimates.csv'
    write_csv(result, csv)
    header = csv.read_text(encoding='utf-8').splitlines()[0].split(',')
    assert header[-1] == 'joint1/acceleration'

    params = tmp_path / 'params.yaml'
    assert main(['tune', str(bag), '--model', 'white_jerk', '-o', str(params),
                 '--png', str(tmp_path / 'tune.png')]) == 0
    written = yaml.safe_load(params.read_text(encoding='utf-8'))
    section = next(iter(written.values()))['ros__parameters']
    assert section['model'] == 'white_jerk'
    assert '(rad/s^3)^2 s' in capsys.readouterr().out
    assert main(['replay', str(bag), '--model', 'white_jerk', '-o',
                 str(tmp_path / 'replayed.csv')]) == 0
    assert 'white_jerk' in capsys.readouterr().out
    assert main(['replay', str(bag), '--config', str(params), '--model', 'white_jerk']) == 2
    assert '--model is for a replay without --config' in capsys.readouterr().err


def test_the_model_free_default_is_the_likeliest_model_of_the_bag(tmp_path, capsys):
    """auto: white_jerk on a white-jerk path, white_acceleration on a white-acceleration one."""
    bag, _ = jerk_bag(tmp_path / 'jerk')
    jerk = choose_model(read_joint_stream(bag))
    assert jerk.model == 'white_jerk'
    assert jerk.log_likelihood['white_jerk'] > jerk.log_likelihood['white_acceleration'] + 10
    assert jerk.tunings == jerk.candidates['white_jerk']
    rng = np.random.default_rng(41)
    stamps = np.arange(6000, dtype=np.int64) * DT_NS
    position, _ = white_acceleration_path(stamps, 1.0, rng)
    path = one_joint_bag(tmp_path / 'acceleration', stamps,
                         position + 1e-3 * rng.standard_normal(len(stamps)))
    acceleration = choose_model(read_joint_stream(path))
    assert acceleration.model == 'white_acceleration'
    assert (acceleration.log_likelihood['white_acceleration']
            > acceleration.log_likelihood['white_jerk'] + 10)
    params = tmp_path / 'params.yaml'
    assert main(['tune', str(bag), '-o', str(params), '--png', str(tmp_path / 'tune.png')]) == 0
    out = capsys.readouterr().out
    assert 'model white_jerk: the likeliest' in out
    text = params.read_text(encoding='utf-8')
    written = yaml.safe_load(text)
    assert written['/**/observer']['ros__parameters']['model'] == 'white_jerk'
    # the filler (white acceleration) takes the noise identified for its own model
    filler = written['/**/velocity_filler']['ros__parameters']
    acceleration_q = jerk.candidates['white_acceleration'][0].q_used
    assert filler['process_noise'][0] == pytest.approx(acceleration_q)
    assert acceleration_q != written['/**/observer']['ros__parameters']['process_noise'][0]
    assert "the noise identified for the filler's model, white_acceleration" in text


def test_white_jerk_is_identified_across_the_gaps_of_the_faults_bag():
    """The 95 % bound of q is found, not a NaN raised from its search.

    The bag's 5 s gaps make the 3-state filter's variances break down at rho ~ e^32, and
    the model-free default identifies both models on every bag.
    """
    stream = read_joint_stream(REPO / 'bags' / 'faults')
    tuning = identify_joint(stream.stamps, stream.position[:, 0], model=WhiteJerk)
    assert math.isfinite(tuning.q)
    assert tuning.q > 0
    assert 'q < 755 (rad/s^3)^2 s (95 %)' in tuning.note
    assert choose_model(stream).model == 'white_acceleration'


# -- the node --------------------------------------------------------------------------------
@pytest.mark.ros
def test_the_observer_node_publishes_the_acceleration_only_for_a_three_state_model(ros):
    pytest.importorskip('rclpy')
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    from trajectory_msgs.msg import JointTrajectory

    from joint_observer.core.stream.messages import stamp_ns
    from joint_observer.nodes.observer import ObserverNode

    probe = ros.probe()
    reliable = QoSProfile(depth=1000)
    got: dict[str, list] = {'est': [], 'acc': [], 'cov': []}
    probe.create_subscription(JointState, 'joint_states_estimated', got['est'].append, reliable)
    probe.create_subscription(JointTrajectory, 'joint_states_estimated/acceleration',
                              got['acc'].append, reliable)
    probe.create_subscription(Float64MultiArray, 'joint_states_estimated/covariance',
                              got['cov'].append, reliable)
    samples = probe.create_publisher(JointState, 'joint_states', reliable)
    observer = ros.start(ObserverNode, {'joints': ['joint1'], 'model': 'white_jerk',
                                        'rate': 100.0, 'encoder_noise': [1e-3],
                                        'process_noise': [1e3]})
    wait_for(lambda: samples.get_subscription_count() > 0
             and observer.acceleration.get_subscription_count() > 0
             and observer.covariance.get_subscription_count() > 0, 15.0, 'the topics matched')
    now = probe.get_clock().now().nanoseconds
    for k in range(20):
        t = now + k * 10_000_000
        msg = JointState(name=['joint1'], position=[0.5 * 4.0 * (k * 0.01) ** 2])
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t, 10**9)
        samples.publish(msg)
        wait_for(lambda k=k: len(got['acc']) > k and len(got['est']) > k, 15.0,
                 f'estimate {k}')
    wait_for(lambda: len(got['cov']) >= 20, 15.0, 'the covariance rows')
    for est, acc in zip(got['est'], got['acc'], strict=True):
        assert stamp_ns(acc.header.stamp) == stamp_ns(est.header.stamp)
        assert list(acc.joint_names) == ['joint1']
        assert len(acc.points) == 1
        point = acc.points[0]
        assert list(point.positions) == list(est.position)
        assert list(point.velocities) == list(est.velocity)
        assert len(point.accelerations) == 1
        assert math.isfinite(point.accelerations[0])
        assert len(point.effort) == 0
    assert got['acc'][-1].points[0].accelerations[0] > 0.5  # the parabola's 4 rad/s^2, settling
    cov = got['cov'][-1]
    assert cov.layout.dim[1].label == 'P_qq,P_qv,P_qa,P_vv,P_va,P_aa,innovation'
    assert len(cov.data) == 7

    plain = ros.start(ObserverNode, {'joints': ['joint1'], 'rate': 100.0},
                      namespace=ros.namespace + '/plain')
    assert plain.acceleration is None
    topic = f'{ros.namespace}/plain/joint_states_estimated/acceleration'
    assert probe.count_publishers(topic) == 0


def test_the_nominal_loop_refuses_an_observer_of_other_states_than_the_plant():
    sim, controller = parse('sim_joint', {}), parse('controller', {})
    with pytest.raises(ModelError, match=r"sim_joint damped_joint has \['q', 'qdot'\], the "
                                         r"observer's white_jerk \['q', 'qdot', 'qddot'\]"):
        loop_noise_std(sim, parse_observer(JERK), controller)
    assert loop_noise_std(sim, parse_observer({'rate': RATE}), controller)[0] > 0


# -- a long stream: the model chosen on its subsets, the kept one identified whole ------
def _joint_stream(stamps: np.ndarray, y: np.ndarray) -> JointStream:
    t = stamps.astype(np.int64) + T0
    return JointStream(topic='/joint_states', joints=('joint1',), by_index=False,
                       messages=len(t), other_name_sets=(), stamps=t, log_times=t,
                       position=y.reshape(-1, 1), velocity=None, effort=None,
                       report=None)  # type: ignore[arg-type]


@pytest.fixture
def short_subsets(monkeypatch):
    """A "long" stream is one of more than 20 000 samples; its subset 10 blocks of 500."""
    for module in (noise, tuning):
        monkeypatch.setattr(module, 'SUBSET_FROM', 20_000)
    monkeypatch.setattr(noise, 'SUBSET_SAMPLES', 5_000)


@pytest.mark.usefixtures('short_subsets')
def test_a_long_stream_chooses_its_model_on_the_subsets_and_identifies_the_kept_one_whole():
    """The choice of 30 000 samples from 10 blocks of 500; the answers the whole stream's."""
    stamps, _, y = noisy_path(52, 30.0, 1e3, 1e-3)
    jerk = _joint_stream(stamps, y)
    choice = choose_model(jerk)
    assert choice.model == 'white_jerk'
    assert choice.log_likelihood['white_jerk'] > choice.log_likelihood['white_acceleration'] + 10
    whole = tuning.tune_streams(jerk, KINEMATIC_MODELS, report=False)
    on_subsets = tuning.tune_streams(jerk, KINEMATIC_MODELS, report=False, subset=True)
    # the kept model and the velocity filler's (white acceleration) are the whole stream's
    for model in KINEMATIC_MODELS:
        assert choice.candidates[model][0].q == whole[model][0].q
        assert choice.candidates[model][0].sigma == whole[model][0].sigma
    assert choice.tunings[0].whiteness is not None  # judged, on the whole stream
    # the likelihoods compared are the subsets', not the whole stream's
    assert choice.log_likelihood == {m: on_subsets[m][0].log_likelihood for m in KINEMATIC_MODELS}
    assert on_subsets['white_jerk'][0].q != whole['white_jerk'][0].q
    rng = np.random.default_rng(53)
    acceleration_stamps = np.arange(30_000, dtype=np.int64) * DT_NS
    position, _ = white_acceleration_path(acceleration_stamps, 1.0, rng)
    acceleration = _joint_stream(acceleration_stamps,
                                 position + 1e-3 * rng.standard_normal(len(position)))
    choice = choose_model(acceleration)
    assert choice.model == 'white_acceleration'
    assert choice.tunings[0].q == tuning.tune_streams(
        acceleration, ('white_acceleration',), report=False)['white_acceleration'][0].q
    # white jerk, not kept, is its subsets' alone
    assert choice.candidates['white_jerk'][0].q == tuning.tune_streams(
        acceleration, ('white_jerk',), report=False, subset=True)['white_jerk'][0].q


@pytest.mark.usefixtures('short_subsets')
def test_a_subsets_log_likelihood_is_each_blocks_given_its_first_readings():
    """Both models condition every block on its first GIVEN readings: they compare fairly."""
    stamps, _, y = noisy_path(54, 30.0, 1e3, 1e-3)
    for model in (WhiteAcceleration, WhiteJerk):
        [tuned] = identify_joint_models(stamps, y, models=(model,), given=3, subset=True)
        by_blocks = noise._subset(noise._Stream(np.zeros(len(y)), np.zeros(len(y) - 1), y,
                                                DT, noise.chain_states(model))).blocks
        assert len(by_blocks) == noise.SUBSET_BLOCKS
        assert sum(stop - start for start, stop in by_blocks) == 5_000
        each = sum(log_likelihood(stamps[start:stop], y[start:stop], tuned.q, tuned.sigma,
                                  model=model, given=3) for start, stop in by_blocks)
        assert tuned.log_likelihood == pytest.approx(each, rel=1e-9, abs=1e-6)


def test_the_joints_of_every_sample_share_their_times_and_tune_as_each_alone():
    """A held joint first: the two others still share one t and dt, and tune as alone."""
    stamps, _, y = noisy_path(55, 3.0, 1e3, 1e-3)
    held = np.repeat(y[::5], 5)[:len(y)]
    position = np.column_stack([held, y, 0.5 * y + 1e-3 * np.sin(np.arange(len(y)))])
    t = stamps.astype(np.int64) + T0
    stream = JointStream(topic='/joint_states', joints=('held', 'a', 'b'), by_index=False,
                         messages=len(t), other_name_sets=(), stamps=t, log_times=t,
                         position=position, velocity=None, effort=None,
                         report=None)  # type: ignore[arg-type]
    assert [h.held for h in tuning.holdings(stream)] == [True, False, False]
    joints = tuning.prepared_joints(stream)
    assert joints[1].stream.dt is joints[2].stream.dt
    assert joints[1].stream.t is joints[2].stream.t
    assert joints[0].stream.dt is not joints[1].stream.dt
    assert len(joints[0].stream.y) < len(y)  # its new values alone
    tuned = tuning.tune_streams(stream, KINEMATIC_MODELS, prepared=joints)
    for j in (1, 2):
        alone = identify_joint_models(t, position[:, j], models=(WhiteAcceleration, WhiteJerk),
                                      name=stream.joints[j], given=3)
        assert [tuned[m][j] for m in KINEMATIC_MODELS] == list(alone)
