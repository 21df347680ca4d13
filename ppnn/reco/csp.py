"""Cubic spline path (CSP) after Collins-Fekete et al. 2015 (PMB 60, 5071).

In the (z, x) plane of one transverse direction the path is the cubic Hermite curve

    P(t) = h00(t) P0 + h10(t) T0 + h01(t) P1 + h11(t) T1,   t in [0, 1],

P0 = (z_in, x_in), P1 = (z_out, x_out), T0 = Lambda0 |P1 - P0| (cos theta_in, sin theta_in),
T1 = Lambda1 |P1 - P0| (cos theta_out, sin theta_out), with the Collins-Fekete factors

    Lambda0 = 1.01 + 0.43 (WEPL / R0)^2,   Lambda1 = 0.99 - 0.46 (WEPL / R0)^2,

R0 = CSDA range in water of the beam energy, WEPL the water-equivalent path length
of the track: R(E_in) - R(E_out) from the CSDA range table when energies are
given, else the fixed ``wepl_mm`` of the estimator (default: the geometric
thickness, i.e. a water phantom).  The curve is sampled at the plane depths by
solving z(t) = z_j for t (4 Newton steps on the cubic z(t), started at the
linear fraction; z(t) is monotone for |theta| < 60 deg and Lambda in (0.5, 1.5)).
|P1 - P0| is the distance in the (z, x) plane of this direction (the 3-D
distance differs by < 1e-3 relative for pCT angles).

Range table: ``ppnn.physics.stopping.csda_range_mm(E, G4_WATER)`` (the simulator's own
water, I = 78 eV), recorded in :meth:`CSPEstimator.metadata`.
"""

from __future__ import annotations

import math
import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from numba import njit

from ppnn.core.errors import PhysicsConfigError
from ppnn.physics.materials import get_material
from ppnn.physics.stopping import csda_range_mm
from ppnn.reco.base import check_inputs, check_z, chunk_rows, prepare_out

__all__ = ["CSPEstimator", "lambda_factors", "csda_range_water_mm", "RANGE_TABLE"]

#: the range table of R0 and the per-track WEPL (recorded in the estimator's metadata)
RANGE_TABLE = "ppnn.physics.stopping.csda_range_mm(G4_WATER)"
_WATER = get_material("G4_WATER")


def csda_range_water_mm(energy_MeV: np.ndarray) -> tuple[np.ndarray, str]:
    """CSDA range in water (mm) of protons of kinetic energy ``energy_MeV`` (MeV), and the
    name of the table: :func:`ppnn.physics.stopping.csda_range_mm` for ``G4_WATER``
    (Bethe with I = 78 eV; within 0.5 % of NIST PSTAR's I = 75 eV ranges at 100-230 MeV)."""
    return np.asarray(csda_range_mm(np.asarray(energy_MeV, dtype=np.float64), _WATER), dtype=np.float64), RANGE_TABLE


