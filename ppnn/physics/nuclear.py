"""Nuclear interactions of protons: cross-section tables and numba samplers.

The model (docs/nuclear.md) is fitted to the ICRU Report 63 evaluated data for p + 16O
(parameters in :mod:`ppnn.physics.nuclear_params`, written by ``scripts/fit_nuclear.py``):

* **non-elastic** p + nucleus (A > 1): ICRU 63 p + 16O cross section, scaled to other
  nuclei by (A/16)^(2/3) (geometric scaling, cf. Letaw et al. 1983, Sihver et al. 1993).
  The exiting proton is the *leading* (most energetic) secondary proton, whose energy
  and lab angle follow a model built from the ICRU 63 double-differential proton
  spectra; other secondaries are not followed.
* **nuclear elastic** on nuclei with A > 1 above 5 degrees (CM): ICRU 63 p + 16O
  elastic, scaled by (A/16)^(2/3), with the point-charge Rutherford part subtracted by
  default (multiple Coulomb scattering already contains it); angular distribution of
  16O for all nuclei, recoil energy from two-body kinematics with the material's
  effective target mass.
* **p-p elastic** on hydrogen: sigma from the fit of Fippel & Soukup (2004, Med. Phys.
  31, 2263; used by MCsquare), isotropic in the CM frame, exact relativistic two-body
  kinematics; the faster of the two outgoing protons is followed.
* No nuclear interaction below 7 MeV (the lowest ICRU 63 energy; a 7 MeV proton has a
  0.6 mm residual range in water). Above 250 MeV the 250 MeV data are used.

Tables (contract "Nuclear tables" in docs/CONTRACTS.md)
------------------------------------------------------
``build_nuclear_tables(materials) -> NuclearTables``; energies on a log-spaced grid
``energy_grid_MeV`` (K,). ICDF rows are sampled at u = linspace(0, 1, M) by linear
interpolation; the energy index is log-linear (``grid_position``) and the sample is
interpolated between the two neighbouring grid energies (quantile interpolation).

Samplers (``@njit(cache=True)``, callable from numba kernels and from Python)
-----------------------------------------------------------------------------
All angles are polar angles relative to the incident direction; the azimuth is uniform
in [0, 2 pi) and is drawn by the caller. ``u*`` are independent uniforms in [0, 1).
Table arguments are the arrays of :class:`NuclearTables` of the same name.

``grid_position(T_MeV, energy_grid_MeV) -> (k: int, f: float)``
    Log-linear position: T lies between grid[k] and grid[k+1] with weight f (clamped).
``macro_per_mm(T_MeV, imat, energy_grid_MeV, macro_table) -> float``
    Macroscopic cross section (1/mm) of material ``imat`` from any (n_mat, K) table.
``sample_nonelastic(T_MeV, u1, u2, u3, energy_grid_MeV, nonel_p_prob, nonel_eps_icdf,
nonel_eps_edges, nonel_theta_icdf_rad) -> (alive: bool, T_new_MeV: float,
theta_rad: float)``
    Leading secondary proton of a non-elastic event. ``alive`` is False when the event
    has no secondary proton (u1 >= nonel_p_prob) or when the leading proton goes
    backwards (theta >= pi/2, not transportable in a forward slab kernel). Energy cut-offs
    (protons of a few MeV cannot exit) are the transport's business.
``sample_o_elastic(T_MeV, u, energy_grid_MeV, el_theta_icdf_rad, target_mass_MeV)
-> (T_new_MeV, theta_rad)``
    Nuclear elastic scattering: lab angle from the 16O distribution, energy after the
    recoil of a target of mass ``target_mass_MeV`` (use ``el_target_mass_MeV[imat]``).
``sample_pp_elastic(T_MeV, u) -> (T_new_MeV, theta_rad)``
    p-p elastic, isotropic in CM; returns the faster proton (cos theta_CM = u in [0, 1)):
    T_new = T (1 + u) / 2 and cos(theta_lab) = sqrt(T_new (T + 2m) / (T (T_new + 2m))),
    so theta_lab <= atan(sqrt(2m / (T + 2m))) (43.6 deg at 200 MeV).
``pp_elastic_kinematics(T_MeV, cos_theta_cm) -> (T1, theta1, T2, theta2)``
    Both outgoing protons (for tests and diagnostics).
``two_body_elastic_energy(T_MeV, theta_lab_rad, m_MeV, M_MeV) -> T_new_MeV``
    Relativistic kinetic energy of a projectile (mass m) scattered elastically at lab
    angle theta on a target at rest (mass M >= m).

Pure-numpy reference functions: :func:`nonelastic_cross_section_mb`,
:func:`o_elastic_cross_section_mb`, :func:`o_elastic_dsigma_domega_b_sr`,
:func:`pp_elastic_cross_section_cm2_per_g`, :func:`pp_elastic_cross_section_mb`,
:func:`removal_fraction_water`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import NamedTuple, Protocol

import numpy as np
from numba import njit

from ppnn.physics import nuclear_params as P
from ppnn.core.constants import (
    ATOMIC_MASS_UNIT_MeV,
    AVOGADRO_PER_MOL,
    ELECTRON_MASS_MeV,
    MB_TO_CM2,
    OXYGEN16_NUCLEUS_MASS_MeV,
    PROTON_MASS_MeV,
)
from ppnn.core.errors import PhysicsConfigError

__all__ = [
    "ATOMIC_WEIGHT",
    "EL_THETA_MIN_RAD",
    "NONEL_MIN_ENERGY_MEV",
    "NuclearTables",
    "build_nuclear_tables",
    "grid_position",
    "macro_per_mm",
    "sample_nonelastic",
    "sample_o_elastic",
    "sample_pp_elastic",
    "pp_elastic_kinematics",
    "two_body_elastic_energy",
    "nonelastic_cross_section_mb",
    "o_elastic_cross_section_mb",
    "o_elastic_dsigma_domega_b_sr",
    "pp_elastic_cross_section_cm2_per_g",
    "pp_elastic_cross_section_mb",
    "leading_proton_mean_eps",
    "csda_energy_water",
    "removal_fraction_water",
]

# --- constants ---------------------------------------------------------------------
EL_THETA_MIN_RAD = math.radians(5.0)  # ICRU 63 elastic distributions start at 5 deg (CM)
NONEL_MIN_ENERGY_MEV = float(P.NONEL_ENERGY_MEV[0])  # 7 MeV, lowest ICRU 63 energy
A_OXYGEN = 15.999  # standard atomic weight used for the (A/16)^(2/3) scaling reference
# Hydrogen mass fraction of water (2 x 1.008 / 18.015, CIAAW standard atomic weights):
# the Fippel & Soukup p-p fit is per gram of WATER; we divide by it to get per g of H.
W_H_WATER = 2 * 1.008 / (2 * 1.008 + 15.999)

# Standard atomic weights (CIAAW 2021 conventional values, IUPAC Periodic Table 2022).
ATOMIC_WEIGHT: Mapping[str, float] = {
    "H": 1.008, "He": 4.0026, "Li": 6.94, "Be": 9.0122, "B": 10.81, "C": 12.011,
    "N": 14.007, "O": 15.999, "F": 18.998, "Ne": 20.180, "Na": 22.990, "Mg": 24.305,
    "Al": 26.982, "Si": 28.085, "P": 30.974, "S": 32.06, "Cl": 35.45, "Ar": 39.95,
    "K": 39.098, "Ca": 40.078, "Ti": 47.867, "Cr": 51.996, "Mn": 54.938, "Fe": 55.845,
    "Co": 58.933, "Ni": 58.693, "Cu": 63.546, "Zn": 65.38, "Br": 79.904, "Sr": 87.62,
    "Ag": 107.87, "Sn": 118.71, "I": 126.90, "Ba": 137.33, "W": 183.84, "Au": 196.97,
    "Pb": 207.2,
}  # fmt: skip


class MaterialLike(Protocol):
    """What :func:`build_nuclear_tables` needs of a material."""

    density_g_cm3: float
    mass_fractions: Mapping[str, float]


class NuclearTables(NamedTuple):
    """Numba-friendly nuclear tables (all float64 numpy arrays).

    Shapes: K energies, n_mat materials, M quantiles, J bins of T'/T.
    """

    energy_grid_MeV: np.ndarray  # (K,) log-spaced
    macro_nonel_per_mm: np.ndarray  # (n_mat, K)
    macro_el_per_mm: np.ndarray  # (n_mat, K) nuclear elastic on A > 1 above 5 deg
    macro_pp_per_mm: np.ndarray  # (n_mat, K) p-p elastic on hydrogen
    el_theta_icdf_rad: np.ndarray  # (K, M_el) lab angle of 16O elastic
    el_target_mass_MeV: np.ndarray  # (n_mat,) effective elastic target mass
    nonel_p_prob: np.ndarray  # (K,)
    nonel_eps_icdf: np.ndarray  # (K, M_eps) T'/T of the leading proton
    nonel_eps_edges: np.ndarray  # (J+1,)
    nonel_theta_icdf_rad: np.ndarray  # (K, J, M_th) lab angle given the T'/T bin


# --- pure-numpy reference functions ------------------------------------------------
def _atomic_weight(element: str) -> float:
    try:
        return ATOMIC_WEIGHT[element]
    except KeyError:
        raise PhysicsConfigError(
            f"element {element!r} is not supported by the nuclear model; "
            f"known elements: {', '.join(sorted(ATOMIC_WEIGHT))}"
        ) from None


def _a_scale(element: str) -> float:
    """Geometric (A/16)^(2/3) scale of a nucleus relative to 16O (0 for H)."""
    if element == "H":
        return 0.0
    return (_atomic_weight(element) / A_OXYGEN) ** (2.0 / 3.0)


def nonelastic_cross_section_mb(T_MeV: np.ndarray | float, element: str = "O") -> np.ndarray:
    """Non-elastic p + nucleus cross section (mb).

    ICRU 63 p + 16O (linear interpolation; 0 below 7 MeV, constant above 250 MeV)
    times (A/16)^(2/3); 0 for hydrogen.
    """
    T = np.asarray(T_MeV, dtype=float)
    s = np.interp(T, P.NONEL_ENERGY_MEV, P.NONEL_SIGMA_MB)
    return np.where(T < NONEL_MIN_ENERGY_MEV, 0.0, s) * _a_scale(element)


def _log_interp_weights(T: np.ndarray, nodes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index i and weight f (log-linear, clamped) of T between nodes[i] and nodes[i+1]."""
    x = np.interp(np.log(np.maximum(T, 1e-12)), np.log(nodes), np.arange(nodes.size))
    i = np.minimum(np.floor(x).astype(int), nodes.size - 2)
    return i, x - i


