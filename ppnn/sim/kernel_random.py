"""Per-proton random streams of the numba kernels: SplitMix64 uniforms and normals.

Every proton has its own SplitMix64 state seeded by ``mix64(mix64(seed) ^ (global_index * C_IDX))``
(``GOLDEN`` is the increment), so results depend only on (seed, global proton index).
:func:`uniform` gives (0, 1) doubles, :func:`normal2` a pair of standard normals
(Box-Muller), :func:`normal` one standard normal (ziggurat, 128 layers).  All are
``inline='always'`` numba functions taking a one-element uint64 state array.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, uint64

__all__ = [
    "TWO_PI",
    "INV_SQRT3",
    "GOLDEN",
    "C_IDX",
    "mix64",
    "uniform",
    "normal2",
    "normal",
]


TWO_PI = 2.0 * math.pi
INV_SQRT3 = 1.0 / math.sqrt(3.0)

GOLDEN = uint64(0x9E3779B97F4A7C15)
_M1 = uint64(0xBF58476D1CE4E5B9)
_M2 = uint64(0x94D049BB133111EB)
C_IDX = uint64(0xD1B54A32D192ED03)


@njit(inline="always", cache=True)
def mix64(z):
    """SplitMix64's finaliser: a uint64 mixed into a well-distributed uint64."""
    z = (z ^ (z >> uint64(30))) * _M1
    z = (z ^ (z >> uint64(27))) * _M2
    return z ^ (z >> uint64(31))


@njit(inline="always", cache=True)
def uniform(st):
    """(new state, u in (0, 1))."""
    st = st + GOLDEN
    z = mix64(st)
    return st, ((z >> uint64(11)) + 0.5) * (1.0 / 9007199254740992.0)


@njit(inline="always", cache=True)
def normal2(st):
    """(new state, n1, n2): two standard normals (Marsaglia polar method: no trigonometry)."""
    while True:
        st = st + GOLDEN
        z = mix64(st)
        a = ((z >> uint64(11)) + 0.5) * (2.0 / 9007199254740992.0) - 1.0
        st = st + GOLDEN
        z = mix64(st)
        b = ((z >> uint64(11)) + 0.5) * (2.0 / 9007199254740992.0) - 1.0
        r2 = a * a + b * b
        if r2 < 1.0 and r2 > 0.0:
            f = math.sqrt(-2.0 * math.log(r2) / r2)
            return st, a * f, b * f


def _ziggurat_tables(c: int = 128, r: float = 3.442619855899, v: float = 9.91256303526217e-3):
    """Marsaglia-Tsang ziggurat for the standard normal, 128 layers (Doornik 2005, "An improved
    ziggurat method to generate normal random samples"): layer abscissae x (c+1,) and ratios x[i+1]/x[i]."""
    x = np.zeros(c + 1)
    x[0] = v / math.exp(-0.5 * r * r)
    x[1] = r
    for k in range(2, c):
        x[k] = math.sqrt(-2.0 * math.log(v / x[k - 1] + math.exp(-0.5 * x[k - 1] ** 2)))
    x[c] = 0.0
    return x, x[1:] / x[:-1]


_ZIG_X, _ZIG_R = _ziggurat_tables()
_ZIG_TAIL = 3.442619855899


@njit(inline="always", cache=True)
def normal(st):
    """(new state, n): one standard normal (ziggurat; one 64-bit draw in 98.8 % of calls)."""
    while True:
        st = st + GOLDEN
        z = mix64(st)
        k = int(z & uint64(127))
        u = ((z >> uint64(11)) + 0.5) * (2.0 / 9007199254740992.0) - 1.0
        if abs(u) < _ZIG_R[k]:
            return st, u * _ZIG_X[k]
        if k == 0:
            # tail beyond r (Marsaglia 1964)
            while True:
                st, u1 = uniform(st)
                st, u2 = uniform(st)
                a = math.log(u1) / _ZIG_TAIL
                b = math.log(u2)
                if -2.0 * b >= a * a:
                    break
            return st, (a - _ZIG_TAIL) if u < 0.0 else (_ZIG_TAIL - a)
        xx = u * _ZIG_X[k]
        f0 = math.exp(-0.5 * (_ZIG_X[k] * _ZIG_X[k] - xx * xx))
        f1 = math.exp(-0.5 * (_ZIG_X[k + 1] * _ZIG_X[k + 1] - xx * xx))
        st, u3 = uniform(st)
        if f1 + u3 * (f0 - f1) < 1.0:
            return st, xx
