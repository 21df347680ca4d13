"""Energy-adaptive most likely path (as RTKConsortium/PCT ``EnergyAdaptiveMLPFunction``).

The plain MLP needs a polynomial of 1/(beta^2 p^2) fitted to the phantom.  The
energy-adaptive MLP (Krah et al. 2019, Phys. Med. Biol. 64 195014, as implemented in
RTKConsortium/PCT ``pctEnergyAdaptiveMLPFunction.{h,cxx}``; docs/scanner.md)
instead takes each proton's own entry and exit energies and models the inverse
scattering power as linear in depth between them,

    1/T(u) = (beta c p(u) / 13.6 MeV)^2 X0 = a u + b,
    b = 1/T(E_in),  a = (1/T(E_out) - 1/T(E_in)) / L,

without Highland's log term (13.6 MeV and X0 cancel in the path).  The most likely
path for that scattering power has the closed form (PCT ``Init``/``Evaluate``)

    x(u) = x_in + d1 v + d2 v^2 + d3 (v + 1) ln(v + 1),   v = u a / b,

with ``A, B, C, D`` the integrals of PCT's ``FactorsABCD``, ``c0, c1`` of
``CoefficientsC`` and ``d1 = theta_in b/a - d3``, ``d2 = c1 b^2/(2 a^3)``,
``d3 = c0 b/a^2 - c1 b^2/a^3``.  It is computed per track (vectorised over tracks).
PCT's proton mass 938.3 MeV is replaced by CODATA's 938.272 MeV
(:data:`ppnn.physics.stopping.PROTON_MASS_MeV`).  A track with ``|v(L)| < 1e-6``
(no energy loss) takes the exact limit, the cubic of a constant scattering power.

On measured data the entry energy is the beam energy less the mean loss in the
upstream tracker (:func:`ppnn.sim.scanner.entry_energy_MeV`) and the exit energy the
detector reading corrected to the exit face (``energy_out_meas_MeV``).
"""

from __future__ import annotations

import numpy as np

from ppnn.core.errors import PhysicsConfigError
from ppnn.physics.materials import get_material
from ppnn.physics.stopping import PROTON_MASS_MeV, csda_energy_after_MeV
from ppnn.reco.base import check_inputs, check_z, chunk_rows, prepare_out

__all__ = ["EnergyAdaptiveMLPEstimator", "inverse_scattering_power_mm", "HIGHLAND_E0_MeV", "X0_WATER_MM"]

HIGHLAND_E0_MeV = 13.6  #: MeV (Highland, as PCT's FlexibleMLP; cancels in the path)
X0_WATER_MM = 361.0  #: radiation length of water used by PCT, mm (36.1 cm; cancels in the path)


def inverse_scattering_power_mm(energy_MeV: np.ndarray) -> np.ndarray:
    """1/T = (beta c p / 13.6 MeV)^2 X0, mm (PCT ``GetLinearCoefficients``)."""
    e = np.asarray(energy_MeV, dtype=np.float64)
    pv = (e + 2 * PROTON_MASS_MeV) * e / (e + PROTON_MASS_MeV)
    return (pv / HIGHLAND_E0_MeV) ** 2 * X0_WATER_MM


