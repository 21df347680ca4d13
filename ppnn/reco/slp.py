"""Straight line path (SLP): the line from the entry to the exit position."""

from __future__ import annotations

import os

import numpy as np

from ppnn.reco.base import check_inputs, check_z, prepare_out
from ppnn.reco.mlp import apply_operator

__all__ = ["SLPEstimator"]


class SLPEstimator:
    """x(z) = x_in + (x_out - x_in) (z - z_in) / (z_out - z_in); angles unused.

    A linear estimator like the MLP: applied with the same row kernel, operator
    rows (1 - w, 0, w, 0), w = (z - z_in) / (z_out - z_in).

    Parameters
    ----------
    z_mm : (P,) plane depths in mm (entrance first, exit last).
    """

    name = "slp"

    def __init__(self, z_mm: np.ndarray, *, threads: int | None = None) -> None:
        self.z_mm = check_z(z_mm)
        w = (self.z_mm - self.z_mm[0]) / (self.z_mm[-1] - self.z_mm[0])  # (P,)
        w[0], w[-1] = 0.0, 1.0
        op = np.zeros((4, w.size))
        op[0], op[2] = 1.0 - w, w
        self.operator = op
        self._ops = {np.dtype(np.float64): op, np.dtype(np.float32): op.astype(np.float32)}
        self.threads = int(threads or os.cpu_count() or 1)

    def predict(self, x_in_mm, theta_in_rad, x_out_mm, theta_out_rad, *,
                out: np.ndarray | None = None) -> np.ndarray:
        """(N,) inputs -> (N, P) positions in mm (dtype of ``out``, default float64)."""
        x_in, th_in, x_out, th_out = check_inputs(x_in_mm, theta_in_rad, x_out_mm, theta_out_rad)
        out = prepare_out(out, x_in.shape[0], self.z_mm.size, np.float64)
        return apply_operator(self._ops[out.dtype], x_in, th_in, x_out, th_out, out,
                              threads=self.threads)

    def metadata(self) -> dict:
        """JSON-able description."""
        return {"method": self.name}
