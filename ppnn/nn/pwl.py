"""numba kernels of the fast PPNN estimators, and the tables of its piecewise-affine form.

The estimators that use them live in :mod:`ppnn.reco`: :class:`ppnn.reco.ppnn_fused.FusedPPNN`
(``ppnn-fused``) and :class:`ppnn.reco.ppnn_pwl.PiecewiseLinearPPNN` (``ppnn-pwl``).  They
compute *the same function* as :class:`ppnn.reco.ppnn_estimator.PPNNEstimator` and write
straight into a preallocated (N, P) output.  numba ``parallel=True`` kernels, one track
per iteration in blocks of tracks, each track's output row written once (no temporaries
of size N x P).

* :func:`fused_kernel` - the PPNN forward pass fused per track (activations stay in L1),
  float32 like torch.
* :func:`region_tables` / :func:`pwl_kernel` - a ReLU network of the two inputs
  (dx, dtheta) is piecewise affine in them: every activation pattern is a convex
  polygon of the input plane on which the 199 outputs are ``c + a0 dx + a1 dtheta``.
  A grid over the input domain (with a finer sub-grid in cells that a region
  boundary crosses) maps a track to its region; a cell is used only where all its
  corners have the same activation pattern, which (the regions being convex)
  proves the whole cell lies in that region.  In a mixed sub-cell the track is
  tested against the corners' regions: a region is the set where every hidden
  unit's pre-activation (an affine function of the inputs there) has the region's
  sign, and over the sub-cell most units keep one sign at all four corners, hence
  everywhere in it (:func:`region_tests`); only the few others are tested, from a
  list of float64 coefficients stored per sub-cell.  Tracks outside the grid or in
  no candidate region get the fused dense forward pass, in the same kernel.
  Cost per track: two table look-ups (three in a mixed sub-cell, batched per block
  of tracks so that their cache misses overlap) and 3 x 199 multiply-adds, in two
  passes (all regions, then all output rows).

Units: positions mm, angles rad.  Shapes: inputs (N,), outputs (N, P).
"""


from __future__ import annotations

import numpy as np
from numba import njit, prange

from ppnn.core.parallel import BLOCK

__all__ = ["SIGN_TOLERANCE", "network_arrays", "dense_weights", "linear_skip", "input_normalisation",
           "feature_columns", "fused_kernel", "pwl_kernel", "activation_patterns", "region_ids", "affine_maps",
           "region_tests", "region_tables"]


def network_arrays(net) -> tuple[dict[str, np.ndarray], bool]:
    """A PPNN's tensors as float64 numpy arrays (``state_dict`` names) and its linear-baseline flag.

    ``net``: a :class:`ppnn.nn.network.PPNN` (torch), or a model read without torch, an
    object with ``state`` (name -> float32 array, :func:`ppnn.nn.network_config.tensor_shapes`)
    and ``config`` (:class:`ppnn.nn.network_config.PPNNConfig`) such as
    :class:`ppnn.nn.modelio.LoadedModel`.  Both give the same float64 values.
    """
    state = getattr(net, "state", None)
    if state is not None and not callable(state):
        arrays = {k: np.asarray(v, dtype=np.float64) for k, v in state.items()}
    else:  # a torch module
        arrays = {k: v.detach().double().cpu().numpy() for k, v in net.state_dict().items()}
    return arrays, bool(getattr(net.config, "linear_baseline", False))


