"""The demo judges its own loop: lockstep gives the lab's lines, planted failures exit 1.

Each test runs ``joint-observer demo`` for real (the three nodes in one process on a private
domain, the recorder, the verdict) and reads what it leaves: its output, its exit code,
``verdict.json``. A loop that closes is one whose commands came from the control law and
whose q_true stayed in the band around the nominal response (joint_observer.offline.verdict).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml

from joint_observer.offline.verdict import MAX_WATCHDOG_SHARE

REPO_ROOT = Path(__file__).resolve().parent.parent
DEFAULT = REPO_ROOT / 'config' / 'default.yaml'
SCENARIOS = REPO_ROOT / 'config' / 'scenarios'


def _demo(out: Path, *args: str, timeout: float = 240.0) -> tuple[subprocess.CompletedProcess[str],
                                                                  dict[str, Any]]:
    result = subprocess.run([sys.executable, '-m', 'joint_observer.cli', 'demo', '--out',
                             str(out), *args], cwd=REPO_ROOT, capture_output=True, text=True,
                            timeout=timeout, check=False, env=dict(os.environ))
    found = sorted(out.glob('demo_*/verdict.json'))
    verdict = json.loads(found[0].read_text(encoding='utf-8')) if found else {}
    return result, verdict


def _planted(tmp_path: Path, node: str, **values: object) -> Path:
    """config/default.yaml with ``values`` set on ``node``."""
    sections = yaml.safe_load(DEFAULT.read_text(encoding='utf-8'))
    sections[f'/**/{node}']['ros__parameters'].update(values)
    path = tmp_path / f'planted_{node}.yaml'
    path.write_text(yaml.safe_dump(sections), encoding='utf-8')
    return path


@pytest.mark.ros
def test_lockstep_demo_prints_the_lessons_lab_lines_from_its_bag(tmp_path: Path) -> None:
    lab = subprocess.run([sys.executable, '-m', 'joint_observer.cli', 'lab'], cwd=REPO_ROOT,
                         capture_output=True, text=True, timeout=60, check=True)
    expected = lab.stdout.splitlines()[:5]
    assert expected[0] == 't=0.000  q= 0.500  q_hat= 0.003'  # the lesson's first line
    result, verdict = _demo(tmp_path, '--lockstep', '--duration', '4.002')
    assert result.returncode == 0, result.stdout + result.stderr
    # it runs to 4003 samples of simulated time, however long the wall clock takes
    assert '\nlockstep: 4003 samples on /clock, params ' in result.stdout
    assert 'estimates after' not in result.stdout  # (the line of a run cut short)
    lines = result.stdout.splitlines()
    heading = "the lesson's lab, live through ROS in lockstep (q_true, q_hat from the bag):"
    at = lines.index(heading)
    assert lines[at + 1:at + 6] == expected
    assert verdict['closed'] is True
    assert verdict['delay'] == 0
    assert verdict['recorder_missing'] == 0
    assert verdict['sources'] == {'ok': verdict['commands']}  # every command from the law


@pytest.mark.ros
def test_the_demo_loop_closes_and_says_so(tmp_path: Path) -> None:
    result, verdict = _demo(tmp_path, '--duration', '4')
    assert result.returncode == 0, result.stdout + result.stderr
    assert 'lockstep' not in result.stdout  # a free-running loop, for 4 s of wall time
    assert result.stdout.splitlines()[-4] == 'loop closed'
    assert verdict['closed'] is True
    assert verdict['cause'] is None
    assert verdict['watchdog_share'] <= MAX_WATCHDOG_SHARE
    assert verdict['judged_samples'] > 3000
    assert verdict['max_deviation'][0] <= verdict['band'][0]
    assert set(verdict['nodes_cpu']) == {'loop', 'recorder (demo)'}
    # stopped by SIGINT as ros2 launch stops its nodes: a clean stop, nothing FATAL
    logs = [p.read_text(encoding='utf-8') for p in tmp_path.glob('demo_*/logs/*.log')]
    assert logs
    assert not [line for text in logs for line in text.splitlines()
                if 'FATAL' in line or 'Traceback' in line]
    assert 'nodes stopped cleanly' in result.stdout


def _stamped_references(out: Path) -> tuple[list[float], list[float]]:
    """q_ref and qdot_ref of every law command on the run's effort_commands_stamped."""
    from joint_observer.bags import read_messages

    bag = sorted(out.glob('demo_*/bag'))[0]
    q, qd = [], []
    for m in read_messages(bag, topics=['/effort_commands_stamped']):
        if m.msg.header.frame_id == 'ok':
            q.append(float(m.msg.position[0]))
            qd.append(float(m.msg.velocity[0]))
    return q, qd


