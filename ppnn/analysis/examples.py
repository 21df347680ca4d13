"""Example tracks by delta-RMSE quantile (the study's ``fig:examples``).

Among the tracks where PPNN beats MLP (``delta = RMSE(PPNN) - RMSE(MLP) < 0``),
tracks are ranked by improvement (``-delta``, smallest first) and split into
groups by rank: 10 quantiles (figure a), or quartiles with the last quartile (the
largest improvements) split in two halves (figure b, fractions 0-25-50-75-87.5-100
%).  One track per group is drawn at random with a seeded generator, and its true
path is shown with the MLP and PPNN estimates in the x-z plane.
:func:`add_sigma_band` draws an estimator's +-1 predicted sigma band (mm) around its
path in such a track figure.
"""

from __future__ import annotations

import copy
import functools
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd
import plotly.graph_objects as go
from plotly.subplots import make_subplots

from ppnn.analysis import style
from ppnn.core.errors import PPNNError

__all__ = ["group_fractions", "quantile_groups", "pick_tracks_by_quantile", "examples_table", "examples_figure",
           "with_grid", "add_sigma_band"]

QUARTILES_SPLIT = "quartiles-split"


def group_fractions(n_quantiles: int | str = 10) -> np.ndarray:
    """Rank-fraction edges of the groups: ``linspace(0, 1, n+1)`` or the split quartiles."""
    if n_quantiles == QUARTILES_SPLIT:
        return np.array([0.0, 0.25, 0.5, 0.75, 0.875, 1.0])
    if isinstance(n_quantiles, str) or int(n_quantiles) < 1:
        raise PPNNError(f"n_quantiles must be a positive int or {QUARTILES_SPLIT!r}, got {n_quantiles!r}")
    return np.linspace(0.0, 1.0, int(n_quantiles) + 1)


def quantile_groups(delta_rmse: np.ndarray, n_quantiles: int | str = 10) -> np.ndarray:
    """Group number of each track, ``-1`` for tracks with ``delta >= 0`` or NaN.

    Parameters
    ----------
    delta_rmse : (N,) RMSE(PPNN) - RMSE(MLP), mm
    n_quantiles : int or ``"quartiles-split"``

    Returns
    -------
    (N,) int64: group 0 holds the smallest improvements, the last group the largest.
    """
    d = np.asarray(delta_rmse, dtype=np.float64).ravel()
    edges = group_fractions(n_quantiles)
    groups = np.full(d.size, -1, dtype=np.int64)
    neg = np.flatnonzero(np.isfinite(d) & (d < 0))
    m = neg.size
    if m == 0:
        return groups
    order = np.argsort(-d[neg], kind="stable")  # improvement ascending
    rank = np.empty(m, dtype=np.int64)
    rank[order] = np.arange(m)
    groups[neg] = np.searchsorted(edges[1:-1], rank / m, side="right")
    return groups


def pick_tracks_by_quantile(delta_rmse: np.ndarray, n_quantiles: int | str = 10, seed: int = 0) -> np.ndarray:
    """One random track (index into ``delta_rmse``) from each quantile group.

    Parameters
    ----------
    delta_rmse : (N,) per-track RMSE(PPNN) - RMSE(MLP), mm
    n_quantiles : 10 (deciles) or ``"quartiles-split"`` (5 groups)
    seed : seed of the draw (the same seed gives the same tracks)

    Returns
    -------
    (G,) int64 indices, group order (smallest improvement first).

    Raises
    ------
    PPNNError
        When a group is empty (fewer improved tracks than groups).
    """
    groups = quantile_groups(delta_rmse, n_quantiles)
    n_groups = len(group_fractions(n_quantiles)) - 1
    members = np.flatnonzero(groups >= 0)
    counts = np.bincount(groups[members], minlength=n_groups)
    if np.any(counts == 0):
        raise PPNNError(
            f"pick_tracks_by_quantile: {members.size} tracks with delta-RMSE < 0 cannot fill {n_groups} groups "
            f"(empty groups: {np.flatnonzero(counts == 0).tolist()})"
        )
    order = members[np.argsort(groups[members], kind="stable")]
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    rng = np.random.default_rng(seed)
    return order[starts + rng.integers(0, counts)].astype(np.int64)


def examples_table(
    z_mm: np.ndarray,
    indices: Sequence[int],
    true_x_mm: np.ndarray,
    paths_mm: Mapping[str, np.ndarray],
    *,
    delta_rmse: np.ndarray | None = None,
    group_labels: Sequence[str] | None = None,
) -> pd.DataFrame:
    """Tidy paths of the picked tracks.

    Parameters
    ----------
    z_mm : (P,) depths
    indices : (G,) track indices (for labelling)
    true_x_mm : (G, P) true paths
    paths_mm : ``{method: (G, P)}`` estimated paths
    delta_rmse : (G,) delta of each picked track (optional column)
    group_labels : (G,) group names (default ``"Q1".."QG"``)

    Returns
    -------
    DataFrame ``group, track, delta_rmse_mm, method ("true"|...), z_mm, x_mm``.
    """
    z = np.asarray(z_mm, dtype=np.float64)
    idx = np.asarray(indices, dtype=np.int64)
    g = idx.size
    labels = list(group_labels) if group_labels is not None else [f"Q{i + 1}" for i in range(g)]
    dl = np.full(g, np.nan) if delta_rmse is None else np.asarray(delta_rmse, dtype=np.float64)
    frames = []
    for method, arr in {"true": true_x_mm, **dict(paths_mm)}.items():
        a = np.asarray(arr, dtype=np.float64)
        if a.shape != (g, z.size):
            raise PPNNError(f"examples_table: {method} paths have shape {a.shape}, expected {(g, z.size)}")
        frames.append(pd.DataFrame({
            "group": np.repeat(labels, z.size), "track": np.repeat(idx, z.size),
            "delta_rmse_mm": np.repeat(dl, z.size), "method": method,
            "z_mm": np.tile(z, g), "x_mm": a.ravel(),
        }))
    return pd.concat(frames, ignore_index=True)


