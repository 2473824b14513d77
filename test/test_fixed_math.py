"""joint_observer.core.fixed_math: exp, sin, cos, tanh from basic operations, within their bounds.

The bounds are the module docstring's, in ulp of ``math``'s result (libm: itself within about
half an ulp of the true value); the points are seeded draws and dense grids over the ranges
the docstring states, and the special values.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from joint_observer.core import fixed_math

RNG = np.random.default_rng(19)


def ulps(got: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """|got - reference| in units of the last place of the reference."""
    return np.abs(got - reference) / np.spacing(np.abs(reference))


def reference(fn, x: np.ndarray) -> np.ndarray:
    return np.array([fn(float(v)) for v in x])


def test_exp_within_one_ulp_of_libm_over_its_normal_range():
    x = np.concatenate([RNG.uniform(-708.0, 709.78, 100_000), RNG.uniform(-1.0, 1.0, 50_000),
                        np.linspace(-745.0, 709.78, 50_001), [0.0, 1.0, -1.0, 1e-300]])
    want = reference(math.exp, x)
    normal = want >= np.finfo(np.float64).tiny
    assert ulps(fixed_math.exp(x)[normal], want[normal]).max() <= 1.0


def test_exp_special_values():
    got = fixed_math.exp([np.inf, -np.inf, np.nan, 710.0, -746.0, 0.0, -0.0])
    np.testing.assert_array_equal(got, [np.inf, 0.0, np.nan, np.inf, 0.0, 1.0, 1.0])


@pytest.mark.parametrize(('ours', 'libm'), [(fixed_math.sin, math.sin),
                                             (fixed_math.cos, math.cos)], ids=['sin', 'cos'])
def test_sin_cos_within_1e_16_of_libm_and_one_ulp_away_from_zeros_up_to_ten_thousand(ours, libm):
    x = np.concatenate([RNG.uniform(-1e4, 1e4, 100_000), RNG.uniform(-4.0, 4.0, 100_000),
                        np.linspace(-100.0, 100.0, 100_001), np.arange(-64, 65) * (np.pi / 4)])
    want = reference(libm, x)
    got = ours(x)
    away = np.abs(want) >= 1e-3  # near a zero, libm's reduction uses more bits of pi than ours
    assert ulps(got[away], want[away]).max() <= 1.0
    assert np.abs(got - want).max() <= 1.2e-16


def test_sin_cos_of_nonfinite_are_nan_and_of_zero_exact():
    for fn in (fixed_math.sin, fixed_math.cos):
        assert np.isnan(fn([np.inf, -np.inf, np.nan])).all()
    assert fixed_math.sin(0.0) == 0.0
    assert fixed_math.cos(0.0) == 1.0


def test_tanh_within_two_ulp_of_libm():
    x = np.concatenate([RNG.uniform(-30.0, 30.0, 100_000), RNG.uniform(-1.0, 1.0, 100_000),
                        RNG.normal(0.0, 1e-3, 10_000), np.linspace(-0.7, 0.7, 50_001),
                        [1e-300, -1e-300, 0.625, -0.625, 22.0, 1e300]])
    want = reference(math.tanh, x)
    nonzero = want != 0
    assert ulps(fixed_math.tanh(x)[nonzero], want[nonzero]).max() <= 2.0


def test_tanh_special_values():
    got = fixed_math.tanh([np.inf, -np.inf, np.nan, 0.0, -0.0])
    np.testing.assert_array_equal(got, [1.0, -1.0, np.nan, 0.0, -0.0])
    assert math.copysign(1.0, fixed_math.tanh(-0.0)) == -1.0


def test_scalars_and_shapes_pass_through():
    assert fixed_math.sin(np.zeros((3, 2))).shape == (3, 2)
    assert fixed_math.exp(1.0).shape == ()
    assert fixed_math.exp(1.0) == pytest.approx(math.e, rel=2.3e-16)
