"""Bag regression: the recorded bags in bags/ against the code, most of it without a ROS graph.

Each bag in bags/ was recorded from the live three-node graph by ``joint-observer
record-scenario NAME`` with config/scenarios/NAME.yaml (see bags/README.md), so it holds the
encoder samples the observer node received and the estimates and commands the nodes
published. Here:

- the offline replay (:func:`joint_observer.offline.replay.replay`, the observer's own pipeline)
  gives the recorded ``joint_states_estimated`` bit for bit, stamps and all, in order;
- the controller's law (:class:`~joint_observer.core.plant.control.StateFeedback` and
  :class:`~joint_observer.core.plant.control.Reference` of the scenario's controller config)
  applied to the recorded estimates gives the recorded ``effort_commands`` bit for bit;
- the bags open with an independent reader (mcap + mcap_ros2, not rosbags);
- a sqlite3 copy of a bag replays to the same estimates;
- bad input to ``joint-observer replay`` ends in one line and exit code 2;
- live: the observer node fed by ``joint-observer play`` gives the offline estimates.

The controller's reference time base. The node computes ``t = (now - start) / 1e9`` with
``now`` its node clock when it handles an estimate and ``start`` its clock at the first
estimate it took (the bags were recorded when it was its first non-zero clock reading, a
grid point before the bag; the search below finds either). The bags are recorded on a
published clock (``use_sim_time``) that ticks ``T0 + k ms`` exactly, the controller's one
tick ahead of the simulator's, so both are on the 1 ms grid of the sample stamps: ``now =
stamp + d ms`` with d a small integer (the tick the controller had when the estimate came),
and ``start`` one grid point before the bag (the clock starts a warm-up before recording).
Neither is in the bag, so the test recovers them: ``start`` once for the whole bag (a search
over the grid, needed only when the reference depends on t: step, sine), d per command among
a few values. With the exact integers recovered, the law is evaluated as the node evaluates
it, and the commands must be equal with ``==``, not to a tolerance.
"""

from __future__ import annotations

import contextlib
import copy
import functools
import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from joint_observer.bags import BagWriter, read_messages
from joint_observer.cli import main
from joint_observer.core import config
from joint_observer.core.config import make_feedback, make_reference
from joint_observer.core.estimators import NS_PER_S
from joint_observer.core.stream.messages import JointIndex, stamp_ns
from joint_observer.core.stream.pipeline import ObserverPipeline
from joint_observer.offline.replay import replay

REPO_ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = REPO_ROOT / 'config' / 'scenarios'
# the recorded scenario bags; the real-robot bags of scripts/make_robot_bags.py have no
# scenario and are checked in test_robot_bags.py
BAGS = sorted(p.parent for p in (REPO_ROOT / 'bags').glob('*/metadata.yaml')
              if (SCENARIOS / f'{p.parent.name}.yaml').exists())
ESTIMATES = '/joint_states_estimated'
COMMANDS = '/effort_commands'
TICK = 1_000_000  # ns, the clock the bags were recorded on
NOW_OFFSETS = (1, 2, 0, 3, 4, -1)  # d in now = stamp + d ticks, likeliest first
START_RANGE = range(-2, 2000)  # m in start = first stamp - m ticks
WINDOW = 50  # estimates a command may skip (the controller lost them, or they were stale)
TIMEOUT = 30.0  # s, waits on conditions in the live test
RATE = 0.25  # play speed in the live test: a loaded 2-core machine keeps up with 250 Hz


def params(bag: Path) -> Path:
    return SCENARIOS / f'{bag.name}.yaml'


@functools.cache
def recorded(bag: Path, topic: str) -> tuple[Any, ...]:
    return tuple(read_messages(bag, [topic]))


@functools.cache
def replayed(bag: Path) -> Any:
    return replay(bag, config.load(params(bag), 'observer'))


def copy_bag(bag: Path, out: Path, *, storage: str = 'mcap',
             skip: tuple[str, int] | None = None) -> Path:
    """A copy of ``bag`` in ``storage``, without the first messages of a topic (``skip``)."""
    topic, left = skip or ('', 0)
    with BagWriter(out, storage=storage) as writer:
        for m in read_messages(bag):
            if m.topic == topic and left > 0:
                left -= 1
                continue
            if m.topic not in writer.counts:
                writer.add_topic(m.topic, m.msgtype,
                                 qos='sensor_data' if 'joint_states' in m.topic else 'reliable')
            writer.write_raw(m.topic, m.log_time, m.raw)
    return out


