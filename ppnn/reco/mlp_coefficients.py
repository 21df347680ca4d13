"""Coefficients of the fifth-order polynomial of 1/(beta^2 p^2) used by the MLP.

Schulte et al. (2008, Med. Phys. 35, 4849) approximate the scattering power of
the most likely path by a polynomial in depth u from the entrance plane:

    1/(beta^2(u) p^2(u)) = sum_k a_k u^k,   k = 0..5.

Units inside this package: ``a_k`` in MeV^-2 mm^-k (u in mm).  Published sets are
quoted per cm (MeV^-2 cm^-k); :meth:`MLPCoefficients.from_per_cm` converts with
``a_k[mm] = a_k[cm] * 10**-k`` (u_cm = u_mm / 10, so a_k u_cm^k = a_k 10^-k u_mm^k).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ppnn.core.errors import PhysicsConfigError, TrackSetError
from ppnn.physics.materials import get_material
from ppnn.physics.scattering import inv_beta2p2_MeV2
from ppnn.physics.stopping import csda_energy_after_MeV

__all__ = [
    "csda_inv_beta2p2_MeV2",
    "MLPCoefficients",
    "SCHULTE_200MEV_WATER_PER_CM",
    "WATER_230MEV_PER_CM",
    "schulte_200MeV_water",
    "water_230MeV",
    "builtin_coefficients",
    "fit_mlp_coefficients",
    "coefficients_for",
    "box_coefficients",
    "load_coefficients_json",
    "E0_MEV",
    "X0_WATER_MM",
]

#: Highland/Lynch-Dahl constant E0 as used by Schulte et al. 2008 (13.6 MeV).
E0_MEV: float = 13.6
#: Radiation length of water used by Schulte et al. 2008 and the study (36.1 cm).
X0_WATER_MM: float = 361.0

#: Schulte et al. 2008, Table (200 MeV, water), MeV^-2 cm^-k.  a3 = 1.301e-8
#: (a3 = 1.301e-9 seen in one public code is a typo; REFERENCE.md section 4).
SCHULTE_200MEV_WATER_PER_CM: tuple[float, ...] = (
    7.457e-6, 4.548e-7, -5.777e-8, 1.301e-8, -9.228e-10, 2.687e-11,
)
#: 230 MeV water fit used by a public pRad code (REFERENCE.md section 4), MeV^-2 cm^-k.
WATER_230MEV_PER_CM: tuple[float, ...] = (
    5.77059e-6, 2.74001e-7, -2.49026e-8, 4.63381e-9, -2.65153e-10, 6.22291e-12,
)


@dataclass(frozen=True)
class MLPCoefficients:
    """Scattering-power polynomial and constants of the Schulte MLP.

    Parameters
    ----------
    a : tuple of 6 float
        Polynomial coefficients a_0..a_5 of 1/(beta^2 p^2) in MeV^-2 mm^-k,
        depth u in mm from the entrance plane.
    energy_MeV : float > 0
        Beam kinetic energy the set was made for, in MeV.
    source : str
        Where the set comes from (citation or fit provenance).
    log_factor : bool
        Apply the factor (1 + 0.038 ln(L/X0))^2 per sub-interval (Schulte eq. 8-10).
    depth_range_mm : (float, float)
        Depth interval over which the polynomial was fitted (mm); the MLP refuses a
        geometry outside it.
    e0_MeV, x0_mm : float
        E0 = 13.6 MeV and X0 = 361 mm (water, Schulte et al. 2008).
    """

    a: tuple[float, ...]
    energy_MeV: float
    source: str
    log_factor: bool = True
    depth_range_mm: tuple[float, float] = (0.0, 200.0)
    e0_MeV: float = E0_MEV
    x0_mm: float = X0_WATER_MM

    def __post_init__(self) -> None:
        a = tuple(float(v) for v in self.a)
        if len(a) != 6 or not all(math.isfinite(v) for v in a):
            raise PhysicsConfigError(
                f"MLPCoefficients.a: expected 6 finite floats (a0..a5, MeV^-2 mm^-k), got {self.a!r}"
            )
        object.__setattr__(self, "a", a)
        if not (math.isfinite(self.energy_MeV) and self.energy_MeV > 0):
            raise PhysicsConfigError(
                f"MLPCoefficients.energy_MeV: expected a positive energy in MeV, got {self.energy_MeV!r}"
            )
        if not (self.e0_MeV > 0 and self.x0_mm > 0):
            raise PhysicsConfigError(
                f"MLPCoefficients.e0_MeV/x0_mm: expected positive values, got {self.e0_MeV}, {self.x0_mm}"
            )
        lo, hi = (float(v) for v in self.depth_range_mm)
        if not (math.isfinite(lo) and math.isfinite(hi) and hi > lo):
            raise PhysicsConfigError(
                f"MLPCoefficients.depth_range_mm: expected (lo, hi) with hi > lo, got {self.depth_range_mm!r}"
            )
        object.__setattr__(self, "depth_range_mm", (lo, hi))
        object.__setattr__(self, "log_factor", bool(self.log_factor))

    @classmethod
    def from_per_cm(cls, a_per_cm: tuple[float, ...], **kwargs: Any) -> "MLPCoefficients":
        """Build from coefficients in MeV^-2 cm^-k (a_k[mm] = a_k[cm] * 10**-k)."""
        a = tuple(float(v) * 10.0 ** (-k) for k, v in enumerate(a_per_cm))
        return cls(a=a, **kwargs)

    def per_cm(self) -> tuple[float, ...]:
        """The coefficients in MeV^-2 cm^-k (as published)."""
        return tuple(v * 10.0**k for k, v in enumerate(self.a))

    def with_log_factor(self, log_factor: bool) -> "MLPCoefficients":
        """A copy with the log factor switched on or off."""
        d = self.to_json_dict()
        d["log_factor"] = bool(log_factor)
        return MLPCoefficients.from_json_dict(d)

    def evaluate(self, u_mm: np.ndarray) -> np.ndarray:
        """1/(beta^2 p^2) in MeV^-2 at depths ``u_mm`` (mm from the entrance)."""
        return np.polynomial.polynomial.polyval(np.asarray(u_mm, dtype=np.float64), self.a)

    def to_json_dict(self) -> dict[str, Any]:
        """JSON-able dict (coefficients in MeV^-2 mm^-k, units stated)."""
        return {
            "a_MeV-2_mm-k": list(self.a),
            "energy_MeV": self.energy_MeV,
            "source": self.source,
            "log_factor": self.log_factor,
            "depth_range_mm": list(self.depth_range_mm),
            "e0_MeV": self.e0_MeV,
            "x0_mm": self.x0_mm,
        }

    @classmethod
    def from_json_dict(cls, d: dict[str, Any]) -> "MLPCoefficients":
        """Inverse of :meth:`to_json_dict`."""
        try:
            return cls(
                a=tuple(d["a_MeV-2_mm-k"]),
                energy_MeV=float(d["energy_MeV"]),
                source=str(d.get("source", "json")),
                log_factor=bool(d.get("log_factor", True)),
                depth_range_mm=tuple(d.get("depth_range_mm", (0.0, 200.0))),
                e0_MeV=float(d.get("e0_MeV", E0_MEV)),
                x0_mm=float(d.get("x0_mm", X0_WATER_MM)),
            )
        except (KeyError, TypeError) as exc:
            raise PhysicsConfigError(f"MLP coefficients JSON: missing or bad field {exc}") from exc


def schulte_200MeV_water(log_factor: bool = True) -> MLPCoefficients:
    """Schulte et al. 2008 fit for 200 MeV protons in water (fitted over 0-20 cm)."""
    return MLPCoefficients.from_per_cm(
        SCHULTE_200MEV_WATER_PER_CM,
        energy_MeV=200.0,
        source="Schulte et al. 2008, Med. Phys. 35, 4849 (200 MeV, water)",
        log_factor=log_factor,
    )


def water_230MeV(log_factor: bool = True) -> MLPCoefficients:
    """230 MeV water fit of a public pRad code (REFERENCE.md section 4), 0-20 cm."""
    return MLPCoefficients.from_per_cm(
        WATER_230MEV_PER_CM,
        energy_MeV=230.0,
        source="230 MeV water fit of a public pRad code (REFERENCE.md section 4)",
        log_factor=log_factor,
    )


def builtin_coefficients(energy_MeV: float, *, log_factor: bool = True,
                         tolerance_MeV: float = 0.5) -> MLPCoefficients:
    """The built-in water set for ``energy_MeV`` (200 or 230 MeV).

    Raises
    ------
    PhysicsConfigError
        If no built-in set lies within ``tolerance_MeV``; calibrate with
        ``python -m ppnn calibrate-mlp`` instead.
    """
    for maker in (schulte_200MeV_water, water_230MeV):
        c = maker(log_factor)
        if abs(c.energy_MeV - float(energy_MeV)) <= tolerance_MeV:
            return c
    raise PhysicsConfigError(
        f"no built-in MLP coefficients for energy_MeV={energy_MeV} (built in: 200, 230 MeV); "
        "fit them from a water track set with `python -m ppnn calibrate-mlp`"
    )


def _select_planes(z_mm: np.ndarray, step_mm: float) -> np.ndarray:
    """Indices of the planes nearest to z0, z0 + step, ..., up to the exit plane."""
    z0, z1 = z_mm[0], z_mm[-1]
    targets = z0 + step_mm * np.arange(int(np.floor((z1 - z0) / step_mm + 1e-9)) + 1)
    idx = np.abs(z_mm[None, :] - targets[:, None]).argmin(axis=1)
    return np.unique(idx)


def fit_mlp_coefficients(
    z_mm: Any,
    mean_inv_beta2p2_MeV2: np.ndarray | None = None,
    step_mm: float = 5.0,
    *,
    energy_MeV: float | None = None,
    source: str = "fit to simulated mean 1/(beta^2 p^2)",
    log_factor: bool = True,
) -> MLPCoefficients:
    """Fit the fifth-order polynomial to the mean 1/(beta^2 p^2) at ``step_mm`` intervals.

    The study's recalibration: the mean of 1/(beta^2 p^2) over the protons reaching
    each depth, sampled every 5 mm, fitted by least squares with a degree-5
    polynomial in the depth from the entrance plane.

    Parameters
    ----------
    z_mm : (P,) float array of plane depths in mm, or a TrackSet (then
        ``mean_inv_beta2p2_MeV2`` and ``energy_MeV`` are read from it).
    mean_inv_beta2p2_MeV2 : (P,) float array in MeV^-2.
    step_mm : float > 0, sampling interval of the fit (5 mm in the study).
    energy_MeV : beam energy recorded in the result (required for arrays).

    Returns
    -------
    MLPCoefficients with ``a`` in MeV^-2 mm^-k, ``depth_range_mm`` the fitted span.
    """
    if hasattr(z_mm, "z_mm") and mean_inv_beta2p2_MeV2 is None:
        ts = z_mm
        mean_inv_beta2p2_MeV2 = ts.mean_inv_beta2p2_MeV2
        if mean_inv_beta2p2_MeV2 is None:
            raise TrackSetError(
                "track set has no dataset mean_inv_beta2p2_MeV2: simulate with a version that "
                "records it to calibrate the MLP"
            )
        if energy_MeV is None:
            energy_MeV = float(ts.meta.energy_MeV)
        z_mm = ts.z_mm
    z = np.asarray(z_mm, dtype=np.float64)
    f = np.asarray(mean_inv_beta2p2_MeV2, dtype=np.float64)
    if z.ndim != 1 or f.shape != z.shape:
        raise TrackSetError(
            f"mean_inv_beta2p2_MeV2: expected shape {z.shape} matching z_mm, got {f.shape}"
        )
    if not (step_mm > 0):
        raise PhysicsConfigError(f"step_mm: expected > 0, got {step_mm}")
    if energy_MeV is None:
        raise PhysicsConfigError("energy_MeV: required when fitting from arrays")
    idx = _select_planes(z, step_mm)
    u, y = z[idx] - z[0], f[idx]
    if not (np.all(np.isfinite(y)) and np.all(y > 0)):
        raise TrackSetError(
            "mean_inv_beta2p2_MeV2: expected finite positive values at the fitted planes, "
            f"found {y[~(np.isfinite(y) & (y > 0))][:5]}"
        )
    if idx.size < 6:
        raise TrackSetError(
            f"mean_inv_beta2p2_MeV2: need at least 6 sampled planes for a degree-5 fit, got {idx.size}"
        )
    # Fit on a scaled domain for conditioning, then convert to u-power coefficients.
    poly = np.polynomial.Polynomial.fit(u, y, 5)
    a = poly.convert(domain=[-1, 1], window=[-1, 1]).coef
    a = np.pad(a, (0, 6 - a.size))
    return MLPCoefficients(
        a=tuple(float(v) for v in a),
        energy_MeV=float(energy_MeV),
        source=f"{source} (degree 5, {idx.size} planes every {step_mm:g} mm)",
        log_factor=log_factor,
        depth_range_mm=(0.0, float(u[-1])),
    )


def load_coefficients_json(path: str) -> MLPCoefficients:
    """Read an MLPCoefficients JSON file written by ``calibrate-mlp``."""
    try:
        with open(path, encoding="utf-8") as fh:
            d = json.load(fh)
    except (OSError, json.JSONDecodeError) as exc:
        raise PhysicsConfigError(f"{path}: cannot read MLP coefficients JSON: {exc}") from None
    return MLPCoefficients.from_json_dict(d.get("coefficients", d))


def csda_inv_beta2p2_MeV2(z_mm: np.ndarray, energy_MeV: float) -> np.ndarray:
    """1/(beta^2 p^2) in MeV^-2 at each depth for a proton slowing down in water (CSDA).

    Parameters
    ----------
    z_mm : (P,) plane depths in mm (depth from the first plane).
    energy_MeV : kinetic energy at the first plane, MeV.

    Returns
    -------
    (P,) float64, MeV^-2.  Refuses depths where the proton has stopped.
    """
    z = np.asarray(z_mm, dtype=np.float64)
    t = csda_energy_after_MeV(float(energy_MeV), z - z[0], get_material("G4_WATER"))
    if not np.all(t > 0):
        raise PhysicsConfigError(f"MLP calibration: a {energy_MeV:g} MeV proton stops in water before "
                                 f"{z[-1] - z[0]:g} mm (CSDA)")
    return np.asarray(inv_beta2p2_MeV2(t), dtype=np.float64)


def box_coefficients(energy_MeV: float, z_mm: np.ndarray, *, log_factor: bool = True) -> MLPCoefficients:
    """The MLP coefficients for paths anywhere inside the box of planes ``z_mm`` (mm; an object in air, whose
    hull segments may span the whole box): the built-in water set for the energy where its depth range
    covers the box (``ctp404-air``: 200 mm), else a fit to 1/(beta^2 p^2) of the CSDA energy in water over
    the box at about 5 mm steps, the last at the exit plane (``spiral-rods``: 220 mm, ``forbild-head``: 256 mm;
    rule 4 of :func:`coefficients_for`).  Fewer than 2 planes -> :class:`PhysicsConfigError`."""
    z = np.asarray(z_mm, dtype=np.float64)
    if z.ndim != 1 or z.size < 2:
        raise PhysicsConfigError(f"box_coefficients: expected (P,) plane depths, P >= 2, got shape {z.shape}")
    span = float(z[-1] - z[0])
    try:
        c = builtin_coefficients(energy_MeV, log_factor=log_factor)
        if c.depth_range_mm[1] >= span - 1e-6:
            return c
    except PhysicsConfigError:
        pass
    step = span / max(6, round(span / 5.0))
    return fit_mlp_coefficients(z, csda_inv_beta2p2_MeV2(z, energy_MeV), step, energy_MeV=energy_MeV,
                                source="fit to 1/(beta^2 p^2) of the CSDA energy in water over the box",
                                log_factor=log_factor)


def coefficients_for(energy_MeV: float, *, phantom: dict | None = None,
                     z_mm: np.ndarray | None = None,
                     mean_inv_beta2p2_MeV2: np.ndarray | None = None,
                     path: str | None = None, log_factor: bool = True
                     ) -> tuple[MLPCoefficients, str]:
    """The MLP calibration policy; returns the coefficients and a note saying which rule applied.

    1. an explicit JSON file (``--mlp-coeffs``);
    2. the built-in water set for the beam energy (200 MeV: Schulte 2008; 230 MeV:
       the pRad water fit) - for any phantom: the slab phantom uses the 230 MeV
       *water* calibration, as the study did (the MLP assumes a homogeneous water
       medium);
    3. a water track set carrying ``mean_inv_beta2p2_MeV2``: fitted from it (5 mm steps);
    4. otherwise, with the plane depths known, fitted to 1/(beta^2 p^2) of the CSDA energy
       in water at each depth (:func:`csda_inv_beta2p2_MeV2`, the stopping powers of
       ``ppnn.physics.stopping``; the MLP is a water model, so a non-water phantom is
       calibrated as water of the same thickness, as the study does for the slab);
    5. otherwise an error asking for ``calibrate-mlp``.
    """
    if path is not None:
        c = load_coefficients_json(path)
        return c.with_log_factor(log_factor), f"from file {path}"
    try:
        return builtin_coefficients(energy_MeV, log_factor=log_factor), "built-in water set for the beam energy"
    except PhysicsConfigError:
        slabs = (phantom or {}).get("slabs", [])
        water = bool(slabs) and all(s.get("material") == "G4_WATER" for s in slabs)
        if water and mean_inv_beta2p2_MeV2 is not None and z_mm is not None:
            c = fit_mlp_coefficients(z_mm, mean_inv_beta2p2_MeV2, 5.0, energy_MeV=energy_MeV,
                                     source="fit to this track set's mean 1/(beta^2 p^2)",
                                     log_factor=log_factor)
            return c, "fitted from this water track set (no built-in set for the energy)"
        if z_mm is None:
            raise
        c = fit_mlp_coefficients(z_mm, csda_inv_beta2p2_MeV2(z_mm, energy_MeV), 5.0, energy_MeV=energy_MeV,
                                 source="fit to 1/(beta^2 p^2) of the CSDA energy in water (stopping powers)",
                                 log_factor=log_factor)
        return c, "fitted from the stopping powers (CSDA energy in water; the set has no 1/(beta^2 p^2) record)"
