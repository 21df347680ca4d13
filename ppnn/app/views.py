"""From an :class:`~ppnn.eval.evaluation.Evaluation` to (table, figure) per page.

Pure glue without Streamlit: each function picks the arrays a figure needs out of
the cached evaluation, calls the ``ppnn.analysis`` table function and its figure
builder, and returns what the page shows. No physics is computed here: per-track
errors, fits and cuts come from the evaluation, statistics from the analysis
package, predicted paths from the estimators.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd
import plotly.graph_objects as go

from ppnn.analysis import style
from ppnn.analysis.delta_rmse import delta_rmse, delta_rmse_figure, delta_rmse_tables
from ppnn.analysis.deviations import deviation_figure, deviation_tables
from ppnn.analysis.error_vs_deviation import error_vs_deviation_figure, error_vs_deviation_table
from ppnn.analysis.examples import (
    add_sigma_band,
    examples_figure,
    examples_table,
    group_fractions,
    pick_tracks_by_quantile,
    quantile_groups,
)
from ppnn.analysis.history import history_figure, history_from_meta, history_table
from ppnn.analysis.rmse import rmse_vs_depth_figure
from ppnn.analysis.second_derivative import second_derivative_figure, second_derivative_tables
from ppnn.analysis.slab import slab_figure, slab_reduction_table, slab_summary
from ppnn.analysis.timing import timing_figure, timing_table
from ppnn.app.sampling import subsample_indices
from ppnn.core.errors import PPNNError
from ppnn.core.gaussian import fit_gaussian
from ppnn.eval.rmse_tables import rmse_summary
from ppnn.reco.pipeline import predict_xy

__all__ = [
    "rmse_view",
    "deviation_view",
    "error_vs_deviation_view",
    "delta_rmse_view",
    "per_track_delta",
    "example_tracks_view",
    "single_track_view",
    "second_derivative_view",
    "slab_view",
    "timing_view",
    "history_view",
    "projection_fit",
]

_PROJ = {"x": ("dtheta_rad", "dx_mm"), "y": ("dphi_rad", "dy_mm")}


def _methods(ev: Any, methods: Sequence[str]) -> list[str]:
    return [m for m in methods if m in ev.methods]


def rmse_view(evs: Sequence[Any], ks: Sequence[float | None], methods: Sequence[str], *,
              bands: bool = True) -> tuple[pd.DataFrame, Any, pd.DataFrame]:
    """RMSE vs depth for one or more evaluations (one panel each): ``(table, figure, summary)``."""

    frames = [ev.rmse_vs_depth(ks=tuple(ks), methods=_methods(ev, methods)) for ev in evs]
    frames = [f for f in frames if len(f)]
    if not frames:
        raise PPNNError("RMSE vs depth: none of the selected methods is evaluated on this data set")
    df = pd.concat(frames, ignore_index=True)
    fig = rmse_vs_depth_figure(df, bands=bands)
    return df, fig, rmse_summary(df)


def projection_fit(ev: Any, variable: str, values: np.ndarray) -> Any:
    """The evaluation's fit of ``variable`` if it has one, else a core Gaussian fit of ``values``."""
    fit = ev.fits.get(variable)
    return fit_gaussian(values) if fit is None else fit


def deviation_view(evs: Sequence[Any], ks: Sequence[float], *, direction: str = "x",
                   ) -> tuple[pd.DataFrame, Any, pd.DataFrame]:
    """Deviation distributions (dtheta and dx, or dphi and dy) per data set: ``(hist, figure, summary)``."""

    va, vb = _PROJ[direction]
    samples = {ev.dataset: {va: ev.deviations[va], vb: ev.deviations[vb]} for ev in evs}
    fits = {ev.dataset: {v: ev.fits[v] for v in (va, vb) if v in ev.fits} for ev in evs}
    hist, summary = deviation_tables(samples, ks=tuple(ks), fits=fits)  # the cut's fits where it has them
    fig = deviation_figure(hist, summary, ks=tuple(ks))
    return hist, fig, summary


