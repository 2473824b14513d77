"""Fixed-order IEEE arithmetic for small dense matrices: the same bits on every machine.

Every float of the estimate path and of the control law (the discretization at each dt,
Van Loan's Qd, the steady-state Kalman gain, pole placement, the steps) is computed here,
or by the same rule, so that a bag replays bit for bit on any CPU and any Python:

- only IEEE basic operations (+ - * /) on Python floats (doubles, each operation
  correctly rounded, never fused into a multiply-add), in one fixed order written out
  below: no BLAS or LAPACK (whose kernel, chosen per CPU, sums in its own order with
  fused multiply-adds), no numpy reduction (sum, dot, matmul, einsum: their loop is
  dispatched per CPU and may sum in another order), no libm function (glibc picks an
  FMA variant per CPU, and its results are not correctly rounded), and not Python's
  built-in ``sum`` of floats (compensated since Python 3.12, plain before);
- elementwise numpy ``+ - * /`` on float64 arrays are allowed (:func:`bmm`, :func:`bmv`):
  each element is one correctly rounded operation whatever the SIMD width, and the
  order of a sum is the order of the calls;
- a transcendental is written with basic operations (:func:`sin`, :func:`cos`): the
  matrix exponential is a Taylor polynomial, so no scalar ``exp`` is needed at all.

The matrices are lists of rows of Python floats (:func:`mat` and :func:`array` convert).
They are the small systems of a joint (n <= 3 states typically, 2n for Van Loan): the
cost is a few hundred microseconds per dt, and every caller caches per dt.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from joint_observer.core.errors import ModelError

Mat = list[list[float]]
Array = NDArray[np.float64]


# -- conversions and elementary matrices -------------------------------------------------------
def mat(a: ArrayLike) -> Mat:
    """A 2-D array as a list of rows of Python floats."""
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim != 2:
        msg = f'expected a matrix; found shape {arr.shape}'
        raise ModelError(msg)
    rows: Mat = arr.tolist()
    return rows


def array(m: Mat) -> Array:
    """A list of rows as a float64 array (r, c)."""
    cols = len(m[0]) if m else 0
    return np.array(m, dtype=np.float64).reshape(len(m), cols)


def eye(n: int) -> Mat:
    """The identity (n, n)."""
    return [[1.0 if r == c else 0.0 for c in range(n)] for r in range(n)]


def transpose(a: Mat) -> Mat:
    """A'."""
    return [list(col) for col in zip(*a, strict=True)]


def add(a: Mat, b: Mat) -> Mat:
    """A + b."""
    return [[x + y for x, y in zip(ra, rb, strict=True)] for ra, rb in zip(a, b, strict=True)]


def sub(a: Mat, b: Mat) -> Mat:
    """A - b."""
    return [[x - y for x, y in zip(ra, rb, strict=True)] for ra, rb in zip(a, b, strict=True)]


def scale(s: float, a: Mat) -> Mat:
    """S a."""
    return [[s * x for x in row] for row in a]


def symmetric(a: Mat) -> Mat:
    """(a + a') / 2."""
    return [[0.5 * (a[r][c] + a[c][r]) for c in range(len(a))] for r in range(len(a))]


def dot(u: Sequence[float], v: Sequence[float]) -> float:
    """U . v summed from the first term to the last."""
    acc = u[0] * v[0]
    for k in range(1, len(u)):
        acc += u[k] * v[k]
    return acc


def matmul(a: Mat, b: Mat) -> Mat:
    """A b: each entry summed over k = 0, 1, ... in that order."""
    cols = transpose(b)
    return [[dot(row, col) for col in cols] for row in a]


def norm1(a: Mat) -> float:
    """The 1-norm (largest column sum of |a|), rows summed in order."""
    best = 0.0
    for c in range(len(a[0])):
        s = 0.0
        for row in a:
            s += abs(row[c])
        best = max(best, s)
    return best


def max_abs(a: Mat) -> float:
    """The largest |entry|."""
    best = 0.0
    for row in a:
        for x in row:
            best = max(best, abs(x))
    return best


def finite(a: Mat) -> bool:
    """Whether every entry is finite (x - x is 0 only for a finite x)."""
    return all(x - x == 0.0 for row in a for x in row)


