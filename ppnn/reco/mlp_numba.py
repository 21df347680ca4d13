"""The MLP as a numba kernel (``mlp-numba``): the same (4, P) operator as
:class:`ppnn.reco.mlp.MLPEstimator`, 4 FMAs per output value in float64, stored as the
output dtype.  Units: positions mm, angles rad.  Shapes: inputs (N,), outputs (N, P).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ppnn.core.parallel import BLOCK, check_io, dynamic_schedule
from ppnn.reco.mlp import mlp_operator

__all__ = ["mlp_apply", "FastMLPEstimator"]


@njit(parallel=True, cache=True)
def _mlp_kernel(op, x_in, th_in, x_out, th_out, out):  # pragma: no cover - compiled
    n = out.shape[0]
    p = out.shape[1]
    nb = (n + BLOCK - 1) // BLOCK
    a0 = op[0]
    a1 = op[1]
    a2 = op[2]
    a3 = op[3]
    for b in prange(nb):
        for i in range(b * BLOCK, min(n, (b + 1) * BLOCK)):
            x0 = np.float64(x_in[i])
            t0 = np.float64(th_in[i])
            x1 = np.float64(x_out[i])
            t1 = np.float64(th_out[i])
            for k in range(p):
                out[i, k] = a0[k] * x0 + a1[k] * t0 + a2[k] * x1 + a3[k] * t1


def mlp_apply(operator: np.ndarray, x_in_mm, theta_in_rad, x_out_mm, theta_out_rad,
              *, out: np.ndarray | None = None) -> np.ndarray:
    """Apply a (4, P) linear path operator: ``out[i, j] = [x_in, th_in, x_out, th_out]_i @ op[:, j]``.

    Parameters
    ----------
    operator : (4, P) float64
        E.g. :func:`ppnn.reco.mlp.mlp_operator` (columns 0 and P-1 select the
        measured endpoints exactly).
    x_in_mm, theta_in_rad, x_out_mm, theta_out_rad : (N,)
    out : (N, P) float32/float64 C-contiguous, optional (default float32).
    """
    op = np.ascontiguousarray(operator, dtype=np.float64)
    if op.ndim != 2 or op.shape[0] != 4:
        raise ValueError(f"operator: expected shape (4, P), got {op.shape}")
    arrays, out = check_io((x_in_mm, theta_in_rad, x_out_mm, theta_out_rad), out, op.shape[1])
    if out.shape[0]:
        with dynamic_schedule():
            _mlp_kernel(op, *arrays, out)
    return out


class FastMLPEstimator:
    """MLP (Schulte 2008) as a numba kernel over the owner's (4, P) operator.

    Same operator as :class:`ppnn.reco.mlp.MLPEstimator` (so the same paths),
    evaluated in float64 per value and stored straight into ``out`` (default float32).

    Parameters
    ----------
    z_mm : (P,) plane depths, mm.
    coefficients : MLPCoefficients
    """

    name = "mlp-numba"

    def __init__(self, z_mm: np.ndarray, coefficients) -> None:
        self.z_mm = np.asarray(z_mm, dtype=np.float64)
        self.coefficients = coefficients
        self.operator = np.ascontiguousarray(mlp_operator(self.z_mm, coefficients))  # (4, P)

    def predict(self, x_in_mm, theta_in_rad, x_out_mm, theta_out_rad, *, out=None) -> np.ndarray:
        """(N,) inputs -> (N, P) MLP positions in mm (float32 unless ``out`` is float64)."""
        return mlp_apply(self.operator, x_in_mm, theta_in_rad, x_out_mm, theta_out_rad, out=out)

    def metadata(self) -> dict:
        """Method and MLP coefficients (MeV^-2 mm^-k)."""
        return {"method": self.name, "mlp_coefficients": self.coefficients.to_json_dict(),
                "log_factor": self.coefficients.log_factor}

