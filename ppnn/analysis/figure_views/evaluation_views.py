"""Figures of one or more :class:`~ppnn.eval.evaluation.Evaluation` objects, as :class:`FigureView`.

Each function picks the arrays a figure needs out of the evaluation(s), calls the
table function and the figure builder of its ``ppnn.analysis`` module, and returns
the figure with its table: the rule by which the app and the report draw the
figure ids ``fig-rmse``, ``fig-delta``, ``fig-delta-error-a`` / ``-b``,
``fig-delta-rmse`` and ``fig-230mev`` (and the app's per-track scatter).

``direction`` is ``"x"`` (x with theta), ``"y"`` (y with phi) or ``"both"`` (the two
projections pooled, :meth:`~ppnn.eval.evaluation.Evaluation.projections`).  Errors:
:class:`~ppnn.core.errors.PPNNError` when a method or data set a figure needs is
missing.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd
import plotly.graph_objects as go

from ppnn.analysis import style
from ppnn.analysis.delta_rmse import delta_rmse, delta_rmse_figure, delta_rmse_tables
from ppnn.analysis.deviations import deviation_figure, deviation_tables
from ppnn.analysis.error_vs_deviation import error_vs_deviation_figure, error_vs_deviation_table
from ppnn.analysis.figure_views.view import FigureView
from ppnn.analysis.rmse import rmse_vs_depth_figure
from ppnn.analysis.sampling import subsample_indices
from ppnn.analysis.slab import slab_figure, slab_reduction_table, slab_summary
from ppnn.core.errors import PPNNError
from ppnn.core.gaussian import GaussianFit, fit_gaussian
from ppnn.eval.rmse_tables import rmse_summary

__all__ = [
    "PROJECTION_VARIABLES",
    "projection_fit",
    "per_track_delta",
    "rmse_view",
    "deviation_view",
    "error_vs_deviation_view",
    "delta_rmse_view",
    "slab_view",
    "rmse_scatter_view",
]

#: (angle, position) deviation names of each direction; the pooled projections use the x names
PROJECTION_VARIABLES: dict[str, tuple[str, str]] = {"x": ("dtheta_rad", "dx_mm"), "y": ("dphi_rad", "dy_mm"),
                                                    "both": ("dtheta_rad", "dx_mm")}
#: ``variable`` argument -> the name of the projection array it bins
_BY = {"angle": "dtheta_rad", "position": "dx_mm"}


def _methods(ev: Any, methods: Sequence[str]) -> list[str]:
    return [m for m in methods if m in ev.methods]


def _deviation(ev: Any, direction: str, which: int) -> np.ndarray:
    """The angle (``which`` 0) or position (1) deviation per projection of ``direction``."""
    if direction == "both":
        return ev.projections("both")[_BY["angle" if which == 0 else "position"]]
    return np.asarray(ev.deviations[PROJECTION_VARIABLES[direction][which]])


def projection_fit(ev: Any, variable: str, values: np.ndarray) -> GaussianFit:
    """The evaluation's fit of ``variable`` if it has one, else a core Gaussian fit of ``values``."""
    fit = ev.fits.get(variable)
    return fit_gaussian(values) if fit is None else fit


def per_track_delta(ev: Any, k: float | None = None, direction: str = "x") -> np.ndarray:
    """RMSE(PPNN) - RMSE(MLP) per projection (mm, float64); NaN for projections cut by ``k``."""
    for m in ("ppnn", "mlp"):
        if m not in ev.methods:
            raise PPNNError(f"delta-RMSE needs PPNN and MLP; {m.upper()} is not evaluated on this data set")
    if direction == "both":
        rm = ev.projections("both")["rmse"]
    else:
        rm = ev.rmse_x if direction == "x" else ev.rmse_y
    delta = np.asarray(delta_rmse(rm["ppnn"], rm["mlp"]), dtype=np.float64)
    if k is not None:
        kept = (np.concatenate([ev.kept_mask(k, "x"), ev.kept_mask(k, "y")]) if direction == "both"
                else ev.kept_mask(k, direction))  # the projection's own cut
        delta = np.where(kept, delta, np.nan)
    return delta


