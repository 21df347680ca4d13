"""Synthetic track sets for tests and demos (no simulator needed).

:func:`make_synthetic_trackset` draws Gaussian random-walk paths of protons
through water whose spread resembles multiple Coulomb scattering: the
scattering power grows with depth as 1/(pv)^2 while the energy follows the
Bragg-Kleeman range-energy rule.  At 200 MeV over 200 mm it gives a projected
exit-angle sigma of about 38 mrad, a lateral exit sigma of about 3.6 mm and an
x-theta correlation of about 0.8 (REFERENCE.md section 3).
:func:`synthetic_measurements` draws only the entrance and exit measurements of
such tracks (a correlated Gaussian exit with the same spreads).  They are
fixtures, not physics: use :mod:`ppnn.sim.transport` for real data.
"""

from __future__ import annotations

import math

import numpy as np

from ppnn import __version__
from ppnn.core.errors import PhysicsConfigError
from ppnn.physics.scattering import inv_beta2p2_MeV2
from ppnn.io.trackset import NUCLEAR_NONE, NUCLEAR_NONELASTIC, TrackSet, TrackSetMeta

__all__ = ["make_synthetic_trackset", "synthetic_measurements", "measurement_args", "bragg_kleeman_energy_MeV",
           "inv_beta2p2_MeV2"]

# Bragg-Kleeman R = alpha E^p for water: alpha = 0.0022 cm MeV^-p, p = 1.77
# (Bortfeld 1997, Med. Phys. 24, 2024); gives R(200 MeV) = 26.0 cm vs PSTAR 25.96 cm.
_BK_ALPHA_MM = 0.022
_BK_P = 1.77
# Radiation length of water, mm (PDG: 36.08 cm)
_X0_WATER_MM = 360.8
# Effective Fermi-Rossi constant, MeV: 15.0 MeV (Gottschalk 2010) scaled by 38.3/43.5 so that
# sigma_theta after 200 mm water at 200 MeV matches differential Moliere (REFERENCE.md sec. 3).
_ES_EFF_MeV = 15.0 * 38.3 / 43.5


def bragg_kleeman_energy_MeV(energy_MeV: float, depth_mm: np.ndarray) -> np.ndarray:
    """Mean kinetic energy (MeV) at ``depth_mm`` in water for a beam of ``energy_MeV``."""
    r0 = _BK_ALPHA_MM * energy_MeV**_BK_P
    rem = np.maximum(r0 - np.asarray(depth_mm, dtype=np.float64), 0.0)
    return (rem / _BK_ALPHA_MM) ** (1.0 / _BK_P)


