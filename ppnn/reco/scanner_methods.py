"""Registry builders of the estimators for measured data, and applying any estimator to measured inputs.

The registry (:mod:`ppnn.reco.registry`) lists these methods; each builder takes the
registry's request (``z_mm``, ``energy_MeV``, ``mlp_coefficients``, ``dtype``,
``options``):

* ``mlp-tracker`` - MLP with tracker uncertainties (:mod:`ppnn.reco.mlp_tracker`); needs the
  beam energy and the scanner (option ``scanner``: a :class:`~ppnn.sim.scanner.Scanner` or
  its JSON dict, or ``tracker``: a :class:`~ppnn.sim.scanner.TrackerUncertainty`; default
  the shipped ``silicon-strip`` scanner); options
  ``energy_in_MeV`` / ``energy_out_MeV`` set the energies of the plane kicks (defaults:
  the beam energy less the upstream loss, and 0.45 of the beam energy);
* ``mlp-energy`` - energy-adaptive MLP (:mod:`ppnn.reco.mlp_energy_adaptive`);
* ``csp-opt`` - CSP with Collins-Fekete 2016 Lambda as TIGRE (:mod:`ppnn.reco.csp_optimised`);
* ``slp-meas``, ``mlp-meas`` - the plain SLP and MLP, marked to be fed with the
  tracker-extrapolated positions.

Estimators with ``inputs == "measured"`` expect :func:`ppnn.reco.measured.measured_inputs`;
:func:`predict_measured` applies any estimator to the measured inputs of a block.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from ppnn.core.errors import PPNNError
from ppnn.reco.csp_optimised import OptimisedCSPEstimator
from ppnn.reco.measured import measured_inputs
from ppnn.reco.mlp import MLPEstimator
from ppnn.reco.mlp_coefficients import builtin_coefficients
from ppnn.reco.mlp_energy_adaptive import EnergyAdaptiveMLPEstimator
from ppnn.reco.mlp_tracker import TrackerMLPEstimator
from ppnn.reco.slp import SLPEstimator
from ppnn.sim.scanner import Scanner, TrackerUncertainty, entry_energy_MeV, load_scanner, scanner_from_dict

__all__ = [
    "MeasuredSLPEstimator",
    "MeasuredMLPEstimator",
    "DESCRIPTIONS",
    "build_mlp_tracker",
    "build_mlp_energy",
    "build_csp_opt",
    "build_slp_meas",
    "build_mlp_meas",
    "predict_measured",
]

#: method name -> one line for help texts
DESCRIPTIONS: dict[str, str] = {
    "mlp-tracker": "MLP with tracker uncertainties (Krah et al. 2018; RTKConsortium/PCT InitUncertain), measured inputs",
    "mlp-energy": "energy-adaptive MLP (RTKConsortium/PCT EnergyAdaptiveMLPFunction), measured energies",
    "csp-opt": "cubic spline path, Collins-Fekete et al. 2016 Lambda as CERN/TIGRE, per-track WEPL",
    "slp-meas": "straight line between the tracker-extrapolated entry and exit positions",
    "mlp-meas": "most likely path (Schulte 2008) fed with the tracker-extrapolated entry/exit vectors",
}


class MeasuredSLPEstimator(SLPEstimator):
    """The SLP, to be fed with tracker-extrapolated positions."""

    name = "slp-meas"
    inputs = "measured"


class MeasuredMLPEstimator(MLPEstimator):
    """The fast MLP, to be fed with tracker-extrapolated vectors."""

    name = "mlp-meas"
    inputs = "measured"


def _scanner(opt: Mapping[str, Any]) -> Scanner | None:
    sc = opt.get("scanner")
    if sc is None or isinstance(sc, Scanner):
        return sc
    if isinstance(sc, Mapping):
        return scanner_from_dict(sc)
    raise PPNNError(f"option scanner: expected a Scanner or its JSON dict, got {type(sc).__name__}")


def _energy(req: Any) -> float:
    if req.energy_MeV is None:
        raise PPNNError("this method needs energy_MeV (the beam energy)")
    return float(req.energy_MeV)


def build_mlp_tracker(req: Any) -> TrackerMLPEstimator:
    """``mlp-tracker`` from a registry request (options ``scanner`` or ``tracker``, energies)."""
    opt = dict(req.options)
    coeffs = req.mlp_coefficients if req.mlp_coefficients is not None else builtin_coefficients(_energy(req))
    tracker = opt.get("tracker")
    if tracker is None:
        sc = _scanner(opt)
        if sc is None:  # default: the shipped silicon-strip scanner
            sc = load_scanner("silicon-strip")
        e_in = float(opt.get("energy_in_MeV") or entry_energy_MeV(sc, _energy(req)))
        e_out = float(opt.get("energy_out_MeV") or 0.45 * _energy(req))
        tracker = sc.tracker_uncertainty(e_in, e_out)
    if not isinstance(tracker, TrackerUncertainty):
        raise PPNNError(f"option tracker: expected a TrackerUncertainty, got {type(tracker).__name__}")
    return TrackerMLPEstimator(req.z_mm, coeffs, tracker, dtype=req.dtype)


def build_mlp_energy(req: Any) -> EnergyAdaptiveMLPEstimator:
    """``mlp-energy``: entry energy = option ``energy_in_MeV`` or the beam energy less the upstream loss."""
    opt = dict(req.options)
    sc = _scanner(opt)
    e_in = opt.get("energy_in_MeV") or (entry_energy_MeV(sc, _energy(req)) if sc is not None else _energy(req))
    return EnergyAdaptiveMLPEstimator(req.z_mm, float(e_in))


def build_csp_opt(req: Any) -> OptimisedCSPEstimator:
    """``csp-opt`` for the beam energy (option ``wepl_mm``: WEPL when no energies are passed)."""
    return OptimisedCSPEstimator(req.z_mm, _energy(req), wepl_mm=dict(req.options).get("wepl_mm"))


def build_slp_meas(req: Any) -> MeasuredSLPEstimator:
    """``slp-meas``."""
    return MeasuredSLPEstimator(req.z_mm)


def build_mlp_meas(req: Any) -> MeasuredMLPEstimator:
    """``mlp-meas`` (built-in or given MLP coefficients)."""
    coeffs = req.mlp_coefficients if req.mlp_coefficients is not None else builtin_coefficients(_energy(req))
    return MeasuredMLPEstimator(req.z_mm, coeffs, dtype=req.dtype)


def predict_measured(estimator: Any, block: Any, *, energy_in_MeV: float | None = None
                     ) -> tuple[np.ndarray, np.ndarray]:
    """(x_pred, y_pred), each (N, P) mm, of ``estimator`` on the measured inputs of ``block``.

    ``block`` is a field dict or a TrackSet (measured fields used when present, else
    the true surface values); energies go to estimators that take them
    (``accepts_energy``); ``energy_in_MeV`` is the estimated entry energy.
    """
    f = measured_inputs(block, energy_in_MeV=energy_in_MeV)
    kw: dict[str, Any] = {}
    if getattr(estimator, "accepts_energy", False):
        kw = {"energy_in_MeV": f["energy_in_MeV"], "energy_out_MeV": f["energy_out_MeV"]}
    px = estimator.predict(f["x_in_mm"], f["theta_in_rad"], f["x_out_mm"], f["theta_out_rad"], **kw)
    py = estimator.predict(f["y_in_mm"], f["phi_in_rad"], f["y_out_mm"], f["phi_out_rad"], **kw)
    return px, py
