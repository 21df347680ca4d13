"""Straight line path (SLP): the line from the entry to the exit position."""

from __future__ import annotations

import numpy as np

from ppnn.estimators.base import check_inputs, check_z, chunk_rows, prepare_out

__all__ = ["SLPEstimator"]


class SLPEstimator:
    """x(z) = x_in + (x_out - x_in) (z - z_in) / (z_out - z_in); angles unused.

    Parameters
    ----------
    z_mm : (P,) plane depths in mm (entrance first, exit last).
    """

    name = "slp"

    def __init__(self, z_mm: np.ndarray) -> None:
        self.z_mm = check_z(z_mm)
        self._w = (self.z_mm - self.z_mm[0]) / (self.z_mm[-1] - self.z_mm[0])  # (P,)

    def predict(self, x_in_mm, theta_in_rad, x_out_mm, theta_out_rad, *,
                out: np.ndarray | None = None) -> np.ndarray:
        """(N,) inputs -> (N, P) positions in mm (dtype of ``out``, default float64)."""
        x_in, _, x_out, _ = check_inputs(x_in_mm, theta_in_rad, x_out_mm, theta_out_rad)
        n, p = x_in.shape[0], self.z_mm.size
        out = prepare_out(out, n, p, np.float64)
        w = self._w.astype(out.dtype)
        step = chunk_rows(p, out.dtype.itemsize)
        for s in range(0, n, step):
            e = min(n, s + step)
            a = x_in[s:e, None].astype(out.dtype)
            d = x_out[s:e, None].astype(out.dtype) - a
            np.multiply(d, w, out=out[s:e])
            out[s:e] += a
            out[s:e, 0] = a[:, 0]
            out[s:e, -1] = x_out[s:e]
        return out

    def metadata(self) -> dict:
        """JSON-able description."""
        return {"method": self.name}
