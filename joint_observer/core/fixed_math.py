"""exp, sin, cos and tanh whose every bit is the same on every machine.

numpy's ``np.exp``, ``np.sin``, ``np.cos``, ``np.tanh`` (and ``**`` to a power other than
2) run loops chosen per CPU at import (AVX2, AVX-512, SVML, ...), and libm's differ per
library and build: their last bits depend on the machine. These are written with IEEE
basic operations only (``+ - * /`` elementwise on float64 arrays, which are correctly
rounded on every machine, each a separate rounding: numpy fuses no multiply-add), in one
fixed order, plus exact operations (``np.rint``, ``np.ldexp``, comparisons, selection). So
they give the same bits everywhere; ``scripts/make_robot_bags.py`` uses them so that its
bags are the same bytes on every machine.

The algorithms are fdlibm's (Sun, 1993: the polynomials of ``e_exp.c``, ``k_sin.c`` and
``k_cos.c``, Cody-Waite range reduction) and Cephes' rational tanh for small arguments. The
error bounds, checked against ``math`` in test/test_fixed_math.py:

- :func:`exp`: within 1 ulp of ``math.exp`` for -745 <= x <= 709.78 (results above the
  smallest normal number);
- :func:`sin`, :func:`cos`: within 1.2e-16 absolute of ``math.sin``, ``math.cos`` for
  |x| <= 1e4, and within 1 ulp where the result is 1e-3 or more in size; the range
  reduction uses 86 bits of pi/2 (Cody-Waite, no Payne-Hanek), so near a zero of sin or
  cos the relative error is larger, and the absolute error grows with |x| beyond 1e4: not
  meant for huge arguments;
- :func:`tanh`: within 2 ulp of ``math.tanh`` for every finite x.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]

# exp: x = k ln2 + r, |r| <= ln2 / 2; ln2 split so that k * LN2_HI is exact for |k| < 2^20
LN2_HI = 6.93147180369123816490e-01
LN2_LO = 1.90821492927058770002e-10
INV_LN2 = 1.44269504088896338700e+00
EXP_P = (1.66666666666666019037e-01, -2.77777777770155933842e-03, 6.61375632143793436117e-05,
         -1.65339022054652515390e-06, 4.13813679705723846039e-08)
EXP_MAX, EXP_MIN = 709.782712893383973096, -745.13321910194110842  # overflow, underflow to 0

# sin, cos: x = k pi/2 + r, |r| <= pi/4; PIO2_1 has 33 bits, so k * PIO2_1 is exact
PIO2_1 = 1.57079632673412561417e+00
PIO2_1T = 6.07710050650619224932e-11
INV_PIO2 = 6.36619772367581382433e-01
SIN_S = (-1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04,
         2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10)
COS_C = (4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05,
         -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11)

# tanh for |x| < 0.625: x + x z P(z) / Q(z), z = x^2 (Cephes), Q monic
TANH_SMALL = 0.625
TANH_P = (-9.64399179425052238628e-01, -9.92877231001918586564e+01, -1.61468768441708447952e+03)
TANH_Q = (1.12811678491632931402e+02, 2.23548839060100448583e+03, 4.84406305325125486048e+03)
TANH_ONE = 22.0  # tanh(x) rounds to 1 beyond


def _horner(z: Array, coefficients: tuple[float, ...]) -> Array:
    """c0 + z (c1 + z (c2 + ...)), innermost first: a fixed order of roundings."""
    acc = np.full_like(z, coefficients[-1])
    for c in reversed(coefficients[:-1]):
        acc = c + z * acc
    return acc


def _as_array(x: ArrayLike) -> Array:
    return np.array(x, dtype=np.float64, copy=True)


def exp(x: ArrayLike) -> Array:
    """e^x, elementwise (inf above 709.78, 0 below -745.13, NaN for NaN)."""
    x = _as_array(x)
    clipped = np.clip(np.where(np.isfinite(x), x, 0.0), -746.0, 710.0)
    k = np.rint(clipped * INV_LN2)
    hi = clipped - k * LN2_HI
    lo = k * LN2_LO
    r = hi - lo
    z = r * r
    c = r - z * _horner(z, EXP_P)
    y = 1.0 - ((lo - (r * c) / (2.0 - c)) - hi)
    # 2^k in two exact halves: k alone can overflow ldexp's result near the range ends
    half = np.trunc(k / 2.0)
    with np.errstate(over='ignore'):  # beyond EXP_MAX: inf, as below
        out = np.ldexp(np.ldexp(y, half.astype(np.int64)), (k - half).astype(np.int64))
    out = np.where(x > EXP_MAX, np.inf, np.where(x < EXP_MIN, 0.0, out))
    out = np.where(np.isnan(x), np.nan, out)
    return np.where(x == -np.inf, 0.0, out)


def _reduce(x: Array) -> tuple[Array, NDArray[np.int64]]:
    """The reduced argument r = x - k pi/2 with |r| <= pi/4 (about), and k mod 4."""
    k = np.rint(x * INV_PIO2)
    r = (x - k * PIO2_1) - k * PIO2_1T
    return r, np.mod(k, 4.0).astype(np.int64)


def _kernel_sin(r: Array) -> Array:
    z = r * r
    return r + (z * r) * (SIN_S[0] + z * _horner(z, SIN_S[1:]))


def _kernel_cos(r: Array) -> Array:
    z = r * r
    hz = 0.5 * z
    w = 1.0 - hz
    return w + (((1.0 - w) - hz) + z * (z * _horner(z, COS_C)))


def sin(x: ArrayLike) -> Array:
    """The sine of x (rad), elementwise; NaN for an infinite or NaN x."""
    x = _as_array(x)
    r, quadrant = _reduce(np.where(np.isfinite(x), x, 0.0))
    s, c = _kernel_sin(r), _kernel_cos(r)
    out = np.choose(quadrant, [s, c, -s, -c])
    return np.where(np.isfinite(x), out, np.nan)


def cos(x: ArrayLike) -> Array:
    """The cosine of x (rad), elementwise; NaN for an infinite or NaN x."""
    x = _as_array(x)
    r, quadrant = _reduce(np.where(np.isfinite(x), x, 0.0))
    s, c = _kernel_sin(r), _kernel_cos(r)
    out = np.choose(quadrant, [c, -s, -c, s])
    return np.where(np.isfinite(x), out, np.nan)


def tanh(x: ArrayLike) -> Array:
    """The hyperbolic tangent of x, elementwise (NaN for NaN)."""
    x = _as_array(x)
    a = np.abs(x)
    small = np.minimum(a, TANH_SMALL)
    z = small * small
    q = TANH_Q[2] + z * (TANH_Q[1] + z * (TANH_Q[0] + z))
    near = small + small * (z * _horner(z, TANH_P[::-1]) / q)
    far = 1.0 - 2.0 / (exp(2.0 * np.minimum(a, TANH_ONE)) + 1.0)
    out = np.where(a < TANH_SMALL, near, np.where(a < TANH_ONE, far, 1.0))
    return np.where(np.isnan(x), np.nan, np.copysign(out, x))
