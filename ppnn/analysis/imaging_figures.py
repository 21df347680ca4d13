"""Figures of the imaging study (radiographs, CT slices) as pure functions: data in, plotly figure out.

* :func:`images_figure` - images side by side on one colour scale (one panel per method,
  the truth first), optionally as differences from the truth;
* :func:`add_outline` - a line (an object's hull) drawn over every panel of :func:`images_figure`;
* :func:`profile_table` / :func:`profile_figure` - values along a line through each image;
* :func:`mtf_table` / :func:`mtf_figure` - MTF curves of an edge per method, MTF10 marked;
* :func:`rsp_table` / :func:`rsp_figure` - RSP per insert against the truth, per method.

No Streamlit: the app page and the report call these.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pandas as pd
import plotly.graph_objects as go
from plotly.subplots import make_subplots

from ppnn.analysis.style import apply_layout, method_color, method_label
from ppnn.imaging.fom import insert_rsp_table, mtf10_lp_cm, mtf_from_esf
from ppnn.sim.voxel_phantom import VoxelPhantom

__all__ = ["images_figure", "add_outline", "profile_table", "profile_figure", "mtf_table", "mtf_figure", "rsp_table", "rsp_figure"]


def images_figure(images: Mapping[str, np.ndarray], x_mm: np.ndarray, y_mm: np.ndarray, *,
                  truth: np.ndarray | None = None, difference: bool = False, title: str = "",
                  colorbar_title: str = "", zrange: tuple[float, float] | None = None) -> go.Figure:
    """One heat map per entry of ``images`` (method -> (ny, nx)) on one colour scale.

    ``x_mm`` (nx,), ``y_mm`` (ny,) pixel centres.  With ``truth`` it is shown first, or,
    with ``difference=True``, every panel shows ``image - truth`` (symmetric scale).  The axes
    have equal scales (1 mm in x is drawn as long as 1 mm in y).
    """
    panels = dict(images)
    if truth is not None and not difference:
        panels = {"truth": truth, **panels}
    if difference:
        if truth is None:
            raise ValueError("images_figure: difference=True needs the truth")
        panels = {k: v - truth for k, v in panels.items()}
    vals = np.concatenate([np.asarray(v, dtype=float)[np.isfinite(v)].ravel() for v in panels.values()] or [np.zeros(1)])
    if zrange is None:
        if difference:
            a = float(np.nanpercentile(np.abs(vals), 99)) if vals.size else 1.0
            zrange = (-a, a)
        else:
            zrange = (float(np.nanpercentile(vals, 1)), float(np.nanpercentile(vals, 99)))
    fig = make_subplots(rows=1, cols=len(panels), shared_yaxes=True,
                        subplot_titles=[method_label(k) if k != "truth" else "truth" for k in panels])
    for i, (k, v) in enumerate(panels.items(), start=1):
        fig.add_trace(go.Heatmap(z=v, x=x_mm, y=y_mm, coloraxis="coloraxis", name=k), row=1, col=i)
        # 1 mm across is 1 mm down: each panel's x scale anchored to its y axis
        fig.update_xaxes(title_text="x (mm)", scaleanchor=f"y{'' if i == 1 else i}", scaleratio=1.0,
                         constrain="domain", row=1, col=i)
    fig.update_layout(coloraxis={"colorscale": "RdBu_r" if difference else "Gray", "cmin": zrange[0],
                                 "cmax": zrange[1], "colorbar": {"title": colorbar_title}})
    fig.update_yaxes(title_text="mm", row=1, col=1)
    return apply_layout(fig, title=title)


def add_outline(fig: go.Figure, x_mm: np.ndarray, y_mm: np.ndarray, *, name: str = "hull",
                color: str = "#ff7f0e") -> go.Figure:
    """Draw the line ``(x_mm, y_mm)`` ((V,) each, mm in the images' axes; NaN breaks it) over every panel
    of an :func:`images_figure` (one trace per heat map, on its axes; in the legend once).  The panels
    keep their equal scales.  Returns ``fig`` (changed in place)."""
    x = np.asarray(x_mm, dtype=float)
    y = np.asarray(y_mm, dtype=float)
    if x.shape != y.shape or x.ndim != 1:
        raise ValueError(f"add_outline: x_mm and y_mm must be (V,) of one length, got {x.shape} and {y.shape}")
    heatmaps = [t for t in fig.data if t.type == "heatmap"]
    for i, t in enumerate(heatmaps):
        fig.add_trace(go.Scatter(x=x, y=y, mode="lines", name=name, line={"color": color, "width": 1.5},
                                 xaxis=t.xaxis, yaxis=t.yaxis, showlegend=i == 0, legendgroup=name,
                                 hoverinfo="skip"))
    return fig


def profile_table(images: Mapping[str, np.ndarray], x_mm: np.ndarray, y_mm: np.ndarray, *, axis: str = "x",
                  at_mm: float = 0.0) -> pd.DataFrame:
    """Tidy values along the row (``axis="x"``) or column (``"y"``) nearest ``at_mm``: method, position_mm, value."""
    rows = []
    for k, v in images.items():
        v = np.asarray(v)
        if axis == "x":
            i = int(np.argmin(np.abs(np.asarray(y_mm) - at_mm)))
            pos, line = np.asarray(x_mm), v[i, :]
        else:
            i = int(np.argmin(np.abs(np.asarray(x_mm) - at_mm)))
            pos, line = np.asarray(y_mm), v[:, i]
        rows.append(pd.DataFrame({"method": k, "position_mm": pos, "value": line}))
    return pd.concat(rows, ignore_index=True) if rows else pd.DataFrame(columns=["method", "position_mm", "value"])


def profile_figure(df: pd.DataFrame, *, value_label: str = "WEPL (mm)", title: str = "") -> go.Figure:
    """Line per method of :func:`profile_table`."""
    fig = go.Figure()
    for k, g in df.groupby("method", sort=False):
        fig.add_trace(go.Scatter(x=g["position_mm"], y=g["value"], mode="lines", name=method_label(k),
                                 line={"color": method_color(k)}))
    fig.update_xaxes(title_text="position (mm)")
    fig.update_yaxes(title_text=value_label)
    return apply_layout(fig, title=title)


def mtf_table(esfs: Mapping[str, tuple[np.ndarray, np.ndarray]]) -> tuple[pd.DataFrame, dict[str, float]]:
    """MTF curves (method, f_lp_cm, mtf) up to 20 lp/cm and the MTF10 per method from ESFs ``(x_mm, esf)``."""
    rows, m10 = [], {}
    for k, (x, e) in esfs.items():
        f, m = mtf_from_esf(x, e)
        m10[k] = mtf10_lp_cm(f, m)
        sel = f <= 20.0
        rows.append(pd.DataFrame({"method": k, "f_lp_cm": f[sel], "mtf": m[sel]}))
    return (pd.concat(rows, ignore_index=True) if rows else pd.DataFrame(columns=["method", "f_lp_cm", "mtf"])), m10


def mtf_figure(df: pd.DataFrame, mtf10: Mapping[str, float], *, title: str = "") -> go.Figure:
    """MTF per method, the 10 % level dotted and each MTF10 in the legend."""
    fig = go.Figure()
    for k, g in df.groupby("method", sort=False):
        v = mtf10.get(k, float("nan"))
        fig.add_trace(go.Scatter(x=g["f_lp_cm"], y=g["mtf"], mode="lines", line={"color": method_color(k)},
                                 name=f"{method_label(k)} (MTF10 {v:.2f} lp/cm)"))
    fig.add_hline(y=0.1, line_dash="dot", line_color="#888888")
    fig.update_xaxes(title_text="spatial frequency (lp/cm)")
    fig.update_yaxes(title_text="MTF", range=[0, 1.05])
    return apply_layout(fig, title=title)


def rsp_table(slices: Mapping[str, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]],
              phantom: VoxelPhantom) -> pd.DataFrame:
    """Tidy RSP per insert and method from ``method -> (rsp, rsp_true, x_mm, z_mm)``."""
    rows = []
    for k, (rsp, truth, x, z) in slices.items():
        for r in insert_rsp_table(rsp, truth, x, z, phantom):
            rows.append({"method": k, **r})
    return pd.DataFrame(rows)


def rsp_figure(df: pd.DataFrame, *, title: str = "") -> go.Figure:
    """RSP error (%) per insert, one bar group per method, error bars = ROI standard deviation (%)."""
    fig = go.Figure()
    for k, g in df.groupby("method", sort=False):
        fig.add_trace(go.Bar(x=g["insert"], y=g["error_percent"], name=method_label(k),
                             marker_color=method_color(k),
                             error_y={"type": "data", "array": 100 * g["rsp_std"] / g["rsp_true"]}))
    fig.add_hrect(y0=-0.5, y1=0.5, fillcolor="#cccccc", opacity=0.3, line_width=0)
    fig.update_xaxes(title_text="insert")
    fig.update_yaxes(title_text="RSP error (%)")
    return apply_layout(fig.update_layout(barmode="group"), title=title)
