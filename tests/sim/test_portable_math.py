"""`sim.portable_math` against its plain twin (the C library through Python's `math`, element by
element) and against NumPy's CPU-dispatched ufuncs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim import portable_math as pm

UNARY = {"sin": math.sin, "cos": math.cos, "tan": math.tan, "arctan": math.atan}


def _angles(dtype) -> np.ndarray:
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.uniform(-7, 7, 2000), [0.0, -0.0, np.pi, -np.pi, 1e-9, 50.0]])
    return x.astype(dtype)


def _twin(fn, *arrays) -> np.ndarray:
    # Plain twin: the C library's double function per element, rounded to the input dtype.
    dtype = arrays[0].dtype
    return np.array([fn(*(float(a) for a in args)) for args in zip(*arrays, strict=True)],
                    np.float64).astype(dtype)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("name", sorted(UNARY))
def test_unary_functions_equal_the_c_library_bit_for_bit(name, dtype):
    x = _angles(dtype)
    got = getattr(pm, name)(x)
    assert got.dtype == dtype
    np.testing.assert_array_equal(got, _twin(UNARY[name], x))
    # And NumPy's own loop agrees to a few ulps: the same function, other rounding.
    np.testing.assert_allclose(got, getattr(np, name)(x), rtol=4 * np.finfo(dtype).eps,
                               atol=4 * np.finfo(dtype).eps)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_arctan2_equals_the_c_library_bit_for_bit(dtype):
    y, x = _angles(dtype), _angles(dtype)[::-1].copy()
    got = pm.arctan2(y, x)
    np.testing.assert_array_equal(got, _twin(math.atan2, y, x))
    np.testing.assert_allclose(got, np.arctan2(y, x), rtol=4 * np.finfo(dtype).eps, atol=1e-7)


def test_scalars_and_integers_promote_like_numpy():
    assert pm.cos(0) == 1.0 and pm.cos(0).dtype == np.float64
    assert pm.sin(np.float32(1.0)).dtype == np.float32
    assert pm.arctan2(1.0, 1.0) == math.atan2(1.0, 1.0)


def test_dot2_and_solve2_match_blas_and_lapack():
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(5, 3, 2)), rng.normal(size=(5, 3, 2))
    np.testing.assert_allclose(pm.dot2(a, b), np.einsum("...d,...d->...", a, b), rtol=1e-12)
    m, rhs = np.array([[2.0, -1.0], [0.5, 3.0]]), np.array([1.0, -4.0])
    np.testing.assert_allclose(pm.solve2(m, rhs), np.linalg.solve(m, rhs), rtol=1e-12)
    # Worked by hand: 2x - y = 1, 0.5x + 3y = -4 -> det 6.5, x = -1/6.5, y = -8.5/6.5.
    np.testing.assert_allclose(pm.solve2(m, rhs), [-1 / 6.5, -8.5 / 6.5], rtol=1e-12)
