"""RMSE of predicted paths per depth, per track, with bootstrap confidence intervals.

Definitions (mm):

* RMSE per depth, x and y pooled as in the study:
  RMSE(z_j) = sqrt( sum_i [(x_ij - x^_ij)^2 + (y_ij - y^_ij)^2] / (2 N) ).
* Per-track RMSE of one projection over the interior planes:
  sqrt( mean_j (x_ij - x^_ij)^2 ), j = 1..P-2.
* Mean RMSE: the mean of RMSE(z_j) over the interior planes.
* 95 % confidence intervals: Poisson bootstrap (Hanley & MacGibbon 2006) over
  tracks, streamed: track i is summed into group i mod G (G = 4096), the G group
  sums are i.i.d. and get independent Poisson(1) weights in each of B replicates
  (one track per group when N <= G, i.e. the plain Poisson bootstrap).  Memory
  O(G P), cost O(N P + B G P), independent of the chunking; the seed fixes the
  weights, so all methods of one evaluation share replicates.  Percentile
  intervals.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ppnn.core.errors import PPNNError

__all__ = [
    "rmse_per_depth",
    "per_track_rmse",
    "squared_error_per_track",
    "RMSEAccumulator",
    "RMSEResult",
    "bootstrap_rmse_ci",
]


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


@dataclass
class RMSEResult:
    """RMSE per depth with bootstrap CIs (mm); JSON via :meth:`to_json_dict`."""

    rmse_mm: np.ndarray
    ci_low_mm: np.ndarray
    ci_high_mm: np.ndarray
    mean_rmse_mm: float
    mean_ci_mm: tuple[float, float]
    n_tracks: int
    n_boot: int
    seed: int
    n_groups: int
    level: float = 0.95
    extra: dict = field(default_factory=dict)

    def to_json_dict(self) -> dict[str, Any]:
        """JSON-able dict (lists of floats)."""
        return {
            "rmse_mm": self.rmse_mm.tolist(), "ci_low_mm": self.ci_low_mm.tolist(),
            "ci_high_mm": self.ci_high_mm.tolist(), "mean_rmse_mm": self.mean_rmse_mm,
            "mean_rmse_ci_mm": list(self.mean_ci_mm), "n_tracks": self.n_tracks,
            "n_boot": self.n_boot, "bootstrap_seed": self.seed, "bootstrap_groups": self.n_groups,
            "ci_level": self.level,
            "bootstrap": "Poisson(1) weights on interleaved track groups (track i in group "
                         "i mod G), percentile interval",
            **self.extra,
        }


class RMSEAccumulator:
    """Streaming RMSE per depth with a Poisson bootstrap over tracks.

    Track i (counted over all ``add`` calls) is summed into group i mod G
    (G = ``n_groups``).  The G group sums of squared error are i.i.d., so
    resampling them with Poisson(1) weights is the bootstrap over tracks (exactly
    so when N <= G: one track per group).  Memory O(G P), independent of N; the
    result does not depend on how the tracks were chunked, and the same ``seed``
    gives every method of one evaluation the same replicates (paired).
    """

    def __init__(self, n_planes: int, n_boot: int = 200, seed: int = 0,
                 n_groups: int = 4096) -> None:
        if n_boot < 1 or n_groups < 1:
            raise PPNNError(f"n_boot, n_groups: expected >= 1, got {n_boot}, {n_groups}")
        self.n_planes, self.n_boot, self.seed, self.n_groups = n_planes, n_boot, seed, n_groups
        self.group_sum = np.zeros((n_groups, n_planes))   # sum of e_ij over the group's tracks
        self.group_n = np.zeros(n_groups)
        self.n = 0

    def _add_rows(self, e: np.ndarray, g0: int) -> None:
        # rows of e belong to consecutive groups g0, g0+1, ... (wrapping at G)
        G, c = self.n_groups, e.shape[0]
        head = min(c, G - g0)
        self.group_sum[g0:g0 + head] += e[:head]
        self.group_n[g0:g0 + head] += 1
        rest = e[head:]
        full = (rest.shape[0] // G) * G
        if full:
            self.group_sum += rest[:full].reshape(-1, G, self.n_planes).sum(axis=0)
            self.group_n += full // G
        tail = rest[full:]
        self.group_sum[:tail.shape[0]] += tail
        self.group_n[:tail.shape[0]] += 1

    def add(self, pred_x, pred_y, true_x, true_y) -> None:
        """Accumulate one chunk of (c, P) predictions and truths (mm)."""
        e = squared_error_per_track(pred_x, pred_y, true_x, true_y)
        if e.shape[1] != self.n_planes:
            raise PPNNError(f"RMSEAccumulator.add: expected {self.n_planes} planes, got {e.shape[1]}")
        self._add_rows(e, self.n % self.n_groups)
        self.n += e.shape[0]

    def result(self, level: float = 0.95) -> RMSEResult:
        """RMSE per depth, percentile CIs and mean RMSE over the interior planes."""
        if self.n == 0:
            raise PPNNError("no tracks to evaluate (all removed by the cut?)")
        rmse = np.sqrt(self.group_sum.sum(axis=0) / self.n)
        used = min(self.n, self.n_groups)
        w = np.random.default_rng(self.seed).poisson(1.0, size=(self.n_boot, used)).astype(np.float64)
        boot = np.sqrt((w @ self.group_sum[:used]) / np.maximum(w @ self.group_n[:used], 1.0)[:, None])
        q = [(1 - level) / 2 * 100, (1 + level) / 2 * 100]
        lo, hi = np.percentile(boot, q, axis=0)
        inner = slice(1, -1) if self.n_planes > 2 else slice(None)
        mean = float(rmse[inner].mean())
        mlo, mhi = np.percentile(boot[:, inner].mean(axis=1), q)
        return RMSEResult(rmse, lo, hi, mean, (float(mlo), float(mhi)), self.n,
                          self.n_boot, self.seed, used, level)


def bootstrap_rmse_ci(pred_x, pred_y, true_x, true_y, *, n_boot: int = 200, seed: int = 0,
                      level: float = 0.95, n_groups: int = 4096,
                      chunk_size: int = 16384) -> RMSEResult:
    """RMSE per depth (x, y pooled) with Poisson-bootstrap CIs over tracks (seeded)."""
    n, p = np.asarray(pred_x).shape
    acc = RMSEAccumulator(p, n_boot, seed, n_groups)
    for s in range(0, n, chunk_size):
        e = min(n, s + chunk_size)
        acc.add(pred_x[s:e], pred_y[s:e], true_x[s:e], true_y[s:e])
    return acc.result(level)