def rmse_view(evs: Sequence[Any], ks: Sequence[float | None], methods: Sequence[str] | None = None, *,
              bands: bool = True, overlay: tuple[str, str, float | None] | None = None,
              title: str | None = "RMSE vs depth") -> FigureView:
    """``fig-rmse``: RMSE vs depth (mm), one panel per evaluation; summary: mean RMSE over the interior planes.

    ``methods`` None: every evaluated method; ``overlay``: see
    :func:`ppnn.analysis.rmse.rmse_vs_depth_figure`.
    """
    frames = [ev.rmse_vs_depth(tuple(ks)) if methods is None else
              ev.rmse_vs_depth(ks=tuple(ks), methods=_methods(ev, methods)) for ev in evs]
    frames = [f for f in frames if len(f)]
    if not frames:
        raise PPNNError("RMSE vs depth: none of the selected methods is evaluated on this data set")
    df = pd.concat(frames, ignore_index=True)
    fig = rmse_vs_depth_figure(df, overlay=overlay, bands=bands, title=title)
    return FigureView(fig, df, rmse_summary(df))


def deviation_view(evs: Sequence[Any], ks: Sequence[float] = (1.0, 2.0, 3.0), *, direction: str = "x",
                   labels: Sequence[str] | None = None, cut_fits: bool = True,
                   line_ks: Sequence[float] | None = None,
                   title: str | None = "Deviation distributions") -> FigureView:
    """``fig-delta``: angle and position deviation histograms with Gaussian fits, per data set.

    ``labels``: the data set names (default each evaluation's ``dataset``); ``cut_fits``:
    use the evaluation's cut fits where it has them (else fitted here); ``ks``: cuts
    counted in the summary; ``line_ks``: cuts drawn (default ``ks``).  Table: the
    histograms; summary: the fits and fractions outside the cuts.
    """
    va, vb = PROJECTION_VARIABLES[direction]
    names = list(labels) if labels is not None else [ev.dataset for ev in evs]
    samples = {n: {va: _deviation(ev, direction, 0), vb: _deviation(ev, direction, 1)} for n, ev in zip(names, evs)}
    fits = ({n: {v: ev.fits[v] for v in (va, vb) if v in ev.fits} for n, ev in zip(names, evs)}
            if cut_fits else None)
    hist, summary = deviation_tables(samples, ks=tuple(ks), fits=fits)
    fig = deviation_figure(hist, summary, ks=tuple(ks if line_ks is None else line_ks), title=title)
    return FigureView(fig, hist, summary)


def error_vs_deviation_view(ev: Any, variable: str, methods: Sequence[str], *, bin_width: float | None = None,
                            ks: Sequence[float] = (1.0, 3.0), direction: str = "x",
                            range_sigmas: float | None = None, fit: GaussianFit | None = None,
                            title: str | None = None) -> FigureView:
    """``fig-delta-error-a`` (``variable="angle"``) / ``-b`` (``"position"``): per-track RMSE (mm)
    binned by the deviation, with the track counts.

    ``fit``: the core fit of the deviation (default: the evaluation's cut fit, else fitted
    here); ``range_sigmas``: bin ``mu +- range_sigmas * sigma`` only (None: all values;
    projections outside are counted). Summary: ``{"mu", "sigma", "n", "n_underflow",
    "n_overflow"}``.
    """
    proj = ev.projections(direction)
    var = _BY[variable]
    values = proj[var]
    if fit is None:
        fit_var = PROJECTION_VARIABLES[direction][0 if variable == "angle" else 1] if direction != "both" else var
        fit = projection_fit(ev, fit_var, values)
    ms = _methods(ev, methods)
    if not ms:
        raise PPNNError("error vs deviation: none of the selected methods is evaluated on this data set")
    mu, sigma = float(fit.mu), float(fit.sigma)
    vr = (mu - range_sigmas * sigma, mu + range_sigmas * sigma) if range_sigmas else None
    df = error_vs_deviation_table(values, {m: proj["rmse"][m] for m in ms}, variable=var, bin_width=bin_width,
                                  value_range=vr, mu=mu, sigma=sigma, ks=tuple(ks))
    fig = error_vs_deviation_figure(df, mu=mu, sigma=sigma, ks=tuple(ks), title=title)
    return FigureView(fig, df, {"mu": mu, "sigma": sigma, "n": int(values.size),
                                "n_underflow": int(df.attrs.get("n_underflow", 0)),
                                "n_overflow": int(df.attrs.get("n_overflow", 0))})