def dense_weights(net) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Weights of a PPNN (see :func:`network_arrays`) folded with its normalisation.

    Returns float64 lists ``W[l]`` (in_l, out_l) and ``b[l]`` (out_l,) such that
    ``offsets_mm = L(...relu(L(features)))`` with ``L(h) = h @ W + b``: the input
    normalisation is folded into the first layer and the output de-normalisation
    (``* out_std + out_mean``) into the last.  Features are raw (mm, rad).
    """
    a, _ = network_arrays(net)
    n_layers = sum(1 for k in a if k.startswith("layers.") and k.endswith(".weight"))
    ws = [a[f"layers.{i}.weight"].T.copy() for i in range(n_layers)]  # (in, out)
    bs = [a[f"layers.{i}.bias"].copy() for i in range(n_layers)]
    ws[0] = ws[0] / a["in_std"][:, None]
    bs[0] = bs[0] - a["in_mean"] @ ws[0]
    ws[-1] = ws[-1] * a["out_std"][None, :]
    bs[-1] = bs[-1] * a["out_std"] + a["out_mean"]
    return ws, bs


def linear_skip(net) -> tuple[np.ndarray, np.ndarray]:
    """The optional linear baseline of a PPNN (``config.linear_baseline``) in raw features.

    ``offsets += ((f - in_mean) / in_std) @ out_linear = f @ W + b``; returns float64
    ``W`` (F, n_out) and ``b`` (n_out,), zeros when the network has none.
    """
    a, linear = network_arrays(net)
    n_in, n_out = a["in_mean"].size, a["out_mean"].size
    if not linear:
        return np.zeros((n_in, n_out)), np.zeros(n_out)
    w = a["out_linear"] / a["in_std"][:, None]
    return w, -(a["in_mean"] @ w)


def input_normalisation(net) -> tuple[np.ndarray, np.ndarray]:
    """The stored input mean and std (F,) float64 of a PPNN (see :func:`network_arrays`)."""
    a, _ = network_arrays(net)
    return a["in_mean"], a["in_std"]


def feature_columns(features: tuple[str, ...]) -> np.ndarray:
    """Feature codes for the kernels: 0 dx, 1 dtheta, 2 theta_in, 3 theta_out."""
    codes = {"dx": 0, "dtheta": 1, "theta_in": 2, "theta_out": 3}
    try:
        return np.array([codes[f] for f in features], dtype=np.int64)
    except KeyError as exc:
        raise ValueError(f"unknown PPNN feature {exc.args[0]!r}; expected one of {list(codes)}") from None


@njit(inline="always")
def _feature(code, x0, t0, x1, t1):  # pragma: no cover - compiled
    if code == 0:
        return x1 - x0
    if code == 1:
        return t1 - t0
    if code == 2:
        return t0
    return t1


@njit(cache=True)
def _forward_row(ws, bs, lw, lb, codes, x0, t0, x1, t1, h, g, out, i):  # pragma: no cover - compiled
    """Dense ReLU forward pass (+ linear skip lw, lb) of one track into out[i, 1:-1] (+ x0)."""
    nl = len(ws)
    w = ws[0]
    for k in range(w.shape[1]):
        h[k] = bs[0][k]
    for j in range(w.shape[0]):
        f = _feature(codes[j], x0, t0, x1, t1)
        for k in range(w.shape[1]):
            h[k] += f * w[j, k]
    width = w.shape[1]
    for layer in range(1, nl):
        w = ws[layer]
        b = bs[layer]
        for k in range(w.shape[1]):
            g[k] = b[k]
        for j in range(width):
            a = h[j]
            if a > 0:  # ReLU of the previous layer; a zero activation adds nothing
                for k in range(w.shape[1]):
                    g[k] += a * w[j, k]
        width = w.shape[1]
        for k in range(width):
            h[k] = g[k]
    for j in range(lw.shape[0]):
        f = _feature(codes[j], x0, t0, x1, t1)
        for k in range(width):
            h[k] += f * lw[j, k]
    for k in range(width):
        out[i, k + 1] = h[k] + lb[k] + x0


@njit(parallel=True, cache=True)
def fused_kernel(ws, bs, lw, lb, codes, x_in, th_in, x_out, th_out, out):  # pragma: no cover
    n = out.shape[0]
    p = out.shape[1]
    wmax = 1
    for w in ws:
        wmax = max(wmax, w.shape[1])
    nb = (n + BLOCK - 1) // BLOCK
    for b in prange(nb):
        h = np.empty(wmax, dtype=ws[0].dtype)
        g = np.empty(wmax, dtype=ws[0].dtype)
        for i in range(b * BLOCK, min(n, (b + 1) * BLOCK)):
            x0 = x_in[i]
            x1 = x_out[i]
            out[i, 0] = x0
            out[i, p - 1] = x1
            _forward_row(ws, bs, lw, lb, codes, x0, th_in[i], x1, th_out[i], h, g, out, i)


# ----------------------------------------------------------------------------- PPNN piecewise affine
def activation_patterns(ws, bs, f: np.ndarray) -> np.ndarray:
    """Packed ReLU activation patterns (M, bytes) of raw feature points f (M, F), float64."""
    h = f
    bits = []
    for w, b in zip(ws[:-1], bs[:-1]):
        z = h @ w + b
        on = z > 0
        bits.append(on)
        h = np.where(on, z, 0.0)
    return np.packbits(np.concatenate(bits, axis=1), axis=1)


def _mix64(v: np.ndarray) -> np.ndarray:
    """splitmix64 finaliser (uint64, wrapping)."""
    v = (v ^ (v >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    v = (v ^ (v >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return v ^ (v >> np.uint64(31))


def _hash_patterns(packed: np.ndarray) -> np.ndarray:
    """64-bit hash (M,) uint64 of packed patterns (M, bytes)."""
    m, nb = packed.shape
    words = np.zeros((m, (nb + 7) // 8 * 8), dtype=np.uint8)
    words[:, :nb] = packed
    words = words.view(np.uint64)
    h = np.full(m, 0x9E3779B97F4A7C15, dtype=np.uint64)
    with np.errstate(over="ignore"):
        for j in range(words.shape[1]):
            h = _mix64(h ^ _mix64(words[:, j] + np.uint64(j + 1)))
    return h


def region_ids(packed: np.ndarray, table: dict[int, int], store: list[np.ndarray]) -> np.ndarray:
    """Map packed patterns to region ids, adding new ones to ``table``/``store``."""
    keys = _hash_patterns(packed)
    uniq, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    ids = np.empty(len(uniq), dtype=np.int64)
    for u_i, key in enumerate(uniq.tolist()):
        rid = table.get(key)
        if rid is None:
            rid = len(table)
            table[key] = rid
            store.append(packed[first[u_i]])
        ids[u_i] = rid
    return ids[inverse.ravel()]


def affine_maps(ws, bs, patterns: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Affine forms of the regions with packed ``patterns`` (R, bytes).

    Returns ``maps`` (R, F+1, n_out): output offsets (mm) = maps[:, 0] + sum_f
    maps[:, 1+f] * feature_f; ``pre`` (R, F+1, H): every hidden unit's
    pre-activation as the same kind of affine form; ``on`` (R, H) bool: the
    pattern (which units are active).  All float64.
    """
    widths = [w.shape[1] for w in ws[:-1]]
    on = np.unpackbits(patterns, axis=1)[:, : sum(widths)].astype(bool)
    r = len(patterns)
    nf = ws[0].shape[0]
    pre = np.empty((r, nf + 1, sum(widths)))
    # affine form of the current layer's pre-activation: A (R, F, width), c (R, width)
    a = np.broadcast_to(ws[0], (r, *ws[0].shape)).copy()
    c = np.broadcast_to(bs[0], (r, bs[0].size)).copy()
    start = 0
    for layer in range(1, len(ws)):
        wd = widths[layer - 1]
        pre[:, 0, start:start + wd] = c
        pre[:, 1:, start:start + wd] = a
        m = on[:, start:start + wd]
        start += wd
        a = (a * m[:, None, :]) @ ws[layer]
        c = (c * m) @ ws[layer] + bs[layer]
    maps = np.empty((r, nf + 1, ws[-1].shape[1]))
    maps[:, 0] = c
    maps[:, 1:] = a
    return maps, pre, on


