"""Calibration of predicted path uncertainties: coverage per depth and reliability.

For an estimator that predicts a standard deviation per depth (``predicts_sigma``:
PPNN+), the nominal coverage ``p`` corresponds to the interval ``+-c_p sigma`` with
``c_p = Phi^-1((1 + p) / 2)`` (``p = 68.27 %`` gives ``c = 1``).  The observed
coverage at depth ``z_k`` is the fraction of projections whose true position lies
in the interval.  x and y of a track are correlated, so the standard error is that
of the mean over *tracks* of ``c_i = (covered_x + covered_y) / 2`` (a cluster
bootstrap in closed form): ``se = std(c_i) / sqrt(n)``.  The reliability diagram is
observed vs nominal coverage, pooled over the depths of a window (default 10-190 mm
from the entrance, the issue's range).

Memory is bounded: per block of tracks, sums of ``c_i`` and ``c_i^2`` per (level, depth).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from statistics import NormalDist
from typing import Any

import numpy as np
import pandas as pd

from ppnn.core.errors import PPNNError
from ppnn.eval.efficiency import track_fields

__all__ = ["DEFAULT_LEVELS", "ONE_SIGMA", "CALIBRATION_COLUMNS", "Calibration", "interval_factor",
           "calibration"]

#: P(|X| <= 1 sigma) of a Gaussian, erf(1 / sqrt 2)
ONE_SIGMA = math.erf(1 / math.sqrt(2))
#: nominal coverages of the reliability diagram
DEFAULT_LEVELS: tuple[float, ...] = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, ONE_SIGMA, 0.8, 0.9, 0.95, 0.99)
#: columns of :attr:`Calibration.table`
CALIBRATION_COLUMNS = ["dataset", "method", "nominal", "factor", "z_mm", "observed", "se", "n_tracks"]


def interval_factor(level: float) -> float:
    """``c`` with ``P(|X| <= c) = level`` for a standard normal X."""
    if not 0 < level < 1:
        raise PPNNError(f"coverage level must be in (0, 1), got {level!r}")
    return NormalDist().inv_cdf(0.5 * (1 + level))


@dataclass(frozen=True)
class Calibration:
    """Observed coverage per nominal level and interior depth.

    Attributes
    ----------
    table : DataFrame (:data:`CALIBRATION_COLUMNS`): one row per (level, interior depth)
    meta : provenance
    """

    table: pd.DataFrame
    meta: dict = field(default_factory=dict)

    def window(self, z_lo_mm: float = 10.0, z_hi_mm: float = 190.0) -> pd.DataFrame:
        """Rows with ``z_lo_mm <= z - z_entrance <= z_hi_mm``."""
        z0 = float(self.meta.get("z_entrance_mm", 0.0))
        d = self.table["z_mm"] - z0
        return self.table[(d >= z_lo_mm - 1e-9) & (d <= z_hi_mm + 1e-9)]

    def reliability(self, z_lo_mm: float = 10.0, z_hi_mm: float = 190.0) -> pd.DataFrame:
        """Per nominal level: observed coverage pooled over the window's depths (mean), its
        min and max over depth, and the largest per-depth standard error."""
        w = self.window(z_lo_mm, z_hi_mm)
        return (w.groupby(["dataset", "method", "nominal"], sort=False)
                .agg(observed=("observed", "mean"), observed_min=("observed", "min"),
                     observed_max=("observed", "max"), se_max=("se", "max"), n_depths=("z_mm", "size"))
                .reset_index())

    def one_sigma(self, z_lo_mm: float = 10.0, z_hi_mm: float = 190.0, tolerance: float = 0.02) -> dict:
        """The +-1 sigma check: min/max coverage over the window and whether every depth is
        within ``ONE_SIGMA +- tolerance``."""
        w = self.window(z_lo_mm, z_hi_mm)
        w = w[np.isclose(w["nominal"], ONE_SIGMA)]
        if w.empty:
            raise PPNNError("calibration: the 68.27 % level was not computed")
        lo, hi = float(w["observed"].min()), float(w["observed"].max())
        return {"nominal": ONE_SIGMA, "min": lo, "max": hi, "mean": float(w["observed"].mean()),
                "se_max": float(w["se"].max()), "tolerance": tolerance,
                "z_min_mm": float(w.loc[w["observed"].idxmin(), "z_mm"]),
                "z_max_mm": float(w.loc[w["observed"].idxmax(), "z_mm"]),
                "within": bool(lo >= ONE_SIGMA - tolerance and hi <= ONE_SIGMA + tolerance)}


def calibration(
    ts: Any,
    estimator: Any,
    *,
    method: str | None = None,
    dataset: str | None = None,
    levels: Sequence[float] = DEFAULT_LEVELS,
    chunk: int = 20_000,
    progress: Callable[[int, int], None] | None = None,
) -> Calibration:
    """Coverage of the predicted intervals per nominal level and interior depth.

    Parameters
    ----------
    ts : TrackSet (or object with ``z_mm``, ``x_mm``, ``y_mm`` (N, P), the angles and
        ``energy_out_MeV``) - held-out tracks
    estimator : has ``predict_xy_sigma(fields) -> (x, y, x_sigma, y_sigma)``
    method, dataset : labels (defaults: the estimator's name, ``ts.meta``)
    levels : nominal coverages in (0, 1)
    chunk : tracks per block

    Returns
    -------
    Calibration
    """
    if not getattr(estimator, "predicts_sigma", False):
        raise PPNNError(f"calibration: estimator {getattr(estimator, 'name', estimator)!r} predicts no sigma")
    lv = np.asarray(levels, dtype=np.float64)
    factors = np.array([interval_factor(float(v)) for v in lv])
    z = np.asarray(ts.z_mm, dtype=np.float64)
    p = z.size
    n = int(np.shape(ts.theta_in_rad)[0])
    if n < 2:
        raise PPNNError(f"calibration: {n} tracks; at least 2 are needed")
    s1 = np.zeros((lv.size, p - 2))
    s2 = np.zeros((lv.size, p - 2))
    for s in range(0, n, chunk):
        e = min(n, s + chunk)
        f = track_fields(ts, s, e)
        px, py, sx, sy = estimator.predict_xy_sigma(f)
        rx = np.abs(np.asarray(px, dtype=np.float32)[:, 1:-1] - f["x_mm"][:, 1:-1]) / sx  # (n, P-2)
        ry = np.abs(np.asarray(py, dtype=np.float32)[:, 1:-1] - f["y_mm"][:, 1:-1]) / sy
        for i, c in enumerate(factors):
            ci = 0.5 * ((rx <= c).astype(np.float64) + (ry <= c))
            s1[i] += ci.sum(axis=0)
            s2[i] += np.square(ci).sum(axis=0)
        if progress is not None:
            progress(e, n)
    mean = s1 / n
    se = np.sqrt(np.maximum(s2 / n - mean**2, 0.0) / max(n - 1, 1))
    if dataset is None:
        tm = getattr(ts, "meta", None)
        dataset = (f"{tm.phantom.get('name', 'phantom')}{tm.energy_MeV:g}_{tm.physics}" if tm is not None else "tracks")
    method = method or getattr(estimator, "name", "estimator")
    frames = [pd.DataFrame({"dataset": dataset, "method": method, "nominal": float(v), "factor": float(c),
                            "z_mm": z[1:-1], "observed": mean[i], "se": se[i], "n_tracks": n})
              for i, (v, c) in enumerate(zip(lv, factors))]
    table = pd.concat(frames, ignore_index=True)[CALIBRATION_COLUMNS]
    return Calibration(table=table, meta={"n_tracks": n, "levels": lv.tolist(), "z_entrance_mm": float(z[0]),
                                          "se": "std over tracks of (covered_x + covered_y) / 2, / sqrt(n)"})