def lambda_factors(wepl_mm: np.ndarray, r0_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """Collins-Fekete et al. 2015 tangent factors Lambda0, Lambda1 (dimensionless)."""
    q = (np.asarray(wepl_mm, dtype=np.float64) / r0_mm) ** 2
    return 1.01 + 0.43 * q, 0.99 - 0.46 * q


def _csp_rows_py(x_in, th_in, x_out, th_out, lam0, lam1, z, out, s0, s1, iters):  # pragma: no cover
    """Compiled per-track CSP: Hermite curve sampled at z(t) = z_j (Newton), rows s0..s1.

    The loops over planes are innermost (Newton iterations outside them) so that
    they SIMD-vectorise."""
    p = z.size
    length = z[p - 1] - z[0]
    m = p - 2
    target = np.empty(m)
    frac = np.empty(m)
    for j in range(m):
        target[j] = z[j + 1] - z[0]
        frac[j] = target[j] / length
    t = np.empty(m)
    for i in range(s0, s1):
        xa, xb = x_in[i], x_out[i]
        d = math.sqrt(length * length + (xb - xa) * (xb - xa))
        t0z, t0x = lam0[i] * d * math.cos(th_in[i]), lam0[i] * d * math.sin(th_in[i])
        t1z, t1x = lam1[i] * d * math.cos(th_out[i]), lam1[i] * d * math.sin(th_out[i])
        c1, c2, c3 = t0z, 3 * length - 2 * t0z - t1z, -2 * length + t0z + t1z
        for j in range(m):
            t[j] = frac[j]
        for _ in range(iters):
            for j in range(m):
                tj = t[j]
                t[j] = tj - (((c3 * tj + c2) * tj + c1) * tj - target[j]) / ((3 * c3 * tj + 2 * c2) * tj + c1)
        o = out[i]
        o[0] = xa
        o[p - 1] = xb
        for j in range(m):
            tj = min(max(t[j], 0.0), 1.0)
            t2 = tj * tj
            t3 = t2 * tj
            o[j + 1] = ((2 * t3 - 3 * t2 + 1) * xa + (t3 - 2 * t2 + tj) * t0x
                        + (-2 * t3 + 3 * t2) * xb + (t3 - t2) * t1x)


_csp_rows = njit(nogil=True, cache=True, error_model="numpy")(_csp_rows_py)


class CSPEstimator:
    """Cubic spline path with Collins-Fekete Lambda factors.

    Parameters
    ----------
    z_mm : (P,) plane depths in mm.
    energy_MeV : beam kinetic energy (MeV), sets R0.
    wepl_mm : WEPL used when ``predict`` gets no energies (default: the thickness).
    newton_iterations : iterations solving z(t) = z_j (4 reach 1e-13 mm even at
        0.15 rad and WEPL = 0.9 R0; 3 reach 4e-8 mm).
    backend : "numba" (default; compiled per-track kernel on ``threads`` threads) or
        "numpy" (vectorised over chunks of tracks).
    """

    name = "csp"
    accepts_energy = True

    def __init__(self, z_mm: np.ndarray, energy_MeV: float, wepl_mm: float | None = None,
                 newton_iterations: int = 4, *, backend: str | None = None,
                 threads: int | None = None) -> None:
        backend = backend or "numba"
        if backend not in ("numba", "numpy"):
            raise PhysicsConfigError(f"backend: expected 'numba' or 'numpy', got {backend!r}")
        self.backend = backend
        self.threads = int(threads or os.cpu_count() or 1)
        self.z_mm = check_z(z_mm)
        if not (np.isfinite(energy_MeV) and energy_MeV > 0):
            raise PhysicsConfigError(f"energy_MeV: expected a positive energy, got {energy_MeV}")
        self.energy_MeV = float(energy_MeV)
        r0, self.range_table = csda_range_water_mm(np.array([self.energy_MeV]))
        self.r0_mm = float(r0[0])
        thickness = float(self.z_mm[-1] - self.z_mm[0])
        self.wepl_mm = thickness if wepl_mm is None else float(wepl_mm)
        if not (0 <= self.wepl_mm <= self.r0_mm):
            raise PhysicsConfigError(
                f"wepl_mm: expected 0..R0 = {self.r0_mm:.1f} mm, got {self.wepl_mm}"
            )
        self.newton_iterations = int(newton_iterations)

    def track_wepl_mm(self, energy_in_MeV: np.ndarray, energy_out_MeV: np.ndarray) -> np.ndarray:
        """Per-track WEPL = R(E_in) - R(E_out), clipped to [0, R0] (mm)."""
        r_in, _ = csda_range_water_mm(energy_in_MeV)
        r_out, _ = csda_range_water_mm(np.clip(energy_out_MeV, 0.0, None))
        return np.clip(r_in - r_out, 0.0, self.r0_mm)

    def predict(self, x_in_mm, theta_in_rad, x_out_mm, theta_out_rad, *,
                out: np.ndarray | None = None, energy_in_MeV: np.ndarray | None = None,
                energy_out_MeV: np.ndarray | None = None) -> np.ndarray:
        """(N,) inputs -> (N, P) positions in mm; energies (N,) in MeV set per-track WEPL."""
        x_in, th_in, x_out, th_out = check_inputs(x_in_mm, theta_in_rad, x_out_mm, theta_out_rad)
        n, p = x_in.shape[0], self.z_mm.size
        out = prepare_out(out, n, p, np.float64)
        if (energy_in_MeV is None) != (energy_out_MeV is None):
            raise PhysicsConfigError("energy_in_MeV and energy_out_MeV: give both or neither")
        if energy_in_MeV is not None:
            wepl = self.track_wepl_mm(np.asarray(energy_in_MeV), np.asarray(energy_out_MeV))
        else:
            wepl = np.full(n, self.wepl_mm)
        lam0, lam1 = lambda_factors(wepl, self.r0_mm)
        if self.backend == "numba" and n > 0:
            xs = [np.ascontiguousarray(a, dtype=np.float64) for a in (x_in, th_in, x_out, th_out)]
            target = out if out.flags.c_contiguous else np.empty((n, p), dtype=out.dtype)
            nt = max(1, min(self.threads, n // 1024))
            b = np.linspace(0, n, nt + 1).astype(np.int64)

            def work(k: int) -> None:
                _csp_rows(*xs, lam0, lam1, self.z_mm, target, b[k], b[k + 1], self.newton_iterations)

            if nt == 1:
                work(0)
            else:
                with ThreadPoolExecutor(nt) as pool:
                    list(pool.map(work, range(nt)))
            if target is not out:
                out[...] = target
            return out
        z0, z1 = self.z_mm[0], self.z_mm[-1]
        zz = self.z_mm[None, 1:-1]
        frac = (zz - z0) / (z1 - z0)
        step = chunk_rows(p, 8, 4 << 20)
        for s in range(0, n, step):
            e = min(n, s + step)
            xa, xb = x_in[s:e, None].astype(np.float64), x_out[s:e, None].astype(np.float64)
            d = np.hypot(z1 - z0, xb - xa)
            ta, tb = th_in[s:e, None].astype(np.float64), th_out[s:e, None].astype(np.float64)
            t0z, t0x = lam0[s:e, None] * d * np.cos(ta), lam0[s:e, None] * d * np.sin(ta)
            t1z, t1x = lam1[s:e, None] * d * np.cos(tb), lam1[s:e, None] * d * np.sin(tb)
            # z(t) - z0 = c1 t + c2 t^2 + c3 t^3 (Hermite basis expanded)
            L = z1 - z0
            c1 = t0z
            c2 = 3 * L - 2 * t0z - t1z
            c3 = -2 * L + t0z + t1z
            t = np.broadcast_to(frac, (e - s, p - 2)).copy()
            target = zz - z0
            for _ in range(self.newton_iterations):
                g = ((c3 * t + c2) * t + c1) * t - target
                dg = (3 * c3 * t + 2 * c2) * t + c1
                t -= g / dg
            np.clip(t, 0.0, 1.0, out=t)
            t2, t3 = t * t, t * t * t
            h00 = 2 * t3 - 3 * t2 + 1
            h10 = t3 - 2 * t2 + t
            h01 = -2 * t3 + 3 * t2
            h11 = t3 - t2
            out[s:e, 1:-1] = h00 * xa + h10 * t0x + h01 * xb + h11 * t1x
            out[s:e, 0] = x_in[s:e]
            out[s:e, -1] = x_out[s:e]
        return out

    def metadata(self) -> dict:
        """Method, R0, range table and the default WEPL."""
        return {"method": self.name, "energy_MeV": self.energy_MeV, "r0_mm": self.r0_mm,
                "range_table": self.range_table, "default_wepl_mm": self.wepl_mm,
                "backend": self.backend,
                "lambda": "Collins-Fekete et al. 2015: 1.01+0.43 q, 0.99-0.46 q, q=(WEPL/R0)^2"}
