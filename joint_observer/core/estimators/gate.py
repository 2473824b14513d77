"""The outlier gate: a reading too far from its prediction is not fused.

Per joint, the innovation ``nu = y - C x-`` (rad) of a reading is judged by its Mahalanobis
distance against the innovation variance ``S`` (rad^2) the estimator predicts for it::

    d^2 = nu^2 / S          rejected if d > outlier_threshold

The joints are independent filters, so each joint is judged alone (1 degree of freedom:
a normal stream exceeds d with probability ``erfc(d / sqrt(2))``, 2.7e-3 at 3, 5.7e-7
at 5). A rejected reading is not used: its joint is predicted only, the other joints are
fused as usual. A run of more than ``outlier_run_limit`` rejections in a row on a joint is
not a glitch but a real jump (re-homing, a slipped encoder): the next reading beyond the
gate re-initializes that joint from the reading instead (``x = [y, 0, ...]``), so a jump is
rejected for at most ``outlier_run_limit`` samples.

The gate is off with ``outlier_threshold = 0``. The estimators with an innovation variance
use it (:class:`~joint_observer.core.estimators.kalman.Kalman`: ``S = C P- C' + R``;
:class:`~joint_observer.core.estimators.luenberger.Luenberger`: from its propagated error
covariance); finite differences take every reading.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from joint_observer.core.compiled import njit
from joint_observer.core.errors import ModelError
from joint_observer.core.schema import Param, refuse

Array = NDArray[np.float64]
Mask = NDArray[np.bool_]
Ints = NDArray[np.int64]

OUTLIER_THRESHOLD = Param('outlier_threshold', 'double', 0.0, 'a reading whose innovation is '
                          'more than this many predicted standard deviations from the '
                          'prediction (Mahalanobis distance, per joint) is not fused: its '
                          'joint is predicted only (dropped outlier); 0 turns the gate off. '
                          'kalman and luenberger', 'sigma', 0.0, 1e6)
OUTLIER_RUN_LIMIT = Param('outlier_run_limit', 'integer', 10, 'with the gate on: after this '
                          'many rejected readings in a row on a joint, the next one beyond '
                          'the gate re-initializes that joint from the reading (resets '
                          'outlier_run): a real jump is rejected for at most this long',
                          'samples', 1, 1_000_000)
#: the gate's parameters, in the order of the observer's schema
PARAMS = (OUTLIER_THRESHOLD, OUTLIER_RUN_LIMIT)
#: below this distance a gate rejects most of a normal stream (32 % at 1)
LOWEST_THRESHOLD = 1.0


@dataclass(frozen=True)
class GateSettings:
    """The gate of a config: ``threshold`` (Mahalanobis distance, 0 = off), ``run_limit``."""

    threshold: float = 0.0
    run_limit: int = 10

    @classmethod
    def of(cls, values: Mapping[str, Any]) -> GateSettings:
        """outlier_threshold and outlier_run_limit of a config's checked ``values``."""
        return cls(values[OUTLIER_THRESHOLD.name], values[OUTLIER_RUN_LIMIT.name])


def check_gate(threshold: float) -> None:
    """Refuse (ConfigError) a threshold in (0, 1): it would reject most of a normal stream."""
    if 0.0 < threshold < LOWEST_THRESHOLD:
        raise refuse(OUTLIER_THRESHOLD, threshold, 'a gate below 1 standard deviation rejects '
                     'most readings of a normal stream; 0 turns it off')


@dataclass(frozen=True)
class Verdict:
    """What the gate decided for one sample: masks (N,) or None where no joint is concerned."""

    rejected: Mask | None = None  # predicted only
    reinitialized: Mask | None = None  # re-initialized from the reading (a run too long)

    @property
    def clean(self) -> bool:
        """No joint rejected or re-initialized: the sample is fused as without a gate."""
        return self.rejected is None and self.reinitialized is None


CLEAN = Verdict()
#: the flags of :func:`judge_joints`: some joint rejected, some joint re-initialized
REJECTED = 1
REINITIALIZED = 2


@njit(inline='always')
def judge_joints(nu: Array, S: Array, limit2: float, run_limit: int, runs: Ints, runs_new: Ints,
                 rejected: NDArray[np.bool_], reinitialized: NDArray[np.bool_]) -> int:
    """The gate's verdict on innovations nu with variances S: its flags, runs_new and the masks.

    d^2 = nu^2 / S > threshold^2 is beyond the gate; a joint beyond it after run_limit
    rejections in a row is re-initialized, else rejected (see :mod:`.gate`).
    """
    flags = 0
    for i in range(nu.shape[0]):
        beyond = nu[i] * nu[i] > limit2 * S[i]
        reinitialized[i] = beyond and runs[i] >= run_limit
        rejected[i] = beyond and not reinitialized[i]
        runs_new[i] = runs[i] + 1 if rejected[i] else 0
        if rejected[i]:
            flags |= REJECTED
        if reinitialized[i]:
            flags |= REINITIALIZED
    return flags


class OutlierGate:
    """The per-joint gate and its runs of rejections (see the module)."""

    def __init__(self, n_joints: int, settings: GateSettings | None = None) -> None:
        """A gate for ``n_joints``; off without ``settings``."""
        settings = settings or GateSettings()
        if not np.isfinite(settings.threshold) or settings.threshold < 0:
            msg = f'outlier threshold must be finite and >= 0; found {settings.threshold!r}'
            raise ModelError(msg)
        if settings.run_limit < 1:
            msg = f'outlier run limit must be >= 1 (samples); found {settings.run_limit!r}'
            raise ModelError(msg)
        self.settings = settings
        self.on = settings.threshold > 0
        self._limit2 = settings.threshold * settings.threshold
        self.runs = np.zeros(n_joints, dtype=np.int64)  # rejections in a row, per joint
        self._runs_new = np.zeros(n_joints, dtype=np.int64)  # judge_joints' work arrays
        self._rejected = np.zeros(n_joints, dtype=np.bool_)
        self._reinitialized = np.zeros(n_joints, dtype=np.bool_)

    def reset(self) -> None:
        """Forget the runs."""
        self.runs[:] = 0

    def judge(self, innovation: Array, S: Array) -> Verdict:
        """The verdict on innovations (N,) rad with predicted variances S (N,) rad^2.

        By :func:`judge_joints`, the very rule the Kalman filter's kernel applies.
        """
        flags = judge_joints(np.ascontiguousarray(innovation, dtype=np.float64),
                             np.ascontiguousarray(S, dtype=np.float64), self._limit2,
                             self.settings.run_limit, self.runs, self._runs_new,
                             self._rejected, self._reinitialized)
        self.runs[:] = self._runs_new
        if not flags:
            return CLEAN
        return Verdict(self._rejected.copy() if flags & REJECTED else None,
                       self._reinitialized.copy() if flags & REINITIALIZED else None)