def test_every_scenario_has_a_bag():
    assert [b.name for b in BAGS] == sorted(p.stem for p in SCENARIOS.glob('*.yaml'))


# -- offline replay == live observer -----------------------------------------------------------
@pytest.mark.parametrize('bag', BAGS, ids=[b.name for b in BAGS])
def test_replay_reproduces_the_recorded_estimates_bit_for_bit(bag):
    result = replayed(bag)
    live = recorded(bag, ESTIMATES)
    assert result.read == len(recorded(bag, '/joint_states'))
    assert len(live) == len(result.stamps), (
        f'{bag.name}: the node published {len(live)} estimates, the replay gives '
        f'{len(result.stamps)} (replay drops {dict(result.drops)}, resets {dict(result.resets)})')
    joints = list(result.joints)
    for k, m in enumerate(live):
        assert list(m.msg.name) == joints
        assert stamp_ns(m.msg.header.stamp) == result.stamps[k], f'{bag.name}: estimate {k}'
        for field in ('position', 'velocity', 'effort'):
            value, expected = getattr(m.msg, field), getattr(result, field)[k]
            assert value.tolist() == expected.tolist(), f'{bag.name}: estimate {k} {field}'
    print(f'{bag.name}: {len(live)} estimates equal to the replay, bit for bit '  # noqa: T201
          f'(replay dropped {dict(result.drops) or 0}, reset {dict(result.resets) or 0})')


def test_replay_cli_says_it_reproduces_the_recorded_estimates(capsys):
    bag = REPO_ROOT / 'bags' / 'lesson_1dof'
    assert main(['replay', str(bag), '--config', str(params(bag))]) == 0
    out = capsys.readouterr().out
    n = len(recorded(bag, ESTIMATES))
    assert (f'against the recorded /joint_states_estimated: {n} of {n} replayed stamps '
            f'recorded ({n} recorded), {n} identical bit for bit: the replay reproduces the '
            'live observer exactly') in out


def test_replay_of_a_bag_that_starts_late_says_how_far_from_the_recording(tmp_path, capsys):
    """The bag misses the first 100 samples the live observer estimated from."""
    from joint_observer.offline.comparison import compare_recorded

    bag = REPO_ROOT / 'bags' / 'lesson_1dof'
    late = copy_bag(bag, tmp_path / 'late', skip=('/joint_states', 100))
    cfg = config.load(params(bag), 'observer')
    result = replay(late, cfg)
    c = compare_recorded(late, result)
    assert c is not None
    assert not c.bit_for_bit
    assert (c.replayed, c.recorded, c.common) == (2901, 3001, 2901)
    assert c.identical < c.common
    assert c.first_different == 0
    assert c.head_start == pytest.approx(0.1)
    assert c.max_velocity > 10 * c.last_velocity > 0  # it converges to the live estimates
    assert main(['replay', str(late), '--config', str(params(bag))]) == 0
    out = capsys.readouterr().out
    assert 'the recorded estimates begin 0.100 s of stamps before the replayed ones' in out
    # estimates of other joints than the replay's: nothing to compare joint for joint
    from dataclasses import replace

    assert compare_recorded(late, replace(result, joints=('another_joint',))) is None


def test_replay_of_a_bag_whose_estimates_were_recorded_late_matches_the_rest(tmp_path, capsys):
    from joint_observer.offline.comparison import compare_recorded

    bag = REPO_ROOT / 'bags' / 'lesson_1dof'
    late = copy_bag(bag, tmp_path / 'late', skip=(ESTIMATES, 100))
    c = compare_recorded(late, replay(late, config.load(params(bag), 'observer')))
    assert c is not None
    assert (c.replayed, c.recorded, c.common, c.identical) == (3001, 2901, 2901, 2901)
    assert not c.bit_for_bit
    assert c.max_velocity == c.max_position == 0.0
    assert main(['replay', str(late), '--config', str(params(bag))]) == 0
    out = capsys.readouterr().out
    assert '100 replayed estimates were not recorded' in out
    assert 'the first estimate differs' not in out