#: a unit's pre-activation within this of zero counts as either sign (the patterns at the grid
#: points are float64; a track on the far side of a boundary within rounding gets either region,
#: whose maps agree there: the network is continuous)
SIGN_TOLERANCE = 1e-9


@njit(cache=True, nogil=True)
def _subcell_tests(cand, box, pre, on, tests, pos, write):  # pragma: no cover - compiled
    """The test list of one mixed sub-cell at ``tests[pos:]``; returns the position after it.

    ``cand`` (4,): the corner regions (-1 padded) in the order they are tried; ``box``
    (lo0, hi0, lo1, hi1) the sub-cell in raw features.  Layout: ``[n, (r, m, (c, a0, a1) * m) * n]``:
    candidate r holds at a point iff each of its m listed forms is >= -SIGN_TOLERANCE there (a
    pre-activation, negated for an inactive unit).  Units that have r's sign at all four corners
    (by a margin above rounding) have it on the whole sub-cell and are left out; a candidate with a
    unit of the wrong sign at all four corners is dropped; the list ends at a candidate with no test
    left (it holds on the whole sub-cell).  ``write`` False: only measure the length.
    """
    x0lo, x0hi, x1lo, x1hi = box[0], box[1], box[2], box[3]
    s0, s1 = max(abs(x0lo), abs(x0hi)), max(abs(x1lo), abs(x1hi))
    start = pos
    pos += 1
    n = 0
    for q in range(cand.size):
        r = cand[q]
        if r < 0:
            continue
        head = pos
        pos += 2
        m = 0
        dropped = False
        for u in range(on.shape[1]):
            sg = 1.0 if on[r, u] != 0 else -1.0
            c, a0, a1 = sg * pre[r, 0, u], sg * pre[r, 1, u], sg * pre[r, 2, u]
            za, zb = c + a0 * x0lo + a1 * x1lo, c + a0 * x0hi + a1 * x1lo
            zc, zd = c + a0 * x0lo + a1 * x1hi, c + a0 * x0hi + a1 * x1hi
            margin = 1e-7 + 1e-12 * (abs(c) + abs(a0) * s0 + abs(a1) * s1)
            if min(min(za, zb), min(zc, zd)) >= margin - SIGN_TOLERANCE:
                continue  # the region's sign everywhere in the sub-cell
            if max(max(za, zb), max(zc, zd)) < -SIGN_TOLERANCE - margin:
                dropped = True  # the wrong sign everywhere: never this region
                break
            if write:
                tests[pos], tests[pos + 1], tests[pos + 2] = c, a0, a1
            pos += 3
            m += 1
        if dropped:
            pos = head
            continue
        if write:
            tests[head], tests[head + 1] = r, m
        n += 1
        if m == 0:
            break
    if write:
        tests[start] = n
    return pos


