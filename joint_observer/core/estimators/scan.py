"""The fixed-dt recursion of the linear time-invariant estimators, for whole arrays at once.

``x[k] = M x[k-1] + N z[k]`` scanned in blocks (:func:`lti_scan`, :func:`lti_scan_joints`):
what ``batch`` runs for a constant-dt stream of a Luenberger observer or a Kalman filter
with a fixed gain.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def lti_scan(M: Array, N: Array, Z: Array, x0: Array, block: int = 32) -> Array:
    """Run ``x[k] = M x[k-1] + N z[k]`` for k = 1..T from ``x[0] = x0``; returns (T, n).

    Blocked: within a block of S samples ``x[i] = M^i x_start + sum_{j<=i} M^(i-j) b[j]``,
    the sums stepped for all blocks at once; the block starts obey the same kind of
    recursion (``x_start[k+1] = M^S x_start[k] + c[k]``) and are scanned the same way. The
    sums have at most S terms, so the result agrees with the step-by-step loop to rounding,
    whatever the pole locations, repeated ones included. See :func:`lti_scan_joints`.
    """
    Z = np.asarray(Z, dtype=np.float64)
    inputs = [Z[:, c:c + 1] for c in range(Z.shape[1])]
    return lti_scan_joints(M[None], N[None], inputs, np.asarray(x0)[None], block)[:, 0]


def lti_scan_joints(M: Array, N: Array | None, inputs: Sequence[Array], x0: Array,
                    block: int = 32) -> Array:
    """:func:`lti_scan` for J systems at once: ``x_j[k] = M_j x_j[k-1] + N_j z_j[k]``.

    Args:
        M: (J, n, n).
        N: (J, n, m), or None for the identity (then m = n).
        inputs: the m input channels, each (T, J): ``z_j[k] = [c[k, j] for c in inputs]``.
        x0: (J, n), the states before the first sample.
        block: samples per block S.

    Returns:
        x (T, J, n) for k = 1..T.

    Only elementwise array operations, each over all T J samples of a block position
    (no matrix products of T-long arrays, so no BLAS threads: the speed does not depend
    on a contended thread pool).
    """
    J, n = M.shape[0], M.shape[1]
    T = inputs[0].shape[0] if inputs else 0
    if T == 0:
        return np.empty((0, J, n))
    S = max(1, min(block, T))
    nb = -(-T // S)
    channels = [_to_lanes(z, S, nb) for z in inputs]  # channel[i, j, k] = z[k S + i, j]
    X = np.empty((S, n, J, nb))  # X[i, a, j, k]: state a of system j at sample k S + i
    for a in range(n):  # b = N z
        if N is None:
            X[:, a] = channels[a]
        else:
            np.multiply(N[:, a, 0, None], channels[0], out=X[:, a])
            for c in range(1, len(channels)):
                X[:, a] += N[:, a, c, None] * channels[c]
    tmp = np.empty((J, nb))
    for i in range(1, S):  # within each block, from a zero start: c[i] = M c[i-1] + b[i]
        _add_product(M, X[i - 1], X[i], tmp)
    P = np.empty((S + 1, J, n, n))  # P[i] = M^i
    P[0] = np.eye(n)
    for i in range(1, S + 1):
        P[i] = M @ P[i - 1]
    starts = _block_starts(P[S], X[S - 1], x0, block)
    for i in range(S):  # x[k S + i] = M^(i+1) x_start[k] + c[k, i]
        _add_product(P[i + 1], starts, X[i], tmp)
    return _from_lanes(X, T)


def _add_product(M: Array, v: Array, out: Array, tmp: Array) -> None:
    """``out[:, j, k] += M_j v[:, j, k]`` for M (J, n, n), v and out (n, J, nb); tmp (J, nb)."""
    for a in range(M.shape[1]):
        for c in range(M.shape[2]):
            np.multiply(M[:, a, c, None], v[c], out=tmp)
            out[a] += tmp


def _block_starts(MS: Array, last: Array, x0: Array, block: int) -> Array:
    """States before each block, (n, J, nb): ``x_start[k+1] = M^S x_start[k] + last[:, :, k]``."""
    n, _, nb = last.shape
    starts = np.empty(last.shape)
    starts[:, :, 0] = np.asarray(x0, dtype=np.float64).T
    if nb > 4 * block:  # many blocks: scanned the same way, blocked
        rest = lti_scan_joints(MS, None, [last[a, :, :-1].T for a in range(n)], x0, block)
        starts[:, :, 1:] = rest.transpose(2, 1, 0)
    else:
        for k in range(1, nb):
            starts[:, :, k] = np.einsum('jac,cj->aj', MS, starts[:, :, k - 1]) + last[:, :, k - 1]
    return starts


_LANE_CHUNK = 128  # blocks per copy in the lane transposes: the chunk stays in cache


def _to_lanes(z: Array, S: int, nb: int) -> Array:
    """(T, J) as (S, J, nb) with ``out[i, j, k] = z[k S + i, j]``, zero past T."""
    T, J = z.shape
    padded = np.zeros((nb * S, J))
    padded[:T] = z
    blocks = padded.reshape(nb, S, J)
    out = np.empty((S, J, nb))
    for k in range(0, nb, _LANE_CHUNK):  # a transposing copy chunk by chunk, in cache
        out[:, :, k:k + _LANE_CHUNK] = blocks[k:k + _LANE_CHUNK].transpose(1, 2, 0)
    return out


def _from_lanes(X: Array, T: int) -> Array:
    """(S, n, J, nb) lanes back to (T, J, n) in sample order (the inverse of _to_lanes)."""
    S, n, J, nb = X.shape
    out = np.empty((nb, S, J, n))
    for k in range(0, nb, _LANE_CHUNK):
        out[k:k + _LANE_CHUNK] = X[:, :, :, k:k + _LANE_CHUNK].transpose(3, 0, 2, 1)
    return out.reshape(nb * S, J, n)[:T]
