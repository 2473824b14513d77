"""The factories: the estimator, the simulator, the control law and the reference of a config.

Each hands a checked config's values to the class it builds: the algorithms below this
folder take plain values (an estimator or a model class reads a config through the small
protocol it declares, :class:`~joint_observer.core.estimators.base.EstimatorConfig`,
:class:`~joint_observer.core.models.base.ModelConfig`), never a config class.
"""

from __future__ import annotations

from joint_observer.core.config import registry
from joint_observer.core.config.parsing import ControllerConfig, ObserverConfig, SimJointConfig
from joint_observer.core.estimators.base import Estimator
from joint_observer.core.plant.control import Reference, StateFeedback
from joint_observer.core.plant.simulation import JointSimulator


def make_estimator(config: ObserverConfig) -> Estimator:
    """The estimator the observer config asks for, built by its class from the config."""
    return registry.estimator_class(config.estimator).from_config(config)


def make_simulator(config: SimJointConfig) -> JointSimulator:
    """The simulated joints of a sim_joint config."""
    return JointSimulator(config.models, dt=config.dt, encoder_noise=config.encoder_noise,
                          process_noise=config.process_noise,
                          counts_per_revolution=config.counts_per_revolution, x0=config.x0,
                          seed=config.seed, discretization=config.discretization)


def make_feedback(config: ControllerConfig) -> StateFeedback:
    """The control law of a controller config."""
    return StateFeedback(config.K, effort_min=config.effort_min, effort_max=config.effort_max,
                         timeout=config.estimate_timeout)


def make_reference(config: ControllerConfig) -> Reference:
    """The reference trajectory of a controller config."""
    return Reference(kind=config.reference, offset=config.reference_offset,
                     amplitude=config.reference_amplitude,
                     frequency=config.reference_frequency, step_time=config.reference_step_time)
