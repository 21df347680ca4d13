"""Estimated proton paths for imaging: any registered estimator (``ppnn.reco.registry``) or the true path.

:func:`path_model` builds the estimator of a method on a plane grid that suits it
(SLP, CSP and MLP on the planes the image needs; the PPNN on its model's grid, the
shipped model for a 200 mm water-equivalent phantom chosen by
:func:`ppnn.nn.shipped.select_shipped_model`), and :meth:`PathModel.positions` returns
the lateral positions of a block of protons at those planes, from the entry and exit
measurements only.  Method ``"true"`` returns the Monte Carlo positions (the
transport's scoring planes must then be the model's planes).

With a non-ideal scanner (``PathModel.scanner``) the estimators take what the
scanner measured (:func:`ppnn.reco.measured.measured_inputs`: the tracker lines
extrapolated to the phantom faces, the exit energy from the energy detector and the
entry energy estimated as the beam energy less the mean upstream loss); the methods
built for a scanner (``mlp-tracker``, ``mlp-energy``) get that scanner.  ``ppnn-plus``
uses the shipped PPNN+ model and reads the other projection and the exit energy.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import numpy as np

from ppnn.core.errors import PPNNError
from ppnn.nn.shipped import select_shipped_model
from ppnn.reco.measured import has_measurement, measured_inputs
from ppnn.reco.mlp_coefficients import box_coefficients
from ppnn.reco.registry import ESTIMATORS, make_estimator
from ppnn.sim.phantom import water_phantom
from ppnn.sim.scanner import Scanner, entry_energy_MeV
from ppnn.sim.transport import plane_depths_mm

__all__ = ["TRUE_PATH", "imaging_methods", "PathModel", "path_model", "block_inputs"]

#: the Monte Carlo path itself (the resolution limit of any estimator)
TRUE_PATH = "true"


def imaging_methods() -> tuple[str, ...]:
    """Methods an image can be made with: ``"true"`` and the registry's estimators."""
    return (TRUE_PATH, *ESTIMATORS)


