"""Deviation distributions with their Gaussian fits (the study's ``fig:delta``).

Variables: ``dtheta = theta_out - theta_in`` (rad) and ``dx = x_out - x_in`` (mm),
one distribution per data set (EM and full physics).  Each is fitted with a
Gaussian (:func:`ppnn.core.gaussian.fit_gaussian`, the project's one fit: the core
fit of the sigma cuts, or the rms of the whole distribution); the curve is drawn in
counts per bin of the plotted histogram, the cut positions ``mu +- k sigma`` are
marked, and the fraction of tracks outside each cut is reported.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import pandas as pd
import plotly.graph_objects as go
from plotly.subplots import make_subplots

from ppnn.analysis import style
from ppnn.core.gaussian import GaussianFit, fit_gaussian
from ppnn.eval.stats import histogram_with_errors
from ppnn.core.errors import PPNNError

__all__ = ["VARIABLE_LABELS", "deviation_tables", "deviation_figure"]

VARIABLE_LABELS: dict[str, str] = {
    "dtheta_rad": "dtheta = theta_out - theta_in (rad)",
    "dphi_rad": "dphi = phi_out - phi_in (rad)",
    "dx_mm": "dx = x_out - x_in (mm)",
    "dy_mm": "dy = y_out - y_in (mm)",
    "energy_out_MeV": "exit energy (MeV)",
}


def deviation_tables(
    samples: Mapping[str, Mapping[str, np.ndarray]],
    *,
    ks: Sequence[float] = (1.0, 2.0, 3.0),
    n_bins: int = 120,
    range_sigmas: float = 10.0,
    ranges: Mapping[str, tuple[float, float]] | None = None,
    fits: Mapping[str, Mapping[str, GaussianFit]] | None = None,
    sigma: str = "core",
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Histograms, fitted curves and fit summary of the deviation variables.

    Parameters
    ----------
    samples : ``{dataset: {variable: (N,) array}}``; variables named with units
        (``"dtheta_rad"``, ``"dx_mm"``, ...).
    ks : sigma cuts to mark and to count outside.
    n_bins : bins per variable (common edges across data sets).
    range_sigmas : default half-range, in units of the widest fitted sigma,
        around the mean of the fitted means.
    ranges : explicit ``{variable: (lo, hi)}`` overriding the default range.
    fits : precomputed fits ``{dataset: {variable: GaussianFit}}`` (else fitted here).
    sigma : ``"core"`` or ``"rms"``, the fit made where ``fits`` has none.

    Returns
    -------
    hist : DataFrame
        ``dataset, variable, bin_lo, bin_hi, bin_center, count, count_err,
        gauss_count`` (the fitted Gaussian in counts per plotted bin).
    summary : DataFrame
        One row per (dataset, variable): ``n, mu, mu_err, sigma, sigma_err,
        chi2, ndof, frac_outside_<k>sigma`` for each ``k``, ``n_underflow``,
        ``n_overflow`` and ``n_nonfinite`` of the plotted histogram.
    """
    if not samples:
        raise PPNNError("deviation_tables: no data sets given")
    variables = list(dict.fromkeys(v for d in samples.values() for v in d))
    fitted: dict[tuple[str, str], GaussianFit] = {}
    for ds, d in samples.items():
        for var, values in d.items():
            f = None if fits is None else fits.get(ds, {}).get(var)
            fitted[(ds, var)] = f if f is not None else fit_gaussian(values, sigma)
    hist_frames, rows = [], []
    for var in variables:
        fs = [fitted[(ds, var)] for ds in samples if var in samples[ds]]
        if ranges is not None and var in ranges:
            lo, hi = ranges[var]
        else:
            center = float(np.mean([f.mu for f in fs]))
            half = range_sigmas * max(f.sigma for f in fs)
            lo, hi = center - half, center + half
        edges = np.linspace(lo, hi, n_bins + 1)
        width = float(edges[1] - edges[0])
        for ds, d in samples.items():
            if var not in d:
                continue
            f = fitted[(ds, var)]
            h = histogram_with_errors(d[var], edges)
            h.insert(0, "variable", var)
            h.insert(0, "dataset", ds)
            h["gauss_count"] = f.counts_per_bin(h["bin_center"].to_numpy(), width)
            core = np.abs(h["bin_center"].to_numpy() - f.mu) < min(f.window_sigma, range_sigmas) * f.sigma
            resid = (h["count"].to_numpy()[core] - h["gauss_count"].to_numpy()[core]) / np.sqrt(
                np.maximum(h["count"].to_numpy()[core], 1.0))
            hist_frames.append(h)
            row = {"dataset": ds, "variable": var, "n": f.n_total, "fit": f.method, "mu": f.mu, "mu_err": f.mu_err,
                   "sigma": f.sigma, "sigma_err": f.sigma_err, "chi2": float(np.sum(resid**2)),
                   "ndof": int(core.sum()) - 2}
            for k in ks:
                row[f"frac_outside_{k:g}sigma"] = f.fraction_outside(d[var], k)
            row.update(n_underflow=h.attrs["n_underflow"], n_overflow=h.attrs["n_overflow"],
                       n_nonfinite=h.attrs["n_nonfinite"])
            rows.append(row)
    hist = pd.concat(hist_frames, ignore_index=True)
    summary = pd.DataFrame(rows)
    summary.attrs["ks"] = list(ks)
    return hist, summary


