"""The evaluation's per-block kernels (numba): per-track RMSE, binned squared errors, bootstrap sums.

:func:`accumulate_block` adds what :func:`ppnn.eval.evaluation.evaluate_cut_definitions`
keeps for one block of tracks of one method: one parallel numba pass over the
predictions into a reused (G, c, P) float64 buffer of squared errors (rows grouped by
score bin), then one numba pass, parallel over the bootstrap replicates, for the sums.  For each track ``i`` of the
block (c tracks, P planes):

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
  products and sums in track order, zero weights skipped; each replicate by one thread).

Shapes: ``px, py, xt, yt`` (c, P) float32/float64; ``bins`` (G, c) int64 (score bin of
each track per group); ``w`` (B, c) float32 Poisson weights; ``rmse_x, rmse_y`` (c,)
float32 outputs; ``block_sq`` (G, J+1, P) float64, zero on entry; ``boot`` (G, J+1, B, P)
float64 running totals.

The cost is about ``0.63 B`` multiply-adds per track and plane (Poisson(1) zero weights
skipped), plus one pass over the predictions.  Every sum is taken in a fixed order (numpy's
pairwise order per track, track order per bin and replicate), so the results are the same
bytes on any number of threads.
"""

from __future__ import annotations

import numpy as np
import numba
from numba import njit, prange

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


@njit(inline="always")
def _group_error(dx2, dy2, g, gi, e):  # pragma: no cover - compiled
    """The squared error per plane of group ``gi`` (of ``g``) into ``e``: the track's mean of
    ``dx^2`` and ``dy^2`` (one group), else ``dx^2`` (x projection) or ``dy^2`` (y)."""
    p = e.shape[0]
    if g == 1:
        for k in range(p):
            e[k] = 0.5 * (dx2[k] + dy2[k])
    elif gi == 0:
        e[:] = dx2
    else:
        e[:] = dy2


@njit(inline="always")
def _squared_differences(px, py, xt, yt, i, dx2, dy2):  # pragma: no cover - compiled
    """``(x^_ik - x_ik)^2`` and ``(y^_ik - y_ik)^2`` of track ``i`` in float64 into ``dx2``, ``dy2`` (P,)."""
    for k in range(px.shape[1]):
        dx = np.float64(px[i, k]) - np.float64(xt[i, k])
        dy = np.float64(py[i, k]) - np.float64(yt[i, k])
        dx2[k] = dx * dx
        dy2[k] = dy * dy


#: tracks per parallel work item of :func:`_errors_block`
_TRACKS_PER_ITEM = 256


@njit(parallel=True, cache=True)
def _errors_block(px, py, xt, yt, rank, rmse_x, rmse_y, err, plan):  # pragma: no cover - compiled
    """Per-track RMSE and each group's squared errors into ``err[g, rank[g, i]]`` (rows sorted
    by score bin), in parallel over the tracks (each track's values depend on it alone)."""
    c, p = px.shape
    g = rank.shape[0]
    n_mean = p - 2 if p > 2 else p
    n_items = (c + _TRACKS_PER_ITEM - 1) // _TRACKS_PER_ITEM
    for it in prange(n_items):
        stack = np.empty(plan.shape[0])
        dx2 = np.empty(p)
        dy2 = np.empty(p)
        for i in range(it * _TRACKS_PER_ITEM, min(c, (it + 1) * _TRACKS_PER_ITEM)):
            _squared_differences(px, py, xt, yt, i, dx2, dy2)
            rmse_x[i] = np.sqrt(_pairwise_sum(dx2, plan, stack) / n_mean)
            rmse_y[i] = np.sqrt(_pairwise_sum(dy2, plan, stack) / n_mean)
            for gi in range(g):
                _group_error(dx2, dy2, g, gi, err[gi, rank[gi, i]])


#: rows of squared errors per tile of :func:`_bootstrap_sums` (64 x 201 x 8 B = 100 kB: in L2)
_TILE_ROWS = 64