def _elastic_sigma_mb(T: np.ndarray, coulomb_subtracted: bool) -> np.ndarray:
    i, f = _log_interp_weights(T, P.EL_ENERGY_MEV)
    ls = np.log(P.EL_SIGMA_MB)
    s = np.exp((1 - f) * ls[i] + f * ls[i + 1])
    if coulomb_subtracted:
        fr = P.EL_NUCLEAR_FRACTION
        s = s * ((1 - f) * fr[i] + f * fr[i + 1])
    return np.where(T < NONEL_MIN_ENERGY_MEV, 0.0, s)


def _el_cm_icdf(T: float, coulomb_subtracted: bool) -> np.ndarray:
    """CM-angle ICDF (at P.U_LEVELS_EL) at energy T by quantile interpolation."""
    q = P.EL_NUC_THETA_CM_ICDF_RAD if coulomb_subtracted else P.EL_THETA_CM_ICDF_RAD
    i, f = _log_interp_weights(np.asarray([T], float), P.EL_ENERGY_MEV)
    return (1 - f[0]) * q[i[0]] + f[0] * q[i[0] + 1]


def o_elastic_cross_section_mb(
    T_MeV: np.ndarray | float,
    theta_min_rad: float = EL_THETA_MIN_RAD,
    *,
    coulomb_subtracted: bool = False,
) -> np.ndarray:
    """p + 16O elastic cross section above a CM angle ``theta_min_rad`` (mb).

    ``coulomb_subtracted=False`` gives the ICRU 63 elastic (nuclear + Coulomb) as
    tabulated; ``True`` the nuclear part used by the transport (point-charge Rutherford
    subtracted). ``theta_min_rad`` must be >= 5 degrees (the data start there).
    """
    if theta_min_rad < EL_THETA_MIN_RAD - 1e-12:
        raise PhysicsConfigError(
            f"theta_min_rad={theta_min_rad:.4g} is below the 5 degree lower limit of the "
            "ICRU 63 elastic angular distributions"
        )
    T = np.atleast_1d(np.asarray(T_MeV, dtype=float))
    sig = _elastic_sigma_mb(T, coulomb_subtracted)
    if theta_min_rad > EL_THETA_MIN_RAD:
        frac = np.array(
            [
                1.0 - np.interp(theta_min_rad, _el_cm_icdf(t, coulomb_subtracted), P.U_LEVELS_EL)
                for t in T
            ]
        )
        sig = sig * frac
    return sig if np.ndim(T_MeV) else sig[0]


