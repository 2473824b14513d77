"""The compiled discretization (core/linear/compiled_zoh.py) and the kernel's own table slots.

A new dt is discretized inside the Kalman kernel (no Python on the message path): these
tests hold that it gives exact's floats to the bit, compiled or interpreted, and that a
filter whose kernel builds its slots steps a jittered stream to the very floats of one
whose slots Python builds.
"""

from __future__ import annotations

import numpy as np
import pytest

from joint_observer.core import exact
from joint_observer.core.estimators import Kalman
from joint_observer.core.linear.compiled_zoh import process_noise_into, zoh_into
from joint_observer.core.linear.design import white_acceleration_noise
from joint_observer.core.linear.system import discretize_process_noise
from joint_observer.core.models.damped_joint import joint_model

NS = 1_000_000_000


def _random_model(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A chain of integrators of 2 or 3 states with a damped last state: A, B (n,), Q."""
    n = int(rng.integers(2, 4))
    A = np.zeros((n, n))
    for r in range(n - 1):
        A[r, r + 1] = 1.0
    A[n - 1] = -rng.uniform(0.0, 10.0, n) * 10.0 ** rng.uniform(-1.0, 3.0, n)
    B = np.zeros(n)
    B[n - 1] = rng.uniform(0.1, 100.0)
    Q = np.zeros((n, n))
    Q[n - 1, n - 1] = 10.0 ** rng.uniform(-6.0, 6.0)
    return A, B, Q


def test_compiled_zoh_and_van_loan_are_exacts_bits() -> None:
    """Ad, Bd and Qd of 600 random joints at dts below and above the quantum, to the bit."""
    rng = np.random.default_rng(22)
    for _ in range(600):
        A, B, Q = _random_model(rng)
        n = len(B)
        short = int(rng.integers(1, 64_000))  # an exact dt (below DT_QUANTUM_FROM_NS)
        long = int(rng.integers(64, 2_000_000)) * 1000  # up to 2 s: Van Loan halves
        for dt_ns in (short, long):
            dt = dt_ns / NS
            Ad0, Bd0 = exact.zoh(exact.mat(A), exact.mat(B[:, None]), float(dt))
            Qd0 = discretize_process_noise(A, Q, dt)
            Ad, Bd, Qd = np.empty((n, n)), np.empty(n), np.empty((n, n))
            assert zoh_into(A, B, dt, Ad, Bd)
            assert process_noise_into(A, Q, dt, Qd)
            assert np.array_equal(Ad, exact.array(Ad0)), (A, dt_ns)
            assert np.array_equal(Bd, exact.array(Bd0)[:, 0]), (A, dt_ns)
            assert np.array_equal(Qd, Qd0), (A, Q, dt_ns)


def test_a_non_finite_model_is_left_to_python() -> None:
    """A non-finite block gives False (the Python build raises for it), nothing written."""
    A = np.array([[0.0, 1.0], [0.0, np.inf]])
    out = np.full((2, 2), 7.0)
    assert not zoh_into(A, np.array([0.0, 1.0]), 1e-3, out, np.zeros(2))
    assert not process_noise_into(A, np.eye(2), 1e-3, out)
    assert np.all(out == 7.0)


def _filter(*, kernel_builds: bool, steady_state: bool) -> Kalman:
    models = [joint_model(0.5, 1.0), joint_model(0.5, 1.0), joint_model(40.0, 3.0)]
    est = Kalman(models, np.stack([white_acceleration_noise(q) for q in (1.0, 1.0, 50.0)]),
                 [1e-6, 1e-6, 4e-6], steady_state=steady_state)
    if not kernel_builds:
        est.tables.group[:] = -1  # every slot built by Python (DtTables.slot)
    return est


@pytest.mark.parametrize('steady_state', [True, False])
def test_the_kernels_slots_step_as_pythons(steady_state: bool) -> None:
    """A driver's clock stamps (many new dts): the same states, the slots built in the kernel."""
    rng = np.random.default_rng(5)
    T = 3000
    dts = np.where(rng.random(T) < 0.4, rng.integers(3_000, 64_000, T),  # back to back
                   rng.integers(900_000, 1_300_000, T))
    dts[1000:1100] = 1_000_000  # a run at one dt: the steady state is taken there
    stamps = 1_000 * NS + np.cumsum(dts)
    Y = np.cumsum(rng.normal(0.0, 1e-3, (T, 3)), axis=0)
    U = rng.normal(0.0, 0.1, (T, 3))
    runs = {}
    for kernel_builds in (True, False):
        est = _filter(kernel_builds=kernel_builds, steady_state=steady_state)
        built: list[int] = []
        python_build = est.tables._build

        def counted(dt_ns: int, build=python_build, built=built) -> tuple[np.ndarray, ...]:
            built.append(dt_ns)
            return build(dt_ns)

        est.tables._build = counted
        runs[kernel_builds] = (est.batch(stamps, Y, U), len(built), est.tables.version)
    (fast, fast_built, fast_version), (slow, slow_built, slow_version) = runs[True], runs[False]
    assert np.array_equal(fast.state, slow.state)
    assert np.array_equal(fast.innovation, slow.innovation, equal_nan=True)
    assert fast_version == slow_version > 6  # grown, and started again past the limit
    assert slow_built > 1000  # a new dt nearly every message
    assert fast_built == 0  # not one built by Python (the restarts included)
