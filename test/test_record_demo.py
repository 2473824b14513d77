"""``joint-observer demo`` and ``record`` end to end, the Graph's failure path, and the evaluation.

The demo runs the three real nodes as processes on a private domain (claimed by the
demo's Graph, never the session's) and is checked on what it leaves behind: a bag with
every contract topic, its printed figures, a PNG. The evaluation tests use synthetic
arrays with closed-form answers.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from joint_observer.core.plant.control import Reference
from joint_observer.offline.figures import (
    EvaluationError,
    RunData,
    Series,
    evaluate,
    format_evaluation,
    run_data,
)

REPO_ROOT = Path(__file__).resolve().parent.parent
CONTRACT = ('/joint_states', '/joint_states_true', '/joint_states_estimated', '/effort_commands',
            '/diagnostics')
DEMO_SECONDS = 3.0
PNG_MAGIC = b'\x89PNG\r\n\x1a\n'


def _cli(*args: str, timeout: float = 120.0, env: dict[str, str] | None = None
         ) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, '-m', 'joint_observer.cli', *args], cwd=REPO_ROOT,
                          capture_output=True, text=True, timeout=timeout, check=False,
                          env={**os.environ, **(env or {})})


def _figure(output: str, label: str) -> float:
    match = re.search(rf'^{re.escape(label)} \(rad/s\)\s+([-+0-9.eE]+)', output, re.MULTILINE)
    assert match, f'no line {label!r} in:\n{output}'
    return float(match.group(1))


# -- demo --------------------------------------------------------------------------------------
@pytest.fixture(scope='module')
def demo(tmp_path_factory: pytest.TempPathFactory) -> SimpleNamespace:
    out = tmp_path_factory.mktemp('demo')
    result = _cli('demo', '--duration', str(DEMO_SECONDS), '--out', str(out), timeout=180.0)
    folders = sorted(out.glob('demo_*'))
    return SimpleNamespace(result=result, folder=folders[0] if folders else None)


@pytest.mark.ros
def test_demo_exits_0_with_a_bag_of_every_contract_topic(demo: SimpleNamespace) -> None:
    from joint_observer.bags import bag_topics

    assert demo.result.returncode == 0, demo.result.stdout + demo.result.stderr
    bag = demo.folder / 'bag'
    assert (bag / 'metadata.yaml').is_file()
    assert list(bag.glob('*.mcap'))
    topics = bag_topics(bag)
    assert set(CONTRACT) <= set(topics), sorted(topics)
    assert topics['/joint_states'].msgtype == 'sensor_msgs/msg/JointState'
    assert topics['/effort_commands'].msgtype == 'std_msgs/msg/Float64MultiArray'
    assert topics['/joint_states'].count >= 0.8 * DEMO_SECONDS * 1000
    assert topics['/joint_states_true'].count >= 0.8 * DEMO_SECONDS * 1000
    assert topics['/joint_states_estimated'].count > 0
    assert topics['/diagnostics'].count > 0
    assert f'bag  {bag}' in demo.result.stdout


@pytest.mark.ros
def test_demo_estimate_beats_finite_differences(demo: SimpleNamespace) -> None:
    assert demo.result.returncode == 0, demo.result.stdout + demo.result.stderr
    out = demo.result.stdout
    estimate = _figure(out, 'velocity RMSE, estimate vs true')
    fd = _figure(out, 'velocity RMSE, finite differences vs true')
    theory = _figure(out, 'theory sqrt(2) sigma / Ts')
    assert 0 < estimate < fd / 100  # the lesson's lab: 375x; the Kalman filter far more
    assert theory == pytest.approx(np.sqrt(2) * 0.01 / 1e-3, rel=1e-3)  # config/default.yaml
    assert fd == pytest.approx(theory, rel=0.15)
    assert 'left out as transient' in out
    assert re.search(r'estimate rate [0-9.]+ Hz', out)


@pytest.mark.ros
def test_demo_writes_a_png_next_to_the_bag(demo: SimpleNamespace) -> None:
    assert demo.result.returncode == 0, demo.result.stdout + demo.result.stderr
    png = demo.folder / 'run.png'
    assert png.read_bytes()[:8] == PNG_MAGIC
    assert f'plot {png}' in demo.result.stdout


def test_demo_refuses_a_bad_config_in_one_line(tmp_path: Path) -> None:
    bad = tmp_path / 'bad.yaml'
    text = (REPO_ROOT / 'config' / 'default.yaml').read_text(encoding='utf-8')
    bad.write_text(re.sub(r'estimator: \w+', 'estimator: bogus', text), encoding='utf-8')
    result = _cli('demo', '--config', str(bad), '--out', str(tmp_path / 'out'), timeout=60.0)
    assert result.returncode == 2
    assert len(result.stderr.strip().splitlines()) == 1, result.stderr
    assert 'bad.yaml' in result.stderr
    assert "'estimator'" in result.stderr
    assert not (tmp_path / 'out').exists()


# -- record ------------------------------------------------------------------------------------
def test_record_refuses_an_existing_out_in_one_line(tmp_path: Path) -> None:
    (tmp_path / 'bag').mkdir()
    result = _cli('record', str(tmp_path / 'bag'), '--topics', 'chatter', timeout=60.0)
    assert result.returncode == 2
    assert result.stderr.count('\n') == 1, result.stderr
    assert 'exists already' in result.stderr


@pytest.mark.ros
def test_record_writes_what_a_test_publisher_sends(ros, tmp_path: Path) -> None:
    from std_msgs.msg import String

    from joint_observer.bags import read_messages

    node = ros.probe('chatter_publisher')
    publisher = node.create_publisher(String, 'chatter', 10)
    sent = []

    def publish() -> None:
        sent.append(f'hello {len(sent)}')
        publisher.publish(String(data=sent[-1]))

    node.create_timer(0.01, publish)
    topic = f'{ros.namespace}/chatter'
    out = tmp_path / 'bag'
    # the type comes from the graph: the recorder waits for the publisher
    result = _cli('record', str(out), '--topics', topic, '--duration', '1.5', timeout=60.0)
    assert result.returncode == 0, result.stdout + result.stderr
    messages = list(read_messages(out))
    assert messages, result.stdout
    assert {m.topic for m in messages} == {topic}
    assert {m.msgtype for m in messages} == {'std_msgs/msg/String'}
    texts = [m.msg.data for m in messages]
    assert set(texts) <= set(sent)
    assert texts == sorted(texts, key=lambda t: int(t.split()[1]))  # in order, as received
    assert re.search(rf'{re.escape(topic)}\s+{len(messages)} messages', result.stdout)
    assert f'{topic}: 1 publisher matched\n' in result.stdout  # said when it was discovered
    assert np.all(np.diff([m.log_time for m in messages]) >= 0)


@pytest.mark.ros
@pytest.mark.parametrize('sim_time', [False, True])
def test_recorder_logs_the_arrival_not_the_late_callback(ros, tmp_path: Path, sim_time) -> None:
    import time

    from rclpy.parameter import Parameter

    from joint_observer.bags import BagWriter, read_messages
    from joint_observer.live.recorder import Recorder

    with BagWriter(tmp_path / 'bag') as bag:
        recorder = Recorder(bag, context=ros.context, node_name='late_recorder')
        recorder.set_parameters([Parameter('use_sim_time', Parameter.Type.BOOL, sim_time)])
        name = recorder.record('chatter', 'std_msgs/msg/String')
        cdr = bytes([0, 1, 0, 0, 3, 0, 0, 0, ord('h'), ord('i'), 0, 0])  # String 'hi'
        arrived = time.time_ns() - 300_000_000  # waited 0.3 s in the queue
        recorder._on_message(name, cdr, {'received_timestamp': arrived})
        called = recorder.get_clock().now().nanoseconds
        assert recorder.finish() == {name: 1}
        recorder.destroy_node()
    (message,) = list(read_messages(tmp_path / 'bag'))
    assert message.msg.data == 'hi'
    if sim_time:  # no /clock yet: the callback's clock time, 0
        assert message.log_time == called == 0
    else:
        assert message.log_time == arrived


@pytest.mark.ros
def test_recorder_logs_the_send_time_when_asked(ros, tmp_path: Path) -> None:
    import time

    from joint_observer.bags import BagWriter, read_messages
    from joint_observer.live.recorder import Recorder, RecordError

    with pytest.raises(RecordError, match="log_time 'sent' is not one of receive, send"):
        Recorder(BagWriter(tmp_path / 'never'), context=ros.context, log_time='sent')
    assert not (tmp_path / 'never').exists()
    cdr = bytes([0, 1, 0, 0, 3, 0, 0, 0, ord('h'), ord('i'), 0, 0])  # String 'hi'
    sent = time.time_ns() - 700_000_000  # the publisher wrote it 0.7 s ago
    arrived = time.time_ns() - 300_000_000  # it reached the recorder 0.3 s ago
    with BagWriter(tmp_path / 'bag') as bag:
        recorder = Recorder(bag, context=ros.context, node_name='send_recorder', log_time='send')
        name = recorder.record('chatter', 'std_msgs/msg/String')
        recorder._on_message(name, cdr, {'source_timestamp': sent, 'received_timestamp': arrived})
        recorder._on_message(name, cdr, {'source_timestamp': 0, 'received_timestamp': arrived})
        assert recorder.finish() == {name: 2}
        assert recorder.unsent == 1
        recorder.destroy_node()
    first, second = read_messages(tmp_path / 'bag')
    assert first.log_time == sent
    assert second.log_time == arrived


@pytest.mark.ros
def test_record_at_send_times_logs_when_the_publisher_wrote(ros, tmp_path: Path) -> None:
    import time

    from std_msgs.msg import String

    from joint_observer.bags import read_messages

    node = ros.probe('send_time_publisher')
    publisher = node.create_publisher(String, 'chatter', 10)
    windows: dict[str, tuple[int, int]] = {}

    def publish() -> None:
        text = f'hello {len(windows)}'
        before = time.time_ns()
        publisher.publish(String(data=text))
        windows[text] = (before, time.time_ns())

    node.create_timer(0.01, publish)
    topic = f'{ros.namespace}/chatter'
    out = tmp_path / 'bag'
    result = _cli('record', str(out), '--topics', topic, '--duration', '1.5', '--log-time',
                  'send', timeout=60.0)
    assert result.returncode == 0, result.stdout + result.stderr
    assert 'at send times (0 messages had none' in result.stdout, result.stdout
    messages = list(read_messages(out))
    assert messages, result.stdout
    outside = [(m.msg.data, m.log_time, windows[m.msg.data]) for m in messages
               if not windows[m.msg.data][0] <= m.log_time <= windows[m.msg.data][1]]
    assert not outside, outside[:5]


# -- record-scenario ---------------------------------------------------------------------------
@pytest.mark.ros
def test_record_scenario_records_a_bag_that_replays_bit_for_bit(tmp_path: Path) -> None:
    bag = tmp_path / 'lesson_1dof'
    result = _cli('record-scenario', 'lesson_1dof', '--out', str(bag), '--duration', '0.3',
                  '--attempts', '2', timeout=240.0)
    assert result.returncode == 0, result.stdout + result.stderr
    assert 'Traceback' not in result.stderr, result.stderr
    assert 'the replay reproduces the live observer exactly' in result.stdout, result.stdout
    assert (bag / 'metadata.yaml').is_file()


# -- graph -------------------------------------------------------------------------------------
@pytest.mark.ros
def test_graph_reports_a_node_that_exits_early_with_its_log(tmp_path: Path) -> None:
    from joint_observer.live.launcher import Graph, GraphError

    params = REPO_ROOT / 'config' / 'default.yaml'
    with Graph(params, log_dir=tmp_path, nodes=('observer',),
               ros_args={'observer': ['-p', 'estimator:=bogus']}) as graph:
        with pytest.raises(GraphError, match=r'node observer exited early') as caught:
            graph.wait_for(lambda: False, timeout=60.0, what='the observer to fail')
        assert 'estimator' in str(caught.value)  # the tail of its log names the parameter
        assert 1 <= graph.domain_id <= 101


# -- evaluation on synthetic runs --------------------------------------------------------------
TS = 1e-3
M = 3001


def _series(stamp, position, velocity=None, effort=None) -> Series:
    position = np.asarray(position, dtype=float).reshape(len(stamp), -1)
    nan = np.full_like(position, np.nan)
    return Series(np.asarray(stamp, dtype=np.int64), position,
                  nan if velocity is None else np.asarray(velocity, float).reshape(position.shape),
                  nan if effort is None else np.asarray(effort, float).reshape(position.shape))


def _run(q, v, y, q_hat, v_hat, stamps=None) -> RunData:
    stamps = 10**9 + np.arange(M, dtype=np.int64) * 10**6 if stamps is None else stamps
    return RunData(('j',), measured=_series(stamps, y), true=_series(stamps, q, v),
                   estimated=_series(stamps, q_hat, v_hat), commands=Series.empty(1))


def test_velocity_and_position_rmse_of_a_known_error() -> None:
    t = np.arange(M) * TS
    q, v = 0.3 + 0.5 * t, np.full(M, 0.5)
    ev = evaluate(_run(q, v, q, q + 0.002, v - 0.1), sigma=0.01, Ts=TS, transient=0.0)
    (j,) = ev.joints
    assert j.velocity_rmse == pytest.approx(0.1)
    assert j.position_rmse == pytest.approx(0.002)
    assert j.encoder_position_rmse == pytest.approx(0.0)
    assert j.fd_velocity_rmse == pytest.approx(0.0, abs=1e-9)  # exact truth, linear motion
    assert ev.drops == 0
    assert ev.estimate_rate == pytest.approx(1000.0)


def test_finite_differences_of_alternating_noise_have_rmse_2a_over_ts() -> None:
    a = 0.01
    q, v = np.full(M, 0.3), np.zeros(M)
    y = q + a * (-1.0) ** np.arange(M)
    ev = evaluate(_run(q, v, y, q, v), sigma=a, Ts=TS, transient=0.0)
    (j,) = ev.joints
    assert j.fd_velocity_rmse == pytest.approx(2 * a / TS)
    assert j.encoder_position_rmse == pytest.approx(a)
    assert j.fd_theory == pytest.approx(np.sqrt(2) * a / TS)


def test_finite_differences_of_white_noise_match_sqrt2_sigma_over_ts() -> None:
    sigma = 0.01
    rng = np.random.default_rng(7)
    t = np.arange(M) * TS
    w = 2 * np.pi * 0.5
    q, v = 0.2 * np.sin(w * t), 0.2 * w * np.cos(w * t)
    y = q + rng.normal(0.0, sigma, M)
    ev = evaluate(_run(q, v, y, q, v), sigma=sigma, Ts=TS, transient=0.0)
    (j,) = ev.joints
    # 3000 samples: the RMSE of the FD error is within a few percent of its std
    assert j.fd_velocity_rmse == pytest.approx(np.sqrt(2) * sigma / TS, rel=0.05)


def test_finite_differences_skip_the_samples_the_observer_drops() -> None:
    from joint_observer.offline.figures import finite_difference

    ms = 10**6
    # a NaN sample, a duplicated stamp and an out-of-order one among increasing stamps
    stamps = np.array([0, 1, 2, 2, 3, 1, 4], dtype=np.int64) * ms
    y = np.array([0.0, 0.001, np.nan, 0.5, 0.003, 0.9, 0.004])
    t, v = finite_difference(_series(stamps, y))
    assert t.tolist() == [1 * ms, 2 * ms, 3 * ms, 4 * ms]  # from (0, 1, 2(the 0.5), 3, 4)
    assert np.all(np.isfinite(v))
    assert v[:, 0] == pytest.approx([1.0, 499.0, -497.0, 1.0])


def test_transient_is_left_out_and_drops_counted() -> None:
    q, v = np.zeros(M), np.zeros(M)
    v_hat = np.where(np.arange(M) < 1000, 100.0, 0.1)  # wrong for the first 1 s
    stamps = 10**9 + np.arange(M, dtype=np.int64) * 10**6
    keep = np.ones(M, dtype=bool)
    keep[[1500, 1600, 1700]] = False  # three measurements without an estimate
    data = _run(q, v, q, q, v_hat, stamps)
    data = RunData(data.joints, data.measured, data.true,
                   _series(stamps[keep], q[keep], v_hat[keep]), data.commands)
    ev = evaluate(data, sigma=0.01, Ts=TS, transient=1.0)
    assert ev.joints[0].velocity_rmse == pytest.approx(0.1)
    assert ev.window[0] == pytest.approx(1.0)
    assert ev.drops == 3
    assert ev.measurements == M
    assert evaluate(data, sigma=0.01, Ts=TS, transient=0.0).joints[0].velocity_rmse > 10
    text = format_evaluation(ev)
    assert 'the first 1 s left out as transient' in text
    assert '3 of 3001 measurements without an estimate' in text


def test_regulation_error_against_the_reference_over_the_last_half() -> None:
    t = np.arange(M) * TS
    q = np.where(t < 1.5, 1.0, 0.25 + 0.05 * (-1.0) ** np.arange(M))
    v = np.zeros(M)
    reference = Reference(kind='constant', offset=np.array([0.25]), amplitude=np.array([0.0]))
    ev = evaluate(_run(q, v, q, q, v), sigma=0.01, Ts=TS, reference=reference, transient=0.5)
    assert ev.regulation_window == pytest.approx((1.5, 3.0))
    assert ev.joints[0].regulation_rms == pytest.approx(0.05)


def test_a_run_shorter_than_the_transient_is_refused() -> None:
    q = np.zeros(M)
    with pytest.raises(EvaluationError, match='after the 5 s transient'):
        evaluate(_run(q, q, q, q, q), sigma=0.01, Ts=TS, transient=5.0)


def _joint_state(stamp_ns: int, names, position, velocity=(), effort=()):
    sec, nanosec = divmod(stamp_ns, 10**9)
    return SimpleNamespace(header=SimpleNamespace(stamp=SimpleNamespace(sec=sec, nanosec=nanosec)),
                           name=list(names), position=list(position), velocity=list(velocity),
                           effort=list(effort))


def test_messages_are_matched_by_name_and_aligned_by_stamp() -> None:
    def message(topic, t, msg):
        return SimpleNamespace(topic=topic, log_time=t + 5, msg=msg)

    messages = []
    for k in range(5):
        t = 10**9 + k * 10**6
        messages += [
            message('/joint_states', t, _joint_state(t, ['b', 'a'], [2.0 + k, 1.0 + k])),
            message('/joint_states_true', t, _joint_state(t, ['a', 'b'], [1.0 + k, 2.0 + k],
                                                          [10.0, 20.0])),
            message('/effort_commands', t, SimpleNamespace(data=[0.5, -0.5])),
        ]
        if k != 2:  # one measurement without an estimate
            messages.append(message('/joint_states_estimated', t, _joint_state(
                t, ['a', 'b', 'other'], [1.0 + k, 2.0 + k, 9.0], [10.5, 20.0, 0.0])))
    data = run_data(messages, joints=('a', 'b'))
    assert data.measured.position[:, 0].tolist() == [1.0, 2.0, 3.0, 4.0, 5.0]
    assert data.commands.effort[0].tolist() == [0.5, -0.5]
    assert data.commands.stamp[0] == 10**9 + 5
    ev = evaluate(data, sigma=[0.01, 0.02], Ts=TS, transient=0.0)
    a, b = ev.joints
    assert a.velocity_rmse == pytest.approx(0.5)
    assert b.velocity_rmse == pytest.approx(0.0)
    assert b.fd_theory == pytest.approx(np.sqrt(2) * 0.02 / TS)
    assert ev.drops == 1


def test_plot_run_writes_a_png(tmp_path: Path) -> None:
    from joint_observer.offline.plotting import plot_run

    t = np.arange(M) * TS
    q, v = np.cos(t), -np.sin(t)
    y = q + np.random.default_rng(1).normal(0.0, 0.01, M)
    data = _run(q, v, y, q, v)
    ev = evaluate(data, sigma=0.01, Ts=TS)
    path = plot_run(data, tmp_path / 'sub' / 'run.png', evaluation=ev)
    assert path.read_bytes()[:8] == PNG_MAGIC


def test_record_types_are_pairs_or_one_per_topic() -> None:
    from joint_observer.cli import CliError
    from joint_observer.cli.record import parse_types

    assert parse_types(['a', 'b'], []) == {}
    assert parse_types(['a', 'b'], ['b=std_msgs/msg/String']) == {'b': 'std_msgs/msg/String'}
    assert parse_types(['a', 'b'], ['x/msg/A', 'y/msg/B']) == {'a': 'x/msg/A', 'b': 'y/msg/B'}
    with pytest.raises(CliError, match='one TYPE per topic'):
        parse_types(['a', 'b'], ['x/msg/A'])
    with pytest.raises(CliError, match='does not list: c'):
        parse_types(['a'], ['c=x/msg/A'])
