"""Electronic stopping power (Bethe), energy straggling (Bohr) and CSDA ranges.

Above :data:`E_LOW_MeV` the stopping power is the Bethe formula (PDG 2022,
"Passage of particles through matter", eq. 34.5) with the material's I-value,
the exact maximum energy transfer and no shell, Barkas, Bloch or density
corrections (each below 0.2 % for water at 20-300 MeV: this reproduces the
NIST PSTAR CSDA ranges within 0.15 % at 100-250 MeV with I = 75 eV; see
``tests/test_physics_stopping.py``).  Compounds use the material's mean Z/A and I
(Bragg additivity).  Below ``E_LOW_MeV`` (where Bethe fails) the PSTAR water
curve is used, scaled to the material by the Bethe ratio at ``E_LOW_MeV``;
this only matters for protons that stop (they are not kept).

Straggling: Bohr's variance per unit length
``kappa = K m_e c^2 (Z/A) rho (1 - beta^2/2)/(1 - beta^2)`` (MeV^2/mm;
0.0871 MeV^2 per g/cm2 for water in the non-relativistic limit).

The PSTAR table (``ppnn/data/pstar_water.csv``) is NIST PSTAR, liquid water,
public domain: M.J. Berger et al., NIST Standard Reference Database 124.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from importlib import resources

import numpy as np

from ppnn.core.constants import BETHE_K_MeV_cm2_mol, ELECTRON_MASS_MeV, PROTON_MASS_MeV
from ppnn.physics.materials import Material

__all__ = [
    "PROTON_MASS_MeV",  # re-exported from ppnn.core.constants
    "ELECTRON_MASS_MeV",  # re-exported from ppnn.core.constants
    "E_LOW_MeV",
    "bethe_mass_stopping_MeV_cm2_g",
    "stopping_power_MeV_per_mm",
    "bohr_kappa_MeV2_per_mm",
    "RangeTable",
    "range_table",
    "csda_range_mm",
    "csda_energy_after_MeV",
    "load_pstar_water",
]

#: below this kinetic energy the PSTAR water shape replaces Bethe, MeV
E_LOW_MeV = 2.0


def load_pstar_water() -> np.ndarray:
    """NIST PSTAR liquid water (I = 75 eV): (111, 3) array of E (MeV), S (MeV cm2/g), CSDA range (g/cm2)."""
    with resources.files("ppnn.physics.data").joinpath("pstar_water.csv").open("r") as fh:
        return np.loadtxt(fh, delimiter=",", comments="#", skiprows=3)


@lru_cache(maxsize=1)
def _pstar() -> tuple[np.ndarray, np.ndarray]:
    d = load_pstar_water()
    return np.log(d[:, 0]), np.log(d[:, 1])


def _beta2_gamma(T_MeV: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    gamma = 1.0 + T_MeV / PROTON_MASS_MeV
    return 1.0 - 1.0 / gamma**2, gamma


def _bethe(T_MeV: np.ndarray, Z_over_A: float, I_eV: float) -> np.ndarray:
    b2, g = _beta2_gamma(T_MeV)
    bg2 = b2 * g * g
    r = ELECTRON_MASS_MeV / PROTON_MASS_MeV
    tmax = 2 * ELECTRON_MASS_MeV * bg2 / (1 + 2 * g * r + r * r)  # PDG eq. 34.4
    arg = 2 * ELECTRON_MASS_MeV * bg2 * tmax / (I_eV * 1e-6) ** 2
    return BETHE_K_MeV_cm2_mol * Z_over_A / b2 * (0.5 * np.log(arg) - b2)


def bethe_mass_stopping_MeV_cm2_g(T_MeV: np.ndarray | float, material: Material) -> np.ndarray:
    """Mass electronic stopping power, MeV cm2/g, for kinetic energies ``T_MeV`` (any shape, > 0).

    Bethe above :data:`E_LOW_MeV`; PSTAR-water shape scaled to the material below.
    """
    T = np.asarray(T_MeV, dtype=np.float64)
    za, I = material.Z_over_A, material.I_eV
    s = _bethe(np.maximum(T, E_LOW_MeV), za, I)
    low = T < E_LOW_MeV
    if np.any(low):
        lnE, lnS = _pstar()
        shape = np.exp(np.interp(np.log(np.maximum(T[low], 1e-3)), lnE, lnS))
        ref = np.exp(np.interp(np.log(E_LOW_MeV), lnE, lnS))
        s = np.array(s, copy=True)
        s[low] = shape / ref * _bethe(np.array(E_LOW_MeV), za, I)
    return s


def stopping_power_MeV_per_mm(T_MeV: np.ndarray | float, material: Material) -> np.ndarray:
    """Linear stopping power, MeV/mm."""
    return bethe_mass_stopping_MeV_cm2_g(T_MeV, material) * material.density_g_cm3 * 0.1


def bohr_kappa_MeV2_per_mm(T_MeV: np.ndarray | float, material: Material) -> np.ndarray:
    """Bohr energy-straggling variance per unit path, MeV^2/mm (relativistic factor included)."""
    b2, _ = _beta2_gamma(np.asarray(T_MeV, dtype=np.float64))
    per_g_cm2 = BETHE_K_MeV_cm2_mol * ELECTRON_MASS_MeV * material.Z_over_A * (1 - 0.5 * b2) / (1 - b2)
    return per_g_cm2 * material.density_g_cm3 * 0.1


@dataclass(frozen=True)
class RangeTable:
    """CSDA range table on a log-spaced energy grid.

    Attributes
    ----------
    energy_MeV : (K,) float64
        Kinetic energies, from 1 keV.
    range_mm : (K,) float64
        CSDA range at each energy, mm (range at 1 keV from PSTAR's shape).
    """

    energy_MeV: np.ndarray
    range_mm: np.ndarray

    def range_at(self, T_MeV: np.ndarray | float) -> np.ndarray:
        """CSDA range, mm (log-log interpolation)."""
        return np.exp(np.interp(np.log(T_MeV), np.log(self.energy_MeV), np.log(self.range_mm)))

    def energy_at(self, range_mm: np.ndarray | float) -> np.ndarray:
        """Inverse: kinetic energy whose CSDA range is ``range_mm``, MeV (0 for range <= 0)."""
        r = np.asarray(range_mm, dtype=np.float64)
        e = np.exp(np.interp(np.log(np.maximum(r, 1e-300)), np.log(self.range_mm), np.log(self.energy_MeV)))
        return np.where(r > 0, e, 0.0)


@lru_cache(maxsize=32)
def _range_table(material: Material, e_max_MeV: float, n: int) -> RangeTable:
    e = np.geomspace(1e-3, e_max_MeV, n)
    inv_s = 1.0 / stopping_power_MeV_per_mm(e, material)
    # range at 1 keV: PSTAR's R(1 keV) scaled by the stopping-power ratio to water
    d = load_pstar_water()
    r0 = d[0, 2] * 10.0 / material.density_g_cm3 * (d[0, 1] / bethe_mass_stopping_MeV_cm2_g(e[0], material))
    # trapezoid in ln E: dR = E / S d(ln E) (second-order accurate on the log grid)
    f = e * inv_s
    dl = np.diff(np.log(e))
    r = r0 + np.concatenate([[0.0], np.cumsum(0.5 * (f[1:] + f[:-1]) * dl)])
    return RangeTable(e, r)


def range_table(material: Material, *, e_max_MeV: float = 1000.0, n: int = 20001) -> RangeTable:
    """Cached :class:`RangeTable` of ``material`` up to ``e_max_MeV``."""
    return _range_table(material, float(e_max_MeV), int(n))


def csda_range_mm(T_MeV: np.ndarray | float, material: Material) -> np.ndarray:
    """CSDA range of protons of kinetic energy ``T_MeV`` in ``material``, mm."""
    return range_table(material).range_at(T_MeV)


def csda_energy_after_MeV(T_MeV: np.ndarray | float, path_mm: np.ndarray | float, material: Material) -> np.ndarray:
    """Kinetic energy left after ``path_mm`` of CSDA slowing down (0 if the proton stops), MeV."""
    tab = range_table(material)
    return tab.energy_at(tab.range_at(T_MeV) - np.asarray(path_mm, dtype=np.float64))
