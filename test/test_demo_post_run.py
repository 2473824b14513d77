"""The demo's post-run phase: the bag read once, in columns, and the same figures and verdict.

ROS-free: a demo-like bag is written from the lesson's lab loop (run_lab) with the demo's
topics (the encoder, the truth, the estimates, the commands and the stamped
commands, some of them the watchdog's, log times a little out of order), then judged as
``joint-observer demo`` judges its own bag, and compared with the message-at-a-time path
(rosbags' deserialization, the nominal loop through the core's classes, the O(n^2) tracking
spread) that the demo used before.
"""

from __future__ import annotations

import argparse
import builtins
import dataclasses
import io
import math
from pathlib import Path

import numpy as np
import pytest

from joint_observer.bags import BagWriter
from joint_observer.cdr import Float64MultiArrayEncoder, JointStateEncoder
from joint_observer.core import config
from joint_observer.core.closed_loop import band as loop
from joint_observer.core.closed_loop import compiled_band as loop_fast
from joint_observer.core.closed_loop.lab import lesson_lines, run_lab
from joint_observer.nodes.sim_joint import LOCKSTEP_START

REPO_ROOT = Path(__file__).resolve().parent.parent
DEFAULT = REPO_ROOT / 'config' / 'default.yaml'
T0 = round(LOCKSTEP_START * 1e9)  # the first sample's stamp, ns, as in lockstep
DT = 1_000_000
STEPS = 4020  # the lab's five lines need 4002 samples


def _demo_like_bag(folder: Path, *, steps: int = STEPS) -> Path:
    """``folder/bag``: the lab's loop as the demo records it (module docstring)."""
    lab = run_lab(steps=steps)
    rng = np.random.default_rng(7)
    joints = ('joint1',)
    plain = JointStateEncoder(joints)
    ok, stale = JointStateEncoder(joints, 'ok'), JointStateEncoder(joints, 'stale')
    command = Float64MultiArrayEncoder(1)
    watchdog = rng.random(len(lab.t)) < 0.003
    rows: list[tuple[str, int, bytes]] = []
    for k in range(len(lab.t)):
        stamp = T0 + k * DT
        sec, nsec = divmod(stamp, 10**9)
        late = int(rng.integers(0, 300_000))  # the encoder's log time jitters: out of order
        rows.append(('/joint_states', stamp + late,
                     plain.encode(sec, nsec, [lab.y[k]], None, [lab.u[k - 1] if k else 0.0])))
        rows.append(('/joint_states_true', stamp + 100_000,
                     plain.encode(sec, nsec, [lab.x[k, 0]], [lab.x[k, 1]])))
        rows.append(('/joint_states_estimated', stamp + 400_000,
                     plain.encode(sec, nsec, [lab.x_hat[k, 0]], [lab.x_hat[k, 1]])))
        u = 0.0 if watchdog[k] else lab.u[k]
        rows.append(('/effort_commands', stamp + 500_000, command.encode([u])))
        stamped = (stale.encode(0, 0, [0.0], [0.0], [u]) if watchdog[k]
                   else ok.encode(sec, nsec, [0.0], [0.0], [u]))
        rows.append(('/effort_commands_stamped', stamp + 500_001, stamped))
    bag = folder / 'bag'
    with BagWriter(bag, storage='mcap') as writer:
        writer.add_topic('/joint_states', 'sensor_msgs/msg/JointState', qos='sensor_data')
        for topic in ('/joint_states_true', '/joint_states_estimated', '/effort_commands_stamped'):
            writer.add_topic(topic, 'sensor_msgs/msg/JointState')
        writer.add_topic('/effort_commands', 'std_msgs/msg/Float64MultiArray')
        for topic, log_time, data in rows:
            writer.write_raw(topic, log_time, data)
    return bag


@pytest.fixture(scope='module')
def demo_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _demo_like_bag(tmp_path_factory.mktemp('demo'))


def _old_path(monkeypatch: pytest.MonkeyPatch) -> None:
    """The post-run as it was: messages through rosbags, the loop through the classes."""
    from joint_observer.bags.bulk import columns
    from joint_observer.bags.bulk.array_reader import _NotBulk

    def not_bulk(*_: object) -> None:
        raise _NotBulk

    def spread(sim, observer, controller, offset):  # type: ignore[no-untyped-def]
        r = loop.position_autocovariance(sim, observer, controller, offset.shape[0])
        return r[:, 0], np.array([loop.mean_square_spread(r[j], offset[:, j])
                                  for j in range(offset.shape[1])])

    monkeypatch.setattr(columns, '_read_bulk', not_bulk)
    monkeypatch.setattr(loop_fast, 'nominal_response', loop.nominal_response)
    monkeypatch.setattr(loop_fast, 'tracking_spread', spread)