def o_elastic_dsigma_domega_b_sr(
    T_MeV: float, theta_cm_rad: np.ndarray | float, *, coulomb_subtracted: bool = False
) -> np.ndarray:
    """dsigma/dOmega (b/sr, CM) of p + 16O elastic reconstructed from the model's ICDF.

    Density of the piecewise-linear ICDF (constant between stored quantiles) times the
    cross section above 5 degrees, divided by 2 pi sin(theta). 0 below 5 degrees.
    """
    th = np.atleast_1d(np.asarray(theta_cm_rad, dtype=float))
    q = _el_cm_icdf(float(T_MeV), coulomb_subtracted)
    u = P.U_LEVELS_EL
    j = np.clip(np.searchsorted(q, th, side="right") - 1, 0, q.size - 2)
    dens = (u[j + 1] - u[j]) / np.maximum(q[j + 1] - q[j], 1e-300)  # per rad
    sig_b = _elastic_sigma_mb(np.asarray([T_MeV], float), coulomb_subtracted)[0] * 1e-3
    out = np.where((th >= q[0]) & (th <= q[-1]), sig_b * dens / (2 * np.pi * np.sin(th)), 0.0)
    return out if np.ndim(theta_cm_rad) else out[0]


def pp_elastic_cross_section_cm2_per_g(T_MeV: np.ndarray | float) -> np.ndarray:
    """p-p elastic cross section per gram of HYDROGEN (cm^2/g).

    Fippel & Soukup (2004) fit as used by MCsquare, sigma = 0.315 E^-1.126 + 3.78e-6 E
    (cm^2/g, E in MeV), is per gram of water; divided here by water's hydrogen mass
    fraction (0.1119). Check: 23 mb per proton at 200 MeV, the measured p-p elastic
    cross section. Energies below 1 MeV are clamped to 1 MeV.
    """
    E = np.maximum(np.asarray(T_MeV, dtype=float), 1.0)
    return (0.315 * E**-1.126 + 3.78e-6 * E) / W_H_WATER


