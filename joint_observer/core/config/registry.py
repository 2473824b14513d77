"""Every model and estimator by name: the one list a new one is added to.

A model is a :class:`~joint_observer.core.models.base.JointModel` subclass, an estimator an
:class:`~joint_observer.core.estimators.base.Estimator` subclass, each in a file of its own
under ``core/models/`` or ``core/estimators/``; importing it here and adding it to
:data:`MODELS` or :data:`ESTIMATORS` is all that registers it. The observer's
``estimator`` parameter takes the names of :data:`ESTIMATORS`, and its schema lists their
parameters.
"""

from __future__ import annotations

from typing import TypeVar

from joint_observer.core.errors import ConfigError
from joint_observer.core.estimators.base import Estimator
from joint_observer.core.estimators.finite_difference import FiniteDifference
from joint_observer.core.estimators.kalman import Kalman
from joint_observer.core.estimators.kalman_bank import KalmanBank
from joint_observer.core.estimators.luenberger import Luenberger
from joint_observer.core.models.base import JointModel
from joint_observer.core.models.damped_joint import DampedJoint
from joint_observer.core.models.white_acceleration import WhiteAcceleration
from joint_observer.core.models.white_jerk import WhiteJerk
from joint_observer.core.schema import Param

T = TypeVar('T')

#: the models, by name
MODELS: dict[str, type[JointModel]] = {
    cls.name: cls for cls in (DampedJoint, WhiteAcceleration, WhiteJerk)}
#: the model sim_joint simulates and the controller designs its law for: the lesson's joint
PLANT_MODEL: type[JointModel] = DampedJoint
#: the observer's default model: any robot's joint, of unknown dynamics and no input (the
#: lesson's configs name theirs)
OBSERVER_MODEL: type[JointModel] = WhiteAcceleration

#: the estimators, by name, in the lesson's order (the naive baseline first): the order of
#: their parameters in the observer's schema
ESTIMATORS: dict[str, type[Estimator]] = {
    cls.name: cls for cls in (FiniteDifference, Luenberger, Kalman, KalmanBank)}
#: the observer's ``estimator`` choices: the most capable first, as its default
ESTIMATOR_CHOICES: tuple[str, ...] = tuple(reversed(ESTIMATORS))
DEFAULT_ESTIMATOR: str = Kalman.name


def model_params() -> tuple[Param, ...]:
    """The parameters the models declare, each once, model by model."""
    params: dict[str, Param] = {}
    for cls in MODELS.values():
        for p in cls.params:
            params.setdefault(p.name, p)
    return tuple(params.values())


def estimator_params() -> tuple[Param, ...]:
    """The parameters the estimators declare, estimator by estimator."""
    return tuple(p for cls in ESTIMATORS.values() for p in cls.params)


def _lookup(table: dict[str, T], name: str, what: str) -> T:
    """``table[name]``, or a ConfigError naming what is known."""
    found = table.get(name)
    if found is None:
        msg = f'unknown {what} {name!r}; expected one of {", ".join(table)}'
        raise ConfigError(msg)
    return found


def estimator_class(name: str) -> type[Estimator]:
    """The estimator registered as ``name``."""
    return _lookup(ESTIMATORS, name, 'estimator')


def model_class(name: str) -> type[JointModel]:
    """The model registered as ``name``."""
    return _lookup(MODELS, name, 'model')
