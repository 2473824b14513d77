"""The Luenberger observer of the lesson, in predictor form, with its error-growth guard."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from joint_observer.core import exact
from joint_observer.core.errors import ModelError
from joint_observer.core.estimators.base import (
    Array,
    Estimate,
    Estimator,
    EstimatorConfig,
    EstimatorError,
    _DtCache,
    _mv,
    check_noise,
    stack_models,
)
from joint_observer.core.estimators.gate import OUTLIER_THRESHOLD, GateSettings
from joint_observer.core.estimators.kalman import Kalman
from joint_observer.core.estimators.scan import lti_scan_joints
from joint_observer.core.linear.design import place_each
from joint_observer.core.linear.system import (
    Discretization,
    LinearModel,
    require_observable,
    spectral_radius,
)
from joint_observer.core.models.base import shared_layout
from joint_observer.core.schema import Param, per_joint_gain, refuse
from joint_observer.core.state import POSITION
from joint_observer.core.units import NS_PER_S

#: how far a Luenberger observer may amplify its error under switching dts (see the class)
GROWTH_LIMIT = 100.0
#: the outlier gate's error covariance counts as settled at a dt once a step moves it by no
#: more than this, relative to its largest entry
SIGMA_RTOL = 1e-12

OBSERVER_GAIN = Param('observer_gain', 'double_array', [5.0, 6.0], 'Luenberger gain L = '
                      '[l1, l2, ...] of the continuous observer, one value per state (the '
                      "lesson's [5, 6] for [q, qdot]), for every joint or per joint",
                      '1/s, 1/s^2, ...', -1e9, 1e9)
OBSERVER_POLES = Param('observer_poles', 'double_array', [], 'if set: continuous observer '
                       'poles (real, 1/s, negative) placed instead of observer_gain', '1/s',
                       -1e9, 1e9)


@dataclass(frozen=True)
class LuenbergerSettings:
    """The observer gain of a config: L (N, n), from observer_gain or placed at observer_poles.

    ``L`` is None when the config gives no gain for its model: observer_gain left at the
    lesson's 2-state default for a model of another number of states, and no
    observer_poles; ``missing`` then says what to set. Only the Luenberger observer (and the
    analysis) needs L, so the config is refused only for them.
    """

    L: Array | None
    missing: str = ''

    def gain(self) -> Array:
        """L (N, n), or a ConfigError saying what to set."""
        if self.L is None:
            raise refuse(OBSERVER_GAIN, OBSERVER_GAIN.default, self.missing)
        return self.L


class Luenberger(Estimator):
    """Luenberger observer ``x_hat' = A x_hat + B u + L (y - C x_hat)`` (lesson section 5).

    In discrete time, as the lesson's mini-lab runs it (the predictor form)::

        x_hat[k] = Ad x_hat[k-1] + Bd u + Ld (y[k-1] - C x_hat[k-1])
                 = F x_hat[k-1] + Gu u + Gy y[k-1],     F = Ad - Ld C, Gu = Bd, Gy = Ld

        euler (the lesson): Ad = I + dt A, Bd = dt B, Ld = dt L, so F = I + dt (A - L C)
        zoh: Ad, Bd exact, and Ld placed so that eig(Ad - Ld C) = exp(eig(A - L C) dt)

    so the error obeys ``e[k] = F e[k-1]`` exactly for the discretized plant: the zoh
    observer is unbiased at any dt and keeps the continuous design's error dynamics.
    The estimate at a stamp uses the measurements before it; the innovation is
    ``y[k] - C x_hat[k]``.

    Every F is stable, but a sequence of different ones need not be: with fast poles F is
    far from normal, and alternating dts can grow the error step after step. So the
    observer keeps the product M of the F since a reference step, which bounds the error:
    ``|e[k]| <= |M| |e[ref]|``.
    M restarts (the reference moves to now) whenever ``|M| <= 1``, and a step that would
    take ``|M|`` beyond :data:`GROWTH_LIMIT` is refused with an :class:`EstimatorError`
    before the estimate grows: the error never exceeds GROWTH_LIMIT times the error at the
    last reset. At one dt F^k decays, so a regular stream, at any rate, never trips it.
    (Frobenius norms, which bound the 2-norm from above.)

    The outlier gate (``gate``, :mod:`.gate`) judges ``y[k] - C x_hat[k]`` against the
    innovation variance this observer has under the configured noise (continuous
    ``process_noise`` Q, encoder variance R), from its error covariance propagated step by
    step at the actual dts::

        Sigma[k] = F Sigma[k-1] F' + Ld R Ld' + Qd     (y[k-1] fused)
        Sigma[k] = Ad Sigma[k-1] Ad' + Qd              (y[k-1] rejected: predicted only)
        S[k] = C Sigma[k] C' + R,   Sigma = diag(R, initial_velocity_std^2, 0, ...) at a reset

    so the gate is as wide as the observer's transient after a reset, and widens along a
    run of rejections; at one dt Sigma tends to the steady state ``joint-observer analyze``
    predicts. A reading only enters the estimate at the next step, so a rejected one
    changes nothing at its own stamp: the observer holds ``C x_hat[k]`` in its place, whose
    correction at the next step is zero (``F x + Ld C x = Ad x``, the prediction). The
    growth guard counts F for such a step as for any other.
    """

    name: ClassVar[str] = 'luenberger'
    time_invariant: ClassVar[bool] = True
    params: ClassVar[tuple[Param, ...]] = (OBSERVER_GAIN, OBSERVER_POLES)

    @classmethod
    def settings(cls, values: Mapping[str, Any], models: Sequence[LinearModel]
                 ) -> LuenbergerSettings:
        """L (N, n): observer_gain, n values per joint or for all, or placed at observer_poles."""
        layout = shared_layout(models)
        n = layout.n
        poles = values[OBSERVER_POLES.name]
        given = values[OBSERVER_GAIN.name]
        if not poles and given == OBSERVER_GAIN.default and len(given) != n:
            return LuenbergerSettings(None, missing=(
                f"the lesson's default gain is for [q, qdot]; the model's states "
                f'{list(layout.names)} need {n} values of observer_gain or {n} observer_poles'))
        if not poles:
            return LuenbergerSettings(per_joint_gain(cls.params, values, OBSERVER_GAIN.name,
                                                     len(models), width=n))
        try:
            return LuenbergerSettings(place_each(models, poles, observer=True))
        except ModelError as exc:
            raise refuse(OBSERVER_POLES, poles, str(exc)) from None

    @classmethod
    def settings_of(cls, config: EstimatorConfig) -> LuenbergerSettings:
        """The observer gain of ``config``."""
        return cast('LuenbergerSettings', config.settings[cls.name])

    @classmethod
    def check(cls, config: EstimatorConfig) -> None:
        """Refuse an unstable L at the nominal rate, and a gate without encoder noise.

        L is refused when its discrete error dynamics at ``rate`` do not decay.
        """
        threshold = GateSettings.of(config.values).threshold
        if threshold > 0 and np.any(config.noise.R <= 0):
            raise refuse(OUTLIER_THRESHOLD, threshold, 'the gate measures innovations against '
                         'the encoder noise: it needs encoder_noise > 0 or a quantized encoder')
        cls.settings_of(config).gain()
        param = OBSERVER_POLES if config.values[OBSERVER_POLES.name] else OBSERVER_GAIN
        given = config.values[param.name]
        try:
            observer = cls.from_config(config)
        except ModelError as exc:  # unstable already in continuous time
            raise refuse(param, given, str(exc)) from None
        F = observer.error_matrix(1.0 / config.rate)
        for i, name in enumerate(config.joints):
            radius = spectral_radius(F[i])
            if radius >= 1.0:
                raise refuse(param, given, f'the observer of {name} is unstable at '
                             f'{config.rate:g} Hz: spectral radius {radius:.6f} >= 1')

    @classmethod
    def from_config(cls, config: EstimatorConfig) -> Luenberger:
        """The observer with the gain of ``config`` (observer_gain or observer_poles).

        With the outlier gate on, also the noise it judges by: the config's Q and R
        (:attr:`EstimatorConfig.noise`), initial_velocity_std.
        """
        gate = GateSettings.of(config.values)
        L = cls.settings_of(config).gain()[:, :, None]
        if not gate.threshold:
            return cls(config.models, L, discretization=config.discretization)
        Q, R = config.noise.Q, config.noise.R
        return cls(config.models, L, discretization=config.discretization, gate=gate, Q=Q, R=R,
                   initial_velocity_std=Kalman.settings_of(config).initial_velocity_std)

    def __init__(self, models: Sequence[LinearModel], L: ArrayLike, *,
                 discretization: Discretization = 'zoh', cache_size: int = 256,
                 gate: GateSettings | None = None, Q: ArrayLike | None = None,
                 R: ArrayLike | None = None, initial_velocity_std: float = 1.0) -> None:
        """Build with the continuous observer gain ``L``, (n, 1) for all joints or (N, n, 1).

        With a ``gate`` that is on, the noise it is judged against: continuous Q ((n, n)
        or (N, n, n)), R (rad^2, scalar or (N,), > 0) and the velocity std at a reset (rad/s).
        """
        A, _, C = stack_models(models)
        N, n = A.shape[0], A.shape[1]
        gain = np.array(L, dtype=np.float64)
        if gain.shape in ((n,), (n, 1)):
            gain = np.broadcast_to(gain.reshape(n, 1), (N, n, 1)).copy()
        if gain.shape != (N, n, 1) or not np.all(np.isfinite(gain)):
            msg = (f'Incompatible dimensions of observer gain L; expected ({n}, 1) or '
                   f'({N}, {n}, 1) but found {gain.shape}')
            raise ModelError(msg)
        for i in range(N):
            require_observable(A[i], C[i], f'joint {i}')
            poles = np.linalg.eigvals(A[i] - gain[i] @ C[i])
            if not np.all(poles.real < 0):
                msg = (f'joint {i}: observer gain L = {gain[i].ravel().tolist()} is unstable: '
                       f'eig(A - L C) = {np.round(np.real_if_close(poles), 6).tolist()} '
                       'must have real parts < 0')
                raise ModelError(msg)
        self.L = gain
        self._eye = np.eye(A.shape[1])
        self._Sigma0: Array | None = None
        if gate is not None and gate.threshold > 0:
            if Q is None or R is None:
                msg = ('a Luenberger observer with an outlier gate needs the noise Q and R it '
                       'judges by')
                raise ModelError(msg)
            self.Q, self.R, self._Sigma0 = check_noise(
                N, n, Q, R, initial_velocity_std,
                R_name='the outlier gate measures innovations against the encoder noise: '
                       'R (rad^2)')
        super().__init__(models, discretization=discretization, cache_size=cache_size, gate=gate)
        self._peaks = _DtCache(self._peak_at, cache_size)  # the largest |F^k| over k, per dt
        self._noise = _DtCache(self._noise_at, cache_size)  # the gate's (Ad, Ld R Ld' + Qd, Qd)

    def reset(self, x0: ArrayLike | None = None, P0: ArrayLike | None = None) -> None:
        """Forget the state; the error bound restarts."""
        super().reset(x0, P0)
        self._growth = np.broadcast_to(self._eye, self.A.shape).copy()
        self._Sigma: Array | None = None  # the gate's error covariance of x_hat
        self._fused: NDArray[np.bool_] | None = None  # will the held reading correct x_hat?
        self._settled: Array | None = None  # S once Sigma stops moving at _sigma_dt
        self._sigma_dt: int | None = None  # the dt (ns) of the last propagation

    def _initialize(self, stamp: int, y: Array, u: Array) -> Estimate:
        est = super()._initialize(stamp, y, u)
        if self._Sigma0 is not None:
            self._Sigma = self._Sigma0.copy()
            # from the reading, x_hat = [y, 0]: y - C x_hat = 0 corrects nothing next step
            self._fused = np.full(self.n_joints, self._x0 is not None)
        return est

    def _innovation_variance(self, dt_ns: int, F: Array) -> Array:
        """S (N,) rad^2 of this step's innovation, Sigma propagated to it (see the class).

        At one dt with every reading fused, Sigma converges; once a step changes it by no
        more than 1e-12 of its size, S is kept until the dt changes or a reading is rejected.
        """
        if self._settled is not None and self._sigma_dt == dt_ns:
            return self._settled
        assert self._Sigma is not None  # noqa: S101 - _initialize sets both with the gate on
        assert self._fused is not None  # noqa: S101
        Ad, LRLt_Qd, Qd = self._noise.get(dt_ns)
        # F Sigma F' + Ld R Ld' + Qd
        Sigma = exact.bmm(exact.bmm(F, self._Sigma), F.swapaxes(1, 2)) + LRLt_Qd
        fused = bool(self._fused.all())
        if not fused:  # joints whose last reading was not used: Ad Sigma Ad' + Qd
            off = ~self._fused
            Sigma[off] = exact.bmm(exact.bmm(Ad[off], self._Sigma[off]),
                                   Ad[off].swapaxes(1, 2)) + Qd[off]
            self._fused[:] = True  # this step's verdict marks the ones it rejects
        S: Array = Sigma[:, POSITION, POSITION] + self.R
        still = fused and self._sigma_dt == dt_ns and (
            np.abs(Sigma - self._Sigma).max() <= SIGMA_RTOL * np.abs(Sigma).max())
        self._Sigma, self._sigma_dt = Sigma, dt_ns
        self._settled = S if still else None
        return S

    def _noise_at(self, dt_ns: int) -> tuple[Array, ...]:
        """The gate's Ad, Ld R Ld' + Qd and Qd (N, n, n) at dt_ns (ns)."""
        F, _, Gy = self._cache.get(dt_ns)
        Qd = self._discrete_process_noise(self.Q, dt_ns / NS_PER_S)
        LRLt = exact.bmm(Gy, Gy.swapaxes(1, 2)) * self.R[:, None, None]
        return F + exact.bmm(Gy, self.C), LRLt + Qd, Qd

    def _guard(self, F: Array, dt_ns: int) -> Array:
        """The growth product after a step with F, refused if it passes GROWTH_LIMIT."""
        # decides only (whether to refuse the step): numpy's products, not exact's
        M = F @ self._growth
        squared = np.einsum('nab,nab->n', M, M)  # |M|^2, Frobenius: one reduction
        if squared.max() > GROWTH_LIMIT ** 2:
            msg = (f'the {self.discretization} observer may have amplified its error '
                   f'{float(np.sqrt(squared.max())):.3g}x since its last reset under this '
                   f'sequence of dts (now {dt_ns / NS_PER_S:g} s); more than {GROWTH_LIMIT:g}x '
                   'is refused: its poles are too fast for this jitter')
            raise EstimatorError(msg)
        return self._restarted(M, squared)

    def _restarted(self, M: Array, squared: Array) -> Array:
        """M with I for each joint whose |M|^2 (``squared``) is <= 1: its reference is now."""
        if squared.min() <= 1.0:  # the error is no larger than at the reference
            M[squared <= 1.0] = self._eye
        return M

    def _peak_at(self, dt_ns: int) -> tuple[Array]:
        """Max over k of |F(dt)^k|, up to where it falls to 1 (inf if it does not)."""
        F = self._cache.get(dt_ns)[0]
        power, peak = F, 1.0
        for _ in range(10_000):
            norm = float(np.sqrt(np.einsum('nab,nab->n', power, power)).max())
            if norm <= 1.0:
                break
            peak = max(peak, norm)
            power = F @ power
        else:
            peak = math.inf
        return (np.array(peak),)

    def _discretize(self, dt: float) -> tuple[Array, ...]:
        """Return (F, Gu, Gy) for dt (s)."""
        if self.discretization == 'euler':
            Fo = self.A - exact.bmm(self.L, self.C)  # A - L C
            return np.eye(self.n_states)[None] + dt * Fo, dt * self.B, dt * self.L
        Ad, Bd = super()._discretize(dt)
        # det(z I - (Ad - Ld C)) = det(z I - expm((A - L C) dt)), by Ackermann on the dual,
        # all in exact's fixed-order arithmetic
        Ld = np.stack([self._discrete_gain(Ad[i], i, dt) for i in self._unique])[self._inverse]
        return Ad - exact.bmm(Ld, self.C), Bd, Ld

    def _discrete_gain(self, Ad: Array, i: int, dt: float) -> Array:
        """Ld (n, 1) of joint i: eig(Ad - Ld C) = eig(expm((A - L C) dt))."""
        A, L, C = exact.mat(self.A[i]), exact.mat(self.L[i]), exact.mat(self.C[i])
        target = exact.expm(exact.scale(float(dt), exact.sub(A, exact.matmul(L, C))))
        Ct = exact.transpose(C)
        return exact.array(exact.transpose(exact.ackermann(exact.transpose(exact.mat(Ad)), Ct,
                                                           exact.charpoly(target))))

    def _joint_definition(self) -> list[Array]:
        # with the gate, a joint's noise (Q, R) sets its innovation variance too
        noise = [self.Q, self.R[:, None]] if self._Sigma0 is not None else []
        return [*super()._joint_definition(), self.L, *noise]

    def _discretization_in_use(self, dt_ns: int) -> tuple[Array, ...]:
        """(F, Gu, Gy) at dt_ns (ns), refusing a dt at which the error would grow (euler only)."""
        dt = dt_ns / NS_PER_S
        F, Gu, Gy = self._discretize(dt)
        radius = np.max(np.abs(np.linalg.eigvals(F)), axis=1)
        if not np.all(radius < 1.0):
            msg = (f'the {self.discretization} observer is unstable at dt = {dt:g} s: spectral '
                   f'radius {float(radius.max()):.6f} >= 1 (zoh is stable at any dt)')
            raise EstimatorError(msg)
        return F, Gu, Gy

    def _batch_fixed(self, dt_ns: int, Y: Array, U: Array) -> tuple[Array, Array | None]:
        if self.x is None or self._last_position is None:  # batch() initializes both first
            msg = 'Luenberger batch before its first sample'
            raise RuntimeError(msg)
        F, Gu, Gy = self._cache.get(dt_ns)
        fresh = np.array_equal(self._growth, np.broadcast_to(self._eye, F.shape))
        if not fresh or self._peaks.get(dt_ns)[0] > GROWTH_LIMIT:  # the guard needs every step
            return self._batch_stepped(dt_ns, Y, U)
        power = np.linalg.matrix_power(F, len(Y))  # the growth after the run, from I
        self._growth = self._restarted(power, np.einsum('nab,nab->n', power, power))
        held = np.vstack([self._last_position, Y[:-1]])  # y[k-1]
        # x[k] = F x[k-1] + [Gu Gy] [u; y[k-1]], all joints at once
        X = lti_scan_joints(F, np.concatenate([Gu, Gy], axis=2), [U, held], self.x)
        self.x, self._last_position = X[-1].copy(), Y[-1].copy()
        return X, Y - X[:, :, POSITION]

    def _batch_stepped(self, dt_ns: int, Y: Array, U: Array) -> tuple[Array, Array]:
        assert self.stamp is not None  # noqa: S101 - batch() initializes first
        X = np.empty((len(Y), self.n_joints, self.n_states))
        innovation = np.empty(Y.shape)
        for k in range(len(Y)):
            est = self._step(self.stamp + (k + 1) * dt_ns, dt_ns, Y[k], U[k])
            X[k], innovation[k] = est.state, est.innovation
        return X, innovation

    def error_matrix(self, dt: float) -> Array:
        """F (N, n, n) at period dt (s): the discrete error dynamics ``e[k] = F e[k-1]``."""
        return self._discretize(dt)[0]

    def _step(self, stamp: int, dt_ns: int, y: Array | None, u: Array) -> Estimate:
        if self.x is None or self._last_position is None:  # update() initializes both first
            msg = 'Luenberger stepped before its first sample'
            raise RuntimeError(msg)
        F, Gu, Gy = self._cache.get(dt_ns)
        self._growth = self._guard(F, dt_ns)
        # x_hat[k] = F x_hat[k-1] + Gu u + Gy y[k-1]
        x = _mv(F, self.x) + Gu[:, :, 0] * u[:, None] + Gy[:, :, 0] * self._last_position[:, None]
        if self.gate.on:
            return self._gated_step(stamp, dt_ns, F, x, y, u)
        innovation = None  # no new measurement: keep the last one held
        if y is not None:
            innovation = y - x[:, POSITION]  # y - C x_hat with C = [1, 0, ...]
            self._last_position = y
        self.x = x
        return Estimate(stamp, x.copy(), u, None, innovation)

    def _gated_step(self, stamp: int, dt_ns: int, F: Array, x: Array, y: Array | None,
                    u: Array) -> Estimate:
        """The step through the outlier gate: x_hat[k] (N, n) is computed, y[k] is judged."""
        self.x = x
        S = self._innovation_variance(dt_ns, F)
        if y is None:  # no new measurement: keep the last one held
            return Estimate(stamp, x.copy(), u, None, None)
        innovation = y - x[:, POSITION]  # y - C x_hat with C = [1, 0, ...]
        verdict = self.gate.judge(innovation, S)
        if verdict.clean:
            self._last_position = y
            return Estimate(stamp, x.copy(), u, None, innovation)
        assert self._Sigma is not None  # noqa: S101 - _initialize sets both with the gate on
        assert self._fused is not None  # noqa: S101
        Sigma, self._settled = self._Sigma, None
        held = y.copy()
        if verdict.rejected is not None:  # hold the prediction C x_hat: no correction
            held[verdict.rejected] = x[verdict.rejected, POSITION]
            self._fused[verdict.rejected] = False
        if verdict.reinitialized is not None:  # x_hat = [y, 0], as at a reset
            again = verdict.reinitialized
            assert self._Sigma0 is not None  # noqa: S101 - the gate is on
            x[again] = self._state_from_reading(y)[again]
            Sigma[again] = self._Sigma0[again]
            self._growth[again] = self._eye
            self._fused[again] = False
        self._last_position = held
        return Estimate(stamp, x.copy(), u, None, innovation, verdict.rejected,
                        verdict.reinitialized)

