"""Second derivative of the true tracks per delta-RMSE quartile (the study's ``fig:second_der``).

Finite-difference scheme: the three-point central second difference on the
scoring planes,

    d2x/dz2 (z_i) = 2 [ (x_{i+1} - x_i) / h_+  -  (x_i - x_{i-1}) / h_- ] / (h_+ + h_-),
    h_+ = z_{i+1} - z_i,  h_- = z_i - z_{i-1},

evaluated at the interior planes ``z_1 .. z_{P-2}`` (no value at entrance/exit).
On the uniform 1 mm grid it is ``(x_{i+1} - 2 x_i + x_{i-1}) / (1 mm)^2``; it is
exact for a parabola.  Units: mm / mm^2 = 1/mm.

Figure (a): distribution of all ``d2x/dz2`` values of the tracks of each group
(normalised to the fraction of values per group).  Figure (b): distribution of
the depth at which ``|d2x/dz2|`` is largest, one entry per track.
"""

from __future__ import annotations

import copy
import functools
from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd
import plotly.graph_objects as go
from plotly.subplots import make_subplots

from ppnn.analysis import style
from ppnn.analysis.examples import with_grid
from ppnn.core.errors import PPNNError

__all__ = ["SCHEME", "second_derivative", "second_derivative_tables", "second_derivative_figure"]

SCHEME = "central second difference (3-point, non-uniform form) at interior planes; 1 mm grid: (x[i+1]-2x[i]+x[i-1])/h^2"


def second_derivative(z_mm: np.ndarray, x_mm: np.ndarray) -> np.ndarray:
    """``d2x/dz2`` at the interior planes (see module docstring for the scheme).

    Parameters
    ----------
    z_mm : (P,) strictly increasing depths, P >= 3
    x_mm : (N, P) or (P,) positions, mm

    Returns
    -------
    (N, P-2) (or (P-2,)) float64, 1/mm, at ``z_mm[1:-1]``.
    """
    z = np.asarray(z_mm, dtype=np.float64)
    x = np.asarray(x_mm, dtype=np.float64)  # one cast of a float32 block
    if z.ndim != 1 or z.size < 3 or np.any(np.diff(z) <= 0):
        raise PPNNError("second_derivative: z_mm must be strictly increasing with at least 3 planes")
    if x.shape[-1] != z.size:
        raise PPNNError(f"second_derivative: x has {x.shape[-1]} planes, z has {z.size}")
    hm = z[1:-1] - z[:-2]
    hp = z[2:] - z[1:-1]
    # the same formula with the input cast to float64 once and in-place steps (mixed float32 /
    # float64 operands would cost a cast per operation)
    d2 = np.subtract(x[..., 2:], x[..., 1:-1])
    d2 /= hp
    back = np.subtract(x[..., 1:-1], x[..., :-2])
    back /= hm
    d2 -= back
    d2 *= 2.0 / (hp + hm)
    return d2


