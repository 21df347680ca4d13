"""The parts of a proton CT scanner: tracker planes, the energy detector, the beam shape, the tracker uncertainty.

Frozen, validated dataclasses (lengths in mm, energies in MeV, angles in rad; invalid
values raise :class:`ppnn.core.errors.PhysicsConfigError`), the materials of planes and
gaps, and Highland's width of a thin scatterer.  :class:`ppnn.sim.scanner.Scanner`
assembles them; see that module for the coordinates and the physics.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from types import MappingProxyType
from typing import Any

import numpy as np

from ppnn.core.constants import HIGHLAND_E0_MeV, HIGHLAND_LOG, PROTON_MASS_MeV
from ppnn.core.errors import PhysicsConfigError
from ppnn.physics.materials import MATERIALS, Material

__all__ = [
    "TRACKER_MATERIALS",
    "GAP_KINDS",
    "BEAM_KINDS",
    "SCANNER_NAMES",
    "TrackerPlane",
    "EnergyDetector",
    "BeamShape",
    "TrackerUncertainty",
    "scanner_material",
    "highland_theta0_rad",
]


#: Materials of tracker planes and gaps that the phantoms do not use.
#: ``G4_Si``: Geant4 G4NistMaterialBuilder (2.33 g/cm3, I = 173 eV); X0 = 9.370 cm
#: (PDG atomic and nuclear properties of silicon: 21.82 g/cm2 / 2.329 g/cm3).
#: ``G4_AIR``: Geant4 (dry air near sea level, 1.20479e-3 g/cm3, I = 85.7 eV, mass fractions
#: C 0.000124, N 0.755268, O 0.231781, Ar 0.012827); X0 = 303.9 m (PDG: 36.62 g/cm2).
TRACKER_MATERIALS: Mapping[str, Material] = MappingProxyType(
    {
        "G4_Si": Material("G4_Si", 2.33, 173.0, {"Si": 1.0}, 93.70),
        "G4_AIR": MATERIALS["G4_AIR"],  # one entry: ppnn.physics.materials
    }
)

GAP_KINDS = ("vacuum", "air")  #: values of :attr:`Scanner.gap`
BEAM_KINDS = ("pencil", "parallel", "cone", "scanned")  #: values of :attr:`BeamShape.kind`
#: shipped scanners (``ppnn/sim/scanners/<name>.toml``)
SCANNER_NAMES = ("ideal", "silicon-strip", "thick-tracker")


def scanner_material(name: str) -> Material:
    """A material by name: :data:`TRACKER_MATERIALS` or the phantom materials; else one line naming the known ones."""
    if name in TRACKER_MATERIALS:
        return TRACKER_MATERIALS[name]
    if name in MATERIALS:
        return MATERIALS[name]
    known = ", ".join(dict.fromkeys([*TRACKER_MATERIALS, *MATERIALS]))
    raise PhysicsConfigError(f"unknown tracker material {name!r}; known materials: {known}")


def highland_theta0_rad(x_over_X0: np.ndarray | float, energy_MeV: np.ndarray | float) -> np.ndarray:
    """Highland width of the projected scattering angle, rad (PDG 2022 eq. 34.15, charge 1).

    ``theta0 = 13.6 MeV / (beta c p) sqrt(x/X0) (1 + 0.038 ln(x / (X0 beta^2)))``.

    Parameters
    ----------
    x_over_X0 : float or array >= 0
        Thickness in radiation lengths (0 gives 0).
    energy_MeV : float or array > 0
        Proton kinetic energy, MeV.
    """
    t = np.asarray(x_over_X0, dtype=np.float64)
    e = np.asarray(energy_MeV, dtype=np.float64)
    pv = e * (e + 2 * PROTON_MASS_MeV) / (e + PROTON_MASS_MeV)  # beta c p, MeV
    beta2 = e * (e + 2 * PROTON_MASS_MeV) / (e + PROTON_MASS_MeV) ** 2
    safe = np.where(t > 0, t, 1.0)
    th = HIGHLAND_E0_MeV / pv * np.sqrt(safe) * (1 + HIGHLAND_LOG * np.log(safe / beta2))
    return np.where(t > 0, np.maximum(th, 0.0), 0.0)


def _num(owner: str, name: str, v: Any, *, lo: float | None = 0.0, strict: bool = False,
         hi: float | None = None) -> float:
    """One validated finite number (``lo`` <= v, or < v when ``strict``; v <= ``hi``)."""
    if isinstance(v, bool):
        raise PhysicsConfigError(f"{owner}.{name} must be a number, got {v!r}")
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise PhysicsConfigError(f"{owner}.{name} must be a number, got {v!r}") from None
    if not math.isfinite(f):
        raise PhysicsConfigError(f"{owner}.{name} must be finite, got {v!r}")
    if lo is not None and (f <= lo if strict else f < lo):
        raise PhysicsConfigError(f"{owner}.{name} must be {'>' if strict else '>='} {lo:g}, got {f:g}")
    if hi is not None and f > hi:
        raise PhysicsConfigError(f"{owner}.{name} must be <= {hi:g}, got {f:g}")
    return f


@dataclass(frozen=True)
class TrackerPlane:
    """One x-y tracker plane (measures both transverse coordinates).

    Parameters
    ----------
    distance_mm : float > 0
        Distance of the plane's centre from the phantom surface on its side, mm
        (upstream: before the entrance face; downstream: after the exit face).  No default.
    sigma_p_mm : float >= 0, default 0
        Position resolution per coordinate (Gaussian sigma), mm.  A strip detector
        of pitch p with binary read-out has p / sqrt(12).
    material : str, default "G4_Si"
        Material of the plane (:func:`scanner_material`).
    thickness_mm : float >= 0, default 0
        Physical thickness, mm (0: no material).  Give this or ``x_over_X0``.
    x_over_X0 : float >= 0, optional
        Material budget in radiation lengths of ``material``; sets ``thickness_mm = x_over_X0 X0``
        (both may be given when they agree; the stored form is ``thickness_mm``, this field
        becomes None and :attr:`radiation_lengths` gives x/X0).
    """

    distance_mm: float
    sigma_p_mm: float = 0.0
    material: str = "G4_Si"
    thickness_mm: float = 0.0
    x_over_X0: float | None = None

    def __post_init__(self) -> None:
        o = "TrackerPlane"
        object.__setattr__(self, "distance_mm", _num(o, "distance_mm", self.distance_mm, strict=True, hi=1e5))
        object.__setattr__(self, "sigma_p_mm", _num(o, "sigma_p_mm", self.sigma_p_mm, hi=100.0))
        if not isinstance(self.material, str):
            raise PhysicsConfigError(f"{o}.material must be a material name, got {self.material!r}")
        mat = scanner_material(self.material)
        t = _num(o, "thickness_mm", self.thickness_mm, hi=100.0)
        if self.x_over_X0 is not None:
            x = _num(o, "x_over_X0", self.x_over_X0, hi=0.5)
            if t > 0 and abs(t - x * mat.X0_mm) > 1e-9 * max(1.0, t):
                raise PhysicsConfigError(
                    f"{o}: give thickness_mm or x_over_X0, not both ({t:g} mm of {self.material} is "
                    f"x/X0 = {t / mat.X0_mm:.4g}, not {x:g})"
                )
            if t == 0:
                t = x * mat.X0_mm
            object.__setattr__(self, "x_over_X0", None)  # normalised: thickness_mm is the stored form
        object.__setattr__(self, "thickness_mm", t)
        if t / mat.X0_mm > 0.5:
            raise PhysicsConfigError(f"{o}: {t:g} mm of {self.material} is more than 0.5 X0 (not a tracker plane)")

    @property
    def radiation_lengths(self) -> float:
        """x/X0 of the plane (dimensionless)."""
        return self.thickness_mm / scanner_material(self.material).X0_mm

    def to_json_dict(self) -> dict:
        """JSON-able description (thickness and x/X0 both stated)."""
        return {"distance_mm": self.distance_mm, "sigma_p_mm": self.sigma_p_mm, "material": self.material,
                "thickness_mm": self.thickness_mm, "x_over_X0": self.radiation_lengths}


@dataclass(frozen=True)
class EnergyDetector:
    """Residual-energy detector just after the last downstream plane.

    Parameters
    ----------
    resolution_percent : float >= 0, default 0
        Relative resolution: sigma = resolution_percent / 100 * E (E the true energy at the detector).
    resolution_MeV : float >= 0, default 0
        Absolute resolution, MeV; combined with the relative one in quadrature.
    """

    resolution_percent: float = 0.0
    resolution_MeV: float = 0.0

    def __post_init__(self) -> None:
        o = "EnergyDetector"
        object.__setattr__(self, "resolution_percent", _num(o, "resolution_percent", self.resolution_percent, hi=50.0))
        object.__setattr__(self, "resolution_MeV", _num(o, "resolution_MeV", self.resolution_MeV, hi=100.0))

    @property
    def is_perfect(self) -> bool:
        """True when the detector measures the energy exactly."""
        return self.resolution_percent == 0.0 and self.resolution_MeV == 0.0

    def sigma_MeV(self, energy_MeV: np.ndarray | float) -> np.ndarray:
        """Gaussian sigma of a reading at true energy ``energy_MeV``, MeV."""
        e = np.asarray(energy_MeV, dtype=np.float64)
        return np.hypot(self.resolution_percent / 100.0 * e, self.resolution_MeV)

    def to_json_dict(self) -> dict:
        """JSON-able description."""
        return {"resolution_percent": self.resolution_percent, "resolution_MeV": self.resolution_MeV}


@dataclass(frozen=True)
class BeamShape:
    """The beam's phase space, defined at the phantom entrance plane ``z = 0`` as if in vacuum.

    The transport starts each proton at the farthest upstream plane on the straight
    line through the sampled point at ``z = 0`` (a cone: at the source), then
    transports it through the upstream planes to the phantom.

    Parameters
    ----------
    kind : {"pencil", "parallel", "cone", "scanned"}, default "pencil"
        ``pencil``: one Gaussian spot at (0, 0); ``parallel``: a broad beam along +z,
        uniform over ``field_x_mm`` x ``field_y_mm``; ``cone``: a point source
        ``source_distance_mm`` upstream of the entrance face lighting that field
        uniformly; ``scanned``: Gaussian spots at ``spot_positions_mm`` (or on a
        grid of ``spot_spacing_mm`` over the field), proton i in spot i mod n_spots.
    spot_sigma_mm : float >= 0, default 0
        Gaussian sigma of x and y around a spot centre (pencil, scanned) or of the
        source position (cone), mm.
    divergence_sigma_rad : float >= 0, default 0
        Gaussian sigma of the projected angles around the nominal direction, rad (<= 0.5).
    field_x_mm, field_y_mm : float >= 0, default 0
        Full widths of the field at ``z = 0``, mm (parallel, cone, scanned grid).
    source_distance_mm : float > 0, default 0
        Cone only: distance of the point source upstream of the entrance face, mm.
    spot_positions_mm : tuple of (x, y), default ()
        Scanned only: spot centres at ``z = 0``, mm.
    spot_spacing_mm : float >= 0, default 0
        Scanned only, when no positions are given: grid pitch over the field, mm.
    energy_spread_MeV, energy_spread_percent : float >= 0, default 0
        Gaussian sigma of the kinetic energy (absolute, or relative to the beam energy;
        in quadrature when both are given).
    """

    kind: str = "pencil"
    spot_sigma_mm: float = 0.0
    divergence_sigma_rad: float = 0.0
    field_x_mm: float = 0.0
    field_y_mm: float = 0.0
    source_distance_mm: float = 0.0
    spot_positions_mm: tuple[tuple[float, float], ...] = ()
    spot_spacing_mm: float = 0.0
    energy_spread_MeV: float = 0.0
    energy_spread_percent: float = 0.0

    def __post_init__(self) -> None:
        o = "BeamShape"
        if self.kind not in BEAM_KINDS:
            raise PhysicsConfigError(f"{o}.kind must be one of {', '.join(BEAM_KINDS)}, got {self.kind!r}")
        for name, hi in (("spot_sigma_mm", 1e3), ("divergence_sigma_rad", 0.5), ("field_x_mm", 2e3),
                         ("field_y_mm", 2e3), ("source_distance_mm", 1e5), ("spot_spacing_mm", 1e3),
                         ("energy_spread_MeV", 100.0), ("energy_spread_percent", 20.0)):
            object.__setattr__(self, name, _num(o, name, getattr(self, name), hi=hi))
        try:
            spots = tuple((float(p[0]), float(p[1])) for p in self.spot_positions_mm)
            if any(len(p) != 2 for p in self.spot_positions_mm):
                raise ValueError
        except (TypeError, ValueError, IndexError):
            raise PhysicsConfigError(f"{o}.spot_positions_mm must be a list of [x, y] pairs in mm") from None
        if not all(math.isfinite(c) for p in spots for c in p):
            raise PhysicsConfigError(f"{o}.spot_positions_mm must be finite")
        object.__setattr__(self, "spot_positions_mm", spots)
        if self.kind == "cone" and self.source_distance_mm <= 0:
            raise PhysicsConfigError(f"{o}: a cone beam needs source_distance_mm > 0")
        if self.kind in ("parallel", "cone") and (self.field_x_mm <= 0 or self.field_y_mm <= 0):
            raise PhysicsConfigError(f"{o}: a {self.kind} beam needs field_x_mm > 0 and field_y_mm > 0")
        if self.kind == "scanned" and not spots and not (
            self.spot_spacing_mm > 0 and self.field_x_mm >= 0 and self.field_y_mm >= 0
        ):
            raise PhysicsConfigError(f"{o}: a scanned beam needs spot_positions_mm or spot_spacing_mm > 0")
        if self.kind != "scanned" and spots:
            raise PhysicsConfigError(f"{o}.spot_positions_mm is only for kind = 'scanned', not {self.kind!r}")

    def spots_mm(self) -> np.ndarray:
        """(S, 2) spot centres at ``z = 0``, mm (pencil: the origin; others: the origin too)."""
        if self.kind != "scanned":
            return np.zeros((1, 2))
        if self.spot_positions_mm:
            return np.asarray(self.spot_positions_mm, dtype=np.float64)
        def axis(width: float) -> np.ndarray:
            n = int(math.floor(width / self.spot_spacing_mm + 1e-9))
            return (np.arange(n + 1) - n / 2.0) * self.spot_spacing_mm
        gx, gy = np.meshgrid(axis(self.field_x_mm), axis(self.field_y_mm), indexing="xy")
        return np.column_stack([gx.ravel(), gy.ravel()])

    def energy_sigma_MeV(self, energy_MeV: float) -> float:
        """Gaussian sigma of the beam energy around ``energy_MeV``, MeV."""
        return math.hypot(self.energy_spread_MeV, self.energy_spread_percent / 100.0 * energy_MeV)

    def to_json_dict(self) -> dict:
        """JSON-able description."""
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["spot_positions_mm"] = [list(p) for p in self.spot_positions_mm]
        return d


@dataclass(frozen=True)
class TrackerUncertainty:
    """Measurement model of the entry and exit vectors (x, theta) for the tracker-aware MLP.

    Parameters (``_in``: upstream pair, ``_out``: downstream pair)
    ----------
    sigma_p_in_mm, sigma_p_out_mm : float >= 0
        Position resolution of each plane of the pair, mm.
    spacing_in_mm, spacing_out_mm : float > 0
        Distance between the two planes of the pair, mm.
    distance_in_mm, distance_out_mm : float >= 0
        Distance from the plane nearest the phantom to the phantom surface, mm.
    scatter_in_rad2, scatter_out_rad2 : float >= 0
        Variance of the projected-angle kick in the plane nearest the phantom, rad^2.
    """

    sigma_p_in_mm: float
    spacing_in_mm: float
    distance_in_mm: float
    scatter_in_rad2: float
    sigma_p_out_mm: float
    spacing_out_mm: float
    distance_out_mm: float
    scatter_out_rad2: float

    def __post_init__(self) -> None:
        o = "TrackerUncertainty"
        for f in fields(self):
            strict = f.name.startswith("spacing")
            object.__setattr__(self, f.name, _num(o, f.name, getattr(self, f.name), strict=strict))

    def tracker_covariances(self) -> tuple[np.ndarray, np.ndarray]:
        """(2, 2) covariances of (x, theta) measured at the near plane, upstream and downstream.

        Upstream: x at the near plane, theta = (x_near - x_far)/d, so
        ``sigma_p^2 [[1, 1/d], [1/d, 2/d^2]]`` plus the kick of the near plane on theta;
        downstream: x at the near plane, theta = (x_far - x_near)/d: the off-diagonal
        term changes sign (Krah et al. 2018, PMB 63 135013, eqs. 14-15).
        """
        def cov(sp: float, d: float, kick: float, sign: float) -> np.ndarray:
            s2 = sp * sp
            return np.array([[s2, sign * s2 / d], [sign * s2 / d, 2 * s2 / (d * d) + kick]])

        return (cov(self.sigma_p_in_mm, self.spacing_in_mm, self.scatter_in_rad2, 1.0),
                cov(self.sigma_p_out_mm, self.spacing_out_mm, self.scatter_out_rad2, -1.0))

    def to_json_dict(self) -> dict:
        """JSON-able description."""
        return {f.name: getattr(self, f.name) for f in fields(self)}