def delta_rmse_view(ev: Any, k: float, *, direction: str = "x", bin_width_mm: float | None = None,
                    fit: GaussianFit | None = None,
                    title: str | None = "RMSE(PPNN) - RMSE(MLP) per track") -> FigureView:
    """``fig-delta-rmse``: RMSE(PPNN) - RMSE(MLP) per projection (mm) outside / inside the
    ``k``-sigma cut in angle; table: the histograms, summary: per group.

    ``fit``: the core fit of the angle deviation (default: the evaluation's, else fitted here).
    """
    delta = per_track_delta(ev, None, direction)
    dev = _deviation(ev, direction, 0)
    if fit is None:
        fit = projection_fit(ev, PROJECTION_VARIABLES[direction][0], dev)
    hist, summary = delta_rmse_tables(delta, dev, mu=float(fit.mu), sigma=float(fit.sigma), k=float(k),
                                      bin_width_mm=bin_width_mm)
    return FigureView(delta_rmse_figure(hist, title=title), hist, summary)


def slab_view(evs: Sequence[Any], ks: Sequence[float | None], *, ci: float = 0.95,
              figure_ks: Sequence[float | None] | None = None,
              title: str | None = "Water vs slab phantom, 230 MeV") -> FigureView:
    """``fig-230mev``: water vs slab RMSE (MLP, PPNN) and the reduction (%) by PPNN.

    ``ks``: the cuts of the table; ``figure_ks``: the cuts whose RMSE curves are drawn
    (default all); ``ci``: the bootstrap interval of the reduction.  Table: RMSE vs
    depth; summary: ``{"reduction": per depth, "summary": over the interior planes}``.
    """
    for ev in evs:
        for m in ("mlp", "ppnn"):
            if m not in ev.methods:
                raise PPNNError(f"slab comparison needs MLP and PPNN on {ev.dataset}; {m.upper()} is missing")
    rmse_df = pd.concat([ev.rmse_vs_depth(ks=tuple(ks), methods=("mlp", "ppnn")) for ev in evs], ignore_index=True)
    reps: dict = {}
    for ev in evs:
        reps.update(ev.rmse_replicates(ks=tuple(ks), methods=("mlp", "ppnn")))
    red = slab_reduction_table(rmse_df, replicates=reps, ci=ci)
    drawn = rmse_df if figure_ks is None else rmse_df[rmse_df["cut"].isin({style.cut_label(k) for k in figure_ks})]
    return FigureView(slab_figure(drawn, red, title=title), rmse_df, {"reduction": red, "summary": slab_summary(red)})


def rmse_scatter_view(ev: Any, variable: str, methods: Sequence[str], *, direction: str = "x",
                      max_points: int = 20_000, seed: int = 0) -> FigureView:
    """Per-track RMSE (mm) against the deviation, one point per projection, subsampled for the
    browser; table: the drawn points, note: how many are drawn."""
    proj = ev.projections(direction)
    var = _BY[variable]
    ms = _methods(ev, methods)
    n = int(proj[var].size)
    per_method = max(100, int(max_points) // max(len(ms), 1))
    idx = subsample_indices(n, per_method, seed=seed)
    frames = [pd.DataFrame({"method": m, "track": proj["index"][idx], var: proj[var][idx],
                            "rmse_mm": proj["rmse"][m][idx]}) for m in ms]
    df = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=["method", "track", var, "rmse_mm"])
    fig = go.Figure()
    for m in ms:
        d = df[df["method"] == m]
        fig.add_trace(go.Scatter(x=d[var], y=d["rmse_mm"], mode="markers", name=style.method_label(m),
                                 marker=dict(size=3, opacity=0.5, color=style.method_color(m))))
    fig.update_layout(xaxis_title=var.replace("_rad", " (rad)").replace("_mm", " (mm)"),
                      yaxis_title="per-track RMSE (mm)", yaxis_type="log", template="plotly_white",
                      title="Per-track RMSE vs deviation", height=420)
    note = (f"showing {idx.size:,} of {n:,} projections per method (uniform random subsample, seed {seed}) "
            "so the browser stays responsive" if idx.size < n else f"all {n:,} projections")
    return FigureView(fig, df, note=note)
