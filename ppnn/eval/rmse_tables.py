"""The tidy RMSE-vs-depth tables of the evaluation (the study's figure ``fig:rmse``).

Rows come from :meth:`ppnn.eval.evaluation.Evaluation.rmse_vs_depth` (RMSE per
plane, x and y pooled, with its bootstrap band, per method and sigma cut; the
definitions are in :mod:`ppnn.eval.metrics`); :func:`rmse_summary` condenses them
to one mean per (data set, method, cut).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ppnn.eval.cuts import cut_label

__all__ = ["RMSE_COLUMNS", "rmse_curve_frame", "rmse_summary"]

RMSE_COLUMNS = [
    "dataset", "method", "k", "cut", "fraction_kept", "n_kept", "z_mm", "rmse_mm", "ci_lo_mm", "ci_hi_mm",
]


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
