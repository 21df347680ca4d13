"""Figures of the learned filter (pure functions: DataFrame -> figure or table).

* :func:`efficiency_figure` - mean RMSE vs fraction of protons kept per (method,
  filter), from :attr:`ppnn.eval.efficiency.EfficiencyCurves.table`, with the
  bootstrap band and markers at the exact k-sigma points;
* :func:`efficiency_summary` - the efficiency curves' mean RMSE at a few fractions kept
  (the table beside :func:`efficiency_figure`).

Errors: :class:`~ppnn.core.errors.PPNNError` when a table lacks a needed column.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import plotly.graph_objects as go

from ppnn.analysis import style

__all__ = ["FILTER_LABELS", "FILTER_DASHES", "efficiency_figure", "efficiency_summary"]

#: legend text per filter
FILTER_LABELS: dict[str, str] = {"core": "k-sigma cut (core sigma)", "rms": "k-sigma cut (rms sigma)",
                                 "sigma": "own predicted uncertainty",
                                 "oracle": "true error (oracle, not applicable)"}
#: line dash per filter
FILTER_DASHES: dict[str, str] = {"core": "solid", "rms": "dash", "sigma": "solid", "oracle": "dot"}
#: line dash per filter
FILTER_DASHES: dict[str, str] = {"core": "solid", "rms": "dash", "sigma": "solid", "oracle": "dot"}


def efficiency_figure(df: pd.DataFrame, *, bands: bool = True, title: str | None = "RMSE vs fraction of protons kept",
                      target: tuple[str, str, float] | None = ("mlp", "core", 3.0)) -> go.Figure:
    """Mean RMSE (mm) vs fraction kept (%), one line per (method, filter).

    ``target = (method, filter, k)`` draws a horizontal line at that curve's RMSE at
    ``k`` sigma (the MLP's 3-sigma core cut by default) when it is in ``df``.
    """
    style.require_columns(df, ["method", "filter", "fraction_kept", "mean_rmse_mm", "ci_lo_mm", "ci_hi_mm", "k"], "efficiency_figure")
    fig = go.Figure()
    for (method, filt), g in df.groupby(["method", "filter"], sort=False):
        g = g.sort_values("fraction_kept")
        color = style.method_color(method)
        name = f"{style.method_label(method)}: {FILTER_LABELS.get(filt, filt)}"
        x = 100 * g["fraction_kept"].to_numpy()
        if bands and np.isfinite(g["ci_lo_mm"]).any():
            fig.add_trace(go.Scatter(x=np.r_[x, x[::-1]], y=np.r_[g["ci_hi_mm"].to_numpy(), g["ci_lo_mm"].to_numpy()[::-1]],
                                     fill="toself", fillcolor=style.rgba(color, 0.15), line=dict(width=0),
                                     hoverinfo="skip", showlegend=False, name=f"{name} 95% CI"))
        fig.add_trace(go.Scatter(x=x, y=g["mean_rmse_mm"].to_numpy(), mode="lines", name=name,
                                 line=dict(color=color, dash=FILTER_DASHES.get(filt, "dot"), width=2)))
        pts = g[np.isfinite(g["k"].to_numpy(dtype=float))]
        if len(pts):
            fig.add_trace(go.Scatter(x=100 * pts["fraction_kept"].to_numpy(), y=pts["mean_rmse_mm"].to_numpy(),
                                     mode="markers+text", text=[f"{k:g}s" for k in pts["k"]], textposition="top left",
                                     marker=dict(color=color, size=7, symbol="circle" if filt == "core" else "square"),
                                     name=f"{name} at k sigma", showlegend=False))
    if target is not None:
        m, f, k = target
        sub = df[(df["method"] == m) & (df["filter"] == f) & np.isclose(df["k"].to_numpy(dtype=float), k)]
        if len(sub):
            y = float(sub["mean_rmse_mm"].iloc[0])
            fig.add_hline(y=y, line=dict(color="#555555", dash="dot", width=1),
                          annotation_text=f"{style.method_label(m)}, {k:g} sigma {f} cut: {y:.3f} mm "
                                          f"({100 * float(sub['fraction_kept'].iloc[0]):.1f}% kept)",
                          annotation_position="top left")
    fig.update_xaxes(title_text="protons kept (%)")
    fig.update_yaxes(title_text="mean RMSE over depth (mm)")
    return style.apply_layout(fig, title=title)


def efficiency_summary(df: pd.DataFrame, fractions=(0.9, 0.95, 0.97, 1.0)) -> pd.DataFrame:
    """Mean RMSE (mm) of each (method, filter) curve at the given fractions kept (linear interpolation
    between the computed thresholds; NaN outside the computed range), one row per curve."""
    style.require_columns(df, ["method", "filter", "fraction_kept", "mean_rmse_mm"], "efficiency_summary")
    rows = []
    for (m, f), g in df.groupby(["method", "filter"], sort=False):
        g = g.sort_values("fraction_kept")
        x, y = g["fraction_kept"].to_numpy(dtype=float), g["mean_rmse_mm"].to_numpy(dtype=float)
        row = {"method": style.method_label(m), "filter": FILTER_LABELS.get(f, f)}
        for fr in fractions:
            row[f"{100 * fr:g}% kept (mm)"] = float(np.interp(fr, x, y)) if x[0] <= fr <= x[-1] else np.nan
        rows.append(row)
    return pd.DataFrame(rows)
