"""RMSE versus depth per method and sigma cut (the study's figure ``fig:rmse``).

Definition (as the study, x and y pooled): at plane ``p``

    RMSE(z_p) = sqrt( 1/(2 N) * sum_i [ (x_pred - x_true)^2 + (y_pred - y_true)^2 ] )

over the ``N`` tracks kept by the cut.  The 95 % band is a Poisson bootstrap over
tracks (each track enters a replicate ``Poisson(1)`` times; percentile interval),
seeded.  The same table is produced from arrays here and from the binned sums of
:class:`ppnn.eval.evaluation.Evaluation` (cheap for any cut).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import pandas as pd

from ppnn.core.errors import PPNNError
from ppnn.eval.cuts import cut_label
from ppnn.eval.metrics import squared_error_per_track
from ppnn.eval.stats import percentile_ci, poisson_bootstrap_weights

__all__ = [
    "squared_error_per_depth",
    "rmse_depth_with_ci",
    "rmse_curve_frame",
    "rmse_vs_depth_table",
    "rmse_summary",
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
            "cut": cut_label(k),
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
