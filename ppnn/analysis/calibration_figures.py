"""Figures of an estimator's predicted uncertainty against what it does (PPNN+'s calibration).

* :func:`coverage_figure` - observed coverage of +-1 predicted sigma per depth, with
  the 68.27 % +- 2 % target band, from :attr:`ppnn.eval.calibration.Calibration.table`;
* :func:`reliability_figure` - observed vs nominal coverage (the reliability diagram)
  from :meth:`ppnn.eval.calibration.Calibration.reliability`;
* :func:`sigma_vs_depth_table`, :func:`add_sigma_traces` and :func:`sigma_summary` - the
  calibration check of the RMSE page: an estimator's root-mean-square predicted sigma per
  depth (mm; for a calibrated estimator, its expected RMSE) next to its observed RMSE, from
  the one evaluation (:meth:`ppnn.eval.evaluation.Evaluation.sigma_curve`).

Errors: :class:`~ppnn.core.errors.PPNNError` when a table lacks a needed column.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import plotly.graph_objects as go

from ppnn.analysis import style
from ppnn.core.errors import PPNNError
from ppnn.eval.calibration import ONE_SIGMA

__all__ = ["SIGMA_COLUMNS", "coverage_figure", "reliability_figure", "sigma_vs_depth_table", "add_sigma_traces",
           "sigma_summary"]

#: columns of :func:`sigma_vs_depth_table`
SIGMA_COLUMNS = ["dataset", "method", "cut", "k", "z_mm", "rmse_mm", "rms_sigma_mm", "mean_sigma_mm"]


def coverage_figure(df: pd.DataFrame, *, level: float = ONE_SIGMA, tolerance: float = 0.02,
                    title: str | None = "Coverage of +-1 predicted sigma vs depth") -> go.Figure:
    """Observed coverage (%) at nominal ``level`` per depth, one line per (data set, method),
    with its +-2 se band and the target band ``level +- tolerance``."""
    style.require_columns(df, ["dataset", "method", "nominal", "z_mm", "observed", "se"], "coverage_figure")
    sub = df[np.isclose(df["nominal"].to_numpy(dtype=float), level)]
    if sub.empty:
        raise PPNNError(f"coverage_figure: no rows at nominal coverage {level:.4f}")
    fig = go.Figure()
    z_all = sub["z_mm"].to_numpy()
    zr = [float(z_all.min()), float(z_all.max())]
    fig.add_trace(go.Scatter(x=zr + zr[::-1], y=[100 * (level + tolerance)] * 2 + [100 * (level - tolerance)] * 2,
                             fill="toself", fillcolor="rgba(120,120,120,0.15)", line=dict(width=0),
                             name=f"target {100 * level:.1f} +- {100 * tolerance:g} %", hoverinfo="skip"))
    for i, ((ds, m), g) in enumerate(sub.groupby(["dataset", "method"], sort=False)):
        color = style.DATASET_COLORS[i % len(style.DATASET_COLORS)]
        z = g["z_mm"].to_numpy()
        obs, se = 100 * g["observed"].to_numpy(), 100 * g["se"].to_numpy()
        fig.add_trace(go.Scatter(x=np.r_[z, z[::-1]], y=np.r_[obs + 2 * se, (obs - 2 * se)[::-1]], fill="toself",
                                 fillcolor=style.rgba(color, 0.2), line=dict(width=0), hoverinfo="skip",
                                 showlegend=False, name=f"{ds}: {style.method_label(m)} +-2 se"))
        fig.add_trace(go.Scatter(x=z, y=obs, mode="lines", line=dict(color=color, width=2),
                                 name=f"{ds}: {style.method_label(m)}"))
    fig.update_xaxes(title_text="depth z (mm)")
    fig.update_yaxes(title_text="true position within +-1 predicted sigma (%)")
    return style.apply_layout(fig, title=title)


def reliability_figure(df: pd.DataFrame, *, title: str | None = "Reliability of the predicted uncertainty") -> go.Figure:
    """Observed vs nominal coverage (%), pooled over depth, with the per-depth min-max range
    as error bars and the diagonal (perfect calibration)."""
    style.require_columns(df, ["dataset", "method", "nominal", "observed", "observed_min", "observed_max"], "reliability_figure")
    fig = go.Figure()
    fig.add_trace(go.Scatter(x=[0, 100], y=[0, 100], mode="lines", line=dict(color="#888888", dash="dot"),
                             name="perfect calibration"))
    for i, ((ds, m), g) in enumerate(df.groupby(["dataset", "method"], sort=False)):
        color = style.DATASET_COLORS[i % len(style.DATASET_COLORS)]
        g = g.sort_values("nominal")
        obs = 100 * g["observed"].to_numpy()
        fig.add_trace(go.Scatter(
            x=100 * g["nominal"].to_numpy(), y=obs, mode="lines+markers", line=dict(color=color, width=2),
            error_y=dict(type="data", symmetric=False, array=100 * g["observed_max"].to_numpy() - obs,
                         arrayminus=obs - 100 * g["observed_min"].to_numpy(), thickness=1),
            name=f"{ds}: {style.method_label(m)} (bars: range over depth)"))
    fig.update_xaxes(title_text="nominal coverage (%)", range=[0, 100])
    fig.update_yaxes(title_text="observed coverage (%)", range=[0, 100])
    return style.apply_layout(fig, title=title, width=640, height=600)


def sigma_vs_depth_table(evs, ks, methods) -> pd.DataFrame:
    """Observed RMSE and predicted sigma per depth (:data:`SIGMA_COLUMNS`) of the methods that predict one.

    Parameters
    ----------
    evs : sequence of :class:`ppnn.eval.evaluation.Evaluation`
    ks : cuts (None: no cut)
    methods : methods to include (those without predicted sigmas are skipped)

    ``rms_sigma_mm = sqrt(mean sigma^2)`` over the kept samples (x and y pooled; equal to the
    RMSE for a calibrated estimator), ``mean_sigma_mm`` their mean; NaN at the endpoint planes.
    """
    frames = []
    for ev in evs:
        for m in methods:
            if m not in getattr(ev, "sigma_sq_sum", {}):
                continue
            for k in ks:
                rms, mean = ev.sigma_curve(m, k)
                r = ev.rmse_curve(m, k)[0]
                ke = ev.k_effective(k)
                frames.append(pd.DataFrame({"dataset": ev.dataset, "method": m, "cut": style.cut_label(ke),
                                            "k": np.nan if ke is None else ke, "z_mm": ev.z_mm, "rmse_mm": r,
                                            "rms_sigma_mm": rms, "mean_sigma_mm": mean}))
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=SIGMA_COLUMNS)


def add_sigma_traces(fig: go.Figure, df: pd.DataFrame) -> go.Figure:
    """Draw each (data set, method, cut)'s RMS predicted sigma (dotted, the method's colour) into the
    panel of its data set of an :func:`ppnn.analysis.rmse.rmse_vs_depth_figure`; returns ``fig``."""
    style.require_columns(df, ["dataset", "method", "cut", "z_mm", "rms_sigma_mm"], "add_sigma_traces")
    titles = [a.text for a in (fig.layout.annotations or ())]
    for (ds, m, cut), g in df.groupby(["dataset", "method", "cut"], sort=False):
        col = titles.index(ds) + 1 if ds in titles else 1
        fig.add_trace(go.Scatter(x=g["z_mm"].to_numpy(), y=g["rms_sigma_mm"].to_numpy(), mode="lines",
                                 name=f"{ds}: {style.method_label(m)}, {cut}: predicted sigma (rms)",
                                 line=dict(color=style.method_color(m), dash="dot", width=3)),
                      row=1, col=col)
    return fig


def sigma_summary(df: pd.DataFrame) -> pd.DataFrame:
    """Mean over the interior planes of the RMSE and the predicted sigmas, per (data set, method, cut),
    and their ratio (1 for a calibrated estimator)."""
    style.require_columns(df, SIGMA_COLUMNS, "sigma_summary")
    inner = df[np.isfinite(df["rms_sigma_mm"].to_numpy(dtype=float))]
    out = inner.groupby(["dataset", "method", "cut"], sort=False)[["rmse_mm", "rms_sigma_mm", "mean_sigma_mm"]].mean()
    out = out.reset_index().rename(columns={"rmse_mm": "mean_rmse_mm", "rms_sigma_mm": "mean_rms_sigma_mm",
                                            "mean_sigma_mm": "mean_sigma_mm"})
    out["rms_sigma_over_rmse"] = out["mean_rms_sigma_mm"] / out["mean_rmse_mm"]
    return out
