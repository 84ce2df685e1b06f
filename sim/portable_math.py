"""Transcendental functions that give the same bits on every x86-64 CPU.

NumPy picks the loop of `np.sin`, `np.cos`, `np.arctan2`, `np.tan`, `np.arctan` and `np.power`
at run time by the CPU's features: on an AVX-512 machine (X86_V4) they run Intel SVML code,
on an AVX2 machine (X86_V3) NumPy's own SIMD code (sin, cos) or the C library (arctan2, tan,
power), and the results differ in the last bits. The generator and the simulator turn such
bits into discrete outcomes (a resampled road point more or less, an agent inside or outside a
radius, a collision one step earlier), so the same seed gave other scenes and other rollouts on
another machine. These ufuncs call the C library's double-precision function element by
element from numba-compiled loops (numba's code for plain arithmetic does not change with the
CPU: same bits for x86-64, x86-64-v2, v3 and haswell targets), and round float32 inputs'
results from the double result, so every machine with the same C library gets the same bits.

They cost a scalar call per element (tens of ns), so use them where the values decide
something (generation, world set-up, inverse dynamics), not in a per-step hot loop over
observations. numba uses Intel's SVML in vectorised loops only when `intel-cmplr-lib-rt` is
installed (`numba.config.USING_SVML`), which the project does not depend on; with it, set
`NUMBA_DISABLE_INTEL_SVML=1` for these bits.

Each function takes and returns arrays like its NumPy namesake (float32 in, float32 out;
integers and Python floats as float64).
"""

from __future__ import annotations

import math

import numpy as np
from numba import vectorize

_UNARY = ["float32(float32)", "float64(float64)"]
_BINARY = ["float32(float32, float32)", "float64(float64, float64)"]


@vectorize(_UNARY, cache=True)
def sin(x):
    return math.sin(np.float64(x))


@vectorize(_UNARY, cache=True)
def cos(x):
    return math.cos(np.float64(x))


@vectorize(_UNARY, cache=True)
def tan(x):
    return math.tan(np.float64(x))


@vectorize(_UNARY, cache=True)
def arctan(x):
    return math.atan(np.float64(x))


@vectorize(_BINARY, cache=True)
def arctan2(y, x):
    return math.atan2(np.float64(y), np.float64(x))


def dot2(a, b):
    """a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]: a 2-vector dot product without BLAS, whose
    kernel (and so its rounding) depends on the CPU."""
    a, b = np.asarray(a), np.asarray(b)
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]


def solve2(m, rhs) -> np.ndarray:
    """x with m @ x = rhs for one 2 x 2 matrix, by Cramer's rule (LAPACK's kernels depend on the
    CPU); raises ZeroDivisionError-free: a singular m gives inf or nan like a division."""
    m, rhs = np.asarray(m, np.float64), np.asarray(rhs, np.float64)
    det = m[0, 0] * m[1, 1] - m[0, 1] * m[1, 0]
    return np.array([(rhs[0] * m[1, 1] - m[0, 1] * rhs[1]) / det,
                     (m[0, 0] * rhs[1] - rhs[0] * m[1, 0]) / det])