def pp_elastic_cross_section_mb(T_MeV: np.ndarray | float) -> np.ndarray:
    """p-p elastic cross section per hydrogen atom (mb)."""
    return pp_elastic_cross_section_cm2_per_g(T_MeV) * ATOMIC_WEIGHT["H"] / AVOGADRO_PER_MOL / MB_TO_CM2


def leading_proton_mean_eps(T_MeV: float, tables: NuclearTables) -> float:
    """Mean T'/T of the leading proton (given that there is one) from the tables."""
    k, f = grid_position(float(T_MeV), tables.energy_grid_MeV)
    row = (1 - f) * tables.nonel_eps_icdf[k] + f * tables.nonel_eps_icdf[k + 1]
    return float(np.trapezoid(row, np.linspace(0.0, 1.0, row.size)))


# --- CSDA in water (self-contained Bethe) ------------------------------------------
def _bethe_water_MeV_per_mm(T: np.ndarray, I_eV: float = 75.0) -> np.ndarray:
    """Bethe stopping power of water (MeV/mm), no shell/density corrections.

    K = 0.307075 MeV cm^2/mol (PDG), Z/A = 0.55509 (water), rho = 1 g/cm^3.
    """
    m, me = PROTON_MASS_MeV, ELECTRON_MASS_MeV
    g = 1 + T / m
    b2 = 1 - 1 / g**2
    wmax = 2 * me * b2 * g**2 / (1 + 2 * g * me / m + (me / m) ** 2)
    arg = 2 * me * b2 * g**2 * wmax / (I_eV * 1e-6) ** 2
    return 0.307075 * 0.55509 / b2 * (0.5 * np.log(arg) - b2) / 10.0


