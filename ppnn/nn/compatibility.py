"""Whether a PPNN model fits a data set: THE compatibility rule and its tolerances.

A model predicts at the plane depths it was trained on, for protons of the energy it
was trained on.  :func:`model_mismatches` compares a model's energy (MeV) and plane
depths (mm) with a data set's and lists what differs, in a fixed order (energy,
thickness, plane count, plane depths).  Its callers act on the list:
:func:`ppnn.nn.modelio.load_model` refuses the first mismatch,
:func:`ppnn.nn.shipped.select_shipped_model` drops the models that have one, and
the app (:func:`ppnn.app.discovery.model_compatibility`) shows them all.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "ENERGY_RTOL",
    "Z_ATOL_MM",
    "THICKNESS_ATOL_MM",
    "Mismatch",
    "energy_matches",
    "model_mismatches",
]

#: beam energies agree when within this relative tolerance (0.1 %)
ENERGY_RTOL: float = 1e-3
#: plane depths (and the span between the first and last plane) agree within this, mm (1 um)
Z_ATOL_MM: float = 1e-3
#: slab thicknesses of a phantom description are compared on this grid, mm (1 um)
THICKNESS_ATOL_MM: float = 1e-3


@dataclass(frozen=True)
class Mismatch:
    """One way in which a model does not fit a data set.

    Attributes
    ----------
    kind : ``"energy"`` (MeV), ``"thickness"`` (z[-1] - z[0], mm), ``"plane_count"``
        (planes) or ``"plane_depths"`` (same count, depths differ)
    model, data : the model's and the data set's value (MeV, mm or a count); for
        ``"plane_depths"`` the last plane depth of each, mm
    max_dz_mm : for ``"plane_depths"``, the largest depth difference, mm; else None
    """

    kind: str
    model: float
    data: float
    max_dz_mm: float | None = None


def energy_matches(model_MeV: float, data_MeV: float) -> bool:
    """Whether two beam energies (MeV) agree within :data:`ENERGY_RTOL`."""
    return math.isclose(float(model_MeV), float(data_MeV), rel_tol=ENERGY_RTOL)


def model_mismatches(
    *,
    model_energy_MeV: float | None,
    model_z_mm: Sequence[float] | np.ndarray | None,
    energy_MeV: float | None = None,
    z_mm: Sequence[float] | np.ndarray | None = None,
    thickness_mm: float | None = None,
) -> list[Mismatch]:
    """What keeps a model from a data set: an empty list when it fits.

    Parameters
    ----------
    model_energy_MeV, model_z_mm : the model's beam energy (MeV) and (P,) plane depths (mm);
        None skips the checks that need them
    energy_MeV : the data set's beam energy, MeV (None: not checked)
    z_mm : the data set's (P,) plane depths, mm (None: not checked); the depths are
        compared only when the plane counts agree
    thickness_mm : the data set's phantom thickness, mm, compared with
        ``model_z_mm[-1] - model_z_mm[0]`` (None: not checked)

    Returns
    -------
    list of :class:`Mismatch`, in the order energy, thickness, plane count, plane depths.
    """
    out: list[Mismatch] = []
    if energy_MeV is not None and model_energy_MeV is not None and not energy_matches(model_energy_MeV, energy_MeV):
        out.append(Mismatch("energy", float(model_energy_MeV), float(energy_MeV)))
    zm = None if model_z_mm is None else np.asarray(model_z_mm, dtype=np.float64).ravel()
    if thickness_mm is not None and zm is not None and zm.size:
        thickness = float(zm[-1] - zm[0])
        if abs(thickness - float(thickness_mm)) > Z_ATOL_MM:
            out.append(Mismatch("thickness", thickness, float(thickness_mm)))
    if z_mm is not None and zm is not None:
        zd = np.asarray(z_mm, dtype=np.float64).ravel()
        if zd.size != zm.size:
            out.append(Mismatch("plane_count", zm.size, zd.size))
        elif zd.size:
            dz = float(np.max(np.abs(zd - zm)))
            if not dz <= Z_ATOL_MM:
                out.append(Mismatch("plane_depths", float(zm[-1]), float(zd[-1]), dz))
    return out
