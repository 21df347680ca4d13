"""Water vs slab phantom at 230 MeV (the study's ``fig:230mev``).

(a) RMSE vs depth for both phantoms, PPNN and MLP; (b) the percentage reduction
of the RMSE by PPNN over MLP at each depth,

    reduction(z) = 100 * (RMSE_MLP(z) - RMSE_PPNN(z)) / RMSE_MLP(z)   [%],

NaN where RMSE_MLP = 0 (entrance and exit planes, exact by construction).  With
paired bootstrap replicates (same resampled tracks for both methods, as
:class:`ppnn.eval.evaluation.Evaluation` keeps) the reduction gets a
percentile interval.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pandas as pd
import plotly.graph_objects as go
from plotly.subplots import make_subplots

from ppnn.analysis import style
from ppnn.eval.stats import percentile_ci
from ppnn.core.errors import PPNNError

__all__ = ["percentage_reduction", "slab_reduction_table", "slab_summary", "slab_figure"]


def percentage_reduction(rmse_ref: np.ndarray, rmse_new: np.ndarray) -> np.ndarray:
    """``100 (ref - new) / ref`` elementwise; NaN where ``ref == 0``."""
    a = np.asarray(rmse_ref, dtype=np.float64)
    b = np.asarray(rmse_new, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(a > 0, 100.0 * (a - b) / a, np.nan)


def slab_reduction_table(
    rmse_df: pd.DataFrame,
    *,
    ref: str = "mlp",
    new: str = "ppnn",
    replicates: Mapping[tuple[str, str, str], np.ndarray] | None = None,
    ci: float = 0.95,
) -> pd.DataFrame:
    """Percentage reduction per depth, per data set and cut.

    Parameters
    ----------
    rmse_df : an :meth:`ppnn.eval.evaluation.Evaluation.rmse_vs_depth` frame holding
        ``ref`` and ``new`` for each data set (e.g. "water230_full", "slab230_full")
    ref, new : methods (reduction of ``new`` over ``ref``)
    replicates : optional ``{(dataset, method, cut): (B, P) bootstrap RMSE
        replicates}``, paired between methods
    ci : interval level

    Returns
    -------
    DataFrame ``dataset, cut, k, z_mm, rmse_ref_mm, rmse_new_mm, reduction_pct,
    ci_lo_pct, ci_hi_pct``.
    """
    frames = []
    for (ds, cut), g in rmse_df.groupby(["dataset", "cut"], sort=False):
        a = g[g["method"] == ref]
        b = g[g["method"] == new]
        if not len(a) or not len(b):
            continue
        if not np.array_equal(a["z_mm"].to_numpy(), b["z_mm"].to_numpy()):
            raise PPNNError(f"slab_reduction_table: {ref} and {new} depths differ for {ds}")
        red = percentage_reduction(a["rmse_mm"].to_numpy(), b["rmse_mm"].to_numpy())
        lo = hi = np.full(red.size, np.nan)
        if replicates is not None and (ds, ref, cut) in replicates and (ds, new, cut) in replicates:
            reps = percentage_reduction(replicates[(ds, ref, cut)], replicates[(ds, new, cut)])
            lo, hi = percentile_ci(reps, ci, axis=0)
        frames.append(pd.DataFrame({
            "dataset": ds, "cut": cut, "k": a["k"].iloc[0], "z_mm": a["z_mm"].to_numpy(),
            "rmse_ref_mm": a["rmse_mm"].to_numpy(), "rmse_new_mm": b["rmse_mm"].to_numpy(),
            "reduction_pct": red, "ci_lo_pct": lo, "ci_hi_pct": hi,
        }))
    if not frames:
        raise PPNNError(f"slab_reduction_table: no data set holds both {ref!r} and {new!r}")
    return pd.concat(frames, ignore_index=True)


def slab_summary(reduction: pd.DataFrame) -> pd.DataFrame:
    """Mean and maximum reduction (interior planes) and the depth of the maximum."""
    rows = []
    for (ds, cut), g in reduction.groupby(["dataset", "cut"], sort=False):
        r = g["reduction_pct"].to_numpy()
        ok = np.isfinite(r)
        i = int(np.nanargmax(np.where(ok, r, -np.inf))) if ok.any() else 0
        rows.append({"dataset": ds, "cut": cut, "mean_reduction_pct": float(np.nanmean(r)) if ok.any() else np.nan,
                     "max_reduction_pct": float(r[i]) if ok.any() else np.nan,
                     "z_of_max_mm": float(g["z_mm"].to_numpy()[i]) if ok.any() else np.nan,
                     "mean_rmse_ref_mm": float(np.nanmean(g["rmse_ref_mm"])),
                     "mean_rmse_new_mm": float(np.nanmean(g["rmse_new_mm"]))})
    return pd.DataFrame(rows)


def slab_figure(rmse_df: pd.DataFrame, reduction: pd.DataFrame, *,
                title: str | None = "Water vs slab phantom, 230 MeV") -> go.Figure:
    """(a) RMSE per method (colour) and phantom (dash); (b) reduction in % with its band."""
    fig = make_subplots(rows=1, cols=2, subplot_titles=["RMSE vs depth", "reduction of RMSE by PPNN over MLP"])
    datasets = list(dict.fromkeys(rmse_df["dataset"]))
    dashes = ["solid", "dash", "dot", "dashdot"]
    for j, ds in enumerate(datasets):
        for (method, cut), g in rmse_df[rmse_df["dataset"] == ds].groupby(["method", "cut"], sort=False):
            fig.add_trace(go.Scatter(x=g["z_mm"].to_numpy(), y=g["rmse_mm"].to_numpy(), mode="lines",
                                     line=dict(color=style.method_color(method), dash=dashes[j % 4]),
                                     name=f"{ds}: {style.method_label(method)}, {cut}"), row=1, col=1)
    for j, ((ds, cut), g) in enumerate(reduction.groupby(["dataset", "cut"], sort=False)):
        c = style.DATASET_COLORS[j % len(style.DATASET_COLORS)]
        if np.isfinite(g["ci_lo_pct"]).any():
            ok = np.isfinite(g["ci_lo_pct"].to_numpy())
            x = g["z_mm"].to_numpy()[ok]
            fig.add_trace(go.Scatter(x=np.concatenate([x, x[::-1]]),
                                     y=np.concatenate([g["ci_hi_pct"].to_numpy()[ok], g["ci_lo_pct"].to_numpy()[ok][::-1]]),
                                     fill="toself", fillcolor=style.rgba(c, 0.2), line=dict(width=0),
                                     hoverinfo="skip", showlegend=False, name=f"{ds} {cut} 95% CI"), row=1, col=2)
        fig.add_trace(go.Scatter(x=g["z_mm"].to_numpy(), y=g["reduction_pct"].to_numpy(), mode="lines",
                                 line=dict(color=c), name=f"{ds}: reduction, {cut}"), row=1, col=2)
    fig.update_xaxes(title_text="depth z (mm)")
    fig.update_yaxes(title_text="RMSE (mm)", row=1, col=1)
    # near the exit RMSE_MLP -> 0 and the ratio is unstable: show at most -100 .. 100 %
    r = reduction["reduction_pct"].to_numpy()
    r = r[np.isfinite(r)]
    if r.size:
        lo, hi = max(float(r.min()), -100.0), min(float(r.max()), 100.0)
        pad = 0.05 * max(hi - lo, 1.0)
        fig.update_yaxes(range=[lo - pad, hi + pad], row=1, col=2)
    fig.update_yaxes(title_text="reduction (%)", row=1, col=2)
    return style.apply_layout(fig, title=title, width=1200)
