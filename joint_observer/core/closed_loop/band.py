"""Did the loop close: the nominal closed-loop response and the noise band around it.

The live demo's verdict: the true position q must stay within a band around the response
the loop would have without noise. :func:`nominal_response` runs that noise-free loop
through the package's own classes, in the order of :mod:`joint_observer.core.closed_loop.lab`::

    sample k:  y[k] = measure();  x_hat[k] = observer.update(k dt, y[k], u[k-1])
               u[k] = law(x_hat[k]);  plant.step(u[k])        (held over [k, k+1])

and :func:`loop_noise_std` gives the band's width: the steady-state standard deviation of
q around that response, from the discrete Lyapunov equation of the noisy linear loop.

Per joint, with ``u = -K x_hat`` (the deviation from the nominal response obeys the same
linear loop as long as the effort limits are not reached) and the plant
``x[k+1] = Ad x[k] + Bd u[k] + w[k]``, ``w ~ N(0, Qd)``, the estimators update as:

- Luenberger (predictor form): ``x_hat[k+1] = F x_hat[k] + Gu u[k] + Gy y[k]``; the
  estimate published for sample k is the prior from y[k-1], u[k-1].
- Kalman (filter form, steady state): ``x_hat[k+1] = (I - G C)(Ad x_hat[k] + Bd u[k])
  + G y[k+1]``; the published estimate is the posterior, which has used y[k+1].
- finite differences: ``x_hat[k+1] = [y[k+1], (y[k+1] - y[k]) / dt]`` (y[k] = q_hat[k]).

with ``y[k] = q[k] + v[k]``, ``v ~ N(0, sigma^2 + delta^2 / 12)`` (the encoder's
quantization step delta = 2 pi / counts as uniform noise). Written as
``x_hat[k+1] = M x_hat[k] + Nu u[k] + Ny y[k+j]`` (j = 0 predictor, 1 filter), the loop
state ``z = [x; x_hat]`` evolves as ``z[k+1] = Phi z[k] + noise``, and its covariance
solves ``S = Phi S Phi' + W``.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, replace

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from joint_observer.core.config import (
    ControllerConfig,
    ObserverConfig,
    SimJointConfig,
    make_estimator,
    make_feedback,
    make_simulator,
)
from joint_observer.core.errors import ModelError
from joint_observer.core.estimators import (
    NS_PER_S,
    Estimator,
    FiniteDifference,
    Kalman,
    Luenberger,
    dt_key,
)
from joint_observer.core.linear.design import white_acceleration_noise
from joint_observer.core.linear.system import as_matrix, discretize_process_noise, spectral_radius
from joint_observer.core.models.base import encoder_variance

Array = NDArray[np.float64]


@dataclass(frozen=True)
class NominalResponse:
    """The noise-free closed loop, sample k at ``t[k] = k dt``.

    Attributes:
        t: time from sample 0 (T,), s.
        x: true state (T, N, 2): rad, rad/s.
        x_hat: the estimate published for each sample (T, N, 2): rad, rad/s.
        u: torque the plant applies over [k, k+1] (T, N), N m: the command of sample
            k - delay (``u0`` before there is one).

    """

    t: Array
    x: Array
    x_hat: Array
    u: Array


@dataclass(frozen=True)
class _ObserverForm:
    """``x_hat[k+1] = M x_hat[k] + Nu u[k] + Ny y[k + current]``, per joint (N, ...)."""

    M: Array  # (N, n, n)
    Nu: Array  # (N, n, 1)
    Ny: Array  # (N, n, 1)
    current: bool  # filter form (y[k+1]) rather than predictor form (y[k])


def _joints(sim: SimJointConfig, observer: ObserverConfig,
            controller: ControllerConfig) -> tuple[str, ...]:
    """The joints the three configs share, in order; refused if they differ.

    Also refused: an observer whose model has other states than the plant's (the nominal
    loop stacks [x; x_hat], one layout for both).
    """
    if not sim.joints == observer.joints == controller.joints:
        msg = (f'the loop needs the same joints in the same order in sim_joint '
               f'{list(sim.joints)}, observer {list(observer.joints)} and controller '
               f'{list(controller.joints)}')
        raise ModelError(msg)
    if observer.layout != sim.layout:
        msg = (f'the nominal loop needs the observer to estimate the states of the plant: '
               f"sim_joint {sim.model.name} has {list(sim.layout.names)}, the observer's "
               f'{observer.model.name} {list(observer.layout.names)}')
        raise ModelError(msg)
    return sim.joints


def _period_ns(sim: SimJointConfig) -> int:
    """The stamps' period (ns): the sim's dt, as core.lab stamps its samples."""
    return round(sim.dt * NS_PER_S)


def _estimator_dt(estimator: Estimator, dt_ns: int) -> float:
    """The dt (s) the estimator discretizes at for samples dt_ns (ns) apart."""
    if isinstance(estimator, FiniteDifference):
        return dt_ns / NS_PER_S  # a difference quotient takes the exact dt
    return dt_key(dt_ns) / NS_PER_S


def _series(value: ArrayLike | None, name: str, shape: tuple[int, ...]) -> Array | None:
    """A reference array of exactly ``shape``, finite, or None."""
    if value is None:
        return None
    array = np.asarray(value, dtype=np.float64)
    if array.shape != shape or not np.all(np.isfinite(array)):
        msg = f'{name} must be finite with shape {shape}; found shape {array.shape}'
        raise ModelError(msg)
    return array


def nominal_response(sim: SimJointConfig, observer: ObserverConfig,
                     controller: ControllerConfig, *, x0: ArrayLike, x_hat0: ArrayLike,
                     steps: int, delay: int = 0, x_ref: ArrayLike | None = None,
                     u_ff: ArrayLike | None = None, u0: ArrayLike | None = None,
                     skipped: ArrayLike | None = None) -> NominalResponse:
    """Run the noise-free closed loop for ``steps`` samples at the sim's dt.

    The plant is :func:`make_simulator` of ``sim`` with encoder noise, process noise and
    quantization off (quantization counts as noise in :func:`loop_noise_std`); the
    observer is :func:`make_estimator` of ``observer`` reset to ``x_hat0`` (a Kalman filter
    from its reset covariance, as the node starts: its gain is a function of time, not of
    the data, so the noise-free loop carries the same start as the noisy one); the law
    is :func:`make_feedback` of ``controller``, called with ``now == stamp`` (no estimate
    is ever stale), its effort limits applied.
    The observer is told the torque the plant applied over the interval ending at each
    sample, as the sim's ``joint_states`` report it.

    Args:
        sim: the plant (models, dt, discretization).
        observer: the estimator.
        controller: the gains K and the effort limits.
        x0: true state at sample 0 (N, 2): rad, rad/s.
        x_hat0: estimate at sample 0 (N, 2): rad, rad/s.
        steps: number of samples T >= 1.
        delay: samples d >= 0 from the sample an estimate is from to the first step that
            applies its command: 0 holds u[k] over [k, k+1] (core.lab's loop); d holds
            the command of sample k - d there.
        x_ref: reference state per sample (T, N, 2), rad, rad/s; zero if None.
        u_ff: feedforward torque per sample (T, N), N m; zero if None.
        u0: torque (N,), N m, the plant applies before the first command arrives (the
            first d samples); zero if None.
        skipped: (T,) bool, the samples a simulator behind its clock stepped through
            without publishing them: the plant steps under the torque it holds, the
            observer takes no measurement (its next update spans the gap) and the law
            sends nothing; x_hat there is the last estimate. None: every sample published.

    Returns:
        The trajectories: core.lab's ``run_lab(sigma=0, steps=T - 1)`` for the lesson's
        config with ``x_hat0 = 0``.

    Raises:
        ModelError: different joints in the configs, or an argument of the wrong shape.

    """
    N = len(_joints(sim, observer, controller))
    if isinstance(steps, bool) or int(steps) != steps or steps < 1:
        msg = f'steps must be an integer >= 1; found {steps!r}'
        raise ModelError(msg)
    if isinstance(delay, bool) or int(delay) != delay or delay < 0:
        msg = f'delay must be an integer >= 0 (samples); found {delay!r}'
        raise ModelError(msg)
    T, d = int(steps), int(delay)
    x_start = as_matrix(x0, 'x0', (N, 2))
    estimate_start = as_matrix(x_hat0, 'x_hat0', (N, 2))
    refs = _series(x_ref, 'x_ref', (T, N, 2))
    feedforward = _series(u_ff, 'u_ff', (T, N))
    u_start = _series(u0, 'u0', (N,))
    held = np.zeros(N) if u_start is None else u_start
    gone = np.zeros(T, dtype=bool) if skipped is None else np.asarray(skipped, dtype=bool)
    if gone.shape != (T,):
        msg = f'skipped must have shape ({T},), one flag per sample; found {gone.shape}'
        raise ModelError(msg)

    quiet = np.zeros(N)
    plant = make_simulator(replace(sim, encoder_noise=quiet, process_noise=quiet,
                                   counts_per_revolution=quiet, x0=x_start))
    estimator = make_estimator(observer)
    dt_ns = _period_ns(sim)
    estimator.reset(x0=estimate_start)  # a Kalman filter from its reset covariance, as a node
    law = make_feedback(controller)

    x, x_hat, u = np.empty((T, N, 2)), np.empty((T, N, 2)), np.empty((T, N))
    commands: deque[Array] = deque()
    applied = held  # the torque over the interval that ends at the sample
    last = estimate_start
    for k in range(T):
        stamp = k * dt_ns
        x[k] = plant.x
        if gone[k]:  # not published: nothing measured or sent, the torque held
            plant.step(applied)
            x_hat[k], u[k] = last, applied
            continue
        y = plant.measure()  # y[k] = q[k]
        estimate = estimator.update(stamp, y, applied)  # x_hat[k]
        commands.append(law.compute(stamp, stamp, estimate.state,
                                    None if refs is None else refs[k],
                                    None if feedforward is None else feedforward[k]).effort)
        applied = commands.popleft() if len(commands) > d else held  # u[k - d]
        plant.step(applied)
        x_hat[k], u[k] = estimate.state, applied
        last = estimate.state
    return NominalResponse(np.arange(T, dtype=np.float64) * sim.dt, x, x_hat, u)


def _observer_form(estimator: Estimator, dt: float) -> _ObserverForm:
    """The estimator's update at its steady state and period dt (s), as a linear map."""
    N, n = estimator.n_joints, estimator.n_states
    if isinstance(estimator, Luenberger):
        F, Gu, Gy = estimator._discretize(dt)  # noqa: SLF001 - the discrete observer itself
        return _ObserverForm(F, Gu, Gy, current=False)
    if isinstance(estimator, Kalman):
        G = estimator.steady_state_design(dt)[0]
        models = estimator.discrete_models(dt)
        Ad = np.stack([m.Ad for m in models])
        Bd = np.stack([m.Bd for m in models])
        I_GC = np.eye(n)[None] - G @ estimator.C
        return _ObserverForm(I_GC @ Ad, I_GC @ Bd, G, current=True)
    if isinstance(estimator, FiniteDifference):
        M = np.zeros((N, n, n))
        M[:, 1, 0] = -1.0 / dt  # -y[k] / dt, y[k] being q_hat[k]
        Ny = np.zeros((N, n, 1))
        Ny[:, 0, 0], Ny[:, 1, 0] = 1.0, 1.0 / dt
        return _ObserverForm(M, np.zeros((N, n, 1)), Ny, current=True)
    msg = f'no linear loop model for the estimator {type(estimator).__name__}'
    raise ModelError(msg)


@dataclass(frozen=True)
class _Loop:
    """``z[k+1] = Phi z[k] + Gw w[k] + Gv v``, ``z = [x; x_hat]``, per joint (N, ...).

    v is v[k] for a predictor, v[k+1] for a filter; w ~ N(0, Qd), v ~ N(0, r).
    """

    Phi: Array  # (N, 2n, 2n)
    Gw: Array  # (N, 2n, n)
    Gv: Array  # (N, 2n, 1)
    Qd: Array  # (N, n, n), rad^2, (rad/s)^2
    r: Array  # (N,), rad^2
    current: bool

    @property
    def W(self) -> Array:
        """Covariance (N, 2n, 2n) of the noise that enters z per step."""
        W: Array = (self.Gw @ self.Qd @ self.Gw.swapaxes(1, 2)
                    + self.r[:, None, None] * (self.Gv @ self.Gv.swapaxes(1, 2)))
        return W


def _loop(sim: SimJointConfig, observer: ObserverConfig, controller: ControllerConfig
          ) -> _Loop:
    """The linear loop of the three configs' classes at the sim's dt."""
    _joints(sim, observer, controller)
    plant = make_simulator(sim)
    estimator = make_estimator(observer)
    form = _observer_form(estimator, _estimator_dt(estimator, _period_ns(sim)))
    Ad, Bd = plant.Ad, plant.Bd
    n = Ad.shape[1]
    eye = np.broadcast_to(np.eye(n), Ad.shape)
    BK = Bd @ controller.K[:, None, :]  # the plant's Bd K, (N, n, n)
    NuK = form.Nu @ controller.K[:, None, :]
    NyC = form.Ny @ np.eye(1, n)[None]  # Ny C, C = [1, 0]
    if form.current:  # x_hat[k+1] uses y[k+1] = C (Ad x[k] - Bd K x_hat[k] + w[k]) + v[k+1]
        lower = np.concatenate([NyC @ Ad, form.M - NuK - NyC @ BK], axis=2)
        Gw = np.concatenate([eye, NyC], axis=1)
    else:  # x_hat[k+1] uses y[k] = C x[k] + v[k]
        lower = np.concatenate([NyC, form.M - NuK], axis=2)
        Gw = np.concatenate([eye, np.zeros_like(NyC)], axis=1)
    Phi = np.concatenate([np.concatenate([Ad, -BK], axis=2), lower], axis=1)
    Gv = np.concatenate([np.zeros_like(form.Ny), form.Ny], axis=1)
    Qd = np.stack([discretize_process_noise(m.A, white_acceleration_noise(q, n), sim.dt)
                   for m, q in zip(sim.models, sim.process_noise, strict=True)])
    r = encoder_variance(sim.encoder_noise, sim.counts_per_revolution)
    return _Loop(Phi, Gw, Gv, Qd, r, form.current)


def loop_noise_std(sim: SimJointConfig, observer: ObserverConfig,
                   controller: ControllerConfig) -> Array:
    """Steady-state standard deviation of q_true around the nominal response, per joint.

    The linear loop (effort limits not reached, no delay, samples at the sim's dt) driven
    by the sim's encoder noise sigma, its quantization as uniform noise of variance
    delta^2 / 12 (delta = 2 pi / counts_per_revolution, where counts > 0) and its white
    acceleration noise q, discretized as the simulator draws it (Van Loan's Qd); the
    estimator's update is taken at the stamps' dt, the Kalman filter's at its steady state.

    Args:
        sim: the plant and its noise.
        observer: the estimator.
        controller: the gains K.

    Returns:
        sqrt(Var q) per joint (N,), rad.

    Raises:
        ModelError: different joints in the configs, or a loop that does not settle
            (spectral radius of Phi >= 1), naming the joint and the radius.

    """
    return np.sqrt(loop_covariance(sim, observer, controller)[:, 0, 0])


def loop_covariance(sim: SimJointConfig, observer: ObserverConfig,
                    controller: ControllerConfig) -> Array:
    """Steady-state covariance (N, 4, 4) of the loop state ``[q, qdot, q_hat, qdot_hat]``.

    The noisy linear loop of :func:`loop_noise_std`, its discrete Lyapunov equation solved
    per joint.

    Raises:
        ModelError: different joints in the configs, or a loop that does not settle
            (spectral radius of Phi >= 1), naming the joint and the radius.

    """
    loop = _loop(sim, observer, controller)
    Phi, W = loop.Phi, loop.W
    out = np.empty((len(sim.joints), 4, 4))
    for i, name in enumerate(sim.joints):
        radius = spectral_radius(Phi[i])
        if not radius < 1.0:
            msg = (f'the closed loop of {name} is unstable at {1.0 / sim.dt:g} Hz: spectral '
                   f'radius {radius:.6f} >= 1 (check feedback_gain, the observer and the '
                   'models)')
            raise ModelError(msg)
        out[i] = scipy.linalg.solve_discrete_lyapunov(Phi[i], W[i])
    return out


def velocity_error_std(sim: SimJointConfig, observer: ObserverConfig,
                       controller: ControllerConfig) -> Array:
    """Steady-state std of the published velocity estimate's error, qdot_hat - qdot (N,).

    rad/s, per joint, from :func:`loop_covariance`: the error the estimator makes on this
    plant with this plant's noise (not the noise the estimator assumes: a Kalman filter
    tuned for q = 1 on a plant with q = 0 does better than its own sqrt(P_vv)).
    """
    S = loop_covariance(sim, observer, controller)
    return np.sqrt(S[:, 1, 1] + S[:, 3, 3] - 2.0 * S[:, 1, 3])


def position_autocovariance(sim: SimJointConfig, observer: ObserverConfig,
                            controller: ControllerConfig, lags: int) -> Array:
    """E[dq[k + m] dq[k]] for m = 0 .. lags - 1, per joint (N, lags), rad^2.

    dq is q_true's deviation from the nominal response in the steady state of the noisy
    loop: ``[Phi^m S]_00`` with S from :func:`loop_covariance` (the noise after sample k is
    independent of the loop state at k).
    """
    Phi = _loop(sim, observer, controller).Phi
    S = loop_covariance(sim, observer, controller)
    out = np.empty((len(sim.joints), lags))
    for i in range(len(sim.joints)):
        v = S[i][:, 0].copy()
        for m in range(lags):
            out[i, m] = v[0]
            v = Phi[i] @ v
    return out


def mean_square_spread(autocovariance: Array, offset: Array) -> float:
    """Standard deviation of the mean of ``(offset[k] + dq[k])^2`` over k = 0 .. n - 1.

    For one joint: dq a zero-mean Gaussian process with the ``autocovariance`` (n,) of
    :func:`position_autocovariance`, ``offset`` (n,) a known signal (the nominal response's
    distance from the reference). The mean square's variance is the noise term
    ``2 / n^2 sum_ij r(i - j)^2`` plus the cross term ``4 / n^2 sum_ij a_i a_j r(i - j)``.
    """
    r = np.asarray(autocovariance, dtype=np.float64)
    a = np.asarray(offset, dtype=np.float64)
    n = a.shape[0]
    m = np.arange(1, n)
    weight = n - m  # pairs (i, i + m) in the window
    noise = 2.0 * (n * r[0] ** 2 + 2.0 * np.sum(weight * r[1:n] ** 2))
    lagged = np.correlate(a, a, mode='full')[n - 1:]  # sum_i a_i a_{i+m}, m = 0 .. n - 1
    cross = 4.0 * (r[0] * lagged[0] + 2.0 * np.sum(r[1:n] * lagged[1:]))
    return float(np.sqrt(max(noise + cross, 0.0)) / n)
