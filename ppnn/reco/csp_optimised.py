"""Cubic spline path with the optimised Lambda of Collins-Fekete et al. 2016, as CERN/TIGRE uses it.

Collins-Fekete et al. 2016 (Phys. Med. Biol. 61 8232, "Developing a phenomenological
model of the proton trajectory within a heterogeneous medium required for proton
imaging") weight the entry and exit tangents of the cubic spline by

    Lambda0 = 1.01 + 0.43 q,   Lambda1 = 0.99 - 0.46 q,   q = (WEPL / WEPL_ref)^2.

CERN/TIGRE's pCT extension (``Common/CUDA/improvedForwardProjections.cu``,
``ParticleKernel``, read at the fetched snapshot) applies them as follows, which this
module reproduces for the slab geometry (hull = the phantom faces):

* ``WEPL_ref = 10 * 0.00244 * E^1.75`` mm (Bragg-Kleeman rule, E the beam energy in MeV);
* the transverse coordinate is a cubic in t = (z - z_in)/L,
  ``x(t) = a t^3 + b t^2 + c t + d``, with ``c = Lambda0 |P1 - P0| sin(theta_in)``,
  ``T1 = Lambda1 |P1 - P0| sin(theta_out)``, ``|P1 - P0| = sqrt((x_out - x_in)^2 + L^2)``
  per projection, ``a = 2 x_in + c - 2 x_out + T1``, ``b = -3 x_in - 2 c + 3 x_out - T1``,
  ``d = x_in`` (TIGRE turns its slopes into sines: ``dir / sqrt(dir^2 + 1)``);
* WEPL per proton; here from the entry and (measured) exit energies,
  ``R(E_in) - R(E_out)`` with the water CSDA range of :func:`ppnn.reco.csp.csda_range_water_mm`.

Unlike ``csp`` (:mod:`ppnn.reco.csp`, a Hermite curve in both z and x sampled by
solving z(t) = z_j), z is linear in t here, as in TIGRE.
"""

from __future__ import annotations

import numpy as np

from ppnn.core.errors import PhysicsConfigError
from ppnn.reco.base import check_inputs, check_z, chunk_rows, prepare_out
from ppnn.reco.csp import csda_range_water_mm

__all__ = ["OptimisedCSPEstimator", "bragg_kleeman_range_mm", "optimised_lambda"]


def bragg_kleeman_range_mm(energy_MeV: float) -> float:
    """TIGRE's reference WEPL ``10 * 0.00244 * E^1.75`` mm (259.6 mm at 200 MeV)."""
    return 10.0 * 0.00244 * float(energy_MeV) ** 1.75


def optimised_lambda(wepl_mm: np.ndarray, ref_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """Collins-Fekete et al. 2016 tangent weights (Lambda0, Lambda1) for WEPL / WEPL_ref."""
    q = (np.asarray(wepl_mm, dtype=np.float64) / ref_mm) ** 2
    return 1.01 + 0.43 * q, 0.99 - 0.46 * q


class OptimisedCSPEstimator:
    """Cubic spline path, Collins-Fekete 2016 Lambda, TIGRE's parametrisation.

    Parameters
    ----------
    z_mm : (P,) plane depths in mm.
    energy_MeV : float > 0
        Beam energy (WEPL_ref) and the entry energy when ``predict`` gets none, MeV.
    wepl_mm : float, optional
        WEPL used when ``predict`` gets no energies (default: the geometric thickness).
    """

    name = "csp-opt"
    accepts_energy = True
    inputs = "measured"

    def __init__(self, z_mm: np.ndarray, energy_MeV: float, wepl_mm: float | None = None) -> None:
        self.z_mm = check_z(z_mm)
        if not (np.isfinite(energy_MeV) and energy_MeV > 0):
            raise PhysicsConfigError(f"energy_MeV: expected a positive energy, got {energy_MeV}")
        self.energy_MeV = float(energy_MeV)
        self.ref_mm = bragg_kleeman_range_mm(self.energy_MeV)
        self.wepl_mm = float(self.z_mm[-1] - self.z_mm[0]) if wepl_mm is None else float(wepl_mm)

    def track_wepl_mm(self, energy_in_MeV: np.ndarray, energy_out_MeV: np.ndarray) -> np.ndarray:
        """Per-track WEPL = R(E_in) - R(E_out) in water (mm), >= 0."""
        r_in, _ = csda_range_water_mm(np.asarray(energy_in_MeV, np.float64))
        r_out, _ = csda_range_water_mm(np.clip(np.asarray(energy_out_MeV, np.float64), 0.0, None))
        return np.clip(r_in - r_out, 0.0, None)

    def predict(self, x_in_mm, theta_in_rad, x_out_mm, theta_out_rad, *, out: np.ndarray | None = None,
                energy_in_MeV: np.ndarray | None = None, energy_out_MeV: np.ndarray | None = None) -> np.ndarray:
        """(N,) inputs -> (N, P) positions in mm; energies (N,) MeV set the per-track WEPL."""
        x_in, th_in, x_out, th_out = check_inputs(x_in_mm, theta_in_rad, x_out_mm, theta_out_rad)
        n, p = x_in.shape[0], self.z_mm.size
        out = prepare_out(out, n, p, np.float64)
        if energy_out_MeV is None:
            wepl = np.full(n, self.wepl_mm)
        else:
            e_in = np.full(n, self.energy_MeV) if energy_in_MeV is None else energy_in_MeV
            wepl = self.track_wepl_mm(e_in, energy_out_MeV)
        lam0, lam1 = optimised_lambda(wepl, self.ref_mm)
        length = float(self.z_mm[-1] - self.z_mm[0])
        t = ((self.z_mm - self.z_mm[0]) / length)[None, :]
        h00, h10 = 2 * t**3 - 3 * t**2 + 1, t**3 - 2 * t**2 + t
        h01, h11 = -2 * t**3 + 3 * t**2, t**3 - t**2
        step = chunk_rows(p, 8, 4 << 20)
        for s in range(0, n, step):
            e = min(n, s + step)
            xa, xb = x_in[s:e, None].astype(np.float64), x_out[s:e, None].astype(np.float64)
            chord = np.hypot(xb - xa, length)
            t0 = lam0[s:e, None] * chord * np.sin(th_in[s:e, None].astype(np.float64))
            t1 = lam1[s:e, None] * chord * np.sin(th_out[s:e, None].astype(np.float64))
            out[s:e] = h00 * xa + h10 * t0 + h01 * xb + h11 * t1
            out[s:e, 0] = x_in[s:e]
            out[s:e, -1] = x_out[s:e]
        return out

    def metadata(self) -> dict:
        """Method, reference WEPL and the default WEPL."""
        return {"method": self.name, "energy_MeV": self.energy_MeV, "wepl_ref_mm": self.ref_mm,
                "default_wepl_mm": self.wepl_mm,
                "lambda": "Collins-Fekete et al. 2016: 1.01+0.43 q, 0.99-0.46 q, q=(WEPL/WEPL_ref)^2 (TIGRE)"}
