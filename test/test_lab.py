"""The lesson's mini-lab (section 6.1): the core reproduces the lesson's own script exactly.

The oracle is the lesson's script, copied verbatim below and executed as it stands; a
``range`` in its namespace records x and x_hat at the start of every iteration, so its
trajectories can be compared with :func:`joint_observer.core.closed_loop.lab.run_lab` at every
step.
"""

from __future__ import annotations

import builtins
import contextlib
import io

import numpy as np
import pytest

from joint_observer.cli import main
from joint_observer.core.closed_loop.lab import lesson_lines, run_lab

# The lesson's section 6.1 script, verbatim.
LESSON_SCRIPT = """
import numpy as np

A = np.array([[0.0, 1.0],
              [0.0, -0.5]])
B = np.array([[0.0],
              [1.0]])
C = np.array([[1.0, 0.0]])
K = np.array([[3.0, 2.0]])      # state-feedback gain
L = np.array([[5.0],
              [6.0]])           # observer gain

Ts = 0.001
steps = 5000

x = np.array([[0.5],
              [0.0]])           # true initial state
x_hat = np.zeros((2, 1))        # initial estimate
rng = np.random.default_rng(0)

for k in range(steps):
    t = k * Ts

    # measurement with additive Gaussian noise
    y = C @ x + 0.01 * rng.standard_normal((1, 1))

    # control uses estimated state
    u = -K @ x_hat

    # true and estimated dynamics (Euler discretization)
    x_dot = A @ x + B @ u
    x_hat_dot = A @ x_hat + B @ u + L @ (y - C @ x_hat)

    x += Ts * x_dot
    x_hat += Ts * x_hat_dot

    if k % 1000 == 0:
        print(f"t={t:5.3f}  q={x[0,0]: .3f}  q_hat={x_hat[0,0]: .3f}")
"""

LESSON_OUTPUT = [
    't=0.000  q= 0.500  q_hat= 0.003',
    't=1.000  q= 0.107  q_hat= 0.149',
    't=2.000  q=-0.115  q_hat=-0.110',
    't=3.000  q=-0.043  q_hat=-0.044',
    't=4.000  q=-0.000  q_hat= 0.000',
]


@pytest.fixture(scope='module')
def oracle():
    """Run the lesson's script; return its printed lines and per-iteration x, x_hat, y, u."""
    namespace: dict = {}
    log: dict[str, list] = {'x': [], 'x_hat': [], 'y': [], 'u': []}

    def recording_range(n):
        for k in builtins.range(n):
            if k:  # the values the previous iteration computed
                log['y'].append(namespace['y'][0, 0])
                log['u'].append(namespace['u'][0, 0])
            log['x'].append(namespace['x'][:, 0].copy())  # x[k], x_hat[k]: loop start
            log['x_hat'].append(namespace['x_hat'][:, 0].copy())
            yield k
        log['y'].append(namespace['y'][0, 0])
        log['u'].append(namespace['u'][0, 0])
        log['x'].append(namespace['x'][:, 0].copy())
        log['x_hat'].append(namespace['x_hat'][:, 0].copy())

    namespace['range'] = recording_range
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(LESSON_SCRIPT, 'lesson_6_1.py', 'exec'), namespace)  # noqa: S102 - the oracle
    return out.getvalue().splitlines(), {k: np.array(v) for k, v in log.items()}


@pytest.fixture(scope='module')
def lab():
    return run_lab()


def test_the_oracle_script_prints_the_lessons_lines(oracle):
    lines, _ = oracle
    assert lines == LESSON_OUTPUT


def test_joint_observer_lab_prints_the_lessons_five_lines_first(capsys):
    assert main(['lab']) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[:5] == LESSON_OUTPUT


def test_lesson_lines_of_run_lab_are_the_scripts(lab, oracle):
    assert lesson_lines(lab) == oracle[0]


def test_run_lab_trajectories_equal_the_lesson_script_at_every_step(lab, oracle):
    _, ref = oracle
    assert lab.x.shape == ref['x'].shape == (5001, 2)
    np.testing.assert_allclose(lab.x, ref['x'], rtol=0, atol=1e-12)
    np.testing.assert_allclose(lab.x_hat, ref['x_hat'], rtol=0, atol=1e-12)
    # the script draws y[k] and applies u[k] in iteration k; run_lab logs them at sample k
    np.testing.assert_allclose(lab.y[:5000], ref['y'], rtol=0, atol=1e-12)
    np.testing.assert_allclose(lab.u[:5000], ref['u'], rtol=0, atol=1e-12)
    np.testing.assert_allclose(lab.t, np.arange(5001) * 1e-3, rtol=1e-15)


def test_lab_finite_differences_are_the_encoder_difference_quotient(lab):
    assert lab.fd_velocity[0] == 0.0  # the first sample initializes [y, 0]
    np.testing.assert_allclose(lab.fd_velocity[1:], np.diff(lab.y) / lab.Ts, rtol=1e-9)


def test_lab_velocity_noise_of_finite_differences_is_sqrt2_sigma_over_ts(lab):
    settled = lab.t >= 1.0
    error = lab.fd_velocity[settled] - lab.x[settled, 1]
    theory = 2 * lab.sigma ** 2 / lab.Ts ** 2  # Problem 3
    n = error.size  # MA(1) errors: Var(mean e^2) = 3 theory^2 / n
    assert abs(np.mean(error ** 2) - theory) < 4 * theory * np.sqrt(3.0 / n)
    observer_error = lab.x_hat[settled, 1] - lab.x[settled, 1]
    assert np.sqrt(np.mean(observer_error ** 2)) < 0.01 * np.sqrt(theory)  # the lesson's point


@pytest.mark.parametrize(('kwargs', 'label'), [
    ({'seed': 1}, 'another seed'),
    ({'sigma': 0.02}, 'more noise'),
])
def test_run_lab_options_change_the_noise(lab, kwargs, label):
    other = run_lab(steps=200, **kwargs)
    assert not np.allclose(other.y, lab.y[:201]), label
    np.testing.assert_array_equal(other.x[0], [0.5, 0.0])


def test_joint_observer_lab_prints_the_theory_and_the_ratios_of_its_own_run(capsys, lab):
    """The lines after the lesson's five: the figures of this very run, not any numbers."""
    import re

    assert main(['lab']) == 0
    out = capsys.readouterr().out
    theory = np.sqrt(2.0) * lab.sigma / lab.Ts  # the lesson's Problem 3: 14.142 rad/s
    settled = lab.t >= 1.0  # the lab's default --settle
    fd_std = np.std(lab.fd_velocity[settled] - lab.x[settled, 1])
    line = re.search(r'finite differences\s+std\s+([0-9.]+) rad/s\s+\(theory sqrt\(2\) sigma '
                     r'/ Ts = ([0-9.]+) rad/s, ratio ([0-9.]+)\)', out)
    assert line, out
    assert float(line.group(2)) == pytest.approx(theory, abs=5e-4)
    assert float(line.group(1)) == pytest.approx(fd_std, abs=5e-4)
    assert float(line.group(3)) == pytest.approx(fd_std / theory, abs=5e-4)