# -- linear systems ----------------------------------------------------------------------------
def solve(a: Mat, b: Mat) -> Mat:
    """X with ``a X = b`` by Gauss-Jordan elimination with partial pivoting.

    The pivot is the first largest |entry| of its column (a choice made on the same bits
    everywhere). Raises ModelError for a pivot of zero (a singular ``a``); a non-finite
    entry gives a non-finite X.
    """
    n = len(a)
    m = [list(ra) + list(rb) for ra, rb in zip(a, b, strict=True)]
    width = len(m[0])
    for k in range(n):
        p = k
        for i in range(k + 1, n):
            if abs(m[i][k]) > abs(m[p][k]):
                p = i
        pivot = m[p][k]
        if pivot == 0.0:
            msg = 'singular matrix in a linear solve'
            raise ModelError(msg)
        m[k], m[p] = m[p], m[k]
        row = m[k]
        for j in range(k, width):
            row[j] = row[j] / pivot
        for i in range(n):
            if i != k:
                f = m[i][k]
                if f != 0.0:
                    other = m[i]
                    for j in range(k, width):
                        other[j] = other[j] - f * row[j]
    return [r[n:] for r in m]


# -- the matrix exponential ---------------------------------------------------------------------
#: Taylor degrees by the scaled norm theta <= 1/2: the first degree m whose remainder bound
#: theta^(m+1) / (m+1)! (times e^theta < 2) is below 2^-56 at the table's theta
_TAYLOR: tuple[tuple[float, int], ...] = ((2.0 ** -20, 3), (2.0 ** -12, 5), (2.0 ** -8, 7),
                                          (2.0 ** -5, 9), (2.0 ** -3, 11), (2.0 ** -2, 13),
                                          (0.5, 16))


def taylor_degree(theta: float) -> int:
    """The Taylor degree :func:`expm` uses for a matrix of 1-norm ``theta`` <= 1/2."""
    for bound, degree in _TAYLOR:
        if theta <= bound:
            return degree
    msg = f'taylor_degree: theta = {theta!r} > 1/2'
    raise ValueError(msg)


def expm(a: Mat) -> Mat:
    """e^a by scaling and squaring a Taylor polynomial.

    ``a`` is halved s times until its 1-norm theta is <= 1/2 (exact: a power of two), the
    Taylor polynomial of degree :func:`taylor_degree` (theta) is summed by Horner's rule
    (truncation below 2^-56 relative), and squared s times.
    """
    n = len(a)
    theta, s = norm1(a), 0
    if theta - theta != 0.0:
        msg = 'expm of a non-finite matrix'
        raise ModelError(msg)
    factor = 1.0
    while theta > 0.5:
        theta *= 0.5
        factor *= 0.5
        s += 1
    x = scale(factor, a) if s else a
    identity = eye(n)
    e = identity
    for k in range(taylor_degree(theta), 0, -1):  # I + x/1 (I + x/2 (I + ... (I + x/m)))
        e = add(identity, scale(1.0 / k, matmul(x, e)))
    for _ in range(s):
        e = matmul(e, e)
    return e


def zoh(A: Mat, B: Mat, dt: float) -> tuple[Mat, Mat]:
    """(Ad, Bd) with ``[[Ad, Bd], [0, I]] = expm([[A, B], [0, 0]] dt)``."""
    n, m = len(A), len(B[0])
    block = [[x * dt for x in ra] + [x * dt for x in rb] for ra, rb in zip(A, B, strict=True)]
    block += [[0.0] * (n + m) for _ in range(m)]
    E = expm(block)
    return [row[:n] for row in E[:n]], [row[n:] for row in E[:n]]


def van_loan(A: Mat, Q: Mat, h: float) -> tuple[Mat, Mat]:
    """(Phi, Qd) over h: ``Phi = e^(A h)``, ``Qd = int_0^h e^(A s) Q e^(A s)' ds``.

    Van Loan's block ``expm([[-A, Q], [0, A']] h) = [[., F12], [0, F22]]`` gives
    ``Phi = F22'`` and ``Qd = Phi F12``.
    """
    n = len(A)
    At = transpose(A)
    block = [[-x * h for x in A[r]] + [x * h for x in Q[r]] for r in range(n)]
    block += [[0.0] * n + [x * h for x in At[r]] for r in range(n)]
    E = expm(block)
    Phi = transpose([row[n:] for row in E[n:]])
    return Phi, matmul(Phi, [row[n:] for row in E[:n]])