def test_replay_comparison_pairs_the_repeated_stamps_of_a_looped_bag(tmp_path):
    """The lesson bag twice, the second time 1 s after the first ended: stamps repeat."""
    from joint_observer.offline.comparison import compare_recorded

    bag = REPO_ROOT / 'bags' / 'lesson_1dof'
    messages = list(read_messages(bag))
    span = messages[-1].log_time - messages[0].log_time + NS_PER_S
    looped = tmp_path / 'looped'
    with BagWriter(looped) as writer:
        for loop in range(2):
            for m in messages:
                if m.topic not in writer.counts:
                    writer.add_topic(m.topic, m.msgtype)
                writer.write_raw(m.topic, m.log_time + loop * span, m.raw)
    result = replay(looped, config.load(params(bag), 'observer'))
    assert dict(result.resets) == {'time_jump_backward': 1}  # confirmed on its 2nd sample
    c = compare_recorded(looped, result)
    assert c is not None
    n = len(recorded(bag, ESTIMATES))
    assert (c.replayed, c.recorded, c.common) == (2 * n - 1, 2 * n, 2 * n - 1)
    assert c.identical == c.first_different == n  # the first loop, each estimate with its twin
    assert not c.bit_for_bit


# -- controller law == live controller ----------------------------------------------------------
class ControllerLaw:
    """The controller node's ``_compute``, with ``now`` and ``start`` given explicitly."""

    def __init__(self, path: Path) -> None:
        cfg = config.load(path, 'controller')
        self.config = cfg
        self.feedback = make_feedback(cfg)  # type: ignore[arg-type]
        self.reference = make_reference(cfg)  # type: ignore[arg-type]
        self.timeout_ns = round(cfg.values['estimate_timeout'] * NS_PER_S)
        self.time_varying = cfg.values['reference'] != 'constant'

    def __call__(self, now: int, start: int, stamp: int, x_hat: np.ndarray) -> Any:
        cfg = self.config
        t = (now - start) / NS_PER_S
        if cfg.values['feedforward']:
            x_ref, u_ff = self.reference.at(t, cfg.damping, cfg.gain)
            return self.feedback.compute(now, stamp, x_hat, x_ref, u_ff)
        x_ref, _ = self.reference.at(t)
        return self.feedback.compute(now, stamp, x_hat, x_ref)


def controller_inputs(bag: Path, law: ControllerLaw) -> tuple[list[Any], list[Any]]:
    """(estimates as (log time, stamp, x_hat in the controller's order), commands)."""
    index = JointIndex(law.config.joints)
    estimates = []
    for m in recorded(bag, ESTIMATES):
        idx = index.lookup(tuple(m.msg.name))
        x_hat = np.stack([np.asarray(m.msg.position)[idx], np.asarray(m.msg.velocity)[idx]], 1)
        estimates.append((m.log_time, stamp_ns(m.msg.header.stamp), x_hat))
    commands = [(m.log_time, np.asarray(m.msg.data, dtype=np.float64))
                for m in recorded(bag, COMMANDS)]
    return estimates, commands


def match(law: ControllerLaw, start: int, estimates: list[Any], first: int, u: np.ndarray
          ) -> tuple[int, int] | None:
    """The (estimate index, d) from ``first`` on whose law at now = stamp + d ticks is ``u``."""
    for i in range(first, min(first + WINDOW, len(estimates))):
        _, stamp, x_hat = estimates[i]
        for d in NOW_OFFSETS:
            command = law(stamp + d * TICK, start, stamp, x_hat)
            if command.status == 'ok' and command.effort.tolist() == u.tolist():
                return i, d
    return None