def csda_energy_water(
    T0_MeV: float, depth_mm: np.ndarray, I_eV: float = 75.0
) -> np.ndarray:
    """Energy (MeV) after ``depth_mm`` of water in the CSDA (Bethe, I = 75 eV, PSTAR's).

    0 beyond the range.
    """
    E = np.geomspace(0.5, T0_MeV, 4000)
    inv = 1.0 / _bethe_water_MeV_per_mm(E, I_eV)
    R = np.concatenate([[0.0], np.cumsum(0.5 * (inv[1:] + inv[:-1]) * np.diff(E))])
    r = R[-1] - np.asarray(depth_mm, dtype=float)
    return np.where(r > 0, np.interp(r, R, E), 0.0)


def removal_fraction_water(
    T0_MeV: float = 200.0,
    depth_mm: float = 200.0,
    *,
    processes: Sequence[str] = ("nonel",),
    energy_of_depth: Callable[[np.ndarray], np.ndarray] | None = None,
    coulomb_subtracted: bool = False,
) -> float:
    """Expected fraction of primaries with at least one nuclear event in water.

    1 - exp(-int_0^depth Sigma(E(z)) dz) with E(z) from :func:`csda_energy_water` or a
    given callable. ``processes``: any of "nonel" (O non-elastic), "pp" (p-p elastic),
    "el" (O elastic above 5 degrees; ``coulomb_subtracted`` as in
    :func:`o_elastic_cross_section_mb`). Water: H 0.111894, O 0.888106, 1 g/cm^3.
    """
    unknown = set(processes) - {"nonel", "pp", "el"}
    if unknown:
        raise PhysicsConfigError(f"processes: unknown {sorted(unknown)}; use nonel, pp, el")
    z = np.linspace(0.0, depth_mm, 2001)
    E = energy_of_depth(z) if energy_of_depth is not None else csda_energy_water(T0_MeV, z)
    E = np.asarray(E, dtype=float)
    w_h, w_o = 0.111894, 0.888106
    n_o_per_cm3 = w_o / A_OXYGEN * AVOGADRO_PER_MOL
    sig = np.zeros_like(E)
    if "nonel" in processes:
        sig += nonelastic_cross_section_mb(E, "O") * MB_TO_CM2 * n_o_per_cm3
    if "el" in processes:
        sig += _elastic_sigma_mb(E, coulomb_subtracted) * MB_TO_CM2 * n_o_per_cm3
    if "pp" in processes:
        sig += np.where(E > 0, pp_elastic_cross_section_cm2_per_g(E) * w_h, 0.0)
    sig_per_mm = np.where(E > 0, sig / 10.0, 0.0)
    return float(1.0 - np.exp(-np.trapezoid(sig_per_mm, z)))


