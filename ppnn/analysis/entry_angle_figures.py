"""RMSE vs projected entry angle (divergent beams): a pure figure of
:func:`ppnn.eval.entry_angle.rmse_vs_entry_angle`'s table.

Errors: :class:`~ppnn.core.errors.PPNNError` when the table lacks a needed column.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import plotly.graph_objects as go

from ppnn.analysis import style

__all__ = ["entry_angle_figure"]


def entry_angle_figure(df: pd.DataFrame, *, bands: bool = True,
                       title: str | None = "RMSE vs projected entry angle") -> go.Figure:
    """RMSE over the interior planes (mm) vs entry angle (mrad), one line per (data set, method)."""
    style.require_columns(df, ["dataset", "method", "angle_mid_rad", "rmse_mm", "ci_lo_mm", "ci_hi_mm"], "entry_angle_figure")
    fig = go.Figure()
    many = df["dataset"].nunique() > 1
    for (ds, m), g in df.groupby(["dataset", "method"], sort=False):
        g = g[np.isfinite(g["rmse_mm"].to_numpy(dtype=float))]
        color = style.method_color(m)
        name = f"{ds}: {style.method_label(m)}" if many else style.method_label(m)
        x = 1e3 * g["angle_mid_rad"].to_numpy()
        if bands and np.isfinite(g["ci_lo_mm"]).any():
            fig.add_trace(go.Scatter(x=np.r_[x, x[::-1]], y=np.r_[g["ci_hi_mm"].to_numpy(), g["ci_lo_mm"].to_numpy()[::-1]],
                                     fill="toself", fillcolor=style.rgba(color, 0.15), line=dict(width=0),
                                     hoverinfo="skip", showlegend=False, name=f"{name} 95% CI"))
        fig.add_trace(go.Scatter(x=x, y=g["rmse_mm"].to_numpy(), mode="lines+markers", name=name,
                                 line=dict(color=color, width=2)))
    fig.update_xaxes(title_text="projected entry angle (mrad)")
    fig.update_yaxes(title_text="RMSE over depth (mm)")
    return style.apply_layout(fig, title=title)