def second_derivative_tables(
    z_mm: np.ndarray,
    true_x_mm: np.ndarray,
    groups: np.ndarray,
    *,
    group_labels: Sequence[str] | None = None,
    n_bins: int = 200,
    value_range: tuple[float, float] | None = None,
    depth_bin_mm: float = 5.0,
    chunk: int = 4096,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Histograms of ``d2x/dz2`` and of the depth of ``max |d2x/dz2|`` per group.

    Parameters
    ----------
    z_mm : (P,) depths
    true_x_mm : (N, P) true paths (any array-like supporting row slicing)
    groups : (N,) int group per track (``-1``: not used), e.g.
        :func:`ppnn.analysis.examples.quantile_groups` with 4 quartiles
    group_labels : names of groups 0..G-1 (default ``"Q1".."QG"``)
    n_bins : bins of the d2x/dz2 histogram
    value_range : its range (default: symmetric, 1.5 x the 99.9 % quantile of
        ``|d2x/dz2|`` over the first 20 000 tracks; values outside are counted)
    depth_bin_mm : bin width of the depth histogram
    chunk : tracks per block (4096: the block's temporaries stay in cache)

    Returns
    -------
    d2 : DataFrame ``group, bin_lo, bin_hi, bin_center, count, count_err,
        fraction, fraction_err`` (``fraction = count / values in group``).
    zmax : DataFrame ``group, bin_lo, bin_hi, bin_center, count, count_err,
        fraction, fraction_err`` in depth (mm).
    Both carry ``attrs["scheme"]``; ``d2`` counts out-of-range values in
    ``attrs["n_outside"]``.
    """
    z = np.asarray(z_mm, dtype=np.float64)
    g = np.asarray(groups, dtype=np.int64).ravel()
    n_groups = int(g.max()) + 1 if g.size and g.max() >= 0 else 0
    if n_groups == 0:
        raise PPNNError("second_derivative_tables: no track belongs to a group")
    labels = list(group_labels) if group_labels is not None else [f"Q{i + 1}" for i in range(n_groups)]
    if len(labels) < n_groups:
        raise PPNNError(f"second_derivative_tables: {len(labels)} labels for {n_groups} groups")
    rows = np.flatnonzero(g >= 0)
    if value_range is None:
        # 1.5 x the 99.9 % quantile of |d2x/dz2| over the first 20 000 tracks: a few
        # single-scattering kinks would otherwise squeeze the distribution into one bin;
        # the values outside are counted (attrs["n_outside"]), not dropped silently
        sample = np.abs(second_derivative(z, np.asarray(true_x_mm[rows[:20_000]])))
        sample = sample[np.isfinite(sample)]
        amax = 1.5 * float(np.quantile(sample, 0.999)) if sample.size else 1.0
        amax = amax if amax > 0 else 1.0
        value_range = (-amax, amax)
    edges = np.linspace(value_range[0], value_range[1], n_bins + 1)
    zi = z[1:-1]
    zedges = np.arange(np.floor(zi[0] / depth_bin_mm) * depth_bin_mm, zi[-1] + depth_bin_mm, depth_bin_mm)
    if zedges[-1] < zi[-1]:
        zedges = np.append(zedges, zedges[-1] + depth_bin_mm)
    # one vectorised pass per block of tracks: the second difference (N, P-2), its histogram
    # bin by arithmetic on the uniform edges (no search), and group x bin counts by bincount
    n_zb = zedges.size - 1
    inv_w = n_bins / (edges[-1] - edges[0])
    hcount = np.zeros(n_groups * n_bins, dtype=np.int64)
    zcount = np.zeros(n_groups * n_zb, dtype=np.int64)
    n_outside = 0
    for s in range(0, rows.size, chunk):
        r = rows[s : s + chunk]
        d2 = second_derivative(z, np.asarray(true_x_mm[r]))
        gr = g[r]
        u = (d2 - edges[0]) * inv_w
        ok = (u >= 0.0) & (u <= n_bins)                      # the last edge belongs to the last bin
        b = np.minimum(u, n_bins - 1).astype(np.int64)
        flat = (gr[:, None] * n_bins + b)[ok]
        n_outside += int(d2.size - flat.size)
        hcount += np.bincount(flat, minlength=n_groups * n_bins)
        zm = zi[np.argmax(np.abs(d2), axis=1)]
        zb = np.clip(((zm - zedges[0]) // depth_bin_mm).astype(np.int64), 0, n_zb - 1)
        zcount += np.bincount(gr * n_zb + zb, minlength=n_groups * n_zb)
    hcount = hcount.reshape(n_groups, n_bins)
    zcount = zcount.reshape(n_groups, n_zb)
    n_vals = np.bincount(g[rows], minlength=n_groups) * (z.size - 2)
    n_tracks = np.bincount(g[rows], minlength=n_groups)

    def frame(counts: np.ndarray, e: np.ndarray, totals: np.ndarray) -> pd.DataFrame:
        out = []
        for i in range(n_groups):
            c = counts[i].astype(np.float64)
            tot = max(int(totals[i]), 1)
            out.append(pd.DataFrame({
                "group": labels[i], "bin_lo": e[:-1], "bin_hi": e[1:], "bin_center": 0.5 * (e[:-1] + e[1:]),
                "count": counts[i], "count_err": np.sqrt(c), "fraction": c / tot, "fraction_err": np.sqrt(c) / tot,
            }))
        return pd.concat(out, ignore_index=True)

    d2df = frame(hcount, edges, n_vals)
    zdf = frame(zcount, zedges, n_tracks)
    for df in (d2df, zdf):
        df.attrs["scheme"] = SCHEME
    d2df.attrs["n_outside"] = n_outside
    return d2df, zdf


@functools.lru_cache(maxsize=1)
def _panels_layout() -> tuple[dict, Any, Any]:
    """``make_subplots`` of the two panels, computed once (``make_subplots`` is slow, and every redraw needs it):
    layout without the template, and the subplot grid (:func:`ppnn.analysis.examples.with_grid`)."""
    fig = make_subplots(rows=1, cols=2, subplot_titles=["d2x/dz2 per delta-RMSE quartile", "depth of max |d2x/dz2|"])
    layout = fig.layout.to_plotly_json()
    layout.pop("template", None)  # style.apply_layout sets the template
    return layout, fig._grid_ref, fig._grid_str


def second_derivative_figure(d2: pd.DataFrame, zmax: pd.DataFrame, *,
                             title: str | None = "Second derivative of the true tracks") -> go.Figure:
    """(a) d2x/dz2 distribution per group (log y); (b) depth of max |d2x/dz2|.

    Built as one figure from trace and layout dictionaries (validated once) on the cached
    two-panel layout: the page redraws it on every cut change.
    """
    grid = _panels_layout()
    layout = copy.deepcopy(grid[0])
    data = []
    for i, (grp, g) in enumerate(d2.groupby("group", sort=False)):
        c = style.DATASET_COLORS[i % len(style.DATASET_COLORS)]
        data.append(dict(type="scatter", x=g["bin_center"].to_numpy(), y=style.log_safe(g["fraction"]),
                         mode="lines", line=dict(color=c, shape="hvh"), name=str(grp), legendgroup=str(grp),
                         xaxis="x", yaxis="y"))
        h = zmax[zmax["group"] == grp]
        data.append(dict(type="scatter", x=h["bin_center"].to_numpy(), y=h["fraction"].to_numpy(), mode="lines",
                         line=dict(color=c, shape="hvh"), name=f"{grp} depth", legendgroup=str(grp),
                         showlegend=False, xaxis="x2", yaxis="y2"))
    n_out = d2.attrs.get("n_outside")
    if n_out:
        layout["annotations"].append(dict(text=f"{n_out} values outside the range", xref="x domain",
                                          yref="y domain", x=0.98, y=0.98, showarrow=False, font=dict(size=10)))
    layout["xaxis"]["title"] = {"text": "d2x/dz2 (1/mm)"}
    layout["xaxis2"]["title"] = {"text": "z of max |d2x/dz2| (mm)"}
    layout["yaxis"].update(title={"text": "fraction of values"}, type="log")
    layout["yaxis2"]["title"] = {"text": "fraction of tracks"}
    return style.apply_layout(with_grid(go.Figure(data=data, layout=layout), grid), title=title, width=1200)
