"""The zero-order hold and Van Loan's Qd as compiled loops, to the bit of ``core/exact.py``.

:func:`zoh_into` and :func:`process_noise_into` are :func:`exact.zoh
<joint_observer.core.exact.zoh>` and :func:`~.system.discretize_process_noise` written again
over float64 arrays, operation for operation in the same order (every sum from its first
term to its last, each ``+ - * /`` on its own: no fused multiply-add, no reduction), so that
compiled by numba (:mod:`joint_observer.core.compiled`, which asks for no fast-math) or
interpreted they give the very floats of the Python lists' version. The Kalman kernel calls
them for a dt it has no table slot for (a driver's stamps jittered by its clock bring a new
dt every few messages), so a new dt costs a few microseconds in the compiled step, not the
Python path's 120-220 us. ``test/test_compiled_zoh.py`` checks them against exact's to the
bit.

Each returns False where the Python version raises (a non-finite matrix, a Qd that is not
finite): the caller then leaves the dt to the Python path, which raises its error.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from joint_observer.core.compiled import njit

Array = NDArray[np.float64]


@njit(inline='always')
def _matmul(a: Array, b: Array, out: Array) -> None:
    """Out = a b (out not a or b): each entry summed over k = 0, 1, ... (exact.matmul)."""
    for r in range(a.shape[0]):
        for c in range(b.shape[1]):
            acc = a[r, 0] * b[0, c]
            for k in range(1, a.shape[1]):
                acc += a[r, k] * b[k, c]
            out[r, c] = acc


@njit(inline='always')
def sandwich(A: Array, M: Array, T: Array, out: Array) -> None:
    """Write (A M) A' to out through T (n, n), each sum from its first term on; out may be M."""
    n = M.shape[0]
    for r in range(n):
        for c in range(n):
            acc = A[r, 0] * M[0, c]
            for m in range(1, n):
                acc += A[r, m] * M[m, c]
            T[r, c] = acc
    for r in range(n):
        for c in range(n):
            acc = T[r, 0] * A[c, 0]
            for m in range(1, n):
                acc += T[r, m] * A[c, m]
            out[r, c] = acc


@njit(inline='always')
def _norm1(a: Array) -> float:
    """The largest column sum of |a|, rows summed in order (exact.norm1)."""
    best = 0.0
    for c in range(a.shape[1]):
        s = 0.0
        for r in range(a.shape[0]):
            s += abs(a[r, c])
        if s > best:  # noqa: PLR1730 - Python's max(best, s): best unless s is larger (NaN)
            best = s
    return best


@njit(inline='always')
def _taylor_degree(theta: float) -> int:  # noqa: PLR0911 - exact's table, row by row
    """exact.taylor_degree for theta <= 1/2 (exact._TAYLOR's table)."""
    if theta <= 2.0 ** -20:
        return 3
    if theta <= 2.0 ** -12:
        return 5
    if theta <= 2.0 ** -8:
        return 7
    if theta <= 2.0 ** -5:
        return 9
    if theta <= 2.0 ** -3:
        return 11
    if theta <= 2.0 ** -2:
        return 13
    return 16


@njit
def expm_into(a: Array, e: Array) -> bool:  # noqa: C901 - one flat loop
    """E = e^a (m, m) as exact.expm computes it; False for a non-finite ``a`` (e unset)."""
    m = a.shape[0]
    theta, s = _norm1(a), 0
    if theta - theta != 0.0:
        return False
    factor = 1.0
    while theta > 0.5:
        theta *= 0.5
        factor *= 0.5
        s += 1
    x = a.copy()
    if s:
        for r in range(m):
            for c in range(m):
                x[r, c] = factor * a[r, c]
    for r in range(m):
        for c in range(m):
            e[r, c] = 1.0 if r == c else 0.0
    tmp = np.empty((m, m))
    for k in range(_taylor_degree(theta), 0, -1):  # I + x/1 (I + x/2 (I + ... (I + x/m)))
        _matmul(x, e, tmp)
        inverse = 1.0 / k
        for r in range(m):
            for c in range(m):
                e[r, c] = (1.0 if r == c else 0.0) + inverse * tmp[r, c]
    for _ in range(s):
        _matmul(e, e, tmp)
        e[:, :] = tmp
    return True


@njit
def zoh_into(A: Array, B: Array, dt: float, Ad: Array, Bd: Array) -> bool:
    """Ad (n, n), Bd (n,) of A (n, n), B (n,) (one input) over dt (s), as exact.zoh gives them."""
    n = A.shape[0]
    block = np.zeros((n + 1, n + 1))
    for r in range(n):
        for c in range(n):
            block[r, c] = A[r, c] * dt
        block[r, n] = B[r] * dt
    E = np.empty((n + 1, n + 1))
    if not expm_into(block, E):
        return False
    for r in range(n):
        for c in range(n):
            Ad[r, c] = E[r, c]
        Bd[r] = E[r, n]
    return True


@njit
def process_noise_into(A: Array, Q: Array, dt: float, Qd: Array) -> bool:  # noqa: C901, PLR0912
    """Qd (n, n) of A, Q (n, n) over dt (s), as system.discretize_process_noise gives it.

    Van Loan's block over h = dt / 2^s with |A| h <= 1, doubled s times; False where the
    Python version raises (a block or a Qd that is not finite).
    """
    n = A.shape[0]
    norm, halvings = _norm1(A) * dt, 0
    if norm - norm != 0.0:  # not finite: the halving would not end
        return False
    while norm > 1.0:
        norm *= 0.5
        halvings += 1
    h = dt
    for _ in range(halvings):
        h *= 0.5
    block = np.zeros((2 * n, 2 * n))  # [[-A h, Q h], [0, A' h]]
    for r in range(n):
        for c in range(n):
            block[r, c] = -A[r, c] * h
            block[r, n + c] = Q[r, c] * h
            block[n + r, n + c] = A[c, r] * h
    E = np.empty((2 * n, 2 * n))
    if not expm_into(block, E):
        return False
    Phi = np.empty((n, n))
    F12 = np.empty((n, n))
    for r in range(n):
        for c in range(n):
            Phi[r, c] = E[n + c, n + r]  # F22'
            F12[r, c] = E[r, n + c]
    D = np.empty((n, n))
    _matmul(Phi, F12, D)  # Qd(h) = Phi F12
    PD = np.empty((n, n))
    T = np.empty((n, n))
    for _ in range(halvings):  # Qd(2h) = Qd(h) + Phi Qd(h) Phi', Phi(2h) = Phi(h)^2
        sandwich(Phi, D, PD, T)
        for r in range(n):
            for c in range(n):
                D[r, c] = D[r, c] + T[r, c]
        _matmul(Phi, Phi, T)
        Phi[:, :] = T
    for r in range(n):
        for c in range(n):
            v = 0.5 * (D[r, c] + D[c, r])
            if not np.isfinite(v):
                return False
            Qd[r, c] = v
    return True
