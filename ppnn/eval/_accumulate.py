"""The evaluation's per-block kernels (numba): per-track RMSE, binned squared errors, bootstrap sums.

:func:`accumulate_block` adds what :func:`ppnn.eval.evaluation.evaluate_cut_definitions`
keeps for one block of tracks of one method: one parallel numba pass over the
predictions, then numpy sums and BLAS products over the block's score bins (one
reused (G, c, P) float64 buffer of squared errors).  For each track ``i`` of the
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
* and ``w[b, i]`` times it to the bootstrap sums of its bin, replicate ``b``: per bin
  the float64 matrix product ``w[:, bin] @ e[bin]`` (B, P), added to the totals.

Shapes: ``px, py, xt, yt`` (c, P) float32/float64; ``bins`` (G, c) int64 (score bin of
each track per group); ``w`` (B, c) float32 Poisson weights; ``rmse_x, rmse_y`` (c,)
float32 outputs; ``block_sq`` (G, J+1, P) float64, zero on entry; ``boot`` (G, J+1, B, P)
float64 running totals.

The cost is ``B`` multiply-adds per track and plane in the BLAS (zero weights included:
a dense product is ~10x faster per operation than the skipping loop it replaced, which
did 0.63 B), plus one pass over the predictions.  Measured on 298 454 tracks x 201
planes, 32 replicates, 2 methods, this 2-core machine: 1.7 s -> 0.9 s (the loop it
replaced, numba, one thread).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange
from threadpoolctl import threadpool_limits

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


def accumulate_block(px, py, xt, yt, bins, w, rmse_x, rmse_y, block_sq, boot, plan,
                     scratch: np.ndarray | None = None) -> np.ndarray:
    """Add one block of one method (see the module docstring); ``plan``: :func:`rmse_plan` of P.

    The per-track RMSE and the squared errors, rows grouped by score bin (stable: track
    order within a bin), in one parallel numba pass (:func:`_errors_block`); then per group
    and bin ``block_sq[g, j] = e[bin j].sum(axis=0)`` (numpy's own sum over the bin's rows in
    track order) and one float64 matrix product ``boot[g, j] += w[:, bin j] @ e[bin j]``
    (B, P): the bootstrap sums, the bulk of the work, at the BLAS's speed.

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
    # one BLAS thread: the products are small (B x n_j x P), and idle OpenBLAS threads spin and take
    # the cores from the numba pass of the next block (measured: 3.6 s -> 2.3 s for the whole evaluation)
    with threadpool_limits(1, user_api="blas"):
        _bin_sums(bins, order, w, err, block_sq, boot)
    return scratch


def _bin_sums(bins, order, w, err, block_sq, boot) -> None:
    """Per group and score bin: the bin's sum of squared errors and its bootstrap products."""
    g, c = bins.shape
    for gi in range(g):
        sorted_bins = bins[gi, order[gi]]
        ws = w[:, order[gi]].astype(np.float64)  # (B, c), columns in bin order
        starts = np.flatnonzero(np.r_[True, sorted_bins[1:] != sorted_bins[:-1]]) if c else np.zeros(0, np.int64)
        stops = np.r_[starts[1:], c]
        for s, e in zip(starts.tolist(), stops.tolist()):
            j = sorted_bins[s]
            block_sq[gi, j] += err[gi, s:e].sum(axis=0)
            if ws.shape[0]:
                boot[gi, j] += ws[:, s:e] @ err[gi, s:e]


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
