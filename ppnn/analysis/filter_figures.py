"""Figures of the learned filter and of PPNN+'s calibration (pure functions: DataFrame -> figure).

* :func:`efficiency_figure` - mean RMSE vs fraction of protons kept per (method,
  filter), from :attr:`ppnn.eval.efficiency.EfficiencyCurves.table`, with the
  bootstrap band and markers at the exact k-sigma points;
* :func:`coverage_figure` - observed coverage of +-1 predicted sigma per depth, with
  the 68.27 % +- 2 % target band, from :attr:`ppnn.eval.calibration.Calibration.table`;
* :func:`reliability_figure` - observed vs nominal coverage (the reliability diagram)
  from :meth:`ppnn.eval.calibration.Calibration.reliability`;
* :func:`entry_angle_figure` - RMSE vs projected entry angle per method (divergent
  beams), from :func:`ppnn.eval.entry_angle.rmse_vs_entry_angle`;
* :func:`sigma_vs_depth_table` and :func:`add_sigma_traces` - the calibration check of
  the RMSE page: an estimator's root-mean-square predicted sigma per depth (for a
  calibrated estimator, its expected RMSE) next to its observed RMSE, from the one
  evaluation (:meth:`ppnn.eval.evaluation.Evaluation.sigma_curve`);
* :func:`efficiency_summary` - the efficiency curves' mean RMSE at a few fractions kept
  (the table beside :func:`efficiency_figure`);
* :func:`add_sigma_band` - a path's +-1 predicted sigma band in a track figure.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import plotly.graph_objects as go

from ppnn.analysis import style
from ppnn.core.errors import PPNNError
from ppnn.eval.calibration import ONE_SIGMA

__all__ = ["FILTER_LABELS", "FILTER_DASHES", "SIGMA_COLUMNS", "efficiency_figure", "coverage_figure",
           "reliability_figure", "entry_angle_figure", "sigma_vs_depth_table", "add_sigma_traces",
           "sigma_summary", "efficiency_summary", "add_sigma_band"]

#: columns of :func:`sigma_vs_depth_table`
SIGMA_COLUMNS = ["dataset", "method", "cut", "k", "z_mm", "rmse_mm", "rms_sigma_mm", "mean_sigma_mm"]

#: legend text per filter
FILTER_LABELS: dict[str, str] = {"core": "k-sigma cut (core sigma)", "rms": "k-sigma cut (rms sigma)",
                                 "sigma": "own predicted uncertainty",
                                 "oracle": "true error (oracle, not applicable)"}
#: line dash per filter
FILTER_DASHES: dict[str, str] = {"core": "solid", "rms": "dash", "sigma": "solid", "oracle": "dot"}


def _need(df: pd.DataFrame, columns: list[str], what: str) -> None:
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise PPNNError(f"{what}: missing columns {missing}")


def efficiency_figure(df: pd.DataFrame, *, bands: bool = True, title: str | None = "RMSE vs fraction of protons kept",
                      target: tuple[str, str, float] | None = ("mlp", "core", 3.0)) -> go.Figure:
    """Mean RMSE (mm) vs fraction kept (%), one line per (method, filter).

    ``target = (method, filter, k)`` draws a horizontal line at that curve's RMSE at
    ``k`` sigma (the MLP's 3-sigma core cut by default) when it is in ``df``.
    """
    _need(df, ["method", "filter", "fraction_kept", "mean_rmse_mm", "ci_lo_mm", "ci_hi_mm", "k"], "efficiency_figure")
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


def coverage_figure(df: pd.DataFrame, *, level: float = ONE_SIGMA, tolerance: float = 0.02,
                    title: str | None = "Coverage of +-1 predicted sigma vs depth") -> go.Figure:
    """Observed coverage (%) at nominal ``level`` per depth, one line per (data set, method),
    with its +-2 se band and the target band ``level +- tolerance``."""
    _need(df, ["dataset", "method", "nominal", "z_mm", "observed", "se"], "coverage_figure")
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
    _need(df, ["dataset", "method", "nominal", "observed", "observed_min", "observed_max"], "reliability_figure")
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


def entry_angle_figure(df: pd.DataFrame, *, bands: bool = True,
                       title: str | None = "RMSE vs projected entry angle") -> go.Figure:
    """RMSE over the interior planes (mm) vs entry angle (mrad), one line per (data set, method)."""
    _need(df, ["dataset", "method", "angle_mid_rad", "rmse_mm", "ci_lo_mm", "ci_hi_mm"], "entry_angle_figure")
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
    _need(df, ["dataset", "method", "cut", "z_mm", "rms_sigma_mm"], "add_sigma_traces")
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
    _need(df, SIGMA_COLUMNS, "sigma_summary")
    inner = df[np.isfinite(df["rms_sigma_mm"].to_numpy(dtype=float))]
    out = inner.groupby(["dataset", "method", "cut"], sort=False)[["rmse_mm", "rms_sigma_mm", "mean_sigma_mm"]].mean()
    out = out.reset_index().rename(columns={"rmse_mm": "mean_rmse_mm", "rms_sigma_mm": "mean_rms_sigma_mm",
                                            "mean_sigma_mm": "mean_sigma_mm"})
    out["rms_sigma_over_rmse"] = out["mean_rms_sigma_mm"] / out["mean_rmse_mm"]
    return out


def efficiency_summary(df: pd.DataFrame, fractions=(0.9, 0.95, 0.97, 1.0)) -> pd.DataFrame:
    """Mean RMSE (mm) of each (method, filter) curve at the given fractions kept (linear interpolation
    between the computed thresholds; NaN outside the computed range), one row per curve."""
    _need(df, ["method", "filter", "fraction_kept", "mean_rmse_mm"], "efficiency_summary")
    rows = []
    for (m, f), g in df.groupby(["method", "filter"], sort=False):
        g = g.sort_values("fraction_kept")
        x, y = g["fraction_kept"].to_numpy(dtype=float), g["mean_rmse_mm"].to_numpy(dtype=float)
        row = {"method": style.method_label(m), "filter": FILTER_LABELS.get(f, f)}
        for fr in fractions:
            row[f"{100 * fr:g}% kept (mm)"] = float(np.interp(fr, x, y)) if x[0] <= fr <= x[-1] else np.nan
        rows.append(row)
    return pd.DataFrame(rows)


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