# --- table construction -------------------------------------------------------------
def _resample_icdf(levels: np.ndarray, q: np.ndarray, m: int, u_max: float = 1.0) -> np.ndarray:
    """Resample ICDF rows q (..., L) at levels to u = linspace(0, 1, m) (u capped)."""
    u = np.minimum(np.linspace(0.0, 1.0, m), u_max)
    flat = q.reshape(-1, q.shape[-1])
    out = np.array([np.interp(u, levels, r) for r in flat])
    return out.reshape(q.shape[:-1] + (m,))


def _cm_to_lab_angle(T: float, theta_cm: np.ndarray, m: float, M: float) -> np.ndarray:
    """Lab polar angle of a projectile (m) scattered at CM angle theta_cm on M at rest."""
    E = T + m
    p = math.sqrt(T * (T + 2 * m))
    s = m * m + M * M + 2 * E * M
    rs = math.sqrt(s)
    p_cm = p * M / rs
    e1_cm = (s + m * m - M * M) / (2 * rs)
    g = (E + M) / rs
    b = p / (E + M)
    pz = g * (p_cm * np.cos(theta_cm) + b * e1_cm)
    return np.arctan2(p_cm * np.sin(theta_cm), pz)


def build_nuclear_tables(
    materials: Sequence[MaterialLike],
    *,
    n_energies: int = 120,
    energy_min_MeV: float = 1.0,
    energy_max_MeV: float = 300.0,
    n_quantiles_eps: int = 128,
    n_quantiles_theta: int = 64,
    n_quantiles_el: int = 256,
    coulomb_subtracted: bool = True,
) -> NuclearTables:
    """Build the nuclear tables for ``materials`` (index = material index of the kernel).

    Parameters
    ----------
    materials
        Objects with ``density_g_cm3`` (g/cm^3) and ``mass_fractions`` (element symbol
        -> mass fraction).
    n_energies, energy_min_MeV, energy_max_MeV
        Log-spaced energy grid (MeV).
    n_quantiles_eps, n_quantiles_theta, n_quantiles_el
        M of the uniform-u ICDF rows. Angle ICDFs end at the 1 - 1e-4 quantile (the
        extreme tail is folded into the last interval instead of reaching 180 deg).
    coulomb_subtracted
        Subtract point-charge Rutherford scattering from the ICRU elastic (default,
        since multiple Coulomb scattering already contains it).

    Returns
    -------
    NuclearTables
    """
    if n_energies < 2 or not (0 < energy_min_MeV < energy_max_MeV):
        raise PhysicsConfigError(
            f"energy grid: need n_energies >= 2 and 0 < energy_min_MeV < energy_max_MeV, "
            f"got {n_energies}, {energy_min_MeV}, {energy_max_MeV}"
        )
    grid = np.geomspace(energy_min_MeV, energy_max_MeV, n_energies)
    n_mat = len(materials)
    nonel = np.zeros((n_mat, n_energies))
    el = np.zeros((n_mat, n_energies))
    pp = np.zeros((n_mat, n_energies))
    mass = np.full(n_mat, OXYGEN16_NUCLEUS_MASS_MeV)  # 16O (AME2020)
    sig_nonel_o = nonelastic_cross_section_mb(grid, "O") * MB_TO_CM2
    sig_el_o = _elastic_sigma_mb(grid, coulomb_subtracted) * MB_TO_CM2
    sig_pp = pp_elastic_cross_section_cm2_per_g(grid)
    for i, mat in enumerate(materials):
        rho = float(getattr(mat, "density_g_cm3", float("nan")))
        if not (rho > 0 and math.isfinite(rho)):
            raise PhysicsConfigError(
                f"materials[{i}].density_g_cm3 must be positive and finite, got {rho}"
            )
        fractions = dict(mat.mass_fractions)
        w_scale = 0.0  # sum_el w/A (A/16)^(2/3), per gram (mol/g)
        w_mass = 0.0
        for elem, w in fractions.items():
            w = float(w)
            if w < 0 or not math.isfinite(w):
                raise PhysicsConfigError(
                    f"materials[{i}].mass_fractions[{elem!r}] must be >= 0, got {w}"
                )
            A = _atomic_weight(elem)
            if elem == "H":
                pp[i] = sig_pp * w * rho / 10.0
                continue
            c = w / A * _a_scale(elem)
            w_scale += c
            w_mass += c * A * ATOMIC_MASS_UNIT_MeV
        nonel[i] = AVOGADRO_PER_MOL * rho * w_scale * sig_nonel_o / 10.0
        el[i] = AVOGADRO_PER_MOL * rho * w_scale * sig_el_o / 10.0
        if w_scale > 0:
            mass[i] = w_mass / w_scale

    # Leading-proton ICDFs: quantile interpolation in log T between ICRU energies.
    i, f = _log_interp_weights(grid, P.NONEL_ENERGY_MEV)
    p_prob = (1 - f) * P.LEAD_P_PROB[i] + f * P.LEAD_P_PROB[i + 1]
    eps_l = (1 - f)[:, None] * P.LEAD_EPS_ICDF[i] + f[:, None] * P.LEAD_EPS_ICDF[i + 1]
    th_l = (1 - f)[:, None, None] * P.LEAD_THETA_ICDF_RAD[i] + f[:, None, None] * (
        P.LEAD_THETA_ICDF_RAD[i + 1]
    )
    eps_icdf = _resample_icdf(P.U_LEVELS_EPS, eps_l, n_quantiles_eps)
    th_icdf = _resample_icdf(P.U_LEVELS_THETA, th_l, n_quantiles_theta, u_max=1 - 1e-4)

    # Elastic: CM ICDF at each grid energy, converted to the lab frame for 16O.
    el_lab = np.empty((n_energies, n_quantiles_el))
    m_o = OXYGEN16_NUCLEUS_MASS_MeV
    for k, T in enumerate(grid):
        cm = _el_cm_icdf(max(T, NONEL_MIN_ENERGY_MEV), coulomb_subtracted)
        cm_u = _resample_icdf(P.U_LEVELS_EL, cm, n_quantiles_el, u_max=1 - 1e-4)
        el_lab[k] = _cm_to_lab_angle(float(T), cm_u, PROTON_MASS_MeV, m_o)
    return NuclearTables(
        energy_grid_MeV=grid,
        macro_nonel_per_mm=nonel,
        macro_el_per_mm=el,
        macro_pp_per_mm=pp,
        el_theta_icdf_rad=np.ascontiguousarray(el_lab),
        el_target_mass_MeV=mass,
        nonel_p_prob=np.ascontiguousarray(p_prob),
        nonel_eps_icdf=np.ascontiguousarray(eps_icdf),
        nonel_eps_edges=np.array(P.LEAD_EPS_EDGES, dtype=float),
        nonel_theta_icdf_rad=np.ascontiguousarray(th_icdf),
    )


