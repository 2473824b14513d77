"""Compile the core's numba kernels ahead of use, into numba's on-disk cache.

A kernel compiles on its first call in a process that finds no cache for it: about ten
seconds for the Kalman filter's, once per install (or after its source changed). The
observer node's start-up must not pay that, so ``joint-observer compile`` (and
``scripts/_venv.sh`` after an install) calls :func:`warm`, which runs every kernel on a
tiny input: later processes load the compiled code from the cache in a fraction of a
second. numba keeps the cache in ``__pycache__`` beside the module when that is writable,
else in the user's cache directory (``NUMBA_CACHE_DIR`` overrides both); without numba
there is nothing to compile and the kernels run as Python.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from types import SimpleNamespace

import numpy as np

from joint_observer.core.compiled import COMPILED
from joint_observer.core.config import parse_observer
from joint_observer.core.estimators.kalman import Kalman
from joint_observer.core.estimators.kalman_bank import KalmanBank
from joint_observer.core.identification.noise import identify_joint
from joint_observer.core.models.white_acceleration import WhiteAcceleration
from joint_observer.core.models.white_jerk import WhiteJerk
from joint_observer.core.plant.control import StateFeedback
from joint_observer.core.smoothing.rts import smooth
from joint_observer.core.stream.arrays import message_arrays
from joint_observer.core.stream.pipeline import ObserverPipeline


def _kalman() -> None:
    """The Kalman kernel: one signature serves every call (node, replay, batch)."""
    Kalman([WhiteAcceleration()], np.diag([0.0, 1.0]), 1e-6).prepare([1_000_000])


def _bank() -> None:
    """The bank's step (kalman_bank, the no-config default of a white-jerk stream)."""
    model = WhiteJerk()
    KalmanBank([model], model.process_noise(1.0), 1e-6).prepare([1_000_000])


def _identification() -> None:
    """The maximum-likelihood scan of joint-observer tune."""
    rng = np.random.default_rng(0)
    stamps = np.arange(1, 401, dtype=np.int64) * 1_000_000
    identify_joint(stamps, np.cumsum(rng.normal(0.0, 1e-3, 400)))


def _pipeline() -> None:
    """The reader's check of a replay's messages (ObserverPipeline.process_arrays)."""
    def message(k: int) -> SimpleNamespace:
        stamp = SimpleNamespace(sec=1, nanosec=k * 1_000_000)
        return SimpleNamespace(header=SimpleNamespace(stamp=stamp), name=['a'],
                               position=[0.0], velocity=[], effort=[])

    messages = [message(k) for k in range(1, 21)]
    pipeline = ObserverPipeline(parse_observer({'joints': ['a'], 'rate': 1000.0}))
    pipeline.process_arrays(message_arrays(messages, [2 * 10**9] * 20))


def _smoother() -> None:
    """The forward and backward passes of joint-observer smooth, 2 and 3 states."""
    stamps = np.arange(1, 41, dtype=np.int64) * 1_000_000
    for model in (WhiteAcceleration(), WhiteJerk()):
        kalman = Kalman([model], model.process_noise(1.0), 1e-6, steady_state=False)
        smooth(kalman, stamps, np.zeros((40, 1)), timeout_ns=10**8)


def _control_law() -> None:
    """The controller's law (feedback_torque): an estimate of its own, or a slice of one."""
    law = StateFeedback([[1.0, 1.0]], effort_min=-1.0, effort_max=1.0, timeout=1.0)
    law.compute(0, 0, np.zeros((1, 2)), np.zeros((1, 2)), np.zeros(1))
    law.compute(0, 0, np.zeros((1, 3))[:, :2], np.zeros((1, 2)))
    law.compute(0, 0, np.zeros((1, 2)))


#: what :func:`warm` compiles, by name
KERNELS: dict[str, Callable[[], None]] = {
    'kalman': _kalman, 'kalman_bank': _bank, 'pipeline': _pipeline,
    'identification': _identification, 'smoother': _smoother, 'control law': _control_law}


def warm() -> dict[str, float]:
    """Run every kernel once; seconds each took (compiling, or loading from the cache)."""
    took = {}
    for name, run in KERNELS.items():
        start = time.perf_counter()
        run()
        took[name] = time.perf_counter() - start
    return took


__all__ = ['COMPILED', 'KERNELS', 'warm']