@njit(parallel=True, cache=True)
def _tests_of_cells(cells, cand, lo, h, frac, pre, on, sub, offsets, tests, write):  # pragma: no cover - compiled
    """Per mixed cell k (``cells[k]`` its coarse indices): ``sub[k]`` and, with ``write``, its test lists
    at ``offsets[k]`` on; without, ``offsets[k]`` = the length of cell k's lists."""
    s = sub.shape[1]
    for k in prange(cells.shape[0]):
        box = np.empty(4)
        pos = offsets[k] if write else 0
        for j0 in range(s):
            for j1 in range(s):
                c = cand[k, j0, j1]
                if c[1] == -2:  # a uniform sub-cell
                    sub[k, j0, j1] = c[0]
                    continue
                box[0] = lo[0] + (cells[k, 0] + frac[j0]) * h[0]
                box[1] = lo[0] + (cells[k, 0] + frac[j0 + 1]) * h[0]
                box[2] = lo[1] + (cells[k, 1] + frac[j1]) * h[1]
                box[3] = lo[1] + (cells[k, 1] + frac[j1 + 1]) * h[1]
                sub[k, j0, j1] = -2 - pos
                pos = _subcell_tests(c, box, pre, on, tests, pos, write)
        if not write:
            offsets[k] = pos