def find_start(law: ControllerLaw, estimates: list[Any], commands: list[Any]) -> int:
    """The controller's start (ns): one grid point before the bag that explains the commands."""
    first_stamp = estimates[0][1]
    if not law.time_varying:
        return first_stamp  # t does not matter
    candidates = [first_stamp - m * TICK for m in START_RANGE]
    nonzero = [u for _, u in commands if np.any(u != 0.0)]
    candidates = [s for s in candidates if match(law, s, estimates[:3], 0, nonzero[0])]
    assert candidates, 'no start on the grid explains the first effort command'
    best, pointer = candidates[0], 0  # then keep the candidate that explains every command
    for u in nonzero:
        found = match(law, best, estimates, pointer, u)
        if found is None:
            best = next((s for s in candidates if match(law, s, estimates, pointer, u)), best)
            found = match(law, best, estimates, pointer, u)
        if found is not None:
            pointer = found[0] + 1
    return best


@pytest.mark.parametrize('bag', BAGS, ids=[b.name for b in BAGS])
def test_controller_law_reproduces_the_recorded_effort_commands(bag):
    law = ControllerLaw(params(bag))
    estimates, commands = controller_inputs(bag, law)
    start = find_start(law, estimates, commands)
    pointer, answered, zeros, offsets = 0, 0, 0, set()
    newest = None  # the newest estimate the recorder had before the command
    e = 0
    for log_time, u in commands:
        while e < len(estimates) and estimates[e][0] <= log_time:
            newest = estimates[e][1]
            e += 1
        if not np.any(u != 0.0):  # zero torque: the watchdog or a stale estimate
            zeros += 1
            assert newest is None or abs(log_time - newest) > law.timeout_ns - 3 * TICK, (
                f'{bag.name}: zero torque at {log_time} with an estimate '
                f'{(log_time - newest) / 1e6:.1f} ms old (timeout {law.timeout_ns / 1e6:g} ms)')
            continue
        found = match(law, start, estimates, pointer, u)
        assert found is not None, (
            f'{bag.name}: effort command {u.tolist()} at {log_time} is not the law of any of '
            f'estimates {pointer}..{pointer + WINDOW} at now = stamp + d ms, d in {NOW_OFFSETS}')
        pointer = found[0] + 1
        answered += 1
        offsets.add(found[1])
    assert answered > 0.9 * len(estimates) or bag.name == 'faults'
    print(f'{bag.name}: {answered} effort commands equal to the law of their estimate (of '  # noqa: T201
          f'{len(estimates)} estimates), {zeros} zero-torque commands, all with a stale or no '
          f'estimate; now = stamp + d ms with d in {sorted(offsets)}; start = first stamp - '
          f'{(estimates[0][1] - start) // TICK} ms')


def with_stamped_commands(bag: Path, out: Path) -> Path:
    """A copy of ``bag`` with the ``effort_commands_stamped`` its controller would have sent.

    The bags predate that topic. Each effort command is matched to the estimate whose law
    gives it (as above); the copy gets, at the command's log time, a JointState stamped with
    that estimate's stamp, frame_id ``ok`` and the reference the law used (a zero torque: no
    stamp, frame_id ``stale``). The verdict then judges the bag as it judges a live run.
    """
    from joint_observer.cdr import JointStateEncoder

    law = ControllerLaw(params(bag))
    estimates, commands = controller_inputs(bag, law)
    start = find_start(law, estimates, commands)
    names = law.config.joints
    ok, stale = JointStateEncoder(names, frame_id='ok'), JointStateEncoder(names, 'stale')
    stamped, pointer = [], 0
    for log_time, u in commands:
        found = match(law, start, estimates, pointer, u) if np.any(u != 0.0) else None
        if found is None:
            stamped.append((log_time, stale.encode(0, 0, position=u * 0, velocity=u * 0,
                                                   effort=u)))
            continue
        pointer = found[0] + 1
        stamp = estimates[found[0]][1]
        t = (stamp + found[1] * TICK - start) / NS_PER_S
        x_ref, _ = law.reference.at(t)
        stamped.append((log_time, ok.encode(stamp // NS_PER_S, stamp % NS_PER_S,
                                            position=x_ref[:, 0], velocity=x_ref[:, 1],
                                            effort=u)))
    copy_bag(bag, out)
    with BagWriter(out / 'with_stamped', storage='mcap') as writer:
        for m in read_messages(out):
            if m.topic not in writer.counts:
                writer.add_topic(m.topic, m.msgtype, qos='reliable')
            writer.write_raw(m.topic, m.log_time, m.raw)
        writer.add_topic('/effort_commands_stamped', 'sensor_msgs/msg/JointState',
                         qos='reliable')
        for log_time, data in stamped:
            writer.write_raw('/effort_commands_stamped', log_time, data)
    return out / 'with_stamped'


