"""RMSE versus depth per method and sigma cut (the study's figure ``fig:rmse``).

Definition (as the study, x and y pooled): at plane ``p``

    RMSE(z_p) = sqrt( 1/(2 N) * sum_i [ (x_pred - x_true)^2 + (y_pred - y_true)^2 ] )

over the ``N`` tracks kept by the cut.  The 95 % band is a Poisson bootstrap over
tracks (each track enters a replicate ``Poisson(1)`` times; percentile interval),
seeded.  The same table is produced from arrays here and from the binned sums of
:class:`ppnn.analysis.evaluation.Evaluation` (cheap for any cut).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import pandas as pd
import plotly.graph_objects as go
from plotly.subplots import make_subplots

from ppnn.analysis import style
from ppnn.analysis.stats import percentile_ci, poisson_bootstrap_weights
from ppnn.errors import PPNNError

__all__ = [
    "squared_error_per_depth",
    "rmse_depth_with_ci",
    "rmse_curve_frame",
    "rmse_vs_depth_table",
    "rmse_summary",
    "rmse_vs_depth_figure",
    "RMSE_COLUMNS",
]

RMSE_COLUMNS = [
    "dataset", "method", "k", "cut", "fraction_kept", "n_kept", "z_mm", "rmse_mm", "ci_lo_mm", "ci_hi_mm",
]


def squared_error_per_depth(
    pred_x: np.ndarray, true_x: np.ndarray, pred_y: np.ndarray | None = None, true_y: np.ndarray | None = None
) -> np.ndarray:
    """Per-track squared error at each plane, x and y pooled: ``((dx^2 + dy^2) / 2)``.

    Parameters
    ----------
    pred_x, true_x : (N, P) arrays, mm
    pred_y, true_y : (N, P) arrays, mm, optional (x only when omitted)

    Returns
    -------
    (N, P) float64 array, mm^2
    """
    if pred_y is not None and true_y is not None:
        from ppnn.metrics import squared_error_per_track  # the shared definition

        return squared_error_per_track(pred_x, pred_y, true_x, true_y)
    ex = np.asarray(pred_x, dtype=np.float64) - np.asarray(true_x, dtype=np.float64)
    if ex.ndim != 2:
        raise PPNNError(f"pred_x must be (N, P), got shape {ex.shape}")
    return ex * ex


def rmse_depth_with_ci(
    sq_err: np.ndarray, *, n_boot: int = 100, ci: float = 0.95, seed: int = 0, chunk: int = 20_000
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """RMSE per plane with a Poisson-bootstrap percentile interval over tracks.

    Parameters
    ----------
    sq_err : (N, P) array
        Per-track squared errors (mm^2), e.g. :func:`squared_error_per_depth`.
    n_boot : int
        Bootstrap replicates (0: no interval, NaN bounds).
    ci : float
        Confidence level.
    seed : int
        Seed of the bootstrap weights.
    chunk : int
        Tracks per block (bounded memory: ``chunk * n_boot`` weights).

    Returns
    -------
    rmse, lo, hi : (P,) float64 arrays, mm
    """
    sq = np.asarray(sq_err)
    if sq.ndim != 2:
        raise PPNNError(f"sq_err must be (N, P), got shape {sq.shape}")
    n, p = sq.shape
    if n == 0:
        nan = np.full(p, np.nan)
        return nan, nan.copy(), nan.copy()
    rmse = np.sqrt(sq.mean(axis=0, dtype=np.float64))
    if n_boot <= 0:
        return rmse, np.full(p, np.nan), np.full(p, np.nan)
    rng = np.random.default_rng(seed)
    bsum = np.zeros((n_boot, p), dtype=np.float64)
    bcnt = np.zeros(n_boot, dtype=np.float64)
    for start in range(0, n, chunk):
        block = np.asarray(sq[start : start + chunk], dtype=np.float32)
        w = poisson_bootstrap_weights(block.shape[0], n_boot, rng)
        bsum += (w @ block).astype(np.float64)
        bcnt += w.sum(axis=1, dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        reps = np.sqrt(np.clip(bsum, 0.0, None) / bcnt[:, None])
    lo, hi = percentile_ci(reps, ci, axis=0)
    return rmse, lo, hi


def rmse_curve_frame(
    z_mm: np.ndarray,
    rmse: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    *,
    dataset: str,
    method: str,
    k: float | None,
    fraction_kept: float,
    n_kept: int,
) -> pd.DataFrame:
    """One curve as tidy rows (columns :data:`RMSE_COLUMNS`)."""
    z = np.asarray(z_mm, dtype=np.float64)
    return pd.DataFrame(
        {
            "dataset": dataset,
            "method": method,
            "k": np.nan if k is None else float(k),
            "cut": style.cut_label(k),
            "fraction_kept": float(fraction_kept),
            "n_kept": int(n_kept),
            "z_mm": z,
            "rmse_mm": np.asarray(rmse, dtype=np.float64),
            "ci_lo_mm": np.asarray(lo, dtype=np.float64),
            "ci_hi_mm": np.asarray(hi, dtype=np.float64),
        }
    )[RMSE_COLUMNS]


def rmse_vs_depth_table(
    z_mm: np.ndarray,
    sq_err_by_method: Mapping[str, np.ndarray],
    score: np.ndarray | None = None,
    *,
    ks: Sequence[float | None] = (None, 1.0, 2.0, 3.0),
    dataset: str = "",
    n_boot: int = 100,
    ci: float = 0.95,
    seed: int = 0,
) -> pd.DataFrame:
    """RMSE vs depth for each method and each cut, from per-track squared errors.

    Parameters
    ----------
    z_mm : (P,) plane depths, mm
    sq_err_by_method : mapping method -> (N, P) squared errors (mm^2)
    score : (N,) sigma score (max over cut variables of ``|v - mu| / sigma``);
        the cut ``k`` keeps ``score <= k``.  Required unless ``ks == (None,)``.
    ks : cuts (None = all tracks)
    dataset : label of the data set (a column)
    n_boot, ci, seed : bootstrap settings; the same seed for every method and
        cut, so the replicates are paired across methods.

    Returns
    -------
    DataFrame with columns :data:`RMSE_COLUMNS` (``k`` NaN for "no cut").
    """
    frames = []
    n_total = None
    for method, sq in sq_err_by_method.items():
        sq = np.asarray(sq)
        n_total = sq.shape[0] if n_total is None else n_total
        if sq.shape[0] != n_total:
            raise PPNNError(f"method {method!r}: {sq.shape[0]} tracks, expected {n_total}")
        for k in ks:
            if k is None:
                keep = slice(None)
                n_kept = sq.shape[0]
            else:
                if score is None:
                    raise PPNNError("rmse_vs_depth_table: a sigma cut needs `score`")
                mask = np.asarray(score) <= k
                keep = mask
                n_kept = int(mask.sum())
            r, lo, hi = rmse_depth_with_ci(sq[keep], n_boot=n_boot, ci=ci, seed=seed)
            frames.append(
                rmse_curve_frame(
                    z_mm, r, lo, hi, dataset=dataset, method=method, k=k,
                    fraction_kept=n_kept / max(sq.shape[0], 1), n_kept=n_kept,
                )
            )
    if not frames:
        return pd.DataFrame(columns=RMSE_COLUMNS)
    return pd.concat(frames, ignore_index=True)


def rmse_summary(df: pd.DataFrame, *, interior_only: bool = True) -> pd.DataFrame:
    """Mean RMSE over depth per (dataset, method, cut), with the fraction kept.

    ``interior_only`` drops the entrance and exit planes (where every estimator is
    exact by construction) from the mean.
    """
    d = df
    if interior_only and len(d):
        zmin = d.groupby("dataset")["z_mm"].transform("min")
        zmax = d.groupby("dataset")["z_mm"].transform("max")
        d = d[(d["z_mm"] > zmin) & (d["z_mm"] < zmax)]
    out = (
        d.groupby(["dataset", "method", "cut"], sort=False, dropna=False)
        .agg(k=("k", "first"), fraction_kept=("fraction_kept", "first"), n_kept=("n_kept", "first"),
             mean_rmse_mm=("rmse_mm", "mean"), max_rmse_mm=("rmse_mm", "max"))
        .reset_index()
    )
    return out


def rmse_vs_depth_figure(
    df: pd.DataFrame,
    *,
    overlay: tuple[str, str, float | None] | None = None,
    bands: bool = True,
    title: str | None = "RMSE vs depth",
) -> go.Figure:
    """Plot a :func:`rmse_vs_depth_table`: one panel per data set (EM, full, ...).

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