@functools.lru_cache(maxsize=16)
def _panel_grid(n_rows: int, n_cols: int, n_panels: int) -> tuple[dict, Any, Any]:
    """``make_subplots`` of the grid, computed once per grid (``make_subplots`` is slow): its layout
    (axes domains, one title annotation per panel) without the template, and its subplot
    grid (``_grid_ref``, ``_grid_str``: what ``add_trace(row=, col=)`` on the figure needs)."""
    fig = make_subplots(rows=n_rows, cols=n_cols, subplot_titles=[" "] * n_panels, horizontal_spacing=0.04,
                        vertical_spacing=0.16)
    layout = fig.layout.to_plotly_json()
    layout.pop("template", None)  # style.apply_layout sets the template
    return layout, fig._grid_ref, fig._grid_str


def with_grid(fig: go.Figure, grid: tuple[dict, Any, Any]) -> go.Figure:
    """``fig`` made a subplot figure of ``grid`` (as ``make_subplots`` does it: the grid attributes
    set on the figure), so that traces can be added by ``row``/``col`` afterwards."""
    fig.__dict__["_grid_ref"] = grid[1]
    fig.__dict__["_grid_str"] = grid[2]
    return fig


def examples_figure(df: pd.DataFrame, *, title: str | None = "Example tracks where PPNN beats MLP",
                    n_cols: int = 5) -> go.Figure:
    """Small multiples: one panel per group, true path (black) with estimates.

    Built as one figure from trace and layout dictionaries (validated once) on the cached
    subplot grid: the same figure as ``make_subplots`` + ``add_trace(row, col)``, built with
    less validation work (the track explorer redraws it on every cut change).
    """
    groups = list(dict.fromkeys(df["group"]))
    n_cols = min(n_cols, max(len(groups), 1))
    n_rows = math.ceil(len(groups) / n_cols)
    grid = _panel_grid(n_rows, n_cols, len(groups))
    layout = copy.deepcopy(grid[0])
    data = []
    for i, (grp, sub) in enumerate(df.groupby("group", sort=False)):
        r = sub.iloc[0]
        # two short lines: five panels side by side must not overlap in a narrow page
        d = float(r["delta_rmse_mm"])
        layout["annotations"][i].update(
            text=f"{grp}<br>track {int(r['track'])}" + (f", dRMSE {d:.3f} mm" if np.isfinite(d) else ""),
            font={"size": 10})
        row, col = i // n_cols + 1, i % n_cols + 1
        ax = "" if i == 0 else str(i + 1)
        for method, g in sub.groupby("method", sort=False):
            data.append(dict(type="scatter", x=g["z_mm"].to_numpy(), y=g["x_mm"].to_numpy(), mode="lines",
                             line=dict(color=style.method_color(method), width=2 if method == "true" else 1.5,
                                       dash="solid" if method == "true" else "dash"),
                             name=style.method_label(method), legendgroup=method, showlegend=(i == 0),
                             xaxis=f"x{ax}", yaxis=f"y{ax}"))
        if row == n_rows:
            layout[f"xaxis{ax}"]["title"] = {"text": "z (mm)"}
        if col == 1:
            layout[f"yaxis{ax}"]["title"] = {"text": "x (mm)"}
    fig = style.apply_layout(with_grid(go.Figure(data=data, layout=layout), grid), title=title, width=300 * n_cols,
                             height=320 * n_rows + 80)
    if title:
        fig.update_layout(margin_t=95)  # room between the title and the two-line panel titles
    return fig


def add_sigma_band(fig: go.Figure, z_mm: np.ndarray, path_mm: np.ndarray, sigma_mm: np.ndarray, *,
                   method: str = "ppnn-plus", row: int = 1, col: int = 1, showlegend: bool = True) -> go.Figure:
    """Add the band ``path +- sigma`` (mm) of one track to panel (row, col); returns ``fig``.

    ``z_mm``, ``path_mm`` (P,); ``sigma_mm`` (P-2,) at the interior planes (zero width at the
    measured endpoints) or (P,).
    """
    z = np.asarray(z_mm, dtype=np.float64)
    x = np.asarray(path_mm, dtype=np.float64)
    s = np.asarray(sigma_mm, dtype=np.float64)
    if s.shape == (z.size - 2,):
        s = np.r_[0.0, s, 0.0]
    if x.shape != z.shape or s.shape != z.shape:
        raise PPNNError(f"add_sigma_band: path {x.shape} and sigma {np.shape(sigma_mm)} do not fit {z.size} planes")
    color = style.method_color(method)
    fig.add_trace(go.Scatter(x=np.r_[z, z[::-1]], y=np.r_[x + s, (x - s)[::-1]], fill="toself",
                             fillcolor=style.rgba(color, 0.2), line=dict(width=0), hoverinfo="skip",
                             name=f"{style.method_label(method)} +-1 sigma", legendgroup=f"{method}-sigma",
                             showlegend=showlegend), row=row, col=col)
    return fig