def error_vs_deviation_view(ev: Any, variable: str, methods: Sequence[str], *, bin_width: float | None,
                            ks: Sequence[float] = (1.0, 3.0), direction: str = "x",
                            range_sigmas: float | None = None) -> tuple[pd.DataFrame, Any, dict]:
    """Per-track RMSE binned by ``'angle'`` (dtheta/dphi) or ``'position'`` (dx/dy) deviation.

    ``range_sigmas``: bin ``mu +- range_sigmas * sigma`` of the core fit (None: all values);
    projections outside are counted in the table's ``attrs`` (under/overflow).
    """

    proj = ev.projections(direction)
    var = {"angle": "dtheta_rad", "position": "dx_mm"}[variable]
    values = proj[var]
    fit_var = _PROJ[direction][0 if variable == "angle" else 1] if direction in _PROJ else var
    fit = projection_fit(ev, fit_var, values)
    ms = _methods(ev, methods)
    if not ms:
        raise PPNNError("error vs deviation: none of the selected methods is evaluated on this data set")
    vr = None
    if range_sigmas:
        vr = (float(fit.mu) - range_sigmas * float(fit.sigma), float(fit.mu) + range_sigmas * float(fit.sigma))
    df = error_vs_deviation_table(values, {m: proj["rmse"][m] for m in ms}, variable=var, bin_width=bin_width,
                                  value_range=vr, mu=float(fit.mu), sigma=float(fit.sigma), ks=tuple(ks))
    fig = error_vs_deviation_figure(df, mu=float(fit.mu), sigma=float(fit.sigma), ks=tuple(ks))
    return df, fig, {"mu": float(fit.mu), "sigma": float(fit.sigma), "n": int(values.size),
                     "n_underflow": int(df.attrs.get("n_underflow", 0)), "n_overflow": int(df.attrs.get("n_overflow", 0))}


def per_track_delta(ev: Any, k: float | None = None, direction: str = "x") -> np.ndarray:
    """RMSE(PPNN) - RMSE(MLP) per track in one direction (mm); NaN for tracks cut by ``k``."""

    for m in ("ppnn", "mlp"):
        if m not in ev.methods:
            raise PPNNError(f"delta-RMSE needs PPNN and MLP; {m.upper()} is not evaluated on this data set")
    rm = ev.rmse_x if direction == "x" else ev.rmse_y
    delta = np.asarray(delta_rmse(rm["ppnn"], rm["mlp"]), dtype=np.float64)
    if k is not None:
        delta = np.where(ev.kept_mask(k, direction), delta, np.nan)  # the projection's own cut
    return delta


def delta_rmse_view(ev: Any, k: float, *, direction: str = "x", bin_width_mm: float | None = None,
                    ) -> tuple[pd.DataFrame, Any, pd.DataFrame]:
    """delta-RMSE outside / inside the ``k``-sigma cut in angle: ``(hist, figure, summary)``."""

    delta = per_track_delta(ev, None, direction)
    va = _PROJ[direction][0]
    dev = np.asarray(ev.deviations[va])
    fit = projection_fit(ev, va, dev)
    hist, summary = delta_rmse_tables(delta, dev, mu=float(fit.mu), sigma=float(fit.sigma), k=float(k),
                                      bin_width_mm=bin_width_mm)
    return hist, delta_rmse_figure(hist), summary


def _paths(rows: Any, estimators: Mapping[str, Any], methods: Sequence[str]) -> tuple[dict, dict]:

    fields = rows.fields() if callable(getattr(rows, "fields", None)) else dict(rows)
    px, py = {}, {}
    for m in methods:
        if m in estimators:
            px[m], py[m] = (np.asarray(a) for a in predict_xy(estimators[m], fields))
    return px, py


def example_tracks_view(ev: Any, read_rows: Callable[[np.ndarray], Any], estimators: Mapping[str, Any],
                        methods: Sequence[str], *, n_quantiles: int | str = 10, seed: int = 0,
                        k: float | None = None) -> tuple[pd.DataFrame, Any, np.ndarray]:
    """One random track per delta-RMSE quantile (x-z plane): ``(table, figure, indices)``.

    ``read_rows(sorted indices) -> TrackSet`` reads the picked tracks from the file.
    """

    delta = per_track_delta(ev, k, "x")
    idx = pick_tracks_by_quantile(delta, n_quantiles, seed=int(seed))
    order = np.argsort(idx)
    rows = read_rows(idx[order])
    inv = np.argsort(order)
    px, _ = _paths(rows, estimators, methods)
    n_groups = len(group_fractions(n_quantiles)) - 1
    edges = group_fractions(n_quantiles) * 100
    labels = [f"{edges[g]:g}-{edges[g + 1]:g} %" for g in range(n_groups)]
    df = examples_table(ev.z_mm, idx, np.asarray(rows.x_mm)[inv], {m: p[inv] for m, p in px.items()},
                        delta_rmse=delta[idx], group_labels=labels)
    fig = examples_figure(df, n_cols=5)
    return df, fig, idx