@njit(cache=True)
def _bin_segments(sorted_bins):  # pragma: no cover - compiled
    """Starts (S + 1,) of the runs of equal values of a sorted (c,) array (last entry c)."""
    c = sorted_bins.shape[0]
    starts = np.empty(c + 1, dtype=np.int64)
    n = 0
    for r in range(c):
        if r == 0 or sorted_bins[r] != sorted_bins[r - 1]:
            starts[n] = r
            n += 1
    starts[n] = c
    return starts[:n + 1]


@njit(parallel=True, cache=True)
def _bootstrap_sums(err, order, sorted_bins, w, block_sq, boot, n_threads):  # pragma: no cover - compiled
    """Per group and score bin: ``block_sq[g, j] = e[bin j].sum(axis=0)`` (rows in track order,
    serial) and ``boot[g, j, b] += w[b, i] e[i]`` over the bin's tracks in track order (zero
    weights skipped), in parallel over (group, slice of replicates): each output row is
    added to by one thread only, in the same order whatever the number of threads."""
    g, c, p = err.shape
    n_boot = w.shape[0]
    for gi in range(g):
        starts = _bin_segments(sorted_bins[gi])
        for sg in range(starts.shape[0] - 1):
            acc = block_sq[gi, sorted_bins[gi, starts[sg]]]
            for r in range(starts[sg], starts[sg + 1]):
                row = err[gi, r]
                for k in range(p):
                    acc[k] += row[k]
    n_slices = max(1, min(n_boot, n_threads))
    for t in prange(g * n_slices):
        gi = t // n_slices
        b0 = (t % n_slices) * n_boot // n_slices
        b1 = (t % n_slices + 1) * n_boot // n_slices
        sb = sorted_bins[gi]
        for r0 in range(0, c, _TILE_ROWS):  # a tile of rows stays in cache across the replicates
            r1 = min(c, r0 + _TILE_ROWS)
            for b in range(b0, b1):
                for r in range(r0, r1):
                    wb = np.float64(w[b, order[gi, r]])
                    if wb != 0.0:
                        out = boot[gi, sb[r], b]
                        row = err[gi, r]
                        for k in range(p):
                            out[k] += wb * row[k]


def accumulate_block(px, py, xt, yt, bins, w, rmse_x, rmse_y, block_sq, boot, plan,
                     scratch: np.ndarray | None = None) -> np.ndarray:
    """Add one block of one method (see the module docstring); ``plan``: :func:`rmse_plan` of P.

    The per-track RMSE and the squared errors, rows grouped by score bin (stable: track
    order within a bin), in one parallel numba pass (:func:`_errors_block`); then the bin
    sums and the bootstrap sums (:func:`_bootstrap_sums`, parallel over replicates).  Every
    sum is taken in track order, so the results do not depend on the number of threads.

    ``scratch``: a float64 buffer of at least G c P values for the squared errors, reused
    from block to block (a fresh 30 MB array per block costs its page faults each time);
    returned (a new one when None or too small).
    """
    c, p = px.shape
    g = bins.shape[0]
    if scratch is None or scratch.size < g * c * p or scratch.dtype != np.float64:
        scratch = np.empty(g * c * p, dtype=np.float64)
    order = np.argsort(bins, axis=1, kind="stable")  # (G, c): the block's tracks grouped by bin
    rank = np.empty_like(order)
    np.put_along_axis(rank, order, np.broadcast_to(np.arange(c), order.shape), axis=1)
    err = scratch.reshape(-1)[:g * c * p].reshape(g, c, p)
    _errors_block(px, py, xt, yt, rank, rmse_x, rmse_y, err, plan)
    sorted_bins = np.ascontiguousarray(np.take_along_axis(bins, order, axis=1))
    _bootstrap_sums(err, order, sorted_bins, np.ascontiguousarray(w), block_sq, boot, numba.get_num_threads())
    return scratch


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
