"""Exact, order-free accumulation: fixed-point integer sums and counter-based bootstrap weights.

Why integers.  A float sum depends on the order of its terms; a distributed job adds
its terms in an order set by the chunking and by which worker finishes first.  Each
per-track value ``v >= 0`` is therefore rounded once to the fixed-point integer
``q = floor(v * 2**bits + 1/2)`` (a deterministic function of the track alone) and
the sums are ``int64`` sums of these integers, which are exact and associative: the
result is the same integer for any chunk size, any number of workers and any order
of the reduction.  Overflow is never silent: a per-value cap keeps every chunk's sum
below 2**63 (:data:`MAX_ROWS_PER_TASK` rows of at most :data:`Q_MAX`), and
:func:`checked_add` refuses a sum that wraps.

* :data:`SQ_BITS` - fixed-point bits of the pooled squared error
  ``e = ((x^ - x)^2 + (y^ - y)^2) / 2`` in mm^2 (resolution 2**-24 mm^2 = 6.0e-8 mm^2;
  a value is capped at ``Q_MAX / 2**SQ_BITS`` = 65536 mm^2, an error of 256 mm).
* :data:`INV_BITS` - fixed-point bits of ``1/(beta^2 p^2)`` in MeV^-2 (resolution
  9.1e-13 MeV^-2, about 1.2e-7 of its 200 MeV value 7.5e-6 MeV^-2).
* :func:`bin_squared_errors` - per-track squared errors of one block of paths
  quantised and added into ``(G, P)`` bootstrap-group sums (group ``key % G``).
* :func:`inv_beta2p2_fixed` - the exact per-plane sum of 1/(beta^2 p^2) of a chunk.
* :func:`poisson_weights` - Poisson(1) weights ``(B, G)`` from a counter-based
  SplitMix64 stream of ``(seed, group, replicate)``: no state, no order.
* :func:`tree_sum` - a pairwise tree over a list in index order (used for Dask
  futures and in memory alike).

Shapes: paths (N, P) float32/float64, keys (N,) int64, group sums (G, P) int64.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import TypeVar

import numpy as np
from numba import njit, uint64

from ppnn.core.errors import PPNNError
from ppnn.physics.stopping import PROTON_MASS_MeV

__all__ = [
    "SQ_BITS",
    "INV_BITS",
    "Q_MAX",
    "MAX_ROWS_PER_TASK",
    "POISSON_CAP",
    "bin_squared_errors",
    "inv_beta2p2_fixed",
    "poisson_weights",
    "checked_add",
    "exact_column_totals",
    "fixed_to_float",
    "tree_sum",
]

SQ_BITS = 24
INV_BITS = 40
#: cap of one quantised value (2**40): with at most 2**22 rows a chunk's sum stays below 2**62
Q_MAX = 1 << 40
#: rows one task may bin (so that a task's int64 sums cannot overflow, see Q_MAX)
MAX_ROWS_PER_TASK = 1 << 22
#: Poisson(1) weights are capped here (P(k > 12) = 1.4e-10), as ppnn.eval.stats does
POISSON_CAP = 12

T = TypeVar("T")


@njit(nogil=True, cache=True)
def _bin_kernel(px, py, tx, ty, keys, n_groups, scale, qmax, sq, cnt):  # pragma: no cover - compiled
    n, p = px.shape
    for i in range(n):
        g = keys[i] % n_groups
        cnt[g] += 1
        for k in range(p):
            dx = np.float64(px[i, k]) - np.float64(tx[i, k])
            dy = np.float64(py[i, k]) - np.float64(ty[i, k])
            v = 0.5 * (dx * dx + dy * dy) * scale
            if not v < qmax:  # also NaN
                return i
            sq[g, k] += np.int64(math.floor(v + 0.5))
    return -1


def bin_squared_errors(pred_x_mm: np.ndarray, pred_y_mm: np.ndarray, true_x_mm: np.ndarray,
                       true_y_mm: np.ndarray, keys: np.ndarray, sq_fixed: np.ndarray,
                       count: np.ndarray) -> None:
    """Add one block's quantised pooled squared errors into bootstrap-group sums, in place.

    Parameters
    ----------
    pred_x_mm, pred_y_mm, true_x_mm, true_y_mm : (N, P) float32 or float64
        Predicted and true positions, mm.
    keys : (N,) int64 >= 0
        Bootstrap key of each track (its global row or primary index); the track goes to
        group ``key % G``.
    sq_fixed : (G, P) int64
        Group sums of ``floor(e * 2**SQ_BITS + 1/2)`` with ``e`` the pooled squared error
        (:func:`ppnn.eval.metrics.squared_error_per_track`), mm^2.
    count : (G,) int64
        Tracks per group.

    Raises
    ------
    PPNNError
        A squared error that is NaN or above ``Q_MAX / 2**SQ_BITS`` (65536 mm^2).
    """
    arrs = [np.ascontiguousarray(a) for a in (pred_x_mm, pred_y_mm, true_x_mm, true_y_mm)]
    shape = arrs[0].shape
    if any(a.shape != shape or a.ndim != 2 for a in arrs):
        raise PPNNError(f"bin_squared_errors: expected four equal (N, P) arrays, got {[a.shape for a in arrs]}")
    keys = np.ascontiguousarray(keys, dtype=np.int64)
    if keys.shape != (shape[0],):
        raise PPNNError(f"bin_squared_errors: keys must have shape ({shape[0]},), got {keys.shape}")
    if keys.size and keys.min() < 0:
        raise PPNNError("bin_squared_errors: keys must be >= 0")
    g = count.shape[0]
    if sq_fixed.dtype != np.int64 or count.dtype != np.int64 or sq_fixed.shape != (g, shape[1]):
        raise PPNNError(f"bin_squared_errors: sums must be int64 (G, {shape[1]}) and (G,)")
    bad = _bin_kernel(*arrs, keys, np.int64(g), float(2.0**SQ_BITS), float(Q_MAX), sq_fixed, count)
    if bad >= 0:
        raise PPNNError(f"squared error of track key {int(keys[bad])} is NaN or above "
                        f"{Q_MAX / 2.0**SQ_BITS:g} mm^2: the estimator returned no usable path")


@njit(nogil=True, cache=True)
def _inv_kernel(e_plane, alive, m_p, scale, qmax, out):  # pragma: no cover - compiled
    n, p = e_plane.shape
    for i in range(n):
        if alive[i]:
            for k in range(p):
                t = np.float64(e_plane[i, k])
                v = (t + m_p) ** 2 / (t * (t + 2.0 * m_p)) ** 2 * scale
                if not v < qmax:
                    return i
                out[k] += np.int64(math.floor(v + 0.5))
    return -1


def inv_beta2p2_fixed(energy_plane_MeV: np.ndarray, alive: np.ndarray) -> np.ndarray:
    """Exact per-plane sum over the ``alive`` rows of ``1/(beta^2 p^2)``, fixed point.

    Parameters
    ----------
    energy_plane_MeV : (N, P) float32
        Kinetic energy at each plane, MeV (``run_chunk``'s ``e_plane``).
    alive : (N,) bool
        The rows to sum (protons kept).

    Returns
    -------
    (P,) int64
        ``sum_i floor((T+m)^2 / (T (T+2m))^2 * 2**INV_BITS + 1/2)``; divide by
        ``2**INV_BITS`` and the count for the mean in MeV^-2 (the formula of
        :func:`ppnn.physics.scattering.inv_beta2p2_MeV2`, m the proton mass).
    """
    e = np.ascontiguousarray(energy_plane_MeV)
    out = np.zeros(e.shape[1], np.int64)
    bad = _inv_kernel(e, np.ascontiguousarray(alive, dtype=np.bool_), float(PROTON_MASS_MeV),
                      float(2.0**INV_BITS), float(Q_MAX), out)
    if bad >= 0:
        raise PPNNError(f"1/(beta^2 p^2) of kept proton row {bad} is NaN or above "
                        f"{Q_MAX / 2.0**INV_BITS:g} MeV^-2 (kinetic energy near 0 at a plane)")
    return out


# ----------------------------------------------------------------------------- bootstrap weights
_GOLDEN = uint64(0x9E3779B97F4A7C15)  # SplitMix64 increment (Steele, Lea, Flood 2014)
_M1 = uint64(0xBF58476D1CE4E5B9)  # SplitMix64 finaliser constants (same source)
_M2 = uint64(0x94D049BB133111EB)
_C_GROUP = uint64(0xD1B54A32D192ED03)  # odd multipliers separating the counters (R2 sequence constants)
_C_REP = uint64(0xABC98388FB8FAC03)

#: CDF of Poisson(1) at k = 0..POISSON_CAP-1 (float64); k = #(cdf <= u)
_POISSON1_CDF = np.cumsum(np.exp(-1.0) / np.cumprod(np.r_[1.0, np.arange(1, POISSON_CAP)]))


@njit(inline="always", cache=True)
def _mix64(z):  # pragma: no cover - compiled
    z = (z ^ (z >> uint64(30))) * _M1
    z = (z ^ (z >> uint64(27))) * _M2
    return z ^ (z >> uint64(31))


@njit(nogil=True, cache=True)
def _poisson_kernel(seed, cdf, out):  # pragma: no cover - compiled
    b_n, g_n = out.shape
    s = _mix64(uint64(seed) * _GOLDEN + _GOLDEN)
    for b in range(b_n):
        for g in range(g_n):
            z = _mix64(s + uint64(g) * _C_GROUP + uint64(b + 1) * _C_REP)
            u = np.float64(z >> uint64(11)) * (1.0 / 9007199254740992.0)  # 53 bits -> [0, 1)
            k = 0
            while k < cdf.size and cdf[k] <= u:
                k += 1
            out[b, g] = k


def poisson_weights(seed: int, n_groups: int, n_boot: int) -> np.ndarray:
    """Poisson(1) bootstrap weights ``(n_boot, n_groups)`` int64, from ``(seed, group, replicate)``.

    Counter-based (SplitMix64 of the three numbers, then the inverse CDF): weight
    ``[b, g]`` does not depend on how many groups or replicates are asked for, on
    the chunking or on any order.  Capped at :data:`POISSON_CAP`.
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed < 2**63:
        raise PPNNError(f"bootstrap seed must be an int in [0, 2^63), got {seed!r}")
    out = np.zeros((int(n_boot), int(n_groups)), np.int64)
    if out.size:
        _poisson_kernel(np.uint64(seed), _POISSON1_CDF, out)
    return out


# ----------------------------------------------------------------------------- sums
def checked_add(a: np.ndarray, b: np.ndarray, what: str = "sum") -> np.ndarray:
    """``a + b`` of two non-negative int64 arrays; raises when the sum wraps past 2**63 - 1."""
    if a.dtype != np.int64 or b.dtype != np.int64 or a.shape != b.shape:
        raise PPNNError(f"{what}: expected two int64 arrays of one shape, got {a.dtype}{a.shape} and {b.dtype}{b.shape}")
    out = a + b
    if a.size and ((out < a) | (out < b)).any():  # non-negative terms: a wrap makes the sum smaller
        raise PPNNError(f"{what}: int64 fixed-point overflow (more than 2^63 in one accumulator)")
    return out


def exact_column_totals(a: np.ndarray) -> list[int]:
    """Exact column sums of a (G, P) int64 array as Python ints (no overflow possible)."""
    return [int(v) for v in a.astype(object).sum(axis=0)]


def fixed_to_float(q: np.ndarray | Sequence[int], bits: int) -> np.ndarray:
    """Fixed-point integers to float64 (each rounded once, to nearest)."""
    return np.array([float(int(v)) for v in np.ravel(q)], dtype=np.float64).reshape(np.shape(q)) / 2.0**bits


def tree_sum(items: Sequence[T], add: Callable[[T, T], T]) -> T:
    """Pairwise tree over ``items`` in index order: ((0+1)+(2+3))+... with ``add``.

    The tree depends only on ``len(items)``; with exact integer ``add`` its value
    does not depend on the tree at all.  ``add`` may build Dask futures.
    """
    level = list(items)
    if not level:
        raise PPNNError("tree_sum: nothing to sum")
    while len(level) > 1:
        nxt = [add(level[i], level[i + 1]) for i in range(0, len(level) - 1, 2)]
        if len(level) % 2:
            nxt.append(level[-1])
        level = nxt
    return level[0]