def single_track_view(ev: Any, rows: Any, estimators: Mapping[str, Any], methods: Sequence[str], index: int,
                      ) -> tuple[pd.DataFrame, Any, pd.DataFrame]:
    """One track (``rows`` holds just it): x-z and y-z with every method, and its per-track RMSE."""

    ms = [m for m in methods if m in estimators]
    px, py = _paths(rows, estimators, ms)
    frames = []
    for axis, true, paths in (("x", np.asarray(rows.x_mm), px), ("y", np.asarray(rows.y_mm), py)):
        frames.append(examples_table(ev.z_mm, [int(index)], true, paths, group_labels=[f"{axis} vs depth"]))
    df = pd.concat(frames, ignore_index=True)
    fig = examples_figure(df, title=f"Track {int(index)}", n_cols=2)
    for m in ms:  # estimators that predict their uncertainty (PPNN+): the +-1 sigma band of the path
        if getattr(estimators[m], "predicts_sigma", False):
            fields = rows.fields() if callable(getattr(rows, "fields", None)) else dict(rows)
            _, _, sx, sy = estimators[m].predict_xy_sigma(fields)
            for col, (path, sig) in enumerate(((px[m], sx), (py[m], sy)), start=1):
                add_sigma_band(fig, ev.z_mm, path[0], sig[0], method=m, col=col, showlegend=col == 1)
    rmse = pd.DataFrame([{"method": m, "rmse_x_mm": float(ev.rmse_x[m][index]),
                          "rmse_y_mm": float(ev.rmse_y[m][index])} for m in ms if m in ev.rmse_x])
    return df, fig, rmse


def second_derivative_view(ev: Any, true_x_mm: Any, *, k: float | None = None, max_tracks: int | None = None,
                           seed: int = 0) -> tuple[pd.DataFrame, Any, pd.DataFrame, str]:
    """d2x/dz2 per delta-RMSE quartile and the depth of its maximum: ``(d2, figure, zmax, note)``.

    The quartiles are formed on all tracks (kept by the cut); with ``max_tracks`` the
    histograms use a seeded uniform subsample of the grouped tracks (the note says so),
    which keeps the page responsive on 400 k tracks.
    """

    groups = quantile_groups(per_track_delta(ev, k, "x"), 4)
    members = np.flatnonzero(groups >= 0)
    note = f"all {members.size:,} tracks with delta-RMSE < 0"
    if max_tracks is not None and members.size > max_tracks:
        members = members[subsample_indices(members.size, int(max_tracks), seed=seed)]
        note = (f"histograms of a random {members.size:,} of the {int((groups >= 0).sum()):,} tracks with "
                f"delta-RMSE < 0 (seed {seed}; quartiles from all of them)")
    d2, zmax = second_derivative_tables(ev.z_mm, np.asarray(true_x_mm)[members], groups[members])
    return d2, second_derivative_figure(d2, zmax), zmax, note


def slab_view(evs: Sequence[Any], k: float | None) -> tuple[pd.DataFrame, Any, pd.DataFrame]:
    """Water vs slab RMSE (MLP, PPNN) and the reduction by PPNN: ``(reduction, figure, summary)``."""

    ks = (k,)
    for ev in evs:
        for m in ("mlp", "ppnn"):
            if m not in ev.methods:
                raise PPNNError(f"slab comparison needs MLP and PPNN on {ev.dataset}; {m.upper()} is missing")
    rmse_df = pd.concat([ev.rmse_vs_depth(ks=ks, methods=("mlp", "ppnn")) for ev in evs], ignore_index=True)
    reps: dict = {}
    for ev in evs:
        reps.update(ev.rmse_replicates(ks=ks, methods=("mlp", "ppnn")))
    red = slab_reduction_table(rmse_df, replicates=reps, ci=evs[0].ci)
    return red, slab_figure(rmse_df, red), slab_summary(red)


def timing_view(bench: Mapping | None, *, include_study: bool = True) -> tuple[pd.DataFrame, Any]:
    """Execution time per method from a benchmark result (plus the study's numbers)."""

    if bench is None and not include_study:
        include_study = True  # nothing else to show
    df = timing_table(bench, include_study=include_study)
    return df, timing_figure(df)


def history_view(meta: Mapping, history: Sequence[Mapping] | None = None, *,
                 log_y: bool = True) -> tuple[pd.DataFrame, Any]:
    """Training history of a model from its ``meta.json`` (or ``history.json`` rows)."""

    if history:
        h = pd.DataFrame(list(history))
        df = history_table(h["train_loss"].to_numpy(), h["val_loss"].to_numpy() if "val_loss" in h else None,
                           h["epoch"].to_numpy() if "epoch" in h else None)
    else:
        df = history_from_meta(meta)
    return df, history_figure(df, log_y=log_y)


def rmse_scatter_view(ev: Any, variable: str, methods: Sequence[str], *, direction: str = "x",
                      max_points: int = 20_000, seed: int = 0) -> tuple[pd.DataFrame, Any, str]:
    """Per-track RMSE against the deviation, one point per projection, subsampled for the browser.

    Returns ``(table of the drawn points, figure, note saying how many are drawn)``.
    """


    proj = ev.projections(direction)
    var = {"angle": "dtheta_rad", "position": "dx_mm"}[variable]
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
    return df, fig, note


__all__ += ["rmse_scatter_view"]
