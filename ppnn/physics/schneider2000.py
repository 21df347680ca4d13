"""CT number (HU) -> mass density and elemental composition: Schneider, Bortfeld and Schlegel (2000).

Source: W. Schneider, T. Bortfeld and W. Schlegel, "Correlation between CT numbers and
tissue parameters needed for Monte Carlo simulations of clinical dose distributions",
Phys. Med. Biol. 45 (2000) 459-478: the HU scale from air to bone split into intervals
(air, lung, five adipose/soft-tissue mixtures, soft tissue, connective tissue and
fifteen bone-marrow mixtures), each with one elemental composition (mass %, their table
of the 24 HU intervals), and a piecewise-linear HU -> density relation through the
nodes of :data:`DENSITY_NODES` (linear in between: air to adipose, adipose to soft
tissue, soft tissue, bone).  The numbers below are written out from the paper; this
module holds data only (no project imports), :mod:`ppnn.physics.materials` builds one
:class:`~ppnn.physics.materials.Material` per interval (``SCHNEIDER2000_<NAME>``, I by
Bragg additivity as Geant4 does for these mixtures) and :mod:`ppnn.sim.ct_phantom`
uses both on CT images.

Below the first interval the air composition applies, above the last the last bone
mixture (the paper's bone intervals end at 1600 HU); densities are extrapolated
linearly beyond the last node and clipped at 0.001 g/cm3 below.
"""

from __future__ import annotations

import numpy as np

__all__ = ["ELEMENT_ORDER", "HU_INTERVALS", "DENSITY_NODES", "hu_to_density_g_cm3", "hu_to_interval",
           "interval_material_name"]

#: element order of the composition rows
ELEMENT_ORDER = ("H", "C", "N", "O", "Na", "Mg", "P", "S", "Cl", "Ar", "K", "Ca")

#: (lowest HU of the interval, name, mass % in ELEMENT_ORDER); an interval ends where the next begins
HU_INTERVALS: tuple[tuple[int, str, tuple[float, ...]], ...] = (
    (-1050, "AIR",      (0.0, 0.0, 75.5, 23.2, 0.0, 0.0, 0.0, 0.0, 0.0, 1.3, 0.0, 0.0)),
    (-950, "LUNG",      (10.3, 10.5, 3.1, 74.9, 0.2, 0.0, 0.2, 0.3, 0.3, 0.0, 0.2, 0.0)),
    (-120, "AT_AG_SI1", (11.6, 68.1, 0.2, 19.8, 0.1, 0.0, 0.0, 0.1, 0.1, 0.0, 0.0, 0.0)),
    (-82, "AT_AG_SI2",  (11.3, 56.7, 0.9, 30.8, 0.1, 0.0, 0.0, 0.1, 0.1, 0.0, 0.0, 0.0)),
    (-52, "AT_AG_SI3",  (11.0, 45.8, 1.5, 41.1, 0.1, 0.0, 0.1, 0.2, 0.2, 0.0, 0.0, 0.0)),
    (-22, "AT_AG_SI4",  (10.8, 35.6, 2.2, 50.9, 0.0, 0.0, 0.1, 0.2, 0.2, 0.0, 0.0, 0.0)),
    (8, "AT_AG_SI5",    (10.6, 28.4, 2.6, 57.8, 0.0, 0.0, 0.1, 0.2, 0.2, 0.0, 0.1, 0.0)),
    (19, "SOFT_TISSUE", (10.3, 13.4, 3.0, 72.3, 0.2, 0.0, 0.2, 0.2, 0.2, 0.0, 0.2, 0.0)),
    (80, "CONNECTIVE_TISSUE", (9.4, 20.7, 6.2, 62.2, 0.6, 0.0, 0.0, 0.6, 0.3, 0.0, 0.0, 0.0)),
    (120, "MARROW_BONE01", (9.5, 45.5, 2.5, 35.5, 0.1, 0.0, 2.1, 0.1, 0.1, 0.0, 0.1, 4.5)),
    (200, "MARROW_BONE02", (8.9, 42.3, 2.7, 36.3, 0.1, 0.0, 3.0, 0.1, 0.1, 0.0, 0.1, 6.4)),
    (300, "MARROW_BONE03", (8.2, 39.1, 2.9, 37.2, 0.1, 0.0, 3.9, 0.1, 0.1, 0.0, 0.1, 8.3)),
    (400, "MARROW_BONE04", (7.6, 36.1, 3.0, 38.0, 0.1, 0.1, 4.7, 0.2, 0.1, 0.0, 0.0, 10.1)),
    (500, "MARROW_BONE05", (7.1, 33.5, 3.2, 38.7, 0.1, 0.1, 5.4, 0.2, 0.0, 0.0, 0.0, 11.7)),
    (600, "MARROW_BONE06", (6.6, 31.0, 3.3, 39.4, 0.1, 0.1, 6.1, 0.2, 0.0, 0.0, 0.0, 13.2)),
    (700, "MARROW_BONE07", (6.1, 28.7, 3.5, 40.0, 0.1, 0.1, 6.7, 0.2, 0.0, 0.0, 0.0, 14.6)),
    (800, "MARROW_BONE08", (5.6, 26.5, 3.6, 40.5, 0.1, 0.2, 7.3, 0.3, 0.0, 0.0, 0.0, 15.9)),
    (900, "MARROW_BONE09", (5.2, 24.6, 3.7, 41.1, 0.1, 0.2, 7.8, 0.3, 0.0, 0.0, 0.0, 17.0)),
    (1000, "MARROW_BONE10", (4.9, 22.7, 3.8, 41.6, 0.1, 0.2, 8.3, 0.3, 0.0, 0.0, 0.0, 18.1)),
    (1100, "MARROW_BONE11", (4.5, 21.0, 3.9, 42.0, 0.1, 0.2, 8.8, 0.3, 0.0, 0.0, 0.0, 19.2)),
    (1200, "MARROW_BONE12", (4.2, 19.4, 4.0, 42.5, 0.1, 0.2, 9.2, 0.3, 0.0, 0.0, 0.0, 20.1)),
    (1300, "MARROW_BONE13", (3.9, 17.9, 4.1, 42.9, 0.1, 0.2, 9.6, 0.3, 0.0, 0.0, 0.0, 21.0)),
    (1400, "MARROW_BONE14", (3.6, 16.5, 4.2, 43.2, 0.1, 0.2, 10.0, 0.3, 0.0, 0.0, 0.0, 21.9)),
    (1500, "MARROW_BONE15", (3.4, 15.5, 4.2, 43.5, 0.1, 0.2, 10.3, 0.3, 0.0, 0.0, 0.0, 22.5)),
)  # fmt: skip

