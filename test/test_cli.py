"""The joint-observer command: analyze, params, info, plot, replay figures, one-line errors."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from joint_observer.cli import main

REPO = Path(__file__).resolve().parent.parent
LESSON = REPO / 'config' / 'scenarios' / 'lesson_1dof.yaml'
BAG = REPO / 'bags' / 'lesson_1dof'


def cli(*args: str) -> subprocess.CompletedProcess[str]:
    """Run joint-observer in a subprocess, as a user does."""
    return subprocess.run([sys.executable, '-m', 'joint_observer.cli', *args],
                          capture_output=True, text=True, timeout=120, check=False)


def test_analyze_lesson_config_prints_structure_and_separation(capsys: pytest.CaptureFixture[str]
                                                               ) -> None:
    assert main(['analyze', str(LESSON)]) == 0
    out = capsys.readouterr().out
    assert 'rank 2 of 2' in out
    assert 'K = [3.0, 2.0], L = [5.0, 6.0]' in out
    # eig(A - BK) of the lesson: s^2 + 2.5 s + 3 -> -1.25 +- 1.199j; eig(A - LC): -2.75 +- 0.968j
    assert '-1.2500-1.1990j  -1.2500+1.1990j' in out
    assert '-2.7500-0.9682j  -2.7500+0.9682j' in out
    gap = float(out.split('largest difference ')[1].split()[0])
    assert gap < 1e-9
    assert 'finite differences sqrt(2) sigma / Ts     14.1421' in out


def test_analyze_unobservable_output_matrix_is_one_line_exit_2(tmp_path: Path) -> None:
    bad = tmp_path / 'velocity_sensor.yaml'
    bad.write_text('/**/observer:\n  ros__parameters:\n    output_matrix: [0.0, 1.0]\n')
    done = cli('analyze', str(bad))
    assert done.returncode == 2
    assert 'Traceback' not in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1
    assert "'output_matrix'" in done.stderr
    assert 'not observable' in done.stderr
    assert '[1.0, 0.0] gives no output' in done.stderr


@pytest.mark.parametrize('args', [
    ['analyze', '/no/such/file.yaml'],
    ['replay', '/no/such/bag'],
    ['info', '/no/such/bag'],
    ['plot', '/no/such/bag', '-o', '/no/such/dir/never.png'],
])
def test_missing_input_is_one_line_exit_2(args: list[str]) -> None:
    done = cli(*args)
    assert done.returncode == 2
    assert 'Traceback' not in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1


def test_readme_parameter_tables_are_the_schema() -> None:
    from joint_observer.cli.params import NODES, markdown
    from joint_observer.core.config import SCHEMAS

    assert set(NODES) == set(SCHEMAS), 'every node schema has its README table'
    readme = (REPO / 'README.md').read_text(encoding='utf-8')
    for node in NODES:
        assert markdown(node) in readme, f'README table of {node} is stale: joint-observer params'


def test_info_counts_the_bag(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(['info', str(BAG)]) == 0
    out = capsys.readouterr().out
    assert 'Topic: /joint_states | Type: sensor_msgs/msg/JointState | Count: 3001' in out


def test_plot_writes_a_png_and_refuses_to_overwrite(tmp_path: Path) -> None:
    out = tmp_path / 'run.png'
    assert main(['plot', str(BAG), '-o', str(out), '--config', str(LESSON)]) == 0
    assert out.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    done = cli('plot', str(BAG), '-o', str(out))
    assert done.returncode == 2
    assert 'exists already' in done.stderr


def test_replay_with_truth_prints_estimate_far_below_finite_differences(
        capsys: pytest.CaptureFixture[str]) -> None:
    assert main(['replay', str(BAG), '--config', str(LESSON)]) == 0
    out = capsys.readouterr().out
    row = next(line for line in out.splitlines() if line.startswith('velocity RMSE, estimate'))
    fd_row = next(line for line in out.splitlines() if line.startswith('velocity RMSE, finite'))
    estimate, fd = float(row.split()[-1]), float(fd_row.split()[-1])
    assert estimate < fd / 100
    assert '0 of 3001 measurements without an estimate' in out
