"""``ppnn-fused``: the PPNN forward pass fused per track in a numba kernel (float32, as torch).

The same function as :class:`ppnn.reco.ppnn_estimator.PPNNEstimator` (the kernels:
:mod:`ppnn.nn.pwl`).  Units: positions mm, angles rad.  Shapes: inputs (N,), outputs (N, P).
"""

from __future__ import annotations

import numpy as np

from ppnn.core.parallel import check_io, dynamic_schedule
from ppnn.nn.pwl import dense_weights, feature_columns, fused_kernel, linear_skip

__all__ = ["FusedPPNN"]


class FusedPPNN:
    """PPNN forward pass fused per track in a numba kernel (float32, as torch).

    Parameters
    ----------
    net : ppnn.nn.network.PPNN, or a model read without torch (see :func:`ppnn.nn.pwl.network_arrays`)
    features : tuple of str
        The model's input features (e.g. ``("dx", "dtheta")``).
    z_mm : (P,) plane depths, mm (P = n_outputs + 2).
    """

    name = "ppnn-fused"

    def __init__(self, net, features, z_mm) -> None:
        ws, bs = dense_weights(net)
        self.z_mm = np.asarray(z_mm, dtype=np.float64)
        if ws[-1].shape[1] != self.z_mm.size - 2:
            raise ValueError(f"z_mm: expected {ws[-1].shape[1] + 2} planes for this network, got {self.z_mm.size}")
        self.features = tuple(features)
        self.codes = feature_columns(self.features)  # the kernels' feature codes (F,) int64
        # the kernels' float32 weights (as torch): folded layers ws, bs (numba tuples must be
        # homogeneous: all C-contiguous 2-D / 1-D arrays) and the linear skip lw, lb
        self.ws = tuple(np.ascontiguousarray(w, dtype=np.float32) for w in ws)
        self.bs = tuple(np.ascontiguousarray(b, dtype=np.float32) for b in bs)
        lw, lb = linear_skip(net)
        self.lw = np.ascontiguousarray(lw, dtype=np.float32)
        self.lb = np.ascontiguousarray(lb, dtype=np.float32)

    def predict(self, x_in_mm, theta_in_rad, x_out_mm, theta_out_rad, *, out=None) -> np.ndarray:
        """(N,) inputs -> (N, P) positions in mm (endpoints = measured)."""
        arrays, out = check_io((x_in_mm, theta_in_rad, x_out_mm, theta_out_rad), out, self.z_mm.size)
        arrays = [a.astype(np.float32, copy=False) for a in arrays]
        if out.shape[0]:
            with dynamic_schedule():
                fused_kernel(self.ws, self.bs, self.lw, self.lb, self.codes, *arrays, out)
        return out

    def metadata(self) -> dict:
        """Method name and kernel description."""
        return {"method": self.name, "kernel": "numba fused dense forward, float32"}
