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

The parts (planes, detector, beam, uncertainty, materials) are defined in
:mod:`ppnn.sim.scanner_parts` and re-exported here.
"""

from __future__ import annotations

import json
import os
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from ppnn.core.constants import HIGHLAND_E0_MeV
from ppnn.core.errors import PhysicsConfigError
from ppnn.physics.stopping import stopping_power_MeV_per_mm
from ppnn.sim.scanner_parts import (
    BEAM_KINDS,
    GAP_KINDS,
    SCANNER_NAMES,
    TRACKER_MATERIALS,
    BeamShape,
    EnergyDetector,
    TrackerPlane,
    TrackerUncertainty,
    highland_theta0_rad,
    scanner_material,
)

__all__ = [
    "HIGHLAND_E0_MeV",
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
    "energy_before_MeV",
    "entry_energy_MeV",
]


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
