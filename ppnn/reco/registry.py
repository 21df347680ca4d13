"""Path estimators: SLP, CSP, MLP (reference and fast) and PPNN, one module each.

``make_estimator(method, z_mm, energy_MeV=...)`` builds one; ``reconstruct(ts,
estimator)`` applies it to the x and y projections of a track set.  PPNN (torch)
is imported only when asked for.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ppnn.core.errors import PPNNError
from ppnn.reco.base import PathEstimator
from ppnn.reco.csp import CSPEstimator
from ppnn.reco.mlp import MLPEstimator
from ppnn.reco.mlp_coefficients import MLPCoefficients, builtin_coefficients
from ppnn.reco.mlp_reference import MLPReferenceEstimator
from ppnn.reco.slp import SLPEstimator

__all__ = ["ESTIMATORS", "PathEstimator", "make_estimator", "reconstruct", "predict_xy"]

#: method name -> one-line description
ESTIMATORS: dict[str, str] = {
    "slp": "straight line from entry to exit position",
    "csp": "cubic spline path, Collins-Fekete et al. 2015 Lambda factors",
    "mlp": "most likely path (Schulte 2008), fast 4 x P operator",
    "mlp-reference": "most likely path (Schulte 2008), per-depth reference evaluation",
    "ppnn": "proton path neural network (Ackernley et al.)",
}


def make_estimator(method: str, z_mm: np.ndarray, *, energy_MeV: float | None = None,
                   model_dir: str | None = None,
                   mlp_coefficients: MLPCoefficients | None = None,
                   dtype: Any = np.float64) -> PathEstimator:
    """Build the estimator ``method`` for plane depths ``z_mm`` (mm) and beam energy (MeV).

    MLP methods use ``mlp_coefficients`` or else the built-in water set for the
    energy (200 or 230 MeV); ``ppnn`` needs ``model_dir`` (and checks ``energy_MeV``
    against the model when given).  ``dtype`` is the default
    output dtype of ``mlp``.
    """
    if method not in ESTIMATORS:
        raise PPNNError(f"method: expected one of {', '.join(ESTIMATORS)}, got {method!r}")
    if method == "slp":
        return SLPEstimator(z_mm)
    if energy_MeV is None and method != "ppnn":
        raise PPNNError(f"method {method}: energy_MeV (the beam energy) is required")
    if method == "csp":
        return CSPEstimator(z_mm, energy_MeV)
    if method in ("mlp", "mlp-reference"):
        coeffs = mlp_coefficients or builtin_coefficients(energy_MeV)
        if method == "mlp":
            return MLPEstimator(z_mm, coeffs, dtype=dtype)
        return MLPReferenceEstimator(z_mm, coeffs)
    if model_dir is None:
        raise PPNNError("method ppnn: a model directory is required (--model DIR)")
    from ppnn.reco.ppnn_estimator import PPNNEstimator  # torch, lazily

    return PPNNEstimator(model_dir, z_mm, energy_MeV=energy_MeV)


def predict_xy(estimator: PathEstimator, fields: dict[str, np.ndarray], *,
               out_x: np.ndarray | None = None, out_y: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
    """Apply ``estimator`` to x (with theta) and y (with phi) of a field dict.

    ``fields`` holds (N, P) ``x_mm``/``y_mm`` (only the endpoint columns are read) or
    (N,) ``x_in_mm``/``x_out_mm``/``y_in_mm``/``y_out_mm``, and the (N,) angles;
    energies are passed to estimators that use them (CSP).
    """
    def ends(axis: str) -> tuple[np.ndarray, np.ndarray]:
        if f"{axis}_in_mm" in fields:
            return fields[f"{axis}_in_mm"], fields[f"{axis}_out_mm"]
        a = fields[f"{axis}_mm"]
        return a[:, 0], a[:, -1]

    kw: dict[str, Any] = {}
    if getattr(estimator, "accepts_energy", False) and "energy_in_MeV" in fields:
        kw = {"energy_in_MeV": fields["energy_in_MeV"], "energy_out_MeV": fields["energy_out_MeV"]}
    xi, xo = ends("x")
    yi, yo = ends("y")
    px = estimator.predict(xi, fields["theta_in_rad"], xo, fields["theta_out_rad"], out=out_x, **kw)
    py = estimator.predict(yi, fields["phi_in_rad"], yo, fields["phi_out_rad"], out=out_y, **kw)
    return px, py


def reconstruct(ts: Any, estimator: PathEstimator) -> tuple[np.ndarray, np.ndarray]:
    """Predicted (x_pred, y_pred), each (N, P) mm, for the tracks of a TrackSet."""
    if not np.allclose(np.asarray(ts.z_mm), estimator.z_mm, rtol=0, atol=1e-9):
        raise PPNNError("estimator z_mm differs from the track set's plane depths")
    fields = {k: getattr(ts, k) for k in (
        "x_mm", "y_mm", "theta_in_rad", "theta_out_rad", "phi_in_rad", "phi_out_rad",
        "energy_in_MeV", "energy_out_MeV")}
    return predict_xy(estimator, fields)