def _report(folder: Path, capsys: pytest.CaptureFixture[str]) -> str:
    from joint_observer.cli import demo

    args = argparse.Namespace(transient=1.0, lockstep=True)
    demo.report(args, folder, DEFAULT, {'loop': 1.0})
    return capsys.readouterr().out


def test_the_post_run_opens_the_bag_once(demo_bag: Path, monkeypatch: pytest.MonkeyPatch,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    opened: list[Path] = []
    real = io.open

    def counting(file, *args, **kwargs):  # type: ignore[no-untyped-def]
        if isinstance(file, (str, Path)) and Path(file).resolve().parent == demo_bag.resolve():
            opened.append(Path(file).resolve())
        return real(file, *args, **kwargs)

    monkeypatch.setattr(io, 'open', counting)
    monkeypatch.setattr(builtins, 'open', counting)
    out = _report(demo_bag.parent, capsys)
    assert 'loop closed' in out
    # each file of the bag once: metadata.yaml and its one storage file
    assert sorted(p.name for p in opened) == sorted(p.name for p in demo_bag.iterdir())
    assert len(opened) == len(set(opened)) == 2


def test_the_figures_lab_lines_and_verdict_are_the_message_paths(
        demo_bag: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    from joint_observer.offline.figures import load_run
    from joint_observer.offline.verdict import judge

    joints = config.load(DEFAULT, 'observer').joints
    new_out = _report(demo_bag.parent, capsys)
    new = judge(demo_bag, DEFAULT, lockstep=True)
    # the lab's lines are the lesson's (the bag holds the lab's run)
    lines = new_out.splitlines()
    heading = "the lesson's lab, live through ROS in lockstep (q_true, q_hat from the bag):"
    at = lines.index(heading)
    assert lines[at + 1:at + 6] == lesson_lines(run_lab(steps=STEPS))[:5]
    with monkeypatch.context() as patch:
        _old_path(patch)
        old_out = _report(demo_bag.parent, capsys)
        old = judge(demo_bag, DEFAULT, lockstep=True)
        old_data = load_run(demo_bag, joints)
    assert new_out == old_out  # every printed figure, line for line
    assert new.sources == old.sources
    assert new.sources['stale'] > 0
    assert new.closed
    assert old.closed
    for f in dataclasses.fields(new):
        a, b = getattr(new, f.name), getattr(old, f.name)
        if f.name == 'tracking_bound':  # the same sums in another order
            assert a == pytest.approx(b, rel=1e-12, abs=0.0), f.name
        else:
            assert a == b, f.name
    from joint_observer.offline.demo_columns import read_demo_bag

    data = read_demo_bag(demo_bag, joints).run_data()
    for key in ('measured', 'true', 'estimated', 'commands'):
        a, b = getattr(data, key), getattr(old_data, key)
        for name in ('stamp', 'position', 'velocity', 'effort'):
            assert np.array_equal(getattr(a, name), getattr(b, name), equal_nan=True), (key, name)


def test_the_compiled_nominal_loop_is_the_classes_bit_for_bit() -> None:
    sim, observer, controller = (config.load(DEFAULT, n)
                                 for n in ('sim_joint', 'observer', 'controller'))
    rng = np.random.default_rng(3)
    T = 2000
    for delay in (0, 1, 2):
        skipped = rng.random(T) < 0.05 * delay  # a simulator behind its clock skips samples
        x_ref = np.zeros((T, 1, 2))
        x_ref[700:, 0, 0] = 0.3
        x_ref[:, 0, 1] = rng.normal(0.0, 0.01, T)
        u_ff = rng.normal(0.0, 20.0, (T, 1))  # beyond the effort limits at times
        kwargs = {'x0': [[0.5, 0.1]], 'x_hat0': [[0.0, 0.0]], 'steps': T, 'delay': delay,
                  'x_ref': x_ref, 'u_ff': u_ff if delay else None, 'skipped': skipped}
        a = loop.nominal_response(sim, observer, controller, **kwargs)
        b = loop_fast.nominal_response(sim, observer, controller, **kwargs)
        for name in ('t', 'x', 'x_hat', 'u'):
            assert np.array_equal(getattr(a, name), getattr(b, name)), (delay, name)


def test_the_linear_tracking_spread_is_the_quadratic_one() -> None:
    sim, observer, controller = (config.load(DEFAULT, n)
                                 for n in ('sim_joint', 'observer', 'controller'))
    rng = np.random.default_rng(4)
    for n in (1, 2, 3000):
        offset = (0.1 * np.exp(-np.arange(n) / 300.0) + rng.normal(0.0, 1e-3, n))[:, None]
        r = loop.position_autocovariance(sim, observer, controller, n)
        r0, spread = loop_fast.tracking_spread(sim, observer, controller, offset)
        assert r0[0] == r[0, 0]
        assert math.isclose(spread[0], loop.mean_square_spread(r[0], offset[:, 0]),
                            rel_tol=1e-12)
