"""Estimated proton paths for imaging: any registered estimator (``ppnn.reco.registry``) or the true path.

:func:`path_model` builds the estimator of a method on a plane grid that suits it
(SLP, CSP and MLP on the planes the image needs; the PPNN on its model's grid, the
shipped model for a 200 mm water-equivalent phantom chosen by
:func:`ppnn.nn.shipped.select_shipped_model`), and :meth:`PathModel.positions` returns
the lateral positions of a block of protons at those planes, from the entry and exit
measurements only.  Method ``"true"`` returns the Monte Carlo positions (the
transport's scoring planes must then be the model's planes).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import numpy as np

from ppnn.core.errors import PPNNError
from ppnn.nn.shipped import select_shipped_model
from ppnn.reco.registry import ESTIMATORS, make_estimator
from ppnn.sim.phantom import water_phantom
from ppnn.sim.transport import plane_depths_mm

__all__ = ["TRUE_PATH", "imaging_methods", "PathModel", "path_model"]

#: the Monte Carlo path itself (the resolution limit of any estimator)
TRUE_PATH = "true"


def imaging_methods() -> tuple[str, ...]:
    """Methods an image can be made with: ``"true"`` and the registry's estimators."""
    return (TRUE_PATH, *ESTIMATORS)


@dataclass(frozen=True)
class PathModel:
    """An estimator (or the true path) on plane depths ``z_mm`` (P,), mm."""

    method: str
    z_mm: np.ndarray
    estimator: Any = None

    def positions(self, rows: dict[str, np.ndarray], axis: str = "x") -> np.ndarray:
        """(N, P) positions (mm) along ``axis`` ("x" with theta, "y" with phi) at :attr:`z_mm`.

        ``rows`` holds ``x_mm``/``y_mm`` (N, P_mc) with the entrance first and the exit
        last, the angles and the energies (the transport's rows).  For ``"true"`` the
        Monte Carlo planes must be :attr:`z_mm`.
        """
        pos = rows[f"{axis}_mm"]
        if self.method == TRUE_PATH:
            if pos.shape[1] != self.z_mm.size:
                raise PPNNError(f"true path: the transport has {pos.shape[1]} planes, the image needs {self.z_mm.size}")
            return np.asarray(pos, dtype=np.float64)
        ang = "theta" if axis == "x" else "phi"
        kw = {}
        if ESTIMATORS[self.method].accepts_track_energies:
            kw = {"energy_in_MeV": rows["energy_in_MeV"], "energy_out_MeV": rows["energy_out_MeV"]}
        return np.asarray(self.estimator.predict(pos[:, 0], rows[f"{ang}_in_rad"], pos[:, -1],
                                                 rows[f"{ang}_out_rad"], **kw))

    def metadata(self) -> dict:
        """JSON-able description."""
        if self.estimator is None:
            return {"method": self.method}
        meta = getattr(self.estimator, "metadata", None)
        return meta() if callable(meta) else {"method": self.method}


def path_model(method: str, z_mm: np.ndarray, *, energy_MeV: float, thickness_mm: float, physics: str,
               model: str | os.PathLike | None = None) -> PathModel:
    """The :class:`PathModel` of ``method`` for images that need positions at ``z_mm`` (mm).

    ``ppnn*`` methods use the planes of their model (``model`` or the shipped one for
    ``energy_MeV``, 1 mm planes over ``thickness_mm`` of water and ``physics``); the
    returned :attr:`PathModel.z_mm` then differs from ``z_mm`` (pick the nearest plane).
    """
    if method == TRUE_PATH:
        return PathModel(method, np.asarray(z_mm, dtype=np.float64))
    info = ESTIMATORS.get(method)
    if info is None:
        raise PPNNError(f"method: expected one of {', '.join(imaging_methods())}, got {method!r}")
    if info.needs_model:
        z = plane_depths_mm(thickness_mm, 1.0)
        if model is None:
            model = select_shipped_model(energy_MeV=energy_MeV, z_mm=z, phantom=water_phantom(thickness_mm).to_json_dict(),
                                         physics=physics)
        est = make_estimator(method, z, energy_MeV=energy_MeV, model=model)
        return PathModel(method, np.asarray(est.z_mm, dtype=np.float64), est)
    z = np.asarray(z_mm, dtype=np.float64)
    return PathModel(method, z, make_estimator(method, z, energy_MeV=energy_MeV))
