"""A proton CT scanner: tracker planes, gaps, an energy detector and the beam shape.

The study's set-up records the true entry and exit of each proton at the phantom
surfaces with a parallel pencil beam along +z.  A real scanner measures the
proton with tracker planes of finite resolution and material upstream and
downstream of the phantom, the residual energy with a detector of finite
resolution, and the beam is a broad field, a cone from a point source or a
scanned pencil beam.  :class:`Scanner` describes all of that as a frozen,
validated config read from TOML or JSON (:func:`load_scanner`); the transport
(:mod:`ppnn.sim.transport`) simulates it and records what the scanner measures.

Coordinates (mm): the phantom entrance face is ``z = 0`` and its exit face
``z = L``.  Every tracker plane is given by its ``distance_mm`` from the phantom
surface on its side: an upstream plane sits at ``z = -distance_mm``, a
downstream plane at ``z = L + distance_mm``.

Physics in the scanner (documented in ``docs/scanner.md``):

* a tracker plane is a thin scatterer at its centre: the hit is recorded there,
  then the proton receives a Gaussian projected-angle kick of Highland width
  (PDG 2022, "Passage of particles through matter", eq. 34.15) for the plane's
  x/X0 and loses energy by the Bethe stopping power of its material
  (:mod:`ppnn.physics.stopping`) with Bohr straggling; nuclear interactions in the
  planes are neglected (about 5e-4 per 0.4 mm of silicon);
* gaps are vacuum or air (``G4_AIR``): in air every drift segment scatters with
  Highland's width for its length, with the position-angle correlation of a
  continuous medium, and loses energy;
* the measured hit is the true hit plus a Gaussian of sigma ``sigma_p_mm`` per
  coordinate; the energy detector reading is the energy after the last
  downstream plane plus a Gaussian of sigma
  ``sqrt((resolution_percent/100 E)^2 + resolution_MeV^2)``.

Every parameter has its default and unit in the dataclass docstrings below; the
shipped scanners are ``ppnn/sim/scanners/*.toml`` (:data:`SCANNER_NAMES`).
"""

from __future__ import annotations

import json
import math
import os
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from importlib import resources
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from ppnn.core.errors import PhysicsConfigError
from ppnn.physics.materials import MATERIALS, Material
from ppnn.core.constants import HIGHLAND_E0_MeV, HIGHLAND_LOG, PROTON_MASS_MeV
from ppnn.physics.stopping import stopping_power_MeV_per_mm

__all__ = [
    "HIGHLAND_E0_MeV",  # re-exported from ppnn.core.constants
    "TRACKER_MATERIALS",
    "GAP_KINDS",
    "BEAM_KINDS",
    "SCANNER_NAMES",
    "TrackerPlane",
    "EnergyDetector",
    "BeamShape",
    "Scanner",
    "TrackerUncertainty",
    "scanner_material",
    "highland_theta0_rad",
    "load_scanner",
    "scanner_from_dict",
    "extrapolate_to_surface",
    "energy_loss_MeV",
]


