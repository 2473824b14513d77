"""The Kalman filter: time-varying (Joseph form) or steady-state (DARE) between irregular dts."""

from __future__ import annotations

import contextlib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar, cast

import numpy as np
from numpy.typing import ArrayLike

from joint_observer.core.design import steady_state_kalman
from joint_observer.core.estimators.base import (
    Array,
    Estimate,
    Estimator,
    EstimatorError,
    _DtCache,
    _mv,
    check_noise,
    stack_models,
)
from joint_observer.core.estimators.gate import CLEAN, GateSettings, Verdict
from joint_observer.core.estimators.scan import lti_scan_joints
from joint_observer.core.model import DiscreteModel, Discretization, LinearModel
from joint_observer.core.models.base import ENCODER_NOISE, continuous_process_noise
from joint_observer.core.schema import Param, refuse
from joint_observer.core.state import POSITION
from joint_observer.core.units import NS_PER_S

if TYPE_CHECKING:
    from joint_observer.core.config import ObserverConfig

#: steps in a row at one dt before the steady-state Kalman filter checks whether its
#: propagated P is back at that dt's steady state (a jittered stream never solves a DARE)
SETTLE_STEPS = 8
#: how close (relative to its largest entry) P must be to the DARE's to take it again
SETTLE_RTOL = 1e-6

KALMAN_STEADY_STATE = Param('kalman_steady_state', 'bool', True, 'use the steady-state (DARE) '
                            'gain while samples come at one period (the covariance is '
                            'propagated across irregular ones until it settles again); false '
                            'always propagates the covariance (Joseph form)')
INITIAL_VELOCITY_STD = Param('initial_velocity_std', 'double', 1.0, 'velocity uncertainty at '
                             "initialization (kalman, and the luenberger outlier gate's)",
                             'rad/s', 1e-9, 1e9)


@dataclass(frozen=True)
class KalmanSettings:
    """The Kalman filter's parameters of a config."""

    steady_state: bool
    initial_velocity_std: float  # rad/s


def kalman_noise(config: ObserverConfig) -> tuple[Array, Array]:
    """Continuous Q (N, n, n) of the joints' models and R (N,) rad^2 of their encoders."""
    Q = np.stack([continuous_process_noise(m, q)
                  for m, q in zip(config.models, config.process_noise, strict=True)])
    return Q, config.measurement_variance