@dataclass(frozen=True)
class PathModel:
    """An estimator (or the true path) on plane depths ``z_mm`` (P,), mm.

    ``scanner``: a non-ideal scanner whose measurement the estimator is fed (None: the
    true entry and exit, the ideal scanner); ``energy_in_MeV``: the entry energy then
    assumed for every proton, MeV.
    """

    method: str
    z_mm: np.ndarray
    estimator: Any = None
    scanner: Scanner | None = None
    energy_in_MeV: float | None = None

    def positions(self, rows: dict[str, np.ndarray], axis: str = "x") -> np.ndarray:
        """(N, P) positions (mm) along ``axis`` ("x" with theta, "y" with phi) at :attr:`z_mm`.

        ``rows`` holds ``x_mm``/``y_mm`` (N, P_mc) with the entrance first and the exit
        last, the angles and the energies (the transport's rows; with :attr:`scanner` also
        the measured fields, which the estimator then reads).  For ``"true"`` the Monte
        Carlo planes must be :attr:`z_mm`.
        """
        if self.method == TRUE_PATH:
            pos = rows[f"{axis}_mm"]
            if pos.shape[1] != self.z_mm.size:
                raise PPNNError(f"true path: the transport has {pos.shape[1]} planes, the image needs {self.z_mm.size}")
            return np.asarray(pos, dtype=np.float64)
        f = self.inputs(rows)
        a, o = ("x", "theta"), ("y", "phi")
        (p, ang), (p2, ang2) = (a, o) if axis == "x" else (o, a)
        info = ESTIMATORS[self.method]
        kw: dict[str, np.ndarray] = {}
        if info.both_projections:  # PPNN+: the other projection and the exit energy
            kw = {"other_in_mm": f[f"{p2}_in_mm"], "other_ang_in_rad": f[f"{ang2}_in_rad"],
                  "other_out_mm": f[f"{p2}_out_mm"], "other_ang_out_rad": f[f"{ang2}_out_rad"],
                  "energy_out_MeV": f["energy_out_MeV"]}
        elif info.accepts_track_energies:
            kw = {"energy_in_MeV": f["energy_in_MeV"], "energy_out_MeV": f["energy_out_MeV"]}
        return np.asarray(self.estimator.predict(f[f"{p}_in_mm"], f[f"{ang}_in_rad"], f[f"{p}_out_mm"],
                                                 f[f"{ang}_out_rad"], **kw))

    @property
    def predicts_sigma(self) -> bool:
        """The estimator predicts its own per-depth uncertainty (PPNN+)."""
        return bool(getattr(self.estimator, "predicts_sigma", False))

    def positions_and_variance(self, rows: dict[str, np.ndarray], axis: str = "x") -> tuple[np.ndarray, np.ndarray]:
        """(N, P) positions (mm) as :meth:`positions` and (N,) the path's predicted lateral variance along
        ``axis``, mm^2: the mean over the interior planes of the predicted sigma squared.

        Raises :class:`PPNNError` when the estimator predicts no uncertainty (:attr:`predicts_sigma`).
        """
        if not self.predicts_sigma:
            raise PPNNError(f"method {self.method}: predicts no path uncertainty (ppnn-plus does)")
        f = self.inputs(rows)
        a, o = ("x", "theta"), ("y", "phi")
        (p, ang), (p2, ang2) = (a, o) if axis == "x" else (o, a)
        sig = np.empty((f[f"{p}_in_mm"].shape[0], self.z_mm.size - 2), dtype=np.float32)
        pos = self.estimator.predict(f[f"{p}_in_mm"], f[f"{ang}_in_rad"], f[f"{p}_out_mm"], f[f"{ang}_out_rad"],
                                     other_in_mm=f[f"{p2}_in_mm"], other_ang_in_rad=f[f"{ang2}_in_rad"],
                                     other_out_mm=f[f"{p2}_out_mm"], other_ang_out_rad=f[f"{ang2}_out_rad"],
                                     energy_out_MeV=f["energy_out_MeV"], sigma_out=sig)
        return np.asarray(pos), np.mean(np.square(sig, dtype=np.float64), axis=1)

    def inputs(self, rows: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The estimator inputs of a block: :func:`block_inputs` with :attr:`scanner`."""
        return block_inputs(rows, self.scanner, self.energy_in_MeV)

    def metadata(self) -> dict:
        """JSON-able description."""
        if self.estimator is None:
            return {"method": self.method}
        meta = getattr(self.estimator, "metadata", None)
        return meta() if callable(meta) else {"method": self.method}


def block_inputs(rows: dict[str, np.ndarray], scanner: Scanner | None = None,
                 energy_in_MeV: float | None = None) -> dict[str, np.ndarray]:
    """What the images use of a block of the transport's rows (:func:`ppnn.reco.measured.measured_inputs`).

    With a non-ideal ``scanner``: the measured entry/exit positions and angles, the exit
    energy from the energy detector and ``energy_in_MeV`` (the estimated entry energy,
    MeV) for every proton; else (None or ideal) the true surface values.  (N,) arrays:
    ``x_in_mm`` ... ``phi_out_rad``, ``energy_in_MeV``, ``energy_out_MeV``.
    """
    if scanner is None or scanner.is_ideal:
        return measured_inputs({k: rows[k] for k in ("x_mm", "y_mm", "theta_in_rad", "theta_out_rad", "phi_in_rad",
                                                     "phi_out_rad", "energy_in_MeV", "energy_out_MeV")})
    if not has_measurement(rows):
        raise PPNNError(f"scanner {scanner.name}: the transport's rows hold no measured fields")
    if energy_in_MeV is None:
        raise PPNNError(f"scanner {scanner.name}: the estimated entry energy (energy_in_MeV) is required")
    return measured_inputs(rows, energy_in_MeV=energy_in_MeV)


def path_model(method: str, z_mm: np.ndarray, *, energy_MeV: float, thickness_mm: float, physics: str,
               model: str | os.PathLike | None = None, scanner: Scanner | None = None,
               in_air: bool = False) -> PathModel:
    """The :class:`PathModel` of ``method`` for images that need positions at ``z_mm`` (mm).

    ``ppnn*`` methods use the planes of their model (``model`` or the shipped one for
    ``energy_MeV``, 1 mm planes over ``thickness_mm`` of water and ``physics``; ``ppnn-plus``
    a shipped PPNN+); the returned :attr:`PathModel.z_mm` then differs from ``z_mm`` (pick
    the nearest plane).  ``scanner``: a non-ideal scanner whose measurement the paths use
    (None or an ideal scanner: the true entry and exit).  ``in_air``: the paths run on hull segments
    of an object in air, so ``ppnn-plus`` is the shipped segment model (a learned path for any object) and
    the MLP family takes coefficients that cover the whole box
    (:func:`ppnn.reco.mlp_coefficients.box_coefficients`: a segment may span it).
    """
    sc = None if scanner is None or scanner.is_ideal else scanner
    e_in = None if sc is None else entry_energy_MeV(sc, energy_MeV)
    if method == TRUE_PATH:
        return PathModel(method, np.asarray(z_mm, dtype=np.float64), None, sc, e_in)
    info = ESTIMATORS.get(method)
    if info is None:
        raise PPNNError(f"method: expected one of {', '.join(imaging_methods())}, got {method!r}")
    # the methods built for a scanner model its trackers (default: the shipped silicon-strip one)
    opts: dict = {"scanner": sc} if sc is not None and method in ("mlp-tracker", "mlp-energy") else {}
    if in_air and info.uses_mlp_coefficients and not info.needs_model:
        opts["mlp_coefficients"] = box_coefficients(energy_MeV, np.asarray(z_mm, dtype=np.float64))
    if info.needs_model:
        z = plane_depths_mm(thickness_mm, 1.0)
        if model is None:
            model = select_shipped_model(energy_MeV=energy_MeV, z_mm=z, phantom=water_phantom(thickness_mm).to_json_dict(),
                                         physics=physics, arch="ppnn-plus" if info.both_projections else "ppnn",
                                         in_air=in_air and info.both_projections)
        est = make_estimator(method, z, energy_MeV=energy_MeV, model=model)
        return PathModel(method, np.asarray(est.z_mm, dtype=np.float64), est, sc, e_in)
    z = np.asarray(z_mm, dtype=np.float64)
    return PathModel(method, z, make_estimator(method, z, energy_MeV=energy_MeV, **opts), sc, e_in)
