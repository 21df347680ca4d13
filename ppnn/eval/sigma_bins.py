"""Predicted uncertainty in the one evaluation: per-depth sums of the predicted sigmas, by score bin.

An estimator with ``predicts_sigma`` (PPNN+) returns with its paths a standard
deviation per interior depth (``predict_xy_sigma``: ``x_sigma``, ``y_sigma`` (c, P-2),
mm).  :func:`ppnn.eval.evaluation.evaluate_cut_definitions` wraps such an estimator
in a :class:`SigmaTap` (its ``predict_xy`` keeps the block's sigmas) and a
:class:`SigmaSums` adds them, per group and score bin of each cut definition, exactly
as the squared errors are binned: per group ``g`` and bin ``j`` the sums at each plane
of ``q = (sx^2 + sy^2) / 2`` (the track group) or ``sx^2`` / ``sy^2`` (the x / y
projection groups), and of ``(sx + sy) / 2`` (or ``sx`` / ``sy``): (G, J+1, P)
float64, zero at the two endpoint planes (measured, no sigma).

So for any cut ``k`` the evaluation gives, next to the RMSE of the kept samples, their
root-mean-square predicted sigma ``sqrt(sum q / n)`` - for a calibrated estimator the
expected RMSE (``E[err^2] = E[sigma^2]``), the calibration check of the RMSE page - and
their mean predicted sigma.  Memory: two (G, J+1, P) float64 arrays per method and
definition (646 kB for G = 1 with the default 201 bins and 201 planes).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = ["SigmaTap", "SigmaSums", "sigma_methods"]


def sigma_methods(estimators: Mapping[str, Any]) -> tuple[str, ...]:
    """The methods whose estimator predicts its uncertainty (``predicts_sigma``)."""
    return tuple(m for m, e in estimators.items() if getattr(e, "predicts_sigma", False))


class SigmaTap:
    """An estimator whose ``predict_xy`` also keeps the block's sigmas (``last_sigma``).

    Every other attribute is the wrapped estimator's (name, planes, fields, metadata).
    """

    def __init__(self, estimator: Any) -> None:
        self._est = estimator
        self.last_sigma: tuple[np.ndarray, np.ndarray] | None = None

    def __getattr__(self, name: str) -> Any:
        return getattr(self._est, name)

    def predict_xy(self, fields: Mapping[str, np.ndarray], *, out_x: np.ndarray | None = None,
                   out_y: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``(x, y)`` (c, P) of ``predict_xy_sigma``; the sigmas (c, P-2) kept in ``last_sigma``."""
        px, py, sx, sy = self._est.predict_xy_sigma(fields, out_x=out_x, out_y=out_y)
        self.last_sigma = (sx, sy)
        return px, py


def _bin_sums(bins: np.ndarray, values: np.ndarray, nbins: int) -> tuple[np.ndarray, np.ndarray]:
    """Unique bins of ``bins`` (c,) and the per-bin column sums of ``values`` (c, K) float64."""
    order = np.argsort(bins, kind="stable")
    sb = bins[order]
    starts = np.flatnonzero(np.r_[True, sb[1:] != sb[:-1]])
    return sb[starts], np.add.reduceat(values[order], starts, axis=0)


class SigmaSums:
    """Sums of the predicted sigmas of one method under one cut definition (see the module docstring).

    Parameters
    ----------
    n_groups : G (1: the track; 2: the x and y projections)
    n_bins : J + 1 score bins
    n_planes : P (sigmas fill the interior planes 1 .. P-2)
    """

    def __init__(self, n_groups: int, n_bins: int, n_planes: int) -> None:
        self.sq = np.zeros((n_groups, n_bins, n_planes), dtype=np.float64)
        self.lin = np.zeros((n_groups, n_bins, n_planes), dtype=np.float64)

    def add(self, block_bins: np.ndarray, sx: np.ndarray, sy: np.ndarray) -> None:
        """Add a block: ``block_bins`` (G, c) score bin per group, sigmas (c, P-2) mm."""
        sx = np.asarray(sx, dtype=np.float64)
        sy = np.asarray(sy, dtype=np.float64)
        if sx.shape[0] == 0:
            return
        nb = self.sq.shape[1]
        if block_bins.shape[0] == 1:
            parts = [(0.5 * (sx * sx + sy * sy), 0.5 * (sx + sy))]
        else:
            parts = [(sx * sx, sx), (sy * sy, sy)]
        for g, (q, s) in enumerate(parts):
            j, qs = _bin_sums(block_bins[g], q, nb)
            _, ss = _bin_sums(block_bins[g], s, nb)
            self.sq[g, j, 1:-1] += qs
            self.lin[g, j, 1:-1] += ss
