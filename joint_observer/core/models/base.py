"""A joint model: its state layout, A, B, C, process noise and discretization.

Every model is a :class:`~joint_observer.core.linear.system.LinearModel` ``x' = A x + B u + w``,
``y = C x + v`` of one joint with a single input (torque, N m) and an encoder reading
``y = q`` (``C = [1, 0, ...]``), its state laid out as :mod:`joint_observer.core.state`
says. A model file declares a :class:`JointModel` subclass: its ``name``, ``layout``, the
per-joint parameters it is built from (``params``), A, B and C from them, and the
continuous process noise Q (:meth:`JointModel.process_noise`); it is discretized by the
package's functions (:func:`~joint_observer.core.linear.system.discretize`, Van Loan's
:func:`~joint_observer.core.linear.system.discretize_process_noise`). The registry
(:mod:`joint_observer.core.config.registry`) lists the models by name.

The parameters every model shares are declared here: how it is discretized, its process
noise intensity and the encoder that reads it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar, Protocol, overload

import numpy as np
from numpy.typing import NDArray

from joint_observer.core.errors import ModelError
from joint_observer.core.linear.design import white_acceleration_noise
from joint_observer.core.linear.system import (
    DISCRETIZATIONS,
    DiscreteModel,
    Discretization,
    LinearModel,
    Matrix,
    discretize,
    discretize_process_noise,
)
from joint_observer.core.schema import Param
from joint_observer.core.state import StateLayout, derivatives

Array = NDArray[np.float64]

DISCRETIZATION = Param('discretization', 'string', 'zoh', 'how the continuous model is '
                       'discretized', choices=DISCRETIZATIONS)
PROCESS_NOISE = Param('process_noise', 'double_array', [1.0],
                      "intensity q of the white noise on the model's last state: the "
                      'acceleration for damped_joint and white_acceleration, the jerk for '
                      'white_jerk', '(rad/s^2)^2 s; white_jerk: (rad/s^3)^2 s', 0.0, 1e12)
ENCODER_NOISE = Param('encoder_noise', 'double_array', [0.01],
                      'encoder noise standard deviation sigma', 'rad', 0.0, 1e3)
COUNTS_PER_REVOLUTION = Param('counts_per_revolution', 'integer_array', [0],
                              'encoder resolution; 0 for an unquantized reading', 'counts',
                              0, 2 ** 40)


class ModelConfig(Protocol):
    """What a model class reads of a checked config to build one model per joint.

    The config layer's ``JointModelConfig`` is one; a model never imports the config.
    """

    @property
    def joints(self) -> tuple[str, ...]:
        """The joints, in order."""

    @property
    def damping(self) -> Array:
        """The damping d per joint (1/s)."""

    @property
    def gain(self) -> Array:
        """The gain b per joint (rad/s^2 per N m)."""


def encoder_step(counts_per_revolution: Array) -> Array:
    """The encoder's step D (rad) per joint: 2 pi / counts, 0 for an unquantized one."""
    step: Array = np.where(counts_per_revolution > 0,
                           2 * np.pi / np.maximum(counts_per_revolution, 1), 0.0)
    return step


@overload
def quantization_variance(step: float) -> float: ...
@overload
def quantization_variance(step: Array) -> Array: ...
def quantization_variance(step: float | Array) -> float | Array:
    """The variance D^2 / 12 (rad^2) of rounding a reading to the encoder's step D (rad)."""
    return step ** 2 / 12.0


def encoder_variance(encoder_noise: Array, counts_per_revolution: Array) -> Array:
    """R per joint (rad^2): the noise sigma^2 plus the quantization variance D^2 / 12.

    The one rule for the encoder's variance: the observer config's R
    (:attr:`JointNoise.R`), the loop's noise band and every filter's R take it from here.
    """
    delta = encoder_step(counts_per_revolution)
    variance: Array = encoder_noise ** 2 + quantization_variance(delta)
    return variance


class JointModel(LinearModel):
    """A model of one joint, built from its per-joint parameters.

    A subclass sets ``name``, ``layout`` and ``params``, builds A, B, C in ``__init__``
    (calling ``LinearModel.__init__``) and the tuple of per-joint models of a config in
    :meth:`from_config`; it overrides :meth:`process_noise` if its noise does not drive the
    last state only.
    """

    name: ClassVar[str]
    layout: ClassVar[StateLayout]
    #: the per-joint parameters the model is built from, in the schema's order
    params: ClassVar[tuple[Param, ...]] = ()

    def __post_init__(self) -> None:
        """Check A, B, C as a LinearModel does, and the size of A against the layout."""
        super().__post_init__()
        if self.n_states != self.layout.n:
            msg = (f'{self.name}: the layout {list(self.layout.names)} has {self.layout.n} '
                   f'states; found A of shape {self.A.shape}')
            raise ModelError(msg)

    def process_noise(self, q: float) -> Matrix:
        """Continuous Q for the noise intensity q: white noise driving the last state."""
        return white_acceleration_noise(q, self.layout.n)

    def discretize(self, dt: float, method: Discretization = 'zoh') -> DiscreteModel:
        """Ad, Bd at period dt (s) by ``'zoh'`` or ``'euler'``."""
        return discretize(self, dt, method)

    def discrete_process_noise(self, q: float, dt: float) -> Matrix:
        """Qd at period dt (s) for the noise intensity q (Van Loan)."""
        return discretize_process_noise(self.A, self.process_noise(q), dt)

    @classmethod
    def from_config(cls, config: ModelConfig) -> tuple[JointModel, ...]:
        """One model per joint of ``config``, in the order of its joints."""
        raise NotImplementedError


def layout_of(model: LinearModel) -> StateLayout:
    """The state layout of ``model``: its own, or q and its derivatives for a bare LinearModel."""
    if isinstance(model, JointModel):
        return model.layout
    return derivatives(model.n_states)


def shared_layout(models: Sequence[LinearModel]) -> StateLayout:
    """The one layout of every model in ``models``; refused if they differ."""
    layouts = [layout_of(m) for m in models]
    for i, layout in enumerate(layouts):
        if layout != layouts[0]:
            msg = (f'joint {i}: every joint needs the same states; found {list(layout.names)} '
                   f'and {list(layouts[0].names)} for joint 0')
            raise ModelError(msg)
    return layouts[0]


def continuous_process_noise(model: LinearModel, q: float) -> Matrix:
    """Continuous Q of ``model`` for the noise intensity q (white noise on the last state)."""
    if isinstance(model, JointModel):
        return model.process_noise(q)
    return white_acceleration_noise(q, model.n_states)


@dataclass(frozen=True)
class JointNoise:
    """The noise of N joints as the estimators take it: continuous Q per model, R per encoder.

    Computed once, where a config is parsed (:meth:`of`); the estimators read these plain
    arrays, never the parameters they come from.

    Attributes:
        Q: continuous process noise (N, n, n) of each joint's model at its intensity q
            (:func:`continuous_process_noise`).
        R: encoder variance (N,), rad^2: sigma^2 + D^2 / 12 (:func:`encoder_variance`).

    """

    Q: Array
    R: Array

    @classmethod
    def of(cls, models: Sequence[LinearModel], process_noise: Array, encoder_noise: Array,
           counts_per_revolution: Array) -> JointNoise:
        """The noise of ``models`` from their process_noise, encoder_noise and counts."""
        Q = np.stack([continuous_process_noise(m, q)
                      for m, q in zip(models, process_noise, strict=True)])
        return cls(Q, encoder_variance(encoder_noise, counts_per_revolution))
