"""Damping d (1/s) and gain b (rad/s^2 per N m) of a joint from positions and effort.

``q'' = -d q' + b u + w``, fitted by least squares on tent-window integrals of the recorded
positions (rad) and effort (N m) at their own stamps (s): no velocity estimate enters.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from joint_observer.core.compiled import njit

Array = NDArray[np.float64]

#: effort explains the acceleration when the windowed fit has at least this R^2
MIN_DYNAMICS_R2 = 0.5


@dataclass(frozen=True)
class Dynamics:
    """d (1/s), b (rad/s^2 per N m), their standard errors, the fit's R^2 and half window (s)."""

    damping: float
    gain: float
    se_damping: float
    se_gain: float
    r2: float
    window: float


@dataclass(frozen=True)
class _Integrals:
    """A run's running integrals, the same for every window: int q dt, int u dt, int u s ds."""

    t: Array
    y: Array
    Iq: Array
    Iu: Array
    Ium: Array


def _integrals(t: Array, y: Array, u: Array) -> _Integrals:
    """The running integrals at each stamp (trapezoids for q; u held over the interval)."""
    Iq, Iu, Ium = np.empty(len(t)), np.empty(len(t)), np.empty(len(t))
    _running_integrals(t, y, u, Iq, Iu, Ium)
    return _Integrals(t, y, Iq, Iu, Ium)


@njit
def _running_integrals(t: Array, y: Array, u: Array, Iq: Array, Iu: Array, Ium: Array
                       ) -> None:
    """Write int q dt, int u dt and int u s ds at each stamp (0 at t[0]) in one pass.

    Each term in the order ``0.5 (q0 + q1) h`` and ``u h mid`` and summed in the stamps'
    order: the floats of numpy's products and cumsum over the whole arrays, without their
    six temporaries of the stream's length (an hour at 1 kHz: 29 MB each).
    """
    aq, au, am = 0.0, 0.0, 0.0
    if len(t):
        Iq[0], Iu[0], Ium[0] = 0.0, 0.0, 0.0
    for k in range(1, len(t)):
        h = t[k] - t[k - 1]
        aq += (y[k] + y[k - 1]) * 0.5 * h
        part = u[k] * h
        au += part
        am += part * ((t[k] + t[k - 1]) * 0.5)
        Iq[k], Iu[k], Ium[k] = aq, au, am


def _window_fit(run: _Integrals, m: int) -> Dynamics | None:
    """Least squares of d and b over non-overlapping windows [t0, t1, t2] of m + m samples.

    For the tent phi (0 at t0 and t2, 1 at t1, linear between) integrating
    ``q'' = -d q' + b u + w`` against phi gives, with only positions and effort::

        (q2 - q1) / W2 - (q1 - q0) / W1 = -d (mean_{t1..t2} q - mean_{t0..t1} q)
                                          + b int(phi u dt) + int(phi w dt)

    (W1, W2 the half windows): mean velocities from position differences, the velocity
    term from position means. The effort is held over the interval that ends at its stamp.
    """
    t, y, Iq, Iu, Ium = run.t, run.y, run.Iq, run.Iu, run.Ium
    windows = len(range(0, len(t) - 2 * m, 2 * m))
    if windows < 10:
        return None
    # the samples i0 = 0, 2m, 4m, ... and i1 = i0 + m, i2 = i0 + 2m: strided views, no copies
    i0, i1, i2 = (slice(k * m, k * m + 2 * m * windows, 2 * m) for k in range(3))
    t0, t1, t2 = t[i0], t[i1], t[i2]
    W1, W2 = t1 - t0, t2 - t1
    lhs = (y[i2] - y[i1]) / W2 - (y[i1] - y[i0]) / W1
    mean_diff = (Iq[i2] - Iq[i1]) / W2 - (Iq[i1] - Iq[i0]) / W1
    rise = ((Ium[i1] - Ium[i0]) - t0 * (Iu[i1] - Iu[i0])) / W1  # int (s - t0) / W1 u ds
    fall = (t2 * (Iu[i2] - Iu[i1]) - (Ium[i2] - Ium[i1])) / W2  # int (t2 - s) / W2 u ds
    X = np.column_stack([-mean_diff, rise + fall])
    coef, _, rank, _ = np.linalg.lstsq(X, lhs, rcond=None)
    if rank < 2:
        return None
    residual = lhs - X @ coef
    dof = len(lhs) - 2
    cov = float(residual @ residual) / dof * np.linalg.inv(X.T @ X)
    total = float(np.sum((lhs - lhs.mean()) ** 2))
    r2 = 1.0 - float(residual @ residual) / total if total > 0 else 0.0
    return Dynamics(damping=float(coef[0]), gain=float(coef[1]),
                    se_damping=math.sqrt(max(cov[0, 0], 0.0)),
                    se_gain=math.sqrt(max(cov[1, 1], 0.0)), r2=r2,
                    window=float(np.median(W1)))


def identify_dynamics(t: ArrayLike, position: ArrayLike, effort: ArrayLike
                      ) -> tuple[Dynamics | None, str]:
    """Damping d and gain b of ``q'' = -d q' + b u + w`` from t (s), positions (rad), effort (N m).

    The tent-window least squares of :func:`_window_fit` at half windows from 4 samples to
    an eighth of the run, geometrically spaced; the one with the least relative standard
    error of b is kept. Positions, not filtered velocities, carry the velocity term: a
    causal filter's velocity lags the effort and a smoother's is shrunk by its model, both
    bias b, while the position means are unbiased and their noise falls as the window grows.
    Returns (None, reason) when effort does not explain the acceleration (R^2 < 0.5).
    """
    tt = np.asarray(t, dtype=np.float64)
    y = np.asarray(position, dtype=np.float64)
    u = np.asarray(effort, dtype=np.float64)
    sizes = np.unique(np.round(np.geomspace(4, max(len(tt) // 8, 4), 10)).astype(int))
    run = _integrals(tt, y, u)  # computed once: each window size reads them
    fits = [fit for m in sizes if (fit := _window_fit(run, int(m))) is not None]
    if not fits:
        return None, f'too few samples for a windowed fit: {len(tt)}'
    best = min(fits, key=lambda f: f.se_gain / abs(f.gain) if f.gain else math.inf)
    if best.r2 < MIN_DYNAMICS_R2:
        return None, f'effort does not explain the acceleration: R^2 = {best.r2:.2f}'
    return best, f'windowed fit, half window {best.window:.3g} s, R^2 = {best.r2:.3f}'