@pytest.mark.parametrize('bag', BAGS, ids=[b.name for b in BAGS])
def test_every_bag_regulates_or_tracks_its_reference(bag, tmp_path):
    """ROS-free: the recorded q_true stays in the live verdict's band around the nominal loop.

    Regulation (lesson_1dof, coarse_encoder, arm_7dof) and tracking (step, sine): q_true
    within 5 sigma_q + a delay of up to 2 samples of the noise-free loop from the first
    answered sample, the commands the law's. faults: the drop-out and the stamps from the
    future leave the watchdog's zero torque for over 1 % of the commands, and the verdict
    says so.
    """
    from joint_observer.offline.verdict import judge

    verdict = judge(with_stamped_commands(bag, tmp_path / 'copy'), params(bag))
    if bag.name == 'faults':
        assert not verdict.closed
        assert "watchdog's zero torque" in (verdict.cause or ''), verdict.cause
        return
    assert verdict.closed, verdict.cause
    assert verdict.judged_samples > 1500
    for j, bound in enumerate(verdict.tracking_bound):
        assert verdict.tracking_rms[j] <= bound, (verdict.joints[j], verdict.lines())


# -- an independent reader ----------------------------------------------------------------------
@pytest.mark.parametrize('bag', BAGS, ids=[b.name for b in BAGS])
def test_bag_opens_with_the_mcap_reader(bag):
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    expected = {t['topic_metadata']['name']: t['message_count']
                for t in meta['topics_with_message_count']}
    assert meta['storage_identifier'] == 'mcap'
    (file,) = [bag / name for name in meta['relative_file_paths']]
    counts: dict[str, int] = dict.fromkeys(expected, 0)
    first = None
    with file.open('rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for _, channel, _, decoded in reader.iter_decoded_messages(log_time_order=True):
            counts[channel.topic] += 1
            if first is None and channel.topic == '/joint_states':
                first = decoded
    assert counts == expected
    assert sum(counts.values()) == meta['message_count']
    ours = recorded(bag, '/joint_states')[0].msg
    assert list(first.name) == list(ours.name)
    assert list(first.position) == ours.position.tolist()
    assert (first.header.stamp.sec, first.header.stamp.nanosec) == (
        ours.header.stamp.sec, ours.header.stamp.nanosec)


# -- the same bag in sqlite3 --------------------------------------------------------------------
@pytest.mark.parametrize('name', ['faults', 'arm_7dof'])
def test_sqlite3_copy_replays_to_the_same_estimates(name, tmp_path):
    bag = REPO_ROOT / 'bags' / name
    copy = copy_bag(bag, tmp_path / f'{name}_sqlite3', storage='sqlite3')
    assert (copy / f'{copy.name}.db3').is_file()
    mcap, sqlite = replayed(bag), replay(copy, config.load(params(bag), 'observer'))
    for field in ('log_times', 'stamps', 'position', 'velocity', 'effort'):
        assert np.array_equal(getattr(sqlite, field), getattr(mcap, field)), field
    assert sqlite.drops == mcap.drops
    assert sqlite.resets == mcap.resets


# -- bad input ----------------------------------------------------------------------------------
@pytest.fixture(scope='module')
def bad_inputs(tmp_path_factory):
    """One of each kind of bad input, made from the lesson bag."""
    root = tmp_path_factory.mktemp('bad')
    lesson = REPO_ROOT / 'bags' / 'lesson_1dof'
    folder = root / 'not_a_bag'
    folder.mkdir()
    (folder / 'notes.txt').write_text('no bag here')
    truncated = root / 'truncated'
    corrupt = root / 'corrupt'
    for target in (truncated, corrupt):
        target.mkdir()
        (target / 'metadata.yaml').write_bytes((lesson / 'metadata.yaml').read_bytes())
    data = (lesson / 'lesson_1dof.mcap').read_bytes()
    (truncated / 'lesson_1dof.mcap').write_bytes(data[: len(data) // 2])
    (corrupt / 'lesson_1dof.mcap').write_bytes(data[:8] + bytes(len(data) - 8))
    no_joint_state = root / 'no_joint_state'
    with BagWriter(no_joint_state) as writer:
        writer.add_topic('effort_commands', 'std_msgs/msg/Float64MultiArray')
        for m in recorded(lesson, COMMANDS)[:10]:
            writer.write_raw(COMMANDS, m.log_time, m.raw)
    existing = root / 'existing.csv'
    existing.write_text('keep me\n')
    existing_bag = root / 'existing_bag'
    existing_bag.mkdir()
    (existing_bag / 'metadata.yaml').write_text('keep me\n')
    return {'lesson': lesson, 'arm': REPO_ROOT / 'bags' / 'arm_7dof', 'folder': folder,
            'truncated': truncated, 'corrupt': corrupt, 'no_joint_state': no_joint_state,
            'missing': root / 'nothing_here', 'existing': existing,
            'existing_bag': existing_bag, 'lesson_cfg': params(lesson)}


BAD = {
    'missing-path': (['{missing}'], 'does not exist'),
    'folder-not-a-bag': (['{folder}'], 'is not a bag'),
    'corrupt-file': (['{corrupt}', '--config', '{lesson_cfg}'], 'corrupt'),
    'no-joint-state-topic': (['{no_joint_state}'], 'sensor_msgs/msg/JointState'),
    'missing-topic': (['{lesson}', '--topic', 'no_such_topic', '--config', '{lesson_cfg}'],
                      'no_such_topic'),
    'joints-not-in-bag': (['{arm}', '--config', '{lesson_cfg}'], 'joint1'),
    'output-exists': (['{lesson}', '--config', '{lesson_cfg}', '-o', '{existing}'],
                      'exists already'),
    'output-bag-exists': (['{lesson}', '--config', '{lesson_cfg}', '-o', '{existing_bag}'],
                          'exists already'),
}


@pytest.mark.parametrize('case', list(BAD))
def test_replay_bad_input_is_one_line_and_exit_2(case, bad_inputs, capsys):
    args, expected = BAD[case]
    code = main(['replay', *(a.format(**bad_inputs) for a in args)])
    out, err = capsys.readouterr()
    assert code == 2, f'{case}: exit {code}\n{out}{err}'
    assert err.startswith('joint-observer replay: error: '), err
    assert len(err.strip().splitlines()) == 1, err
    assert 'Traceback' not in err
    assert expected in err, err
    assert bad_inputs['existing'].read_text() == 'keep me\n'  # nothing overwritten
    assert (bad_inputs['existing_bag'] / 'metadata.yaml').read_text() == 'keep me\n'


def test_replay_output_that_exists_is_replaced_with_force(bad_inputs, tmp_path, capsys):
    out_csv = tmp_path / 'estimates.csv'
    out_csv.write_text('old\n')
    assert main(['replay', str(bad_inputs['lesson']), '--config', str(bad_inputs['lesson_cfg']),
                 '-o', str(out_csv), '--force']) == 0
    capsys.readouterr()
    assert out_csv.read_text().startswith('stamp_ns,')


def test_replay_of_a_truncated_bag_reads_up_to_the_cut_and_warns(bad_inputs, capsys):
    """A bag whose .mcap was cut in half (a recorder killed mid-write).

    Chosen behaviour, the one replay is built for (it reads with read_messages_tolerant and
    prints the ReadReport as a warning): the complete messages before the cut are replayed,
    exit 0, one warning line says how many of how many messages were read and where the
    file ends. Today replay stops earlier: ``find_topic`` -> ``bag_topics`` opens the bag
    with the strict rosbags reader, which refuses a file without its footer, so the
    tolerant read is never reached; that ends in one clean line and exit 2, and the test
    is an expected failure until find_topic falls back to what the tolerant read finds.
    """
    code = main(['replay', str(bad_inputs['truncated']), '--config',
                 str(bad_inputs['lesson_cfg'])])
    out, err = capsys.readouterr()
    assert 'Traceback' not in err
    assert code == 0, err
    warnings = [line for line in err.splitlines() if line.startswith('warning: ')]
    assert len(warnings) == 1, err
    assert 'truncated, read' in warnings[0]
    complete = replayed(bad_inputs['lesson'])
    cut = replay(bad_inputs['truncated'], config.load(bad_inputs['lesson_cfg'], 'observer'))
    n = len(cut.stamps)
    assert 0 < n < len(complete.stamps)
    assert cut.report.messages < cut.report.expected
    # what was read is replayed exactly as the whole bag's first n estimates
    assert np.array_equal(cut.stamps, complete.stamps[:n])
    assert np.array_equal(cut.velocity, complete.velocity[:n])
    assert f'{n} estimates' in out


# -- live: the observer node on joint-observer play -----------------------------------------------
class EstimateCollector:
    """A node of its own collecting estimates and diagnostics under ``namespace``."""

    def __init__(self, namespace: str) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState

        self.context = Context()
        rclpy.init(args=[], context=self.context)
        self.node = Node('estimate_collector', context=self.context)
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10000,
                         reliability=ReliabilityPolicy.RELIABLE)
        self.estimates: list[tuple[int, list[float], list[float], list[float]]] = []
        self.diagnostics: list[dict[str, str]] = []
        self.subscription = self.node.create_subscription(
            JointState, f'{namespace}/joint_states_estimated', lambda m: self.estimates.append(
                (stamp_ns(m.header.stamp), list(m.position), list(m.velocity), list(m.effort))),
            qos)
        self.node.create_subscription(
            DiagnosticArray, f'{namespace}/diagnostics', lambda m: self.diagnostics.append(
                {kv.key: kv.value for kv in m.status[0].values})
            if ': publishers of ' not in m.status[0].name else None, qos)  # the estimator's
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        from rclpy.executors import ExternalShutdownException

        with contextlib.suppress(ExternalShutdownException):
            while self.context.ok():
                self.executor.spin_once(timeout_sec=0.01)

    def close(self) -> None:
        self.context.try_shutdown()
        self._thread.join(timeout=5.0)
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()


def wait_until(condition, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


def stop(process: subprocess.Popen[bytes]) -> None:
    if process.poll() is None:
        process.send_signal(2)  # SIGINT: a clean stop
        try:
            process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def explain(cfg: Any, samples: list[Any], live: list[tuple[int, Any]]) -> dict[str, int]:
    """Run the pipeline so that it gives each live estimate, bit for bit; count how.

    Between two consecutive live estimates the bag may have samples with no live estimate:
    lost before the observer (best effort) or estimated but lost on the way to the test's
    subscriber (a reliable, keep-last-10 publisher drops what a slow reader has not taken).
    Each gap is tried as: all of them reached the observer, none did, or a lost run at
    either end; the first that reproduces the next live estimate exactly is taken. Raises
    AssertionError naming the first live estimate no such history explains.
    """
    stamps = [stamp_ns(m.msg.header.stamp) for m in samples]
    where = {s: k for k, s in enumerate(stamps)}
    pipeline = ObserverPipeline(cfg)
    counts = {'explained': 0, 'lost_before': 0, 'lost_after': 0}
    k = 0

    def run(p: ObserverPipeline, indices: list[int]) -> Any:
        estimate = None
        for i in indices:
            estimate = p.process(samples[i].msg, now=samples[i].log_time)
        return estimate

    def values(estimate: Any) -> Any:
        return (estimate.position.tolist(), estimate.velocity.tolist(),
                estimate.effort.tolist())

    for stamp, expected in live:
        i = where[stamp]
        gap = list(range(k, i))
        ends = range(1, len(gap)) if len(gap) <= 50 else range(0)
        hypotheses = [gap, [], *(gap[m:] for m in ends), *(gap[:m] for m in ends)]
        for received in hypotheses:
            trial = copy.deepcopy(pipeline)
            estimate = run(trial, [*received, i])
            if estimate is not None and values(estimate) == expected:
                pipeline = trial
                counts['lost_after'] += len(received)
                counts['lost_before'] += len(gap) - len(received)
                break
        else:
            msg = f'no history of the samples before stamp {stamp} explains its live estimate'
            raise AssertionError(msg)
        counts['explained'] += 1
        k = i + 1
    return counts


@pytest.mark.ros
def test_live_observer_on_play_gives_the_offline_estimates(tmp_path):
    """The observer node on ``joint-observer play`` of the lesson bag gives the replay's estimates.

    The node runs with use_sim_time and the scenario's config, on ``play --topics
    joint_states`` (with /clock), in a namespace of its own.

    Compared by stamp. Every estimate the node published must be the offline pipeline's,
    bit for bit, on the samples that reached the node (:func:`explain` finds which: the
    whole bag, unless best-effort delivery lost some), its diagnostics must show no drop,
    and when no sample was lost on the way, every live estimate must equal the offline
    replay of the whole bag. Also reported: the fraction equal to that replay.
    """
    pytest.importorskip('rclpy')
    bag = REPO_ROOT / 'bags' / 'lesson_1dof'
    cfg = config.load(params(bag), 'observer')
    ns = f'/bag_live{os.getpid()}'
    collector = EstimateCollector(ns)
    remaps = [f'/clock:={ns}/clock', f'/diagnostics:={ns}/diagnostics']
    # the scenario file's /**/observer section applies in the namespace too
    params_file = params(bag)
    observer = subprocess.Popen(
        [sys.executable, '-m', 'joint_observer.nodes.observer', '--ros-args', '--params-file',
         str(params_file), '-p', 'use_sim_time:=true', '-r', f'__ns:={ns}',
         *(a for r in remaps for a in ('-r', r))],
        cwd=REPO_ROOT, stdout=subprocess.DEVNULL, stderr=(tmp_path / 'observer.log').open('w'))
    try:
        assert wait_until(lambda: collector.subscription.get_publisher_count() > 0
                          or observer.poll() is not None, TIMEOUT), 'the observer never came up'
        assert observer.poll() is None, (tmp_path / 'observer.log').read_text()
        # --delay: the bag's start on /clock for 1.5 s first, so that the observer on sim
        # time has a clock before the first sample (its /clock subscription matches on its
        # own; a sample before any clock would be dropped as from the future)
        play = subprocess.run(
            [sys.executable, '-m', 'joint_observer.cli', 'play', str(bag), '--topics',
             'joint_states', '--rate', str(RATE), '--wait-for-subscribers', '--delay', '1.5',
             '--remap', f'/joint_states:={ns}/joint_states', f'/clock:={ns}/clock'],
            cwd=REPO_ROOT, capture_output=True, text=True, timeout=120, check=False)
        assert play.returncode == 0, play.stderr
        full = replayed(bag)
        last = int(full.stamps[-1])
        wait_until(lambda: collector.estimates and collector.estimates[-1][0] == last, 5.0)
    finally:
        stop(observer)
        collector.close()
    live = [(s, (p, v, e)) for s, p, v, e in collector.estimates]
    assert len({s for s, _ in live}) == len(live), 'the node published a stamp twice'
    assert {s for s, _ in live} <= set(full.stamps.tolist()), 'estimates of samples not in the bag'
    dropped = [d.get('dropped') for d in collector.diagnostics]
    assert all(x == '0' for x in dropped), f'the node dropped samples the replay keeps: {dropped}'
    assert {d.get('estimator') for d in collector.diagnostics} == {cfg.values['estimator']}
    counts = explain(cfg, list(recorded(bag, '/joint_states')), live)
    offline = {int(s): (full.position[k].tolist(), full.velocity[k].tolist(),
                        full.effort[k].tolist()) for k, s in enumerate(full.stamps)}
    equal = sum(value == offline[s] for s, value in live)
    print(f'live vs offline ({bag.name}, play --rate {RATE:g}): {len(live)} live estimates of '  # noqa: T201
          f'{len(offline)} samples ({len(live) / len(offline):.1%}); {equal} equal to the '
          f'offline replay of the whole bag ({equal / len(live):.1%}); all {len(live)} equal '
          f'to the replay of the samples that reached the node: {counts["lost_before"]} '
          f'samples lost on the way to it, {counts["lost_after"]} estimates lost on the way '
          'from it to the test')
    if counts['lost_before'] == 0:
        assert equal == len(live)  # then every live estimate is the offline one
    assert len(live) > 0.5 * len(offline), play.stdout