class Kalman(Estimator):
    """Kalman filter of ``x[k] = Ad x[k-1] + Bd u + w``, ``y[k] = C x[k] + v``.

    ``w ~ N(0, Qd(dt))`` from the continuous process noise Q (Van Loan), ``v ~ N(0, R)``::

        x- = Ad x + Bd u                  P- = Ad P Ad' + Qd
        S  = C P- C' + R                  G  = P- C' S^-1
        x  = x- + G (y - C x-)            P  = (I - G C) P- (I - G C)' + G R G'   (Joseph)

    ``steady_state=True`` is the fixed-gain filter, the optimum after the transient: while
    samples come at one dt it uses the DARE's steady-state gain and covariance at that dt
    (from the first step after a reset on). A step at another dt, or a predict-only one,
    leaves the steady state: P is then propagated exactly from the steady-state P, as the
    time-varying filter does, until a run of :data:`SETTLE_STEPS` steps at one dt brings it
    back within :data:`SETTLE_RTOL` of that dt's steady state. Switching between the
    fixed gains of different dts can be unstable, and the propagated covariance cannot: the
    Kalman filter is stable for any sequence of dts; with a real driver's jittered stamps,
    no DARE is solved per new dt either. ``steady_state=False`` always propagates P.

    The outlier gate (``gate``, :mod:`.gate`) judges each joint's innovation against its
    ``S = C P- C' + R`` (the steady state's at its dt while the filter is there). A rejected
    joint is predicted only (``G = 0`` for it: ``x = x-``, ``P = P-``, so its S widens while
    the run lasts); the other joints are fused with their own gains, exactly as without the
    reading, which leaves the steady state for an exact step or a few. A joint re-initialized
    after a run too long restarts at ``x = [y, 0]``, ``P = P0`` alone. Through a gate the
    first step after a reset propagates P0 instead of taking the steady state at once: an S
    that assumed a converged estimate would reject a joint that moves at the reset.
    """

    name: ClassVar[str] = 'kalman'
    has_covariance: ClassVar[bool] = True
    params: ClassVar[tuple[Param, ...]] = (KALMAN_STEADY_STATE, INITIAL_VELOCITY_STD)

    @classmethod
    def settings(cls, values: Mapping[str, Any], models: Sequence[LinearModel]  # noqa: ARG003 - the interface's
                 ) -> KalmanSettings:
        """kalman_steady_state and initial_velocity_std."""
        return KalmanSettings(steady_state=values[KALMAN_STEADY_STATE.name],
                              initial_velocity_std=values[INITIAL_VELOCITY_STD.name])

    @classmethod
    def settings_of(cls, config: ObserverConfig) -> KalmanSettings:
        """The Kalman filter's parameters of ``config``."""
        return cast('KalmanSettings', config.settings[cls.name])

    @classmethod
    def check(cls, config: ObserverConfig) -> None:
        """Refuse an encoder without noise: R = 0 makes the filter's S singular."""
        if np.any(config.measurement_variance <= 0):
            raise refuse(ENCODER_NOISE, config.values[ENCODER_NOISE.name],
                         'the Kalman filter needs sigma > 0 or a quantized encoder')

    @classmethod
    def from_config(cls, config: ObserverConfig) -> Kalman:
        """The filter of ``config``: Q from its models' process noise, R from its encoders."""
        settings = cls.settings_of(config)
        Q, R = kalman_noise(config)
        return cls(config.models, Q, R, steady_state=settings.steady_state,
                   initial_velocity_std=settings.initial_velocity_std,
                   discretization=config.discretization, gate=GateSettings.of(config))

    def __init__(self, models: Sequence[LinearModel], Q: ArrayLike, R: ArrayLike, *,
                 steady_state: bool = True, initial_velocity_std: float = 1.0,
                 discretization: Discretization = 'zoh', cache_size: int = 256,
                 gate: GateSettings | None = None) -> None:
        """Build with continuous Q ((n, n) or (N, n, n)) and R (rad^2, scalar or (N,)).

        ``gate``: the outlier gate (:mod:`.gate`) on ``S = C P- C' + R``; off if None.
        """
        A, _, _ = stack_models(models)
        N, n = A.shape[0], A.shape[1]
        # P0 after a reset: diag(R, initial_velocity_std^2, 0, ...)
        self.Q, self.R, self._P_reset = check_noise(N, n, Q, R, initial_velocity_std)
        self.steady_state = steady_state
        # the DARE's (gain, P) per dt, solved only at a dt the filter settles at
        self._designs = _DtCache(self._design_at, cache_size)
        self._identity = np.eye(n)[None]  # built once, not per update
        self.initial_velocity_std = float(initial_velocity_std)
        super().__init__(models, discretization=discretization, cache_size=cache_size, gate=gate)

    def reset(self, x0: ArrayLike | None = None, P0: ArrayLike | None = None) -> None:
        """Forget the state and covariance."""
        super().reset(x0, P0)
        self.P: Array | None = None
        self._settled: int | None = None  # the dt (ns) whose steady state P is at
        self._run = 0  # steps in a row at the dt of the last one
        self._last_dt: int | None = None

    def _discretize(self, dt: float) -> tuple[Array, ...]:
        """Return (Ad, Bd, Qd) for dt (s)."""
        Ad, Bd = super()._discretize(dt)
        return Ad, Bd, self._discrete_process_noise(self.Q, dt)

    def matrices_at(self, dt_ns: int) -> tuple[Array, Array, Array]:
        """(Ad (N, n, n), Bd (N, n, 1), Qd (N, n, n)) the filter steps with over dt_ns (ns).

        dt_ns is rounded as every step's is (:func:`~.base.dt_key`); cached.
        """
        Ad, Bd, Qd = self._cache.get(self._dt_key(int(dt_ns)))
        return Ad, Bd, Qd

    @property
    def reset_covariance(self) -> Array:
        """P (N, n, n) after a reset: diag(R, initial_velocity_std^2, 0, ...)."""
        return self._P_reset.copy()

    def _discretization_in_use(self, dt: float) -> tuple[Array, ...]:
        """(Ad, Bd, Qd) at dt (s), refusing a euler model unstable at dt for a stable joint."""
        Ad, Bd, Qd = self._discretize(dt)
        if self.discretization == 'euler':
            _check_euler_limit(self.A[self._unique], dt)
        return Ad, Bd, Qd

    def _design_at(self, dt: float) -> tuple[Array, Array, Array]:
        """The DARE's gain (N, n, 1), filtered P (N, n, n) and innovation variance S (N,) at dt.

        ``S = C P- C' + R`` with ``P- = Ad P Ad' + Qd`` (rad^2), for the outlier gate.
        """
        Ad, Bd, Qd = self._cache.get(round(dt * NS_PER_S))
        G, P = self._steady_state(Ad, Bd, Qd, dt)
        S = (Ad @ P @ Ad.swapaxes(1, 2) + Qd)[:, POSITION, POSITION] + self.R
        return G, P, S

    def prepare(self, dts_ns: Iterable[int]) -> None:
        """Cache the matrices, and for the steady-state filter the DARE, for these dt (ns)."""
        dts = [self._dt_key(int(dt_ns)) for dt_ns in dts_ns]
        super().prepare(dts)
        if self.steady_state:
            for dt_ns in dts:
                with contextlib.suppress(ValueError, ArithmeticError):
                    self._designs.get(dt_ns)

    def _joint_definition(self) -> list[Array]:
        return [*super()._joint_definition(), self.Q, self.R[:, None]]

    def _steady_state(self, Ad: Array, Bd: Array, Qd: Array, dt: float) -> tuple[Array, Array]:
        """The DARE's gain (N, n, 1) and filtered P (N, n, n), solved once per joint group."""
        designs = [steady_state_kalman(DiscreteModel(Ad[i], Bd[i], self.C[i], dt), Qd[i],
                                       [[self.R[i]]]) for i in self._unique]
        return (np.stack([d.gain for d in designs])[self._inverse],
                np.stack([d.P for d in designs])[self._inverse])

    def steady_state_design(self, dt: float) -> tuple[Array, Array]:
        """Steady-state gain G (N, n, 1) and filtered covariance P (N, n, n) at dt (s)."""
        Ad, Bd, Qd = self._discretize(dt)
        return self._steady_state(Ad, Bd, Qd, dt)

    @property
    def time_invariant(self) -> bool:
        """Only the steady-state filter: the time-varying one propagates P each step."""
        return self.steady_state

    @property
    def _batch_fast_path(self) -> bool:
        """Both filters, but not through a gate (its verdicts are per sample).

        The time-varying filter becomes a fixed recursion (see _batch_converging).
        """
        return not self.gate.on

    def _batch_fixed(self, dt_ns: int, Y: Array, U: Array) -> tuple[Array, Array | None]:
        if self.x is None or self.P is None:  # batch() initializes both first
            msg = 'Kalman batch before its first sample'
            raise RuntimeError(msg)
        if self.steady_state and self._settled is None and self._last_dt is None:
            self._settled = dt_ns  # the first step after a reset: steady state at once
        if self.steady_state and self._settled == dt_ns:
            return self._scan_steady_state(dt_ns, Y, U)
        return self._batch_converging(dt_ns, Y, U)

    def _scan_steady_state(self, dt_ns: int, Y: Array, U: Array) -> tuple[Array, Array]:
        Ad, Bd = self._cache.get(dt_ns)[:2]
        G, P = self._designs.get(dt_ns)[:2]
        X, innovation = self._scan_fixed_gain(Ad, Bd, G, Y, U)
        self.P = P.copy()
        self._last_dt, self._run = dt_ns, self._run + len(Y)
        return X, innovation

    def _scan_fixed_gain(self, Ad: Array, Bd: Array, G: Array, Y: Array, U: Array
                         ) -> tuple[Array, Array]:
        """States and innovations of the filter with the fixed gain G (N, n, 1), from self.x."""
        assert self.x is not None  # noqa: S101 - the callers check
        I_GC = np.eye(self.n_states)[None] - G @ self.C
        # x[k] = (I - G C) Ad x[k-1] + (I - G C) Bd u[k] + G y[k], all joints at once
        X = lti_scan_joints(I_GC @ Ad, np.concatenate([I_GC @ Bd, G], axis=2), [U, Y], self.x)
        # innovation y[k] - C x-[k], with C x-[k] = Ad[0, :] x[k-1] + Bd[0] u[k]
        predicted = np.empty_like(Y)
        predicted[0] = np.einsum('jc,jc->j', Ad[:, POSITION], self.x)
        predicted[1:] = Ad[:, POSITION, 0] * X[:-1, :, 0]
        for c in range(1, self.n_states):
            predicted[1:] += Ad[:, POSITION, c] * X[:-1, :, c]
        predicted += Bd[:, POSITION, 0] * U
        self.x = X[-1].copy()
        return X, Y - predicted

    def _batch_converging(self, dt_ns: int, Y: Array, U: Array) -> tuple[Array, Array]:
        """P propagated at a fixed dt: stepped until it settles, then the rest scanned.

        At a fixed dt the floating-point Riccati recursion reaches a fixed point exactly
        (P[k] == P[k-1] to the bit), after which every step uses the very same gain: the
        rest is the fixed-gain filter, scanned. The steady-state filter settles earlier, at
        its DARE solution (see the class). If P does not settle within the samples, they
        are all stepped.
        """
        T = Y.shape[0]
        X = np.empty((T, self.n_joints, self.n_states))
        innovation = np.empty(Y.shape)
        k, settled = 0, False
        while k < T and not settled:
            before = self.P
            est = self._step(0, dt_ns, Y[k], U[k])  # the stamp only labels the Estimate
            X[k], innovation[k] = est.state, est.innovation
            k += 1
            settled = (self._settled == dt_ns if self.steady_state else
                       self.P is not None and before is not None
                       and np.array_equal(self.P, before))
        if k < T and self.steady_state:
            X[k:], innovation[k:] = self._scan_steady_state(dt_ns, Y[k:], U[k:])
        elif k < T and self.P is not None:
            Ad, Bd, Qd = self._cache.get(dt_ns)[:3]
            P_pred = Ad @ self.P @ Ad.swapaxes(1, 2) + Qd  # the gain as _step computes it
            PCt = P_pred[:, :, POSITION]
            G = (PCt / (PCt[:, POSITION] + self.R)[:, None])[:, :, None]
            X[k:], innovation[k:] = self._scan_fixed_gain(Ad, Bd, G, Y[k:], U[k:])
        return X, innovation

    def _initialize(self, stamp: int, y: Array, u: Array) -> Estimate:
        est = super()._initialize(stamp, y, u)
        self.P = (self._P0 if self._P0 is not None else self._P_reset).copy()
        return Estimate(stamp, est.state, u, self.P.copy(), np.zeros(self.n_joints))

    def _step(self, stamp: int, dt_ns: int, y: Array | None, u: Array) -> Estimate:
        if self.x is None or self.P is None:  # update() initializes both first
            msg = 'Kalman filter stepped before its first sample'
            raise RuntimeError(msg)
        Ad, Bd, Qd = self._cache.get(dt_ns)
        self._run = self._run + 1 if dt_ns == self._last_dt else 1
        # through a gate, the first step after a reset propagates P0: S must be honest
        first = self._last_dt is None and not self.gate.on
        self._last_dt = dt_ns
        x_pred = _mv(Ad, self.x) + Bd[:, :, 0] * u[:, None]  # x- = Ad x + Bd u
        verdict = None
        if self.steady_state and y is not None and (first or self._settled == dt_ns):
            G3, P, S_ss = self._designs.get(dt_ns)
            innovation = y - x_pred[:, POSITION]  # y - C x- with C = [1, 0, ...]
            if self.gate.on:
                verdict = self.gate.judge(innovation, S_ss)
            if verdict is None or verdict.clean:
                self._settled = dt_ns
                self.x, self.P = x_pred + G3[:, :, 0] * innovation[:, None], P
                return Estimate(stamp, self.x.copy(), u, P.copy(), innovation)
        self._settled = None
        P_pred = Ad @ self.P @ Ad.swapaxes(1, 2) + Qd  # P- = Ad P Ad' + Qd
        if y is None:
            self.x, self.P = x_pred, P_pred
            return Estimate(stamp, x_pred.copy(), u, P_pred.copy(), None)
        return self._exact_update(stamp, dt_ns, x_pred, P_pred, y, u, verdict)

    def _exact_update(self, stamp: int, dt_ns: int, x_pred: Array, P_pred: Array, y: Array,
                      u: Array, verdict: Verdict | None) -> Estimate:
        """The measurement update with the gain of P-, through the gate if it is on.

        ``verdict`` is the gate's on this sample if the steady state has judged it already.
        """
        innovation = y - x_pred[:, POSITION]  # y - C x- with C = [1, 0, ...]
        PCt = P_pred[:, :, POSITION]  # P- C'
        S = PCt[:, POSITION] + self.R  # S = C P- C' + R
        G = PCt / S[:, None]  # G = P- C' S^-1
        if verdict is None:
            verdict = self.gate.judge(innovation, S) if self.gate.on else CLEAN  # d^2 = nu^2 / S
        if verdict.rejected is not None:
            G[verdict.rejected] = 0.0  # predict only: x = x-, and Joseph with G = 0 gives P-
        I_GC = self._identity - G[:, :, None] * self.C  # I - G C
        GRGt = (G[:, :, None] * G[:, None, :]) * self.R[:, None, None]
        P = I_GC @ P_pred @ I_GC.swapaxes(1, 2) + GRGt  # Joseph form
        x = x_pred + G * innovation[:, None]  # x = x- + G (y - C x-)
        if verdict.reinitialized is not None:
            again = verdict.reinitialized  # x = [y, 0, ...], P = P0, as at a reset
            x[again] = self._state_from_reading(y)[again]
            P[again] = self._P_reset[again]
        self.x, self.P = x, P
        if self.steady_state and self._run >= SETTLE_STEPS:
            self._settle(dt_ns)
        return Estimate(stamp, x.copy(), u, self.P.copy(), innovation, verdict.rejected,
                        verdict.reinitialized)

    def _settle(self, dt_ns: int) -> None:
        """Return to the steady state at dt_ns if P is within SETTLE_RTOL of it."""
        assert self.P is not None  # noqa: S101 - the caller has just set it
        try:
            P_ss = self._designs.get(dt_ns)[1]
        except (ValueError, ArithmeticError):  # no stabilizing DARE at this dt: stay exact
            return
        scale = np.abs(P_ss).max(axis=(1, 2))
        if np.all(np.abs(self.P - P_ss).max(axis=(1, 2)) <= SETTLE_RTOL * scale):
            self.P, self._settled = P_ss, dt_ns


def _check_euler_limit(A: Array, dt: float) -> None:
    """Refuse a dt at which euler maps a stable continuous eigenvalue outside the unit circle.

    The joint's ``-damping`` becomes ``1 - damping dt``: beyond ``dt = 2 / damping`` the
    euler model of a stable joint diverges (and the filter built on it).
    """
    for i, Ai in enumerate(A):
        lam = np.linalg.eigvals(Ai)
        stable = lam.real <= 0.0
        radius = np.abs(1.0 + lam[stable] * dt)
        if np.any(radius > 1.0 + 1e-12):
            msg = (f'the euler model of joint group {i} is unstable at dt = {dt:g} s: its stable '
                   f'eigenvalue(s) {np.round(lam[stable], 6).tolist()} map to |1 + lambda dt| = '
                   f'{float(radius.max()):.6g} > 1 (dt must be < 2 / |lambda| = '
                   f'{2.0 / float(np.abs(lam[stable]).max()):.6g} s); zoh has no such limit')
            raise EstimatorError(msg)