@pytest.mark.ros
@pytest.mark.parametrize('scenario', ['step', 'sine'])
def test_the_live_loop_tracks_the_scenarios_reference(tmp_path: Path, scenario: str) -> None:
    # step: 0.5 rad at 1 s, poles -6, -8; sine: 0.3 rad at 1 Hz with model feedforward
    result, verdict = _demo(tmp_path, '--config', str(SCENARIOS / f'{scenario}.yaml'),
                            '--duration', '4')
    assert result.returncode == 0, result.stdout + result.stderr
    assert verdict['closed'] is True, verdict['cause']
    # the reference the controller used is the scenario's, as it published it
    q_ref, qd_ref = _stamped_references(tmp_path)
    if scenario == 'step':
        assert set(q_ref) == {0.0, 0.5}
        assert set(qd_ref) == {0.0}
        amplitude = 0.5
    else:
        assert max(q_ref) == pytest.approx(0.3, abs=1e-4)
        assert min(q_ref) == pytest.approx(-0.3, abs=1e-4)
        assert max(qd_ref) == pytest.approx(0.3 * 2 * 3.141592653589793, abs=1e-3)
        amplitude = 0.3
    # q_true follows it: RMS q_true - q_ref over the last half within what the noise-free
    # loop and the loop's noise give, far below the amplitude a loop that ignored its
    # reference (or lost it) would leave
    bound = verdict['tracking_bound'][0]
    assert bound < amplitude / 5
    assert verdict['tracking_rms'][0] <= bound, verdict
    assert verdict['nominal_tracking_rms'][0] < verdict['noise_std'][0]


@pytest.mark.ros
def test_a_controller_whose_joints_match_nothing_fails_the_verdict(tmp_path: Path) -> None:
    planted = _planted(tmp_path, 'controller', joints=['elbow'])
    result, verdict = _demo(tmp_path / 'out', '--config', str(planted), '--duration', '2')
    assert result.returncode == 1, result.stdout + result.stderr
    assert result.stderr.strip().splitlines()[-1].startswith('demo: loop not closed: ')
    assert verdict['closed'] is False
    assert verdict['sources'].get('ok', 0) == 0
    assert 'took none of the estimates' in verdict['cause']


@pytest.mark.ros
def test_a_simulator_that_drops_the_commands_fails_the_band(tmp_path: Path) -> None:
    # the commands are law commands, but the joint gets them for 1 us of each 1 ms sample
    planted = _planted(tmp_path, 'sim_joint', command_timeout=1e-6)
    result, verdict = _demo(tmp_path / 'out', '--config', str(planted), '--duration', '3')
    assert result.returncode == 1, result.stdout + result.stderr
    assert verdict['closed'] is False
    assert verdict['watchdog_share'] <= MAX_WATCHDOG_SHARE  # the law ran: the band caught it
    assert 'left the band around the nominal closed-loop response' in verdict['cause']
    assert verdict['outside'] > 0


def test_in_order_puts_every_per_joint_value_in_the_observers_order() -> None:
    from joint_observer.core import config
    from joint_observer.offline.verdict import VerdictError, in_order

    params = REPO_ROOT / 'config' / 'scenarios' / 'arm_7dof.yaml'
    sim = config.load(params, 'sim_joint')
    controller = config.load(params, 'controller')
    joints = tuple(config.load(params, 'observer').joints)
    assert joints != tuple(sim.joints)  # the scenario lists them in another order
    ordered = in_order('sim_joint', sim, joints)
    assert ordered.joints == joints
    by_name = dict(zip(sim.joints, zip(sim.damping, sim.x0.tolist(), strict=True), strict=True))
    assert [(d, x) for d, x in zip(ordered.damping, ordered.x0.tolist(), strict=True)] == [
        by_name[j] for j in joints]
    gains = dict(zip(controller.joints, controller.K.tolist(), strict=True))
    assert in_order('controller', controller, joints).K.tolist() == [gains[j] for j in joints]
    with pytest.raises(VerdictError, match='not'):
        in_order('sim_joint', sim, ('joint1',))
