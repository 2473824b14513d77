"""The Kalman step of one joint, compiled once and inlined where a filter runs.

Three forward filters take it: the node's and replay's kernel
(:func:`~joint_observer.core.estimators.kalman_kernel.kalman_run`), the smoother's forward
pass (:func:`joint_observer.core.smoothing.rts.forward_pass`) and the identification's
likelihood scan (:func:`joint_observer.core.identification.noise.chain_scan`). Each is one
compiled loop over a stream; these functions are inlined into it (``inline='always'``: no
call is made, the loop stays one compiled body), so the three filters do the same
arithmetic in the same order, the kernel's (every sum in one fixed order, no fused
multiply-add: a bag replays bit for bit on any CPU, see :mod:`joint_observer.core.exact`).

One joint of n states, a scalar reading ``y = C x + v`` with ``C = [1, 0, ...]``::

    x- = Ad x + Bd u                      predict_state
    P- = Ad P Ad' + s Qd                  predict_covariance (s: the scale of Qd, 1 fixed)
    S  = P-[0, 0] + R,   nu = y - x-[0]   (the caller: it judges nu before fusing it)
    G  = P- C' / S (0 where not fused)    update: Joseph form,
    P  = (I - G C) P- (I - G C)' + G R G'
    x  = x- + G nu                        correct_state

The arguments are one joint's arrays (views of the caller's tables and state).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from joint_observer.core.compiled import njit
from joint_observer.core.linear.compiled_zoh import sandwich

Array = NDArray[np.float64]


@njit(inline='always')
def predict_state(Ad: Array, Bd: Array, x: Array, u: float, out: Array) -> None:
    """Out = Ad x + Bd u: Ad (n, n), Bd (n,), x (n,), out (n,) (not x)."""
    n = x.shape[0]
    for r in range(n):
        acc = Ad[r, 0] * x[0]
        for c in range(1, n):
            acc += Ad[r, c] * x[c]
        out[r] = acc + Bd[r] * u


@njit(inline='always')
def predict_covariance(Ad: Array, Qd: Array, scale: float, P: Array, AP: Array, out: Array
                       ) -> None:
    """Write (Ad P) Ad' + Qd scale to out: all (n, n), through AP (n, n); out is not P."""
    sandwich(Ad, P, AP, out)
    for r in range(P.shape[0]):
        for c in range(P.shape[0]):
            out[r, c] += Qd[r, c] * scale


@njit(inline='always')
def joseph(IGC: Array, P: Array, gain: Array, R: float, T: Array) -> None:
    """P = IGC P IGC' + gain gain' R in place, through T (n, n)."""
    sandwich(IGC, P, T, P)
    for r in range(P.shape[0]):
        for c in range(P.shape[0]):
            P[r, c] += gain[r] * gain[c] * R


@njit(inline='always')
def correct_state(x: Array, gain: Array, nu: float) -> None:
    """X = x- + G nu in place (x holds x-)."""
    for r in range(x.shape[0]):
        x[r] += gain[r] * nu


@njit(inline='always')
def update(P: Array, x: Array, nu: float, S: float, R: float, fuse: bool, gain: Array,  # noqa: PLR0917 - the step's arrays, by position
           IGC: Array, T: Array) -> None:
    """The measurement update in place: P holds P-, x holds x-; gain (n,), IGC, T (n, n).

    ``S = P-[0, 0] + R`` and ``nu = y - x-[0]`` are the caller's; where not ``fuse`` (a
    reading rejected or held) G = 0: P stays P- (through the same Joseph arithmetic), x x-.
    """
    n = P.shape[0]
    for r in range(n):  # G = P- C' S^-1, 0 where the reading is not fused
        gain[r] = P[r, 0] / S if fuse else 0.0
    for r in range(n):  # I - G C, C = [1, 0, ...]
        for c in range(n):
            IGC[r, c] = (1.0 if r == c else 0.0) - (gain[r] if c == 0 else 0.0)
    joseph(IGC, P, gain, R, T)
    correct_state(x, gain, nu)
