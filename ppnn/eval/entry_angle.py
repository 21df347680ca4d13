"""RMSE versus the projected entry angle (divergent beams: where the study's PPNN is blind).

The study's network sees ``dx`` and ``dtheta`` only, so a proton entering at an
angle looks to it like one that scattered.  With a cone beam (point source upstream)
or a scanned pencil beam the entry angle varies, and this table shows what that
costs each estimator: per bin of the projected entry angle (``theta_in`` for the x
projection, ``phi_in`` for y, pooled as the study pools x and y), the RMSE over the
interior planes of the projections in the bin,
``sqrt(mean over projections of mean_k (x_pred - x_true)^2)``, computed from the
per-track RMSEs of an :class:`ppnn.eval.evaluation.Evaluation` (``rmse_x``,
``rmse_y``), with a Poisson bootstrap over tracks (seeded) for the 95 % band.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

from ppnn.core.errors import PPNNError
from ppnn.eval.stats import percentile_ci, poisson_bootstrap_weights

__all__ = ["ENTRY_ANGLE_COLUMNS", "rmse_vs_entry_angle"]

#: columns of :func:`rmse_vs_entry_angle`
ENTRY_ANGLE_COLUMNS = ["dataset", "method", "angle_lo_rad", "angle_hi_rad", "angle_mid_rad", "n_projections",
                       "rmse_mm", "ci_lo_mm", "ci_hi_mm"]


def rmse_vs_entry_angle(ev, theta_in_rad: np.ndarray, phi_in_rad: np.ndarray, *,
                        edges_rad: Sequence[float] | None = None, methods: Sequence[str] | None = None,
                        n_boot: int = 64, seed: int = 0, ci: float = 0.95) -> pd.DataFrame:
    """RMSE per bin of the projected entry angle, per method.

    Parameters
    ----------
    ev : Evaluation (``rmse_x``, ``rmse_y`` (N,) per method, ``dataset``)
    theta_in_rad, phi_in_rad : (N,) entry angles of the evaluated tracks, rad
    edges_rad : bin edges (default: 10 equal bins over the 0.5-99.5 % range of the angles)
    methods : default all of ``ev.methods``
    n_boot, seed, ci : Poisson bootstrap over tracks (x and y of a track together)

    Returns
    -------
    DataFrame (:data:`ENTRY_ANGLE_COLUMNS`), one row per (method, bin); empty bins are NaN.
    """
    th = np.asarray(theta_in_rad, dtype=np.float64)
    ph = np.asarray(phi_in_rad, dtype=np.float64)
    n = ev.n_tracks
    if th.shape != (n,) or ph.shape != (n,):
        raise PPNNError(f"rmse_vs_entry_angle: angles must be ({n},) like the evaluation, got {th.shape}, {ph.shape}")
    ang = np.r_[th, ph]
    if edges_rad is None:
        lo, hi = np.quantile(ang, [0.005, 0.995])
        if hi <= lo:
            lo, hi = lo - 1e-3, hi + 1e-3
        edges = np.linspace(lo, hi, 11)
    else:
        edges = np.asarray(edges_rad, dtype=np.float64)
        if edges.ndim != 1 or edges.size < 2 or not np.all(np.diff(edges) > 0):
            raise PPNNError("rmse_vs_entry_angle: edges_rad must be >= 2 increasing angles (rad)")
    nb = edges.size - 1
    b = np.searchsorted(edges, ang, side="right") - 1  # bin of each projection; outside: -1 or nb
    inside = (b >= 0) & (b < nb)
    b_in = b[inside]
    count = np.bincount(b_in, minlength=nb).astype(np.float64)
    w = poisson_bootstrap_weights(n, max(int(n_boot), 0), np.random.default_rng(seed)).astype(np.float64)  # (B, N)
    w2 = np.concatenate([w, w], axis=1)[:, inside]  # x and y of a track share the weight
    wcount = np.stack([np.bincount(b_in, weights=wi, minlength=nb) for wi in w2]) if n_boot else np.zeros((0, nb))
    rows = []
    for m in methods or ev.methods:
        mse = np.r_[np.square(ev.rmse_x[m], dtype=np.float64), np.square(ev.rmse_y[m], dtype=np.float64)][inside]
        s = np.bincount(b_in, weights=mse, minlength=nb)
        with np.errstate(invalid="ignore", divide="ignore"):
            rmse = np.sqrt(s / count)
            if n_boot:
                reps = np.sqrt(np.stack([np.bincount(b_in, weights=mse * wi, minlength=nb) for wi in w2]) / wcount)
                lo_ci, hi_ci = percentile_ci(reps, ci, axis=0)
            else:
                lo_ci = hi_ci = np.full(nb, np.nan)
        for j in range(nb):
            rows.append({"dataset": ev.dataset, "method": m, "angle_lo_rad": edges[j], "angle_hi_rad": edges[j + 1],
                         "angle_mid_rad": 0.5 * (edges[j] + edges[j + 1]), "n_projections": int(count[j]),
                         "rmse_mm": float(rmse[j]), "ci_lo_mm": float(lo_ci[j]), "ci_hi_mm": float(hi_ci[j])})
    return pd.DataFrame(rows, columns=ENTRY_ANGLE_COLUMNS)
