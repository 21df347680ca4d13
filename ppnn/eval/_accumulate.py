"""The evaluation's per-block kernels (numba): per-track RMSE, binned squared errors, bootstrap sums.

:func:`accumulate_block` makes one pass over a block of tracks of one method and
adds what :func:`ppnn.eval.evaluation.evaluate_cut_definitions` keeps, without
(c, P) temporaries.  For each track ``i`` of the block (c tracks, P planes):

* ``dx_ip = x^_ip - x_ip`` and ``dy_ip`` in float64 (mm);
* the per-track RMSE over the interior planes, ``sqrt(sum_p dx_ip^2 / (P - 2))``, with
  the sum in numpy's pairwise order (:func:`pairwise_plan`), so the float32 result is
  the one ``numpy.sqrt(numpy.mean(d * d, axis=1))`` gives, bit for bit;
* its squared error per plane for each group of the cut definition: one group, the
  track, ``(dx^2 + dy^2) / 2``; or two, the x and y projections, ``dx^2`` and ``dy^2``;
* added to the block's sum of its score bin (rows in track order: the float64 value
  of numpy's ``sum(axis=0)`` of the bin's rows) - the caller adds the block's sums to
  the totals;
* and ``w[b, i]`` times it to the bootstrap sums of its bin, replicate ``b`` (float64
  products and sums; zero weights skipped).

Shapes: ``px, py, xt, yt`` (c, P) float32/float64; ``bins`` (G, c) int64 (score bin of
each track per group); ``w`` (B, c) float32 Poisson weights; ``rmse_x, rmse_y`` (c,)
float32 outputs; ``block_sq`` (G, J+1, P) float64, zero on entry; ``boot`` (G, J+1, B, P)
float64 running totals.

The cost is about ``0.63 B`` multiply-adds per track and plane (the zero weights of
Poisson(1) skipped), a single pass over the predictions.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["accumulate_block", "count_weights", "pairwise_plan", "rmse_plan"]

#: numpy's PW_BLOCKSIZE (numpy/_core/src/umath/loops_utils.h.src): the leaf size of pairwise summation
_PW_BLOCK = 128


def pairwise_plan(lo: int, n: int) -> np.ndarray:
    """numpy's pairwise summation of ``a[lo:lo + n]`` as a postfix program, (K, 2) int64.

    Row ``(start, count)``: push the leaf sum of ``a[start:start + count]`` (count <= 128);
    row ``(-1, 0)``: replace the two top values by their sum (left + right).  numpy
    (``pairwise_sum`` in ``loops_utils.h.src``) splits a run of more than 128 values at
    ``n2 = n // 2 - (n // 2) % 8`` and adds the sums of the two parts.  Built once per
    plane count: numba cannot cache a recursive function, so the kernel runs this program.
    """
    if n <= _PW_BLOCK:
        return np.array([[lo, n]], dtype=np.int64)
    n2 = n // 2
    n2 -= n2 % 8
    return np.concatenate([pairwise_plan(lo, n2), pairwise_plan(lo + n2, n - n2),
                           np.array([[-1, 0]], dtype=np.int64)])


def rmse_plan(p: int) -> np.ndarray:
    """The :func:`pairwise_plan` of a per-track RMSE over P planes: the interior planes
    ``1..P-2`` when P > 2 (the measured entrance/exit columns are exact), else all."""
    return pairwise_plan(1, p - 2) if p > 2 else pairwise_plan(0, p)


@njit(cache=True)
def _leaf_sum(a, lo, n):  # pragma: no cover - compiled
    """numpy's pairwise-sum leaf (n <= 128): eight running sums combined pairwise, then the rest."""
    if n < 8:
        res = 0.0
        for i in range(n):
            res += a[lo + i]
        return res
    r0 = a[lo]
    r1 = a[lo + 1]
    r2 = a[lo + 2]
    r3 = a[lo + 3]
    r4 = a[lo + 4]
    r5 = a[lo + 5]
    r6 = a[lo + 6]
    r7 = a[lo + 7]
    i = 8
    stop = n - n % 8
    while i < stop:
        r0 += a[lo + i]
        r1 += a[lo + i + 1]
        r2 += a[lo + i + 2]
        r3 += a[lo + i + 3]
        r4 += a[lo + i + 4]
        r5 += a[lo + i + 5]
        r6 += a[lo + i + 6]
        r7 += a[lo + i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@njit(cache=True)
def _pairwise_sum(a, plan, stack):  # pragma: no cover - compiled
    """Run a :func:`pairwise_plan` program on ``a`` (``stack``: scratch of at least K values)."""
    top = 0
    for r in range(plan.shape[0]):
        if plan[r, 0] >= 0:
            stack[top] = _leaf_sum(a, plan[r, 0], plan[r, 1])
            top += 1
        else:
            stack[top - 2] = stack[top - 2] + stack[top - 1]
            top -= 1
    return stack[0]


@njit(cache=True)
def accumulate_block(px, py, xt, yt, bins, w, rmse_x, rmse_y, block_sq, boot, plan):  # pragma: no cover
    """Add one block of one method (see the module docstring); ``plan``: :func:`rmse_plan` of P."""
    c, p = px.shape
    g = bins.shape[0]
    n_boot = w.shape[0]
    n_mean = p - 2 if p > 2 else p
    stack = np.empty(plan.shape[0])
    dx2 = np.empty(p)
    dy2 = np.empty(p)
    e = np.empty(p)
    for i in range(c):
        for k in range(p):
            dx = np.float64(px[i, k]) - np.float64(xt[i, k])
            dy = np.float64(py[i, k]) - np.float64(yt[i, k])
            dx2[k] = dx * dx
            dy2[k] = dy * dy
        rmse_x[i] = np.sqrt(_pairwise_sum(dx2, plan, stack) / n_mean)
        rmse_y[i] = np.sqrt(_pairwise_sum(dy2, plan, stack) / n_mean)
        for gi in range(g):
            if g == 1:
                for k in range(p):
                    e[k] = 0.5 * (dx2[k] + dy2[k])
            elif gi == 0:
                e[:] = dx2
            else:
                e[:] = dy2
            j = bins[gi, i]
            acc = block_sq[gi, j]
            for k in range(p):
                acc[k] += e[k]
            for b in range(n_boot):
                wb = np.float64(w[b, i])
                if wb != 0.0:
                    out = boot[gi, j, b]
                    for k in range(p):
                        out[k] += wb * e[k]


@njit(cache=True)
def count_weights(bins, w, boot_count):  # pragma: no cover - compiled
    """Add each track's bootstrap weights ``w`` (B, c) to ``boot_count[g, bins[g, i]]`` (G, J+1, B).

    Integer-valued float32 weights summed in float64: exact, in any order."""
    g, c = bins.shape
    n_boot = w.shape[0]
    for gi in range(g):
        for i in range(c):
            j = bins[gi, i]
            for b in range(n_boot):
                boot_count[gi, j, b] += w[b, i]