# -- polynomials and pole placement --------------------------------------------------------------
def poly_from_roots(roots: Sequence[complex]) -> list[float]:
    """[1, c1, ..., cn] of ``prod (s - r)`` for real roots and conjugate pairs.

    A pair enters as ``s^2 - 2 Re(r) s + |r|^2`` at its root of positive imaginary part
    (the conjugate, of negative imaginary part, is skipped); the factors are multiplied
    in the order of ``roots``.
    """
    coeffs = [1.0]
    for r in roots:
        re, im = float(r.real), float(r.imag)
        if im < 0.0:
            continue
        factor = [1.0, -re] if im == 0.0 else [1.0, -2.0 * re, re * re + im * im]
        out = [0.0] * (len(coeffs) + len(factor) - 1)
        for i, c in enumerate(coeffs):
            for j, f in enumerate(factor):
                out[i + j] = out[i + j] + c * f
        coeffs = out
    return coeffs


def charpoly(a: Mat) -> list[float]:
    """[1, c1, ..., cn] of ``det(s I - a)`` by the Faddeev-LeVerrier recursion.

    ``M_1 = I``, ``c_k = -tr(a M_k) / k``, ``M_(k+1) = a M_k + c_k I``.
    """
    n = len(a)
    coeffs = [1.0]
    M = eye(n)
    for k in range(1, n + 1):
        AM = matmul(a, M)
        tr = AM[0][0]
        for i in range(1, n):
            tr += AM[i][i]
        c = -tr / k
        coeffs.append(c)
        M = [[AM[r][q] + (c if r == q else 0.0) for q in range(n)] for r in range(n)]
    return coeffs


def polyvalm(coeffs: Sequence[float], a: Mat) -> Mat:
    """``a^n + c1 a^(n-1) + ... + cn I`` by Horner's rule."""
    n = len(a)
    phi = [[0.0] * n for _ in range(n)]
    for c in coeffs:
        phi = matmul(phi, a)
        for i in range(n):
            phi[i][i] = phi[i][i] + c
    return phi


def controllability(A: Mat, B: Mat) -> Mat:
    """``[B, A B, ..., A^(n-1) B]`` (n, n m)."""
    cols = [B]
    for _ in range(len(A) - 1):
        cols.append(matmul(A, cols[-1]))
    return [[x for block in cols for x in block[r]] for r in range(len(A))]


def ackermann(A: Mat, B: Mat, coeffs: Sequence[float]) -> Mat:
    """K (1, n) with ``det(s I - (A - B K)) = s^n + c1 s^(n-1) + ... + cn`` for one input.

    Ackermann's formula ``K = e_n' Ctrb^-1 phi(A)``, ``coeffs = [1, c1, ..., cn]``.
    """
    return [solve(controllability(A, B), polyvalm(coeffs, A))[-1]]


# -- the discrete algebraic Riccati equation -----------------------------------------------------
#: SDA stops once an iteration moves H by no more than this, relative to its largest entry
DARE_RTOL = 1e-14
DARE_MAX_ITERATIONS = 64


def dare(a: Mat, b: Mat, q: Mat, r: Mat) -> Mat:
    """X of ``X = a' X a - a' X b (r + b' X b)^-1 b' X a + q`` (scipy's solve_discrete_are).

    The structure-preserving doubling algorithm: ``A_0 = a``, ``G_0 = b r^-1 b'``,
    ``H_0 = q``, and with ``W_k = I + G_k H_k``::

        A_(k+1) = A_k W_k^-1 A_k
        G_(k+1) = G_k + A_k W_k^-1 G_k A_k'
        H_(k+1) = H_k + A_k' H_k W_k^-1 A_k      -> X, quadratically

    until H moves by no more than :data:`DARE_RTOL` of its largest entry. Whether X is
    stabilizing, and finite (the iterate where one leaves the finite numbers is
    returned), is the caller's test. Raises ModelError when the iteration does not
    converge in :data:`DARE_MAX_ITERATIONS`.
    """
    n = len(a)
    A, G, H = a, symmetric(matmul(b, solve(r, transpose(b)))), symmetric(q)
    identity = eye(n)
    for _ in range(DARE_MAX_ITERATIONS):
        W = add(identity, matmul(G, H))
        WA, WG = solve(W, A), solve(W, G)
        At = transpose(A)
        H_new = symmetric(add(H, matmul(At, matmul(H, WA))))
        G = symmetric(add(G, matmul(matmul(A, WG), At)))
        A = matmul(A, WA)
        if not (finite(H_new) and finite(G) and finite(A)):
            return H_new
        change = max_abs(sub(H_new, H))
        H = H_new
        if change <= DARE_RTOL * max_abs(H):
            return H
    msg = 'the doubling iteration did not converge'
    raise ModelError(msg)