def deviation_figure(
    hist: pd.DataFrame,
    summary: pd.DataFrame,
    *,
    ks: Sequence[float] = (1.0, 3.0),
    title: str | None = "Deviation distributions",
    log_y: bool = True,
) -> go.Figure:
    """One panel per variable: histogram (solid), fitted Gaussian (dotted), cuts (thin)."""
    variables = list(dict.fromkeys(hist["variable"]))
    datasets = list(dict.fromkeys(hist["dataset"]))
    colors = {ds: style.DATASET_COLORS[i % len(style.DATASET_COLORS)] for i, ds in enumerate(datasets)}
    fig = make_subplots(rows=1, cols=len(variables), subplot_titles=[VARIABLE_LABELS.get(v, v) for v in variables])
    for col, var in enumerate(variables, start=1):
        for ds in datasets:
            g = hist[(hist["dataset"] == ds) & (hist["variable"] == var)]
            if not len(g):
                continue
            s = summary[(summary["dataset"] == ds) & (summary["variable"] == var)].iloc[0]
            c = colors[ds]
            y = style.log_safe(g["count"]) if log_y else g["count"].to_numpy()
            fig.add_trace(go.Scatter(x=g["bin_center"].to_numpy(), y=y, mode="lines",
                                     line=dict(color=c, shape="hvh", width=2), name=f"{ds} {var}",
                                     legendgroup=ds), row=1, col=col)
            gc = g["gauss_count"].to_numpy().copy()
            if log_y:
                gc[gc < 0.1] = np.nan  # the curve far below one track per bin is not informative
            fig.add_trace(go.Scatter(x=g["bin_center"].to_numpy(), y=gc, mode="lines",
                                     line=dict(color=c, dash="dot", width=1.5),
                                     name=f"{ds} {var} Gaussian fit (sigma = {s['sigma']:.4g} +- {s['sigma_err']:.2g})",
                                     legendgroup=ds), row=1, col=col)
            for k in ks:
                for sign in (-1, 1):
                    fig.add_vline(x=float(s["mu"] + sign * k * s["sigma"]), line=dict(color=c, width=1, dash="dash"),
                                  opacity=0.6, row=1, col=col)
        fig.update_xaxes(title_text=VARIABLE_LABELS.get(var, var), row=1, col=col)
        counts = hist[hist["variable"] == var]["count"]
        fig.update_yaxes(type="log" if log_y else "linear", row=1, col=col,
                         range=style.log_range(counts, pad_decades=0.2) if log_y else None)
    fig.update_yaxes(title_text="tracks per bin", row=1, col=1)
    return style.apply_layout(fig, title=title, width=max(700, 560 * len(variables)))