# --- numba samplers -----------------------------------------------------------------
@njit(cache=True)
def grid_position(T_MeV, energy_grid_MeV):
    """(k, f): T between grid[k] and grid[k+1], log-linear weight f in [0, 1]."""
    K = energy_grid_MeV.shape[0]
    lo = math.log(energy_grid_MeV[0])
    hi = math.log(energy_grid_MeV[K - 1])
    if T_MeV <= energy_grid_MeV[0]:
        return 0, 0.0
    x = (math.log(T_MeV) - lo) / (hi - lo) * (K - 1)
    if x >= K - 1:
        return K - 2, 1.0
    k = int(x)
    return k, x - k


@njit(cache=True)
def _icdf_eval(row, u):
    m = row.shape[0]
    x = u * (m - 1)
    if x <= 0.0:
        return row[0]
    j = int(x)
    if j >= m - 1:
        return row[m - 1]
    t = x - j
    return row[j] + t * (row[j + 1] - row[j])


@njit(cache=True)
def macro_per_mm(T_MeV, imat, energy_grid_MeV, macro_table):
    """Macroscopic cross section (1/mm) of material imat at T (log-linear in energy)."""
    k, f = grid_position(T_MeV, energy_grid_MeV)
    return (1.0 - f) * macro_table[imat, k] + f * macro_table[imat, k + 1]