class EnergyAdaptiveMLPEstimator:
    """MLP whose scattering power follows each track's entry and exit energies.

    Parameters
    ----------
    z_mm : (P,) plane depths in mm.
    energy_MeV : float > 0
        Entry energy used when ``predict`` gets no per-track energies, MeV.
    energy_out_MeV : float, optional
        Exit energy used when ``predict`` gets none, MeV (default: the CSDA energy after the
        geometric thickness of water, :func:`ppnn.physics.stopping.csda_energy_after_MeV`).
    """

    name = "mlp-energy"
    accepts_energy = True
    inputs = "measured"

    def __init__(self, z_mm: np.ndarray, energy_MeV: float, energy_out_MeV: float | None = None) -> None:
        self.z_mm = check_z(z_mm)
        if not (np.isfinite(energy_MeV) and energy_MeV > 0):
            raise PhysicsConfigError(f"energy_MeV: expected a positive energy, got {energy_MeV}")
        self.energy_MeV = float(energy_MeV)
        if energy_out_MeV is None:
            thickness = float(self.z_mm[-1] - self.z_mm[0])
            energy_out_MeV = float(csda_energy_after_MeV(self.energy_MeV, thickness, get_material("G4_WATER")))
        self.energy_out_MeV = float(energy_out_MeV)

    def predict(self, x_in_mm, theta_in_rad, x_out_mm, theta_out_rad, *, out: np.ndarray | None = None,
                energy_in_MeV: np.ndarray | None = None, energy_out_MeV: np.ndarray | None = None) -> np.ndarray:
        """(N,) inputs and energies (MeV) -> (N, P) positions in mm."""
        x_in, th_in, x_out, th_out = check_inputs(x_in_mm, theta_in_rad, x_out_mm, theta_out_rad)
        n, p = x_in.shape[0], self.z_mm.size
        out = prepare_out(out, n, p, np.float64)
        e_in = np.full(n, self.energy_MeV) if energy_in_MeV is None else np.asarray(energy_in_MeV, np.float64)
        if energy_out_MeV is None:
            e_out = np.full(n, self.energy_out_MeV)
        else:
            e_out = np.asarray(energy_out_MeV, np.float64)
        if e_in.shape != (n,) or e_out.shape != (n,):
            raise PhysicsConfigError(f"mlp-energy: energies must have shape ({n},)")
        e_out = np.clip(e_out, 1.0, None)
        length = float(self.z_mm[-1] - self.z_mm[0])
        u = self.z_mm - self.z_mm[0]
        step = chunk_rows(p, 8, 4 << 20)
        for s in range(0, n, step):
            e = min(n, s + step)
            out[s:e] = _paths(x_in[s:e], th_in[s:e], x_out[s:e], th_out[s:e], e_in[s:e], e_out[s:e], u, length)
        return out

    def metadata(self) -> dict:
        """Method and the fixed energies."""
        return {"method": self.name, "energy_MeV": self.energy_MeV, "energy_out_MeV": self.energy_out_MeV,
                "form": "RTKConsortium/PCT EnergyAdaptiveMLPFunction (Krah et al. 2019)"}


def _paths(x0, t0, x2, t2, e_in, e_out, u, length):
    """(n, P) energy-adaptive MLP positions (PCT's closed form), float64."""
    x0, t0, x2, t2 = (np.asarray(a, np.float64)[:, None] for a in (x0, t0, x2, t2))
    b = inverse_scattering_power_mm(e_in)[:, None]
    a = ((inverse_scattering_power_mm(e_out) - inverse_scattering_power_mm(e_in)) / length)[:, None]
    vl = length * a / b
    flat = np.abs(vl) < 1e-6
    a = np.where(flat, -1e-6 * b / length, a)  # placeholder, replaced by the cubic below
    vl = length * a / b
    lg = np.log1p(vl)
    big_a = lg / a
    big_b = (vl - lg) * b / a**2
    big_c = ((vl + 1) * lg - vl) * b / a**2
    big_d = (0.5 * vl * vl + vl - (vl + 1) * lg) * b**2 / a**3
    r = x2 - x0 - t0 * length
    q = t2 - t0
    det = big_a * big_d - big_b * big_c
    c0 = (-big_b * r + big_d * q) / det
    c1 = (big_a * r - big_c * q) / det
    boa = b / a
    d3 = c0 * b / a**2 - c1 * b**2 / a**3
    d1 = t0 * boa - d3
    d2 = 0.5 * c1 * b**2 / a**3
    v = u[None, :] * a / b
    res = x0 + d1 * v + d2 * v * v + d3 * (v + 1) * np.log1p(v)
    if np.any(flat):
        # constant scattering power: the cubic with the four end conditions
        rows = flat[:, 0]
        t = u[None, :] / length
        h00, h10 = 2 * t**3 - 3 * t**2 + 1, t**3 - 2 * t**2 + t
        h01, h11 = -2 * t**3 + 3 * t**2, t**3 - t**2
        res[rows] = (h00 * x0[rows] + h10 * length * t0[rows] + h01 * x2[rows] + h11 * length * t2[rows])
    res[:, 0] = x0[:, 0]
    res[:, -1] = x2[:, 0]
    return res