def make_synthetic_trackset(
    n: int,
    n_planes: int = 201,
    thickness_mm: float = 200.0,
    seed: int = 0,
    energy_MeV: float = 200.0,
    *,
    nuclear_fraction: float = 0.0,
    kink_sigma_rad: float = 0.05,
    energy_spread_MeV: float = 2.1,
    spot_sigma_mm: float = 0.0,
    divergence_sigma_rad: float = 0.0,
) -> TrackSet:
    """Gaussian random-walk tracks through water with MCS-like spread.

    Parameters
    ----------
    n : int >= 0
        Number of tracks.
    n_planes : int >= 2
        Equally spaced scoring planes from 0 to ``thickness_mm``.
    thickness_mm : float > 0
        Water thickness, mm; must be below the Bragg-Kleeman range.
    seed : int
        Seed of :func:`numpy.random.default_rng` (recorded in the metadata).
    energy_MeV : float > 0
        Beam kinetic energy, MeV.
    nuclear_fraction : float in [0, 1]
        Fraction of tracks marked :data:`NUCLEAR_NONELASTIC`; each gets one kink
        of ``kink_sigma_rad`` (per projection) at a uniform random depth and an
        exit energy reduced by a factor uniform in [0.4, 0.9].
    energy_spread_MeV : float >= 0
        Gaussian sigma of the exit energy, MeV.
    spot_sigma_mm, divergence_sigma_rad : float >= 0
        Gaussian beam spot and angular divergence at the entrance.

    Returns
    -------
    TrackSet
        ``source="synthetic"``, ``physics="synthetic"``, with ``mean_inv_beta2p2_MeV2``.
    """
    if int(n) < 0:
        raise PhysicsConfigError(f"n must be >= 0, got {n}")
    if int(n_planes) < 2:
        raise PhysicsConfigError(f"n_planes must be >= 2, got {n_planes}")
    if not (thickness_mm > 0 and energy_MeV > 0):
        raise PhysicsConfigError("thickness_mm and energy_MeV must be > 0")
    if not 0.0 <= nuclear_fraction <= 1.0:
        raise PhysicsConfigError(f"nuclear_fraction must be in [0, 1], got {nuclear_fraction}")
    range_mm = _BK_ALPHA_MM * energy_MeV**_BK_P
    if thickness_mm >= 0.95 * range_mm:
        raise PhysicsConfigError(
            f"thickness_mm={thickness_mm} is too close to the range {range_mm:.1f} mm of {energy_MeV} MeV"
        )
    n, p = int(n), int(n_planes)
    rng = np.random.default_rng(seed)
    z = np.linspace(0.0, float(thickness_mm), p)
    e_planes = bragg_kleeman_energy_MeV(energy_MeV, z)
    inv_pv2 = inv_beta2p2_MeV2(e_planes)
    # scattering power T = (Es/pv)^2 / X0 at the middle of each step, rad^2/mm
    inv_pv2_mid = inv_beta2p2_MeV2(bragg_kleeman_energy_MeV(energy_MeV, 0.5 * (z[1:] + z[:-1])))
    t_step = _ES_EFF_MeV**2 * inv_pv2_mid / _X0_WATER_MM
    s = np.diff(z)

    pos = np.empty((2, n, p), dtype=np.float64)
    pos[:, :, 0] = rng.normal(0.0, spot_sigma_mm, (2, n)) if spot_sigma_mm > 0 else 0.0
    slope = rng.normal(0.0, divergence_sigma_rad, (2, n)) if divergence_sigma_rad > 0 else np.zeros((2, n))
    slope_in = slope.copy()
    for k in range(p - 1):  # loop over planes, vectorised over tracks
        u = rng.standard_normal((2, 2, n))
        a = math.sqrt(t_step[k] * s[k])
        dx = a * s[k] * (0.5 * u[0] + u[1] / (2.0 * math.sqrt(3.0)))
        pos[:, :, k + 1] = pos[:, :, k] + s[k] * slope + dx
        slope = slope + a * u[0]

    e_out = e_planes[-1] + energy_spread_MeV * rng.standard_normal(n)
    nuclear = np.full(n, NUCLEAR_NONE, dtype=np.int8)
    if nuclear_fraction > 0 and n > 0:
        hit = rng.random(n) < nuclear_fraction
        m = int(hit.sum())
        z_kink = rng.uniform(0.0, thickness_mm, m)
        kink = rng.normal(0.0, kink_sigma_rad, (2, m))
        lever = np.clip(z[None, :] - z_kink[:, None], 0.0, None)  # (m, P)
        pos[:, hit, :] += kink[:, :, None] * lever[None]
        slope[:, hit] += kink
        e_out[hit] *= rng.uniform(0.4, 0.9, m)
        nuclear[hit] = NUCLEAR_NONELASTIC
    e_out = np.maximum(e_out, 0.0)

    meta = TrackSetMeta(
        phantom={"name": "water", "slabs": [{"material": "G4_WATER", "thickness_mm": float(thickness_mm)}]},
        energy_MeV=float(energy_MeV),
        physics="synthetic",
        seed=int(seed),
        protons_simulated=n,
        software_version=__version__,
        source="synthetic",
        extra={"generator": "ppnn.sim.synthetic.make_synthetic_trackset", "nuclear_fraction": float(nuclear_fraction)},
    )
    return TrackSet(
        z_mm=z,
        x_mm=pos[0].astype(np.float32),
        y_mm=pos[1].astype(np.float32),
        theta_in_rad=np.arctan(slope_in[0]),
        theta_out_rad=np.arctan(slope[0]),
        phi_in_rad=np.arctan(slope_in[1]),
        phi_out_rad=np.arctan(slope[1]),
        energy_in_MeV=np.full(n, energy_MeV, dtype=np.float32),
        energy_out_MeV=e_out,
        nuclear=nuclear,
        meta=meta,
        mean_inv_beta2p2_MeV2=inv_pv2,
    )


def synthetic_measurements(n_tracks: int, *, seed: int, thickness_mm: float = 200.0,
                           field_half_width_mm: float = 50.0, divergence_rad: float = 0.002,
                           sigma_theta_rad: float = 0.0385, sigma_x_mm: float = 3.60,
                           correlation: float = 0.80) -> dict[str, np.ndarray]:
    """Seeded entry/exit measurements (N,) float32 with realistic spreads.

    Entry positions uniform over +-``field_half_width_mm``, entry angles normal
    (``divergence_rad``); the exit deviates from the straight projection by a
    correlated Gaussian pair (angle sigma 38.5 mrad, position sigma 3.60 mm,
    correlation 0.80: 200 MeV after 200 mm water, Schulte 2008 eq. 8 as in
    ppnn/physics/data/REFERENCE.md section 3; the exit spreads of
    :func:`make_synthetic_trackset` at its defaults).  The entry/exit-only form of the
    same model, for inputs too large for (N, P) paths (benchmarks, estimator tests).

    Returns ``{"x_in_mm", "theta_in_rad", "x_out_mm", "theta_out_rad"}``.
    """
    rng = np.random.default_rng(seed)
    n = int(n_tracks)
    x_in = rng.uniform(-field_half_width_mm, field_half_width_mm, n)
    th_in = rng.normal(0.0, divergence_rad, n)
    u = rng.standard_normal((2, n))
    dth = sigma_theta_rad * u[0]
    dx = sigma_x_mm * (correlation * u[0] + np.sqrt(1.0 - correlation**2) * u[1])
    return {
        "x_in_mm": x_in.astype(np.float32),
        "theta_in_rad": th_in.astype(np.float32),
        "x_out_mm": (x_in + thickness_mm * np.tan(th_in) + dx).astype(np.float32),
        "theta_out_rad": (th_in + dth).astype(np.float32),
    }


def measurement_args(data: dict[str, np.ndarray], rows: slice | None = None) -> tuple[np.ndarray, ...]:
    """``(x_in_mm, theta_in_rad, x_out_mm, theta_out_rad)`` of a :func:`synthetic_measurements` dict
    (the argument order of an estimator's ``predict``), all rows or ``rows``."""
    keys = ("x_in_mm", "theta_in_rad", "x_out_mm", "theta_out_rad")
    return tuple(data[k] if rows is None else data[k][rows] for k in keys)
