"""The verdict's nominal loop and tracking bound in time linear in the run, compiled.

:func:`nominal_response` is :func:`.band.nominal_response` with the loop run by one
compiled kernel (:func:`joint_observer.core.compiled.njit`) where the observer is a
Luenberger observer without outlier gate (the demo's): the plant's ``Ad``, ``Bd``, the
observer's ``(F, Gu, Gy)`` at each update's dt (taken from the estimator itself) and the
law ``u = clip(-K (x_hat - x_ref) + u_ff)``, each product summed in the order the classes
sum it, so the trajectories are those of the classes. Any other observer runs through the
classes (:func:`.band.nominal_response`). The kernel does not apply the Luenberger growth
guard, which only refuses a step (a jitter the observer cannot take): the nominal loop's
samples are on the sim's grid.

:func:`tracking_spread` gives what :func:`.band.position_autocovariance` and
:func:`.band.mean_square_spread` give the verdict's tracking bound, without the (n, n)
sums: with ``r(m) = e0' Phi^m s`` (s the first column of the loop's steady-state
covariance), ``sum_{i<j} a_i a_j r(j - i) = sum_j a_j e0' w_j`` where
``w_j = Phi (w_{j-1} + a_{j-1} s)``, one pass over the window, and ``sum_m (n - m) r(m)^2``
one pass over the lags.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from joint_observer.core.closed_loop.band import NominalResponse, _joints, _loop, loop_covariance
from joint_observer.core.closed_loop.band import nominal_response as nominal_response_of_classes
from joint_observer.core.compiled import njit
from joint_observer.core.config import (
    ControllerConfig,
    ObserverConfig,
    SimJointConfig,
    make_estimator,
    make_feedback,
    make_simulator,
    parse,
)
from joint_observer.core.estimators import Luenberger, dt_key

Array = NDArray[np.float64]


def nominal_response(sim: SimJointConfig, observer: ObserverConfig,
                     controller: ControllerConfig, *, x0: ArrayLike, x_hat0: ArrayLike,
                     steps: int, delay: int = 0, x_ref: ArrayLike | None = None,
                     u_ff: ArrayLike | None = None, u0: ArrayLike | None = None,
                     skipped: ArrayLike | None = None) -> NominalResponse:
    """:func:`.band.nominal_response`, compiled where it can be (module docstring)."""
    _joints(sim, observer, controller)  # refused as the classes refuse it
    estimator = make_estimator(observer)
    args = {'x0': x0, 'x_hat0': x_hat0, 'steps': steps, 'delay': delay, 'x_ref': x_ref,
            'u_ff': u_ff, 'u0': u0, 'skipped': skipped}
    if not (isinstance(estimator, Luenberger) and not estimator.gate.on
            and _fits(sim, estimator.n_states, args)):  # the classes (and their errors)
        return nominal_response_of_classes(sim, observer, controller, **args)  # type: ignore[arg-type]
    T, N, n = int(steps), len(sim.joints), estimator.n_states
    quiet = np.zeros(N)
    plant = make_simulator(replace(sim, encoder_noise=quiet, process_noise=quiet,
                                   counts_per_revolution=quiet,
                                   x0=np.asarray(x0, dtype=np.float64)))
    law = make_feedback(controller)
    gone = np.zeros(T, dtype=bool) if skipped is None else np.asarray(skipped, dtype=bool)
    dt_ns = round(sim.dt * 1e9)
    published = np.flatnonzero(~gone)
    which = np.full(T, -1, dtype=np.int64)  # the matrices of each update, -1: none
    gaps = np.sort(np.diff(published))  # samples between updates: few distinct ones
    gaps = gaps[np.concatenate(([True], gaps[1:] != gaps[:-1]))] if len(gaps) else gaps
    keys = np.array([dt_key(int(g) * dt_ns) for g in gaps], dtype=np.int64)
    distinct = sorted(set(keys.tolist()))
    if distinct:
        slot = np.searchsorted(distinct, keys)  # of each distinct gap
        which[published[1:]] = slot[np.searchsorted(gaps, np.diff(published))]
    matrices = [estimator._cache.get(key) for key in distinct]  # noqa: SLF001 - its own steps
    F = np.array([m[0] for m in matrices]).reshape(-1, N, n, n)
    Gu = np.array([m[1][:, :, 0] for m in matrices]).reshape(-1, N, n)
    Gy = np.array([m[2][:, :, 0] for m in matrices]).reshape(-1, N, n)
    refs = np.zeros((T, N, n)) if x_ref is None else np.asarray(x_ref, dtype=np.float64)
    ff = np.zeros((T, N)) if u_ff is None else np.asarray(u_ff, dtype=np.float64)
    held = np.zeros(N) if u0 is None else np.asarray(u0, dtype=np.float64)
    x, x_hat, u = _run(plant.Ad, plant.Bd[:, :, 0], law.K, law.effort_min, law.effort_max,
                       plant.x.copy(), np.array(x_hat0, dtype=np.float64), refs, ff,
                       x_ref is not None, u_ff is not None, gone, which, F, Gu, Gy, held,
                       int(delay))
    return NominalResponse(np.arange(T, dtype=np.float64) * sim.dt, x, x_hat, u)


def _fits(sim: SimJointConfig, n: int, args: Mapping[str, object]) -> bool:
    """Whether the arguments are what the classes take, for a plant of n states (no error)."""
    steps, delay = args['steps'], args['delay']
    if not (isinstance(steps, (int, np.integer)) and not isinstance(steps, bool) and steps >= 1
            and isinstance(delay, (int, np.integer)) and not isinstance(delay, bool)
            and delay >= 0):
        return False
    T, N = int(steps), len(sim.joints)
    shapes = {'x0': (N, n), 'x_hat0': (N, n), 'x_ref': (T, N, 2), 'u_ff': (T, N), 'u0': (N,),
              'skipped': (T,)}
    for name, shape in shapes.items():
        value = args[name]
        if value is None:
            if name in ('x0', 'x_hat0'):
                return False
            continue
        array = np.asarray(value)
        if array.shape != shape or (name != 'skipped' and not np.all(np.isfinite(array))):
            return False
    return n == 2 or args['x_ref'] is None


@njit
def _run(Ad: Array, Bd: Array, K: Array, u_min: Array, u_max: Array,  # noqa: C901, PLR0917 - one compiled loop
         x0: Array, x_hat0: Array, refs: Array, ff: Array, has_ref: bool, has_ff: bool,
         gone: NDArray[np.bool_], which: NDArray[np.int64], F: Array, Gu: Array, Gy: Array,
         held: Array, delay: int) -> tuple[Array, Array, Array]:
    """The loop of :func:`.band.nominal_response`, its sums in its order."""
    T, N, n = gone.shape[0], x0.shape[0], x0.shape[1]
    x, x_hat, u = np.empty((T, N, n)), np.empty((T, N, n)), np.empty((T, N))
    commands = np.empty((T, N))
    state, estimate, y = x0.copy(), x_hat0.copy(), np.zeros(N)
    applied = held.copy()
    sent = 0
    for k in range(T):
        x[k] = state
        if not gone[k]:
            if which[k] >= 0:  # x_hat[k] = F x_hat[k-1] + Gu u + Gy y[k-1]
                d = which[k]
                new = np.empty((N, n))
                for i in range(N):
                    for a in range(n):
                        acc = F[d, i, a, 0] * estimate[i, 0]
                        for b in range(1, n):
                            acc = acc + F[d, i, a, b] * estimate[i, b]
                        new[i, a] = (acc + Gu[d, i, a] * applied[i]) + Gy[d, i, a] * y[i]
                estimate = new
            for i in range(N):
                y[i] = state[i, 0]  # the noise-free encoder reads q
                error0 = estimate[i, 0] - refs[k, i, 0] if has_ref else estimate[i, 0]
                acc = K[i, 0] * error0
                for b in range(1, n):
                    error = estimate[i, b] - refs[k, i, b] if has_ref else estimate[i, b]
                    acc = acc + K[i, b] * error
                command = -acc
                if has_ff:
                    command = command + ff[k, i]
                commands[sent, i] = min(max(command, u_min[i]), u_max[i])
            sent += 1
            applied = commands[sent - 1 - delay].copy() if sent > delay else held.copy()
        new_state = np.empty((N, n))
        for i in range(N):
            for a in range(n):
                acc = 0.0
                for b in range(n):
                    acc += Ad[i, a, b] * state[i, b]
                new_state[i, a] = acc + Bd[i, a] * applied[i]
        state = new_state
        x_hat[k] = estimate
        u[k] = applied
    return x, x_hat, u


def tracking_spread(sim: SimJointConfig, observer: ObserverConfig,
                    controller: ControllerConfig, offset: ArrayLike) -> tuple[Array, Array]:
    """Per joint: ``r(0)`` (rad^2) and the mean square's spread over a window (module doc).

    ``offset`` (n, N): the nominal response's distance from the reference over the window.
    The same figures as ``position_autocovariance(..., n)[:, 0]`` and
    ``mean_square_spread(r[j], offset[:, j])`` of :mod:`.band`, in time linear in n (NaN
    spreads for an empty window).
    """
    a = np.asarray(offset, dtype=np.float64)
    Phi = _loop(sim, observer, controller).Phi
    S = loop_covariance(sim, observer, controller)
    r0 = np.array([float(S[j][0, 0]) for j in range(len(sim.joints))])
    spread = np.array([_spread(Phi[j], S[j][:, 0].copy(), np.ascontiguousarray(a[:, j]))
                       if a.shape[0] else np.nan for j in range(len(sim.joints))])
    return r0, spread


@njit
def _spread(Phi: Array, s: Array, a: Array) -> float:
    """The standard deviation of mean((a + dq)^2) (:func:`.band.mean_square_spread`)."""
    n, m = a.shape[0], s.shape[0]
    v = s.copy()
    lagged_squares = 0.0  # sum_{l >= 1} (n - l) r(l)^2
    for lag in range(1, n):
        nxt = np.empty(m)
        for p in range(m):
            acc = 0.0
            for q in range(m):
                acc += Phi[p, q] * v[q]
            nxt[p] = acc
        v = nxt
        lagged_squares += (n - lag) * v[0] * v[0]
    w = np.zeros(m)
    pairs = 0.0  # sum_{i < j} a_i a_j r(j - i)
    squares = a[0] * a[0]
    for j in range(1, n):
        nxt = np.empty(m)
        for p in range(m):
            acc = 0.0
            for q in range(m):
                acc += Phi[p, q] * (w[q] + a[j - 1] * s[q])
            nxt[p] = acc
        w = nxt
        pairs += a[j] * w[0]
        squares += a[j] * a[j]
    r0 = s[0]
    noise = 2.0 * (n * r0 * r0 + 2.0 * lagged_squares)
    cross = 4.0 * (r0 * squares + 2.0 * pairs)
    return float(np.sqrt(max(noise + cross, 0.0)) / n)


def warm() -> None:
    """Compile the two kernels into numba's cache on a tiny loop (``joint-observer compile``)."""
    joint = {'joints': ['a'], 'model': 'damped_joint', 'damping': [0.5], 'gain': [1.0]}
    sim = parse('sim_joint', joint)
    observer = parse('observer', {**joint, 'estimator': 'luenberger', 'observer_gain': [5.0, 6.0]})
    controller = parse('controller', {'joints': ['a'], 'damping': [0.5], 'gain': [1.0],
                                      'feedback_gain': [3.0, 2.0]})
    nominal_response(sim, observer, controller, x0=[[0.5, 0.0]], x_hat0=[[0.0, 0.0]],  # type: ignore[arg-type]
                     steps=4, delay=1, x_ref=np.zeros((4, 1, 2)), skipped=np.zeros(4, dtype=bool))
    tracking_spread(sim, observer, controller, np.zeros((3, 1)))  # type: ignore[arg-type]
