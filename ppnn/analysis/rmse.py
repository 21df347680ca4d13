"""RMSE versus depth per method and sigma cut (the study's figure ``fig:rmse``).

Definition (as the study, x and y pooled): at plane ``p``

    RMSE(z_p) = sqrt( 1/(2 N) * sum_i [ (x_pred - x_true)^2 + (y_pred - y_true)^2 ] )

over the ``N`` tracks kept by the cut.  The 95 % band is a Poisson bootstrap over
tracks (each track enters a replicate ``Poisson(1)`` times; percentile interval),
seeded.  The table comes from the binned sums of the one evaluation,
:meth:`ppnn.eval.evaluation.Evaluation.rmse_vs_depth` (cheap for any cut).
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import plotly.graph_objects as go
from plotly.subplots import make_subplots

from ppnn.analysis import style

__all__ = ["rmse_vs_depth_figure"]


def rmse_vs_depth_figure(
    df: pd.DataFrame,
    *,
    overlay: tuple[str, str, float | None] | None = None,
    bands: bool = True,
    title: str | None = "RMSE vs depth",
) -> go.Figure:
    """Plot an :meth:`ppnn.eval.evaluation.Evaluation.rmse_vs_depth` table: one panel per data set (EM, full, ...).

    Colour = method, dash = cut, legend gives the fraction of tracks kept.
    ``overlay = (dataset, method, k)`` draws that curve (dash-dot, grey) in every
    other panel, as the study overlays PPNN on EM in the full-physics panel.
    Bands (fill between CI bounds) are separate traces named ``... 95% CI``.
    """
    datasets = list(dict.fromkeys(df["dataset"])) or [""]
    fig = make_subplots(rows=1, cols=len(datasets), shared_yaxes=True, subplot_titles=datasets,
                        horizontal_spacing=0.06)
    for col, ds in enumerate(datasets, start=1):
        sub = df[df["dataset"] == ds]
        for (method, cut), g in sub.groupby(["method", "cut"], sort=False):
            k = g["k"].iloc[0]
            color = style.method_color(method)
            name = f"{ds}: {style.method_label(method)}, {cut} ({100 * g['fraction_kept'].iloc[0]:.1f}% kept)"
            if bands and np.isfinite(g["ci_lo_mm"]).any():
                fig.add_trace(
                    go.Scatter(
                        x=np.concatenate([g["z_mm"].to_numpy(), g["z_mm"].to_numpy()[::-1]]),
                        y=np.concatenate([g["ci_hi_mm"].to_numpy(), g["ci_lo_mm"].to_numpy()[::-1]]),
                        fill="toself", fillcolor=style.rgba(color, 0.18), line=dict(width=0),
                        hoverinfo="skip", showlegend=False, name=f"{name} 95% CI",
                    ),
                    row=1, col=col,
                )
            fig.add_trace(
                go.Scatter(x=g["z_mm"].to_numpy(), y=g["rmse_mm"].to_numpy(), mode="lines", name=name,
                           line=dict(color=color, dash=style.cut_dash(None if np.isnan(k) else k), width=2)),
                row=1, col=col,
            )
        if overlay is not None and overlay[0] != ds:
            ods, om, ok = overlay
            g = df[(df["dataset"] == ods) & (df["method"] == om) & (df["cut"] == style.cut_label(ok))]
            if len(g):
                fig.add_trace(
                    go.Scatter(x=g["z_mm"].to_numpy(), y=g["rmse_mm"].to_numpy(), mode="lines",
                               name=f"{ods}: {style.method_label(om)}, {style.cut_label(ok)} (overlay)",
                               line=dict(color="#555555", dash="longdashdot", width=2)),
                    row=1, col=col,
                )
        fig.update_xaxes(title_text="depth z (mm)", row=1, col=col)
    fig.update_yaxes(title_text="RMSE (mm)", row=1, col=1)
    style.apply_layout(fig, title=title, width=max(700, 560 * len(datasets)))
    return fig