def region_tests(cells: np.ndarray, cand: np.ndarray, lo: np.ndarray, h: np.ndarray, pre: np.ndarray,
                 on: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The sub-cell table and the test lists of the mixed cells (module docstring).

    Parameters
    ----------
    cells : (K, 2) int coarse indices of the mixed cells.
    cand : (K, s, s, 4) int32 candidate regions of each sub-cell (distinct corner regions, -1
        padded; ``[r, -2, -2, -2]`` for a uniform sub-cell).
    lo, h : (2,) domain start and coarse cell size (raw features).
    pre, on : region pre-activations (R, 3, H) and patterns (R, H), :func:`affine_maps`.

    Returns
    -------
    sub : (K, s, s) int32 - the region (>= 0) of a uniform sub-cell, else ``-2 - offset`` of its
        test list in ``tests``.
    tests : (T,) float64 test lists (:func:`_subcell_tests`).
    """
    k, s = cells.shape[0], cand.shape[1]
    args = (np.ascontiguousarray(cells, dtype=np.int64), np.ascontiguousarray(cand[:k], dtype=np.int32),
            np.asarray(lo, dtype=np.float64), np.asarray(h, dtype=np.float64), np.linspace(0.0, 1.0, s + 1),
            np.ascontiguousarray(pre, dtype=np.float64), np.ascontiguousarray(on, dtype=np.int8))
    sub = np.empty((max(k, 1), s, s), dtype=np.int32)
    sub[k:] = -1
    lengths = np.zeros(k, dtype=np.int64)
    _tests_of_cells(*args, sub, lengths, np.empty(0), False)
    offsets = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64) if k else lengths
    tests = np.empty(int(lengths.sum()))
    _tests_of_cells(*args, sub, offsets, tests, True)
    return sub, tests


@njit(inline="always")
def _passes(tests, pos, d0, d1):  # pragma: no cover - compiled
    """The first candidate of the test list at ``tests[pos]`` that holds at (d0, d1), or -1."""
    n = int(tests[pos])
    pos += 1
    for _ in range(n):
        r = int(tests[pos])
        end = pos + 2 + 3 * int(tests[pos + 1])
        pos += 2
        while pos < end and tests[pos] + tests[pos + 1] * d0 + tests[pos + 2] * d1 >= -SIGN_TOLERANCE:
            pos += 3
        if pos >= end:
            return r
        pos = end
    return -1


@njit(cache=True, nogil=True)
def _regions(codes, lo, inv_h, g, s, table, sub, tests, x_in, th_in, x_out, th_out, i0, i1, rid,
             cell):  # pragma: no cover - compiled
    """``rid[i - i0]``: the region of tracks i0..i1 (-1: outside the grid or in no candidate).

    Three passes over the block, each of independent loads (so their cache misses overlap):
    the coarse table; the sub-cell table of the mixed cells; the test lists of mixed sub-cells.
    ``rid`` (>= i1 - i0,) int32, ``cell`` (>= i1 - i0,) int64 scratch.
    """
    for i in range(i0, i1):
        j = i - i0
        d0 = np.float64(_feature(codes[0], x_in[i], th_in[i], x_out[i], th_out[i]))
        d1 = np.float64(_feature(codes[1], x_in[i], th_in[i], x_out[i], th_out[i]))
        u0 = (d0 - lo[0]) * inv_h[0]
        u1 = (d1 - lo[1]) * inv_h[1]
        rid[j] = -1
        if u0 >= 0.0 and u1 >= 0.0 and u0 < g and u1 < g:
            c0 = int(u0)
            c1 = int(u1)
            t = table[c0, c1]
            rid[j] = t
            if t < 0:  # mixed coarse cell -t-2: its sub-cell
                cell[j] = ((-t - 2) * s + min(int((u0 - c0) * s), s - 1)) * s + min(int((u1 - c1) * s), s - 1)
    flat = sub.reshape(sub.size)
    for j in range(i1 - i0):
        if rid[j] < -1:
            rid[j] = flat[cell[j]]
    for j in range(i1 - i0):
        if rid[j] < -1:  # a mixed sub-cell: its test list
            i = i0 + j
            d0 = np.float64(_feature(codes[0], x_in[i], th_in[i], x_out[i], th_out[i]))
            d1 = np.float64(_feature(codes[1], x_in[i], th_in[i], x_out[i], th_out[i]))
            rid[j] = _passes(tests, -rid[j] - 2, d0, d1)


@njit(parallel=True, cache=True)
def pwl_kernel(ws, bs, lw, lb, codes, lo, inv_h, g, s, table, sub, tests, maps, x_in, th_in, x_out, th_out,
               out):  # pragma: no cover - compiled
    """Region look-up and affine map per track, the dense pass where there is no region; returns
    the number of dense-pass tracks.

    ``table`` (g, g): region of a uniform coarse cell, else ``-2 - k`` (mixed cell k); ``sub``
    and ``tests``: :func:`region_tests`; ``maps`` (R, 3, P-2) float32.  Two passes over blocks of
    ``BLOCK`` tracks: every track's region (:func:`_regions`, into an (N,) int32 array), then
    the output rows, each written once (the second pass keeps the visited regions' maps in cache
    instead of sharing it with the look-up tables).
    """
    n = out.shape[0]
    p = out.shape[1]
    nb = (n + BLOCK - 1) // BLOCK
    wmax = 1
    for w in ws:
        wmax = max(wmax, w.shape[1])
    rid = np.empty(n, dtype=np.int32)
    for b in prange(nb):
        i0 = b * BLOCK
        i1 = min(n, i0 + BLOCK)
        cell = np.empty(BLOCK, dtype=np.int64)
        _regions(codes, lo, inv_h, g, s, table, sub, tests, x_in, th_in, x_out, th_out, i0, i1, rid[i0:i1], cell)
    n_dense = 0
    for b in prange(nb):
        h = np.empty(wmax, dtype=ws[0].dtype)
        hg = np.empty(wmax, dtype=ws[0].dtype)
        dense = 0
        for i in range(b * BLOCK, min(n, (b + 1) * BLOCK)):
            x0 = x_in[i]
            t0 = th_in[i]
            x1 = x_out[i]
            t1 = th_out[i]
            o = out[i]
            o[0] = x0
            o[p - 1] = x1
            r = rid[i]
            if r >= 0:
                f0 = _feature(codes[0], x0, t0, x1, t1)
                f1 = _feature(codes[1], x0, t0, x1, t1)
                c = maps[r, 0]
                a0 = maps[r, 1]
                a1 = maps[r, 2]
                for k in range(p - 2):
                    o[k + 1] = x0 + c[k] + a0[k] * f0 + a1[k] * f1
            else:
                dense += 1
                _forward_row(ws, bs, lw, lb, codes, x0, t0, x1, t1, h, hg, out, i)
        n_dense += dense
    return n_dense


def region_tables(net, *, grid: int = 256, subgrid: int = 8, half_width_sigma: float = 5.0,
                  block_points: int = 65_536) -> dict:
    """The look-up tables of the piecewise-affine form of a 2-input ReLU PPNN (module docstring).

    Parameters
    ----------
    net : a PPNN with two input features (see :func:`network_arrays`)
    grid : cells per axis of the coarse grid over the input domain
    subgrid : sub-cells per axis in each coarse cell that a region boundary crosses
    half_width_sigma : the domain is ``in_mean +- half_width_sigma * in_std`` per feature
    block_points : grid points evaluated per block (bounds the memory)

    Returns
    -------
    dict with ``lo`` (2,) and ``inv_h`` (2,) float64 (domain start and cells per unit),
    ``table`` (grid, grid) int32 (region of a uniform cell, ``-(k+2)`` for mixed cell k),
    ``sub`` (n_mixed, subgrid, subgrid) int32 and ``tests`` (T,) float64 (the sub-cells'
    regions or test lists, :func:`region_tests`), ``maps`` (R, 3, P-2) float32 (offsets mm =
    c + a0 f0 + a1 f1, linear baseline included), ``n_regions``, ``n_mixed_cells`` and
    ``domain`` [(lo, hi)] per feature.
    """
    ws, bs = dense_weights(net)
    mean, std = input_normalisation(net)
    lo = mean - half_width_sigma * std
    hi = mean + half_width_sigma * std
    table: dict[int, int] = {}
    store: list[np.ndarray] = []

    def ids_of(points: np.ndarray) -> np.ndarray:
        out = np.empty(len(points), dtype=np.int64)
        for s in range(0, len(points), block_points):
            out[s:s + block_points] = region_ids(activation_patterns(ws, bs, points[s:s + block_points]), table, store)
        return out

    # coarse corners
    ax0 = np.linspace(lo[0], hi[0], grid + 1)
    ax1 = np.linspace(lo[1], hi[1], grid + 1)
    c0, c1 = np.meshgrid(ax0, ax1, indexing="ij")
    cid = ids_of(np.stack([c0.ravel(), c1.ravel()], axis=1)).reshape(grid + 1, grid + 1)
    same = ((cid[:-1, :-1] == cid[1:, :-1]) & (cid[:-1, :-1] == cid[:-1, 1:])
            & (cid[:-1, :-1] == cid[1:, 1:]))
    coarse = np.where(same, cid[:-1, :-1], -1).astype(np.int32)
    mixed = np.argwhere(~same)
    cand = np.full((max(len(mixed), 1), subgrid, subgrid, 4), -1, dtype=np.int32)
    h0 = (hi[0] - lo[0]) / grid
    h1 = (hi[1] - lo[1]) / grid
    frac = np.linspace(0.0, 1.0, subgrid + 1)
    f0, f1 = np.meshgrid(frac, frac, indexing="ij")
    per_cell = (subgrid + 1) ** 2
    cells_per_block = max(1, block_points // per_cell)
    for s in range(0, len(mixed), cells_per_block):
        cells = mixed[s:s + cells_per_block]
        p0 = lo[0] + (cells[:, 0, None, None] + f0[None]) * h0
        p1 = lo[1] + (cells[:, 1, None, None] + f1[None]) * h1
        sid = ids_of(np.stack([p0.ravel(), p1.ravel()], axis=1)).reshape(len(cells), subgrid + 1, subgrid + 1)
        corners = np.stack([sid[:, :-1, :-1], sid[:, 1:, :-1], sid[:, :-1, 1:], sid[:, 1:, 1:]], axis=-1)
        corners = -np.sort(-corners, axis=-1)                     # descending
        dup = np.zeros(corners.shape, dtype=bool)
        dup[..., 1:] = corners[..., 1:] == corners[..., :-1]
        distinct = np.where(dup, -1, corners)
        distinct = -np.sort(-distinct, axis=-1)                   # distinct first, -1 padding last
        distinct[distinct[..., 1] == -1, 1:] = -2                 # a uniform sub-cell
        cand[s:s + len(cells)] = distinct
    coarse[mixed[:, 0], mixed[:, 1]] = -2 - np.arange(len(mixed), dtype=np.int32)
    pats = np.array(store, dtype=np.uint8).reshape(len(store), -1)
    maps, pre, on = affine_maps(ws, bs, pats)
    lw, lb = linear_skip(net)  # the linear baseline adds to every region's map
    maps[:, 0] += lb
    maps[:, 1:] += lw[None]
    sub, tests = region_tests(mixed, cand, lo, np.array([h0, h1]), pre, on)
    return {"lo": lo.astype(np.float64), "inv_h": (grid / (hi - lo)).astype(np.float64),
            "table": np.ascontiguousarray(coarse), "sub": sub, "tests": tests,
            "maps": np.ascontiguousarray(maps, dtype=np.float32),  # (R, 3, P-2)
            "n_regions": int(len(store)), "n_mixed_cells": int(len(mixed)),
            "domain": [(float(a), float(b)) for a, b in zip(lo, hi)]}