# -- batched products by elementwise numpy operations ------------------------------------------
def bmm(a: Array, b: Array) -> Array:
    """A @ b for stacks (N, r, k) @ (N, k, c), each entry summed over k in order."""
    out: Array = a[:, :, 0, None] * b[:, None, 0, :]
    for k in range(1, a.shape[2]):
        out = out + a[:, :, k, None] * b[:, None, k, :]
    return out


def bmv(a: Array, v: Array) -> Array:
    """A @ v for (N, r, k) @ (N, k) -> (N, r), each entry summed over k in order."""
    out: Array = a[:, :, 0] * v[:, 0, None]
    for k in range(1, a.shape[2]):
        out = out + a[:, :, k] * v[:, k, None]
    return out


def rowdot(a: Array, b: Array) -> Array:
    """``sum_k a[:, k] b[:, k]`` (N,) for (N, k) arrays, summed over k in order."""
    out: Array = a[:, 0] * b[:, 0]
    for k in range(1, a.shape[1]):
        out = out + a[:, k] * b[:, k]
    return out


# -- sine and cosine ------------------------------------------------------------------------------
# pi/2 in three parts of 33 bits (fdlibm's pio2_1, pio2_2, pio2_3): k times each is exact for
# |k| < 2^20, so x - k pi/2 is reduced to within 1e-16 of its exact value
_PIO2_1 = 1.57079632673412561417e+00
_PIO2_2 = 6.07710050630396597660e-11
_PIO2_3 = 2.02226624871116645580e-21
_TWO_OVER_PI = 6.36619772367581382433e-01
#: |x| beyond which the reduction is not exact: sin and cos refuse it
TRIG_LIMIT = 2.0 ** 19 * _PIO2_1
# Taylor coefficients 1/k!, the series cut where (pi/4)^k / k! < 2^-60
_SIN = tuple((1.0 if j % 2 == 0 else -1.0) / float(_f) for j, _f in enumerate(
    (1, 6, 120, 5040, 362880, 39916800, 6227020800, 1307674368000, 355687428096000,
     121645100408832000)))
_COS = tuple((1.0 if j % 2 == 0 else -1.0) / float(_f) for j, _f in enumerate(
    (1, 2, 24, 720, 40320, 3628800, 479001600, 87178291200, 20922789888000,
     6402373705728000, 2432902008176640000)))


def _reduce(x: float) -> tuple[int, float]:
    """(k mod 4, r) with ``x = k pi/2 + r``, |r| <= pi/4 (to rounding)."""
    if not abs(x) < TRIG_LIMIT:
        msg = f'sin/cos: |x| must be < {TRIG_LIMIT:.6g} (rad); found {x!r}'
        raise ModelError(msg)
    k = round(x * _TWO_OVER_PI)
    kf = float(k)
    r = ((x - kf * _PIO2_1) - kf * _PIO2_2) - kf * _PIO2_3
    return k % 4, r


def _series(coeffs: tuple[float, ...], r2: float) -> float:
    acc = coeffs[-1]
    for c in reversed(coeffs[:-1]):
        acc = c + r2 * acc
    return acc


def _sin_r(r: float) -> float:
    return r * _series(_SIN, r * r)


def _cos_r(r: float) -> float:
    return _series(_COS, r * r)


def sincos(x: float) -> tuple[float, float]:
    """(sin x, cos x) of one reduction: the values of :func:`sin` and :func:`cos`."""
    k, r = _reduce(x)
    s, c = _sin_r(r), _cos_r(r)
    return ((s, c), (c, -s), (-s, -c), (-c, s))[k]


def sin(x: float) -> float:
    """Sin x from basic operations: within 2 ulp of 1 of math.sin for |x| < TRIG_LIMIT."""
    k, r = _reduce(x)
    return (_sin_r(r), _cos_r(r), -_sin_r(r), -_cos_r(r))[k]


def cos(x: float) -> float:
    """Cos x from basic operations: within 2 ulp of 1 of math.cos for |x| < TRIG_LIMIT."""
    k, r = _reduce(x)
    return (_cos_r(r), -_sin_r(r), -_cos_r(r), _sin_r(r))[k]
