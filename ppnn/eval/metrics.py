"""RMSE of predicted paths: the definitions the evaluation (:mod:`ppnn.eval.evaluation`) computes.

Definitions (mm):

* Pooled squared error of track i at plane j, x and y pooled as in the study:
  e_ij = [(x_ij - x^_ij)^2 + (y_ij - y^_ij)^2] / 2.
* RMSE per depth: RMSE(z_j) = sqrt( sum_i e_ij / N ).
* Per-track RMSE of one projection over the interior planes:
  sqrt( mean_j (x_ij - x^_ij)^2 ), j = 1..P-2 (the entrance and exit columns are
  the measurements, exact for every estimator).
* Mean RMSE: the mean of RMSE(z_j) over the interior planes.

Confidence intervals (Poisson bootstrap over tracks) and sigma cuts are the
evaluation's (:class:`ppnn.eval.evaluation.Evaluation`).
"""

from __future__ import annotations

import numpy as np

from ppnn.core.errors import PPNNError

__all__ = ["squared_error_per_track", "rmse_per_depth", "per_track_rmse"]


def _check(pred: np.ndarray, true: np.ndarray, name: str) -> None:
    if pred.shape != true.shape or pred.ndim != 2:
        raise PPNNError(f"{name}: expected equal (N, P) shapes, got {pred.shape} and {true.shape}")


def squared_error_per_track(pred_x, pred_y, true_x, true_y) -> np.ndarray:
    """(N, P) float64 pooled squared error e_ij = (dx^2 + dy^2) / 2 in mm^2."""
    for p, t, n in ((pred_x, true_x, "x"), (pred_y, true_y, "y")):
        _check(np.asarray(p), np.asarray(t), n)
    dx = np.asarray(pred_x, dtype=np.float64) - true_x
    dy = np.asarray(pred_y, dtype=np.float64) - true_y
    return 0.5 * (dx * dx + dy * dy)


def rmse_per_depth(pred_x, pred_y, true_x, true_y) -> np.ndarray:
    """(P,) RMSE in mm at each plane, x and y pooled (the study's definition)."""
    e = squared_error_per_track(pred_x, pred_y, true_x, true_y)
    if e.shape[0] == 0:
        raise PPNNError("rmse_per_depth: no tracks")
    return np.sqrt(e.mean(axis=0))


def per_track_rmse(pred: np.ndarray, true: np.ndarray, *, interior: bool = True) -> np.ndarray:
    """(N,) RMSE in mm of each track over the interior planes (all planes if not ``interior``)."""
    pred, true = np.asarray(pred), np.asarray(true)
    _check(pred, true, "per_track_rmse")
    d = pred.astype(np.float64) - true
    if interior and d.shape[1] > 2:
        d = d[:, 1:-1]
    return np.sqrt(np.mean(d * d, axis=1))
