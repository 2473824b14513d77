"""Joint state estimators: finite difference, Luenberger observer, Kalman filter, bank of them.

One interface for all (:class:`Estimator`, in :mod:`.base`), one file per estimator; the
registry (:mod:`joint_observer.core.config.registry`) lists them by name.

Rule: layer 3 of core; imports the ground, ``linear`` and ``models`` only, and reads no
config class.
"""

from joint_observer.core.estimators.base import (
    DT_QUANTUM_FROM_NS,
    DT_QUANTUM_NS,
    BatchEstimate,
    Estimate,
    Estimator,
    EstimatorError,
    dt_key,
    stack_models,
)
from joint_observer.core.estimators.finite_difference import FiniteDifference
from joint_observer.core.estimators.kalman import SETTLE_RTOL, SETTLE_STEPS, Kalman
from joint_observer.core.estimators.kalman_bank import KalmanBank
from joint_observer.core.estimators.luenberger import GROWTH_LIMIT, Luenberger
from joint_observer.core.estimators.scan import lti_scan, lti_scan_joints
from joint_observer.core.units import NS_PER_S

__all__ = [
    'DT_QUANTUM_FROM_NS',
    'DT_QUANTUM_NS',
    'GROWTH_LIMIT',
    'NS_PER_S',
    'SETTLE_RTOL',
    'SETTLE_STEPS',
    'BatchEstimate',
    'Estimate',
    'Estimator',
    'EstimatorError',
    'FiniteDifference',
    'Kalman',
    'KalmanBank',
    'Luenberger',
    'dt_key',
    'lti_scan',
    'lti_scan_joints',
    'stack_models',
]