#: (HU, density g/cm3) nodes of the piecewise-linear HU -> density relation
DENSITY_NODES: tuple[tuple[float, float], ...] = (
    (-1000.0, 0.00121), (-98.0, 0.93), (-97.0, 0.930486), (14.0, 1.03), (23.0, 1.031), (100.0, 1.1199),
    (101.0, 1.0762), (1600.0, 1.9642), (3000.0, 2.8),
)  # fmt: skip

_HU_NODES = np.array([h for h, _ in DENSITY_NODES])
_RHO_NODES = np.array([r for _, r in DENSITY_NODES])
_LOWS = np.array([lo for lo, _, _ in HU_INTERVALS], dtype=np.float64)


def hu_to_density_g_cm3(hu: np.ndarray) -> np.ndarray:
    """Mass density, g/cm3, of CT numbers ``hu`` (any shape): linear between the nodes, linear
    extrapolation above the last node, at least 0.001 g/cm3."""
    h = np.asarray(hu, dtype=np.float64)
    rho = np.interp(h, _HU_NODES, _RHO_NODES)
    slope = (_RHO_NODES[-1] - _RHO_NODES[-2]) / (_HU_NODES[-1] - _HU_NODES[-2])
    rho = np.where(h > _HU_NODES[-1], _RHO_NODES[-1] + slope * (h - _HU_NODES[-1]), rho)
    return np.maximum(rho, 0.001)


def hu_to_interval(hu: np.ndarray) -> np.ndarray:
    """Index into :data:`HU_INTERVALS` of CT numbers ``hu`` (int64, same shape; clipped at both ends)."""
    i = np.searchsorted(_LOWS, np.asarray(hu, dtype=np.float64), side="right") - 1
    return np.clip(i, 0, len(HU_INTERVALS) - 1)


def interval_material_name(index: int) -> str:
    """Material name of interval ``index`` (``SCHNEIDER2000_<NAME>``)."""
    return f"SCHNEIDER2000_{HU_INTERVALS[index][1]}"