@njit(cache=True)
def sample_nonelastic(
    T_MeV, u1, u2, u3, energy_grid_MeV, nonel_p_prob, nonel_eps_icdf, nonel_eps_edges,
    nonel_theta_icdf_rad,
):  # fmt: skip
    """Leading secondary proton of a non-elastic event: (alive, T_new_MeV, theta_rad)."""
    k, f = grid_position(T_MeV, energy_grid_MeV)
    p = (1.0 - f) * nonel_p_prob[k] + f * nonel_p_prob[k + 1]
    if u1 >= p:
        return False, 0.0, 0.0
    eps = (1.0 - f) * _icdf_eval(nonel_eps_icdf[k], u2) + f * _icdf_eval(nonel_eps_icdf[k + 1], u2)
    nb = nonel_eps_edges.shape[0] - 1
    j = 0
    while j < nb - 1 and eps >= nonel_eps_edges[j + 1]:
        j += 1
    th = (1.0 - f) * _icdf_eval(nonel_theta_icdf_rad[k, j], u3) + f * _icdf_eval(
        nonel_theta_icdf_rad[k + 1, j], u3
    )
    alive = eps > 0.0 and th < 0.5 * math.pi
    return alive, eps * T_MeV, th


@njit(cache=True)
def two_body_elastic_energy(T_MeV, theta_lab_rad, m_MeV, M_MeV):
    """Kinetic energy (MeV) of projectile m after elastic scattering at lab angle theta."""
    E = T_MeV + m_MeV
    p = math.sqrt(T_MeV * (T_MeV + 2.0 * m_MeV))
    W = E + M_MeV
    c = math.cos(theta_lab_rad)
    a = m_MeV * m_MeV + E * M_MeV
    den = W * W - p * p * c * c
    disc = a * a - m_MeV * m_MeV * den
    if disc < 0.0:
        disc = 0.0
    p1 = (a * p * c + W * math.sqrt(disc)) / den
    return math.sqrt(p1 * p1 + m_MeV * m_MeV) - m_MeV


@njit(cache=True)
def sample_o_elastic(T_MeV, u, energy_grid_MeV, el_theta_icdf_rad, target_mass_MeV):
    """Nuclear elastic: (T_new_MeV, theta_lab_rad), recoil on a target of given mass."""
    k, f = grid_position(T_MeV, energy_grid_MeV)
    th = (1.0 - f) * _icdf_eval(el_theta_icdf_rad[k], u) + f * _icdf_eval(
        el_theta_icdf_rad[k + 1], u
    )
    return two_body_elastic_energy(T_MeV, th, PROTON_MASS_MeV, target_mass_MeV), th


@njit(cache=True)
def pp_elastic_kinematics(T_MeV, cos_theta_cm):
    """p-p elastic (relativistic, equal masses): (T1, theta1, T2, theta2) in the lab."""
    m = PROTON_MASS_MeV
    T1 = 0.5 * T_MeV * (1.0 + cos_theta_cm)
    T2 = T_MeV - T1
    th1 = 0.0
    th2 = 0.0
    if T1 > 0.0:
        c1 = math.sqrt(T1 * (T_MeV + 2.0 * m) / (T_MeV * (T1 + 2.0 * m)))
        th1 = math.acos(min(c1, 1.0))
    else:
        th1 = 0.5 * math.pi
    if T2 > 0.0:
        c2 = math.sqrt(T2 * (T_MeV + 2.0 * m) / (T_MeV * (T2 + 2.0 * m)))
        th2 = math.acos(min(c2, 1.0))
    else:
        th2 = 0.5 * math.pi
    return T1, th1, T2, th2


@njit(cache=True)
def sample_pp_elastic(T_MeV, u):
    """p-p elastic, faster proton followed: (T_new_MeV, theta_lab_rad); cos th_CM = u."""
    T1, th1, T2, th2 = pp_elastic_kinematics(T_MeV, u)
    return T1, th1
