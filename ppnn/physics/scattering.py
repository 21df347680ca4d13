"""Multiple Coulomb scattering: Gottschalk's differential Moliere scattering power and a single-scattering tail.

Core (Gaussian) part
    The scattering power ``T_dM = f_dM(pv, p1v1) (E_s/pv)^2 / X_S`` (rad^2/mm,
    projected angle) of Gottschalk 2010 (B. Gottschalk, "On the scattering
    power of radiotherapy protons", Med. Phys. 37 (2010) 352, arXiv:0908.1413),
    ``E_s = 15.0 MeV``, X_S the material's scattering length (46.88 g/cm2 for
    water) and ``p1v1`` the incident pv.  Integrated over any number of steps it
    reproduces the Moliere/Hanson characteristic width (``d theta0^2/dx = T``),
    unlike Highland's formula applied per step.

Single-scattering tail
    Rutherford scattering on nuclei (``d sigma/d Omega = (2 Z e^2/pv)^2 / theta^4``,
    small-angle form) above ``theta_c = K_TAIL E_s / pv`` (``K_TAIL = 2.5``,
    i.e. 2.5 times the Fermi-Rossi width of one radiation-length-like
    scattering length), sampled as discrete events.  Above theta_c the
    Gaussian core holds no probability, so the core width is unchanged; the
    tail rate ``sum_i n_i pi (2 Z_i e^2)^2 / (K_TAIL E_s)^2`` does not depend on
    energy.  The nuclear charge form factor ``F^2 = exp(-q^2 <r^2>/3)`` (Gaussian
    charge distribution, ``q = p theta``) is applied by rejection
    (``r_rms = 0.82 A^(1/3) + 0.58 fm``, a fit to electron-scattering radii).
    Atomic electrons cannot deflect a proton beyond ``m_e/m_p`` (0.5 mrad), so
    only nuclei (Z^2) enter the tail.
"""

from __future__ import annotations

import math

import numpy as np

from ppnn.core.constants import HBARC_MeV_mm, PROTON_MASS_MeV
from ppnn.physics.materials import ELEMENTS, Material

__all__ = [
    "ES_MeV",
    "K_TAIL",
    "E2_MeV_mm",
    "HBARC_MeV_mm",  # re-exported from ppnn.core.constants
    "pv_MeV",
    "momentum_MeV",
    "inv_beta2p2_MeV2",
    "f_dM",
    "scattering_power_rad2_per_mm",
    "tail_rate_per_mm",
    "tail_theta_c_rad",
    "tail_r2_over_hbarc2_per_MeV2",
]

#: Gottschalk's E_s for the differential Moliere scattering power, MeV (arXiv:0908.1413)
ES_MeV = 15.0
#: tail threshold in units of E_s/pv (choice of this simulator, documented above)
K_TAIL = 2.5
#: e^2 = alpha hbar c, MeV mm (CODATA 2018: 1.439964 MeV fm)
E2_MeV_mm = 1.439964e-12


def pv_MeV(T_MeV: np.ndarray | float) -> np.ndarray:
    """pv = T (T + 2m) / (T + m), MeV."""
    T = np.asarray(T_MeV, dtype=np.float64)
    return T * (T + 2 * PROTON_MASS_MeV) / (T + PROTON_MASS_MeV)


def momentum_MeV(T_MeV: np.ndarray | float) -> np.ndarray:
    """p = sqrt(T (T + 2m)), MeV/c."""
    T = np.asarray(T_MeV, dtype=np.float64)
    return np.sqrt(T * (T + 2 * PROTON_MASS_MeV))


def inv_beta2p2_MeV2(T_MeV: np.ndarray | float) -> np.ndarray:
    """1/(beta^2 p^2) = (T + m)^2 / [T (T + 2m)]^2, MeV^-2 (7.512e-6 at 200 MeV)."""
    T = np.asarray(T_MeV, dtype=np.float64)
    return (T + PROTON_MASS_MeV) ** 2 / (T * (T + 2 * PROTON_MASS_MeV)) ** 2


def f_dM(pv: np.ndarray | float, p1v1: float) -> np.ndarray:
    """Gottschalk's correction factor f_dM (dimensionless, clipped at >= 0).

    ``f_dM = 0.5244 + 0.1975 lg(1 - (pv/p1v1)^2) + 0.2320 lg(pv) - 0.0098 lg(pv) lg(1 - (pv/p1v1)^2)``,
    pv in MeV; ``1 - (pv/p1v1)^2`` is floored at 1e-12 (pv >= p1v1 at the entrance).
    """
    pv = np.asarray(pv, dtype=np.float64)
    a = np.log10(np.maximum(1.0 - (pv / p1v1) ** 2, 1e-12))
    b = np.log10(pv)
    return np.maximum(0.5244 + 0.1975 * a + 0.2320 * b - 0.0098 * b * a, 0.0)


def scattering_power_rad2_per_mm(T_MeV: np.ndarray | float, T1_MeV: float, material: Material) -> np.ndarray:
    """T_dM for projected angles, rad^2/mm, at kinetic energy T for a beam that entered with T1."""
    pv = pv_MeV(T_MeV)
    return f_dM(pv, float(pv_MeV(T1_MeV))) * (ES_MeV / pv) ** 2 / material.scattering_length_mm


def tail_theta_c_rad(T_MeV: np.ndarray | float) -> np.ndarray:
    """Tail threshold angle theta_c = K_TAIL E_s / pv, rad."""
    return K_TAIL * ES_MeV / pv_MeV(T_MeV)


def tail_rate_per_mm(material: Material) -> float:
    """Rate of single nuclear Coulomb scatters above theta_c before form-factor rejection, 1/mm (energy independent)."""
    n = material.atom_density_per_mm3()
    s = sum(n_i * ELEMENTS[sym].Z ** 2 for sym, n_i in n.items())
    return math.pi * 4.0 * E2_MeV_mm**2 * s / (K_TAIL * ES_MeV) ** 2


def tail_r2_over_hbarc2_per_MeV2(material: Material) -> float:
    """Z^2-weighted mean nuclear <r^2> / (hbar c)^2, MeV^-2 (form factor of the tail)."""
    n = material.atom_density_per_mm3()
    num = den = 0.0
    for sym, n_i in n.items():
        el = ELEMENTS[sym]
        r_fm = 0.82 * el.A_g_mol ** (1 / 3) + 0.58 if el.Z > 1 else 0.84  # proton charge radius 0.84 fm (PDG)
        w = n_i * el.Z**2
        num += w * (r_fm * 1e-12) ** 2
        den += w
    return num / den / HBARC_MeV_mm**2