#: Materials of tracker planes and gaps that the phantoms do not use.
#: ``G4_Si``: Geant4 G4NistMaterialBuilder (2.33 g/cm3, I = 173 eV); X0 = 9.370 cm
#: (PDG atomic and nuclear properties of silicon: 21.82 g/cm2 / 2.329 g/cm3).
#: ``G4_AIR``: Geant4 (dry air near sea level, 1.20479e-3 g/cm3, I = 85.7 eV, mass fractions
#: C 0.000124, N 0.755268, O 0.231781, Ar 0.012827); X0 = 303.9 m (PDG: 36.62 g/cm2).
TRACKER_MATERIALS: Mapping[str, Material] = MappingProxyType(
    {
        "G4_Si": Material("G4_Si", 2.33, 173.0, {"Si": 1.0}, 93.70),
        "G4_AIR": Material(
            "G4_AIR", 1.20479e-3, 85.7, {"C": 0.000124, "N": 0.755268, "O": 0.231781, "Ar": 0.012827}, 303.9e3
        ),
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
    known = ", ".join([*TRACKER_MATERIALS, *MATERIALS])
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
class Scanner:
    """A proton CT scanner (see the module docstring for coordinates and physics).

    Parameters
    ----------
    name : str, default "ideal"
        Label stored with the tracks.
    description : str, default ""
        Free text (source of the numbers).
    upstream, downstream : tuple of TrackerPlane, default ()
        Tracker planes before the entrance face and after the exit face; each side
        has 0 planes (the true surface values are "measured") or at least 2 (a line
        is fitted through the hits and extrapolated to the surface).  Stored sorted by
        beam order (upstream: far to near; downstream: near to far).
    gap : {"vacuum", "air"}, default "vacuum"
        What fills the space between the first upstream plane and the energy detector
        outside the phantom.
    energy_detector : EnergyDetector, default perfect
        Residual-energy detector just after the last downstream plane.
    beam : BeamShape or None, default None
        None: the pencil beam of :class:`ppnn.sim.transport.SimulationConfig`
        (``spot_sigma_mm``, ``divergence_sigma_rad``), i.e. today's beam.
    """

    name: str = "ideal"
    description: str = ""
    upstream: tuple[TrackerPlane, ...] = ()
    downstream: tuple[TrackerPlane, ...] = ()
    gap: str = "vacuum"
    energy_detector: EnergyDetector = field(default_factory=EnergyDetector)
    beam: BeamShape | None = None

    def __post_init__(self) -> None:
        o = "Scanner"
        if not isinstance(self.name, str) or not self.name:
            raise PhysicsConfigError(f"{o}.name must be a non-empty str, got {self.name!r}")
        if not isinstance(self.description, str):
            raise PhysicsConfigError(f"{o}.description must be a str")
        for side in ("upstream", "downstream"):
            planes = getattr(self, side)
            if isinstance(planes, TrackerPlane) or not isinstance(planes, (tuple, list)):
                raise PhysicsConfigError(f"{o}.{side} must be a list of TrackerPlane")
            if not all(isinstance(p, TrackerPlane) for p in planes):
                raise PhysicsConfigError(f"{o}.{side} must be a list of TrackerPlane")
            if len(planes) == 1:
                raise PhysicsConfigError(
                    f"{o}.{side} has 1 plane: a side needs 0 planes (ideal) or at least 2 (a measured direction)"
                )
            d = sorted(p.distance_mm for p in planes)
            if any(b - a < 1e-3 for a, b in zip(d, d[1:])):
                raise PhysicsConfigError(f"{o}.{side}: two planes at the same distance ({d})")
            for p in planes:
                if p.thickness_mm / 2 >= p.distance_mm:
                    raise PhysicsConfigError(f"{o}.{side}: a plane at {p.distance_mm:g} mm overlaps the phantom")
            order = sorted(planes, key=lambda p: -p.distance_mm if side == "upstream" else p.distance_mm)
            object.__setattr__(self, side, tuple(order))
        if self.gap not in GAP_KINDS:
            raise PhysicsConfigError(f"{o}.gap must be one of {', '.join(GAP_KINDS)}, got {self.gap!r}")
        if not isinstance(self.energy_detector, EnergyDetector):
            raise PhysicsConfigError(f"{o}.energy_detector must be an EnergyDetector")
        if self.beam is not None and not isinstance(self.beam, BeamShape):
            raise PhysicsConfigError(f"{o}.beam must be a BeamShape or None")
        if self.beam is not None and self.beam.kind == "cone" and self.upstream:
            if self.beam.source_distance_mm <= self.upstream[0].distance_mm:
                raise PhysicsConfigError(
                    f"{o}: the cone source at {self.beam.source_distance_mm:g} mm must be upstream of the "
                    f"farthest upstream plane ({self.upstream[0].distance_mm:g} mm)"
                )

    # -- properties
    @property
    def is_ideal(self) -> bool:
        """No tracker planes, a perfect energy detector and the default beam: today's behaviour."""
        return not self.upstream and not self.downstream and self.energy_detector.is_perfect and self.beam is None

    @property
    def has_planes(self) -> bool:
        """True when there is at least one tracker plane."""
        return bool(self.upstream or self.downstream)

    def plane_z_mm(self, thickness_mm: float) -> np.ndarray:
        """(K,) z of every plane in beam order (upstream then downstream) for a phantom of ``thickness_mm``."""
        up = [-p.distance_mm for p in self.upstream]
        down = [thickness_mm + p.distance_mm for p in self.downstream]
        return np.array(up + down, dtype=np.float64)

    def to_json_dict(self) -> dict:
        """JSON-able description (what :func:`scanner_from_dict` reads back)."""
        return {
            "name": self.name,
            "description": self.description,
            "upstream": [p.to_json_dict() for p in self.upstream],
            "downstream": [p.to_json_dict() for p in self.downstream],
            "gap": self.gap,
            "energy_detector": self.energy_detector.to_json_dict(),
            "beam": None if self.beam is None else self.beam.to_json_dict(),
        }

    def tracker_uncertainty(self, energy_in_MeV: float, energy_out_MeV: float) -> TrackerUncertainty:
        """The tracker model of the MLP with tracker uncertainties (Krah et al. 2018) for this scanner.

        Uses the two planes nearest the phantom on each side (pair spacing, distance to
        the surface, the larger sigma_p of the pair) and the Highland angle variance of
        the plane nearest the phantom at ``energy_in_MeV`` (upstream) and ``energy_out_MeV``
        (downstream): that plane scatters the proton after (upstream) or between
        (downstream) the two hits that measure the direction.
        """
        def side(planes: tuple[TrackerPlane, ...], e: float, near_last: bool) -> tuple[float, float, float, float]:
            if not planes:
                return 0.0, 1.0, 0.0, 0.0
            near, far = (planes[-1], planes[-2]) if near_last else (planes[0], planes[1])
            sp = max(near.sigma_p_mm, far.sigma_p_mm)
            th = float(highland_theta0_rad(near.radiation_lengths, e))
            return sp, abs(far.distance_mm - near.distance_mm), near.distance_mm, th * th

        si, di, ei, ti = side(self.upstream, energy_in_MeV, True)
        so, do, eo, to = side(self.downstream, energy_out_MeV, False)
        return TrackerUncertainty(si, di, ei, ti, so, do, eo, to)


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


# --------------------------------------------------------------------------- reading
_TOP_KEYS = {f.name for f in fields(Scanner)}


def _section(owner: str, d: Any, cls: type) -> dict:
    if not isinstance(d, Mapping):
        raise PhysicsConfigError(f"{owner} must be a table/object, got {type(d).__name__}")
    known = {f.name for f in fields(cls)}
    bad = sorted(set(d) - known)
    if bad:
        raise PhysicsConfigError(f"{owner}: unknown key(s) {', '.join(bad)}; known: {', '.join(sorted(known))}")
    return dict(d)


def scanner_from_dict(d: Mapping[str, Any]) -> Scanner:
    """Build a :class:`Scanner` from a parsed TOML/JSON mapping (unknown keys are errors).

    ``upstream`` and ``downstream`` are lists of plane tables; ``energy_detector`` and
    ``beam`` are tables (``beam`` absent: the config's pencil beam).
    """
    top = _section("scanner", d, Scanner)
    kw: dict[str, Any] = {k: top[k] for k in ("name", "description", "gap") if k in top}
    for side in ("upstream", "downstream"):
        planes = top.get(side, [])
        if not isinstance(planes, list):
            raise PhysicsConfigError(f"scanner.{side} must be a list of plane tables")
        out = []
        for i, p in enumerate(planes):
            p = _section(f"scanner.{side}[{i}]", p, TrackerPlane)
            if "distance_mm" not in p:
                raise PhysicsConfigError(f"scanner.{side}[{i}].distance_mm is missing")
            out.append(TrackerPlane(**p))
        kw[side] = tuple(out)
    if "energy_detector" in top:
        kw["energy_detector"] = EnergyDetector(**_section("scanner.energy_detector", top["energy_detector"], EnergyDetector))
    if top.get("beam") is not None:
        b = _section("scanner.beam", top["beam"], BeamShape)
        if "spot_positions_mm" in b:
            b["spot_positions_mm"] = tuple(tuple(p) if isinstance(p, (list, tuple)) else p for p in b["spot_positions_mm"])
        kw["beam"] = BeamShape(**b)
    try:
        return Scanner(**kw)
    except TypeError as exc:  # pragma: no cover - keys were checked above
        raise PhysicsConfigError(f"scanner: {exc}") from None


def _parse(text: str, kind: str, where: str) -> dict:
    try:
        d = tomllib.loads(text) if kind == "toml" else json.loads(text)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
        raise PhysicsConfigError(f"{where}: not valid {kind.upper()}: {exc}") from None
    if not isinstance(d, dict):
        raise PhysicsConfigError(f"{where}: expected a table/object at the top level")
    return d.get("scanner", d) if isinstance(d.get("scanner"), dict) else d


def load_scanner(name_or_path: str | os.PathLike | Scanner | None) -> Scanner:
    """A scanner by shipped name (:data:`SCANNER_NAMES`), or from a ``.toml``/``.json`` file.

    ``None`` gives the ideal scanner.  Errors (unknown name, missing file, bad syntax,
    an unknown key, a bad value) raise :class:`PhysicsConfigError` with one line naming it.
    """
    if name_or_path is None:
        return Scanner()
    if isinstance(name_or_path, Scanner):
        return name_or_path
    s = str(name_or_path)
    if s in SCANNER_NAMES:
        text = resources.files("ppnn.sim.scanners").joinpath(f"{s}.toml").read_text(encoding="utf-8")
        return scanner_from_dict(_parse(text, "toml", f"scanner {s!r}"))
    p = Path(s)
    if p.suffix.lower() not in (".toml", ".json"):
        raise PhysicsConfigError(
            f"--scanner: {s!r} is neither a shipped scanner ({', '.join(SCANNER_NAMES)}) nor a .toml/.json file"
        )
    if not p.is_file():
        raise PhysicsConfigError(f"scanner file {s}: no such file")
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise PhysicsConfigError(f"scanner file {s}: cannot read it: {exc}") from None
    return scanner_from_dict(_parse(text, p.suffix.lower().lstrip("."), f"scanner file {s}"))


# --------------------------------------------------------------------------- measurement helpers
def extrapolate_to_surface(z_planes_mm: np.ndarray, hits_mm: np.ndarray, z_surface_mm: float,
                           sigma_p_mm: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Fit a straight line through hits and extrapolate it to a phantom surface.

    Parameters
    ----------
    z_planes_mm : (K,) float, K >= 2
        Plane positions, mm.
    hits_mm : (N, K) float
        Measured transverse coordinate at each plane, mm.
    z_surface_mm : float
        Depth of the surface, mm.
    sigma_p_mm : (K,) float, optional
        Plane resolutions (weights 1/sigma^2; equal weights when all are 0 or None).

    Returns
    -------
    position_mm, angle_rad : (N,) float64
        The line at ``z_surface_mm`` and its projected angle ``atan(slope)``.
    """
    z = np.asarray(z_planes_mm, dtype=np.float64)
    h = np.asarray(hits_mm, dtype=np.float64)
    if sigma_p_mm is None or not np.any(np.asarray(sigma_p_mm) > 0):
        w = np.ones_like(z)
    else:
        s = np.maximum(np.asarray(sigma_p_mm, dtype=np.float64), 1e-6)
        w = 1.0 / (s * s)
    dz = z - z_surface_mm
    sw, swz, swzz = w.sum(), (w * dz).sum(), (w * dz * dz).sum()
    det = sw * swzz - swz * swz
    swh = h @ w
    swzh = h @ (w * dz)
    slope = (sw * swzh - swz * swh) / det
    pos = (swzz * swh - swz * swzh) / det
    return pos, np.arctan(slope)


def energy_loss_MeV(planes: tuple[TrackerPlane, ...], energy_MeV: np.ndarray | float) -> np.ndarray:
    """Mean energy lost in ``planes`` (beam order) by protons of ``energy_MeV`` entering them, MeV.

    The Bethe stopping power at each plane's entrance energy times its thickness
    (first order: about 0.03 MeV per 0.4 mm of silicon at 200 MeV).
    """
    e = np.array(energy_MeV, dtype=np.float64, copy=True)
    e0 = e.copy()
    for p in planes:
        if p.thickness_mm > 0:
            e = e - stopping_power_MeV_per_mm(np.maximum(e, 1.0), scanner_material(p.material)) * p.thickness_mm
    return e0 - e


def energy_before_MeV(planes: tuple[TrackerPlane, ...], energy_after_MeV: np.ndarray | float) -> np.ndarray:
    """Energy before ``planes`` (beam order) of protons leaving them with ``energy_after_MeV``, MeV.

    Inverse of :func:`energy_loss_MeV` plane by plane, last plane first (two
    fixed-point iterations per plane: exact to < 1e-6 MeV for tracker planes).
    """
    e = np.array(energy_after_MeV, dtype=np.float64, copy=True)
    for p in reversed(planes):
        if p.thickness_mm > 0:
            mat = scanner_material(p.material)
            before = e.copy()
            for _ in range(3):
                before = e + stopping_power_MeV_per_mm(np.maximum(before, 1.0), mat) * p.thickness_mm
            e = before
    return e


def entry_energy_MeV(scanner: Scanner, beam_energy_MeV: float) -> float:
    """Mean kinetic energy at the entrance face of protons of ``beam_energy_MeV``, MeV.

    The beam energy less the mean loss in the upstream planes and, with air gaps, in
    the air from the first plane to the phantom (the estimate of the entry energy that
    the energy-adaptive MLP and CSP use on measured data; the scanner has no entry
    energy measurement).
    """
    e = np.array([float(beam_energy_MeV)])
    air = TRACKER_MATERIALS["G4_AIR"]
    planes = scanner.upstream
    for k, p in enumerate(planes):
        if scanner.gap == "air" and k > 0:
            e = e - stopping_power_MeV_per_mm(e, air) * (planes[k - 1].distance_mm - p.distance_mm)
        e = e - energy_loss_MeV((p,), e)
    if scanner.gap == "air" and planes:
        e = e - stopping_power_MeV_per_mm(e, air) * planes[-1].distance_mm
    return float(e[0])


__all__ += ["energy_before_MeV", "entry_energy_MeV"]
