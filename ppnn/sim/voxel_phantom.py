"""3-D voxel phantoms: analytic primitives of the project's materials rasterised to a voxel grid.

A phantom is a list of primitives (:class:`Box`, :class:`Cylinder`, :class:`Sphere`,
:class:`Bars` - a line-pair group - and the image primitives of :mod:`ppnn.sim.label_map`:
the FORBILD head in 2-D and 3-D, a CT image, a CT series) painted in order onto a grid filled with a
``background`` material; a voxel takes the material of the last primitive that
contains its centre.  The beam runs along +z and crosses the phantom from
``z = 0`` (entrance) to ``z = thickness_mm`` (exit), as in the slab phantoms of
:mod:`ppnn.sim.phantom`; x and y are lateral.

Coordinates are those of the *object frame*: a CT scan rotates the object by an
angle ``phi`` about the axis parallel to y through ``rotation_center_mm`` (x, z); a
point ``P`` of the object appears in the beam frame at ``c + R(phi) (P - c)``
(:func:`object_to_beam`, :func:`beam_to_object`).  The transport
(:mod:`ppnn.sim.voxel_transport`) looks the material up in the object frame, so one
grid serves every angle; a CT phantom's grid therefore covers the disc swept by the
beam region (the background fills it).

A grid without a y range (``y_range_mm = None``) has one voxel layer that extends
to +-infinity in y (an object invariant along y: a 2-D slice phantom); with one, the
primitives are painted at every layer's y (3-D objects: ``ctp404-3d``, ``forbild-head-3d``,
a CT series) and the transport looks materials up in (x, y, z).  Points
outside the grid take the material of the nearest edge voxel (the grid's edges
extend to infinity), which makes a water box wider than the beam behave like the
laterally infinite slabs of the slab simulator.

Shipped phantoms are TOML files under ``ppnn/sim/phantoms/`` (:func:`load_phantom`,
:data:`SHIPPED_PHANTOMS`); the format is documented in ``docs/imaging.md``.
"""

from __future__ import annotations

import json
import math
import os
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from ppnn.core.errors import PhysicsConfigError
from ppnn.physics.materials import get_material
from ppnn.sim.ct_phantom import CTImage, CTSeries, is_dicom_source
from ppnn.sim.forbild_head import ForbildHead
from ppnn.sim.forbild_head3d import ForbildHead3D
from ppnn.sim.label_map import ImagePrimitive

__all__ = [
    "Box",
    "Cylinder",
    "Sphere",
    "Bars",
    "Primitive",
    "VoxelPhantom",
    "VoxelGrid",
    "rasterise",
    "load_phantom",
    "load_phantom_file",
    "ct_image_phantom",
    "ct_series_phantom",
    "CT_SERIES_PREFIX",
    "shipped_phantom_names",
    "object_to_beam",
    "beam_to_object",
    "MAX_MATERIALS",
]

#: materials per phantom (the kernel stores material indices as uint8)
MAX_MATERIALS = 255
#: a phantom name ``ct-series:FOLDER`` is the folder's DICOM series as a 3-D phantom (:func:`ct_series_phantom`)
CT_SERIES_PREFIX = "ct-series:"
#: air beyond a CT image or series on every side, mm
_CT_MARGIN_MM = 5.0
_AXES = ("x", "y", "z")


def _vec3(name: str, v: Any) -> tuple[float, float, float]:
    try:
        t = tuple(float(a) for a in v)
    except (TypeError, ValueError):
        raise PhysicsConfigError(f"{name} must be 3 numbers (x, y, z) in mm, got {v!r}") from None
    if len(t) != 3 or not all(math.isfinite(a) for a in t):
        raise PhysicsConfigError(f"{name} must be 3 finite numbers (x, y, z) in mm, got {v!r}")
    return t  # type: ignore[return-value]


def _positive(name: str, v: Any, *, allow_inf: bool = False) -> float:
    if v is None and allow_inf:  # JSON has no inf: None stands for an infinite size
        return math.inf
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise PhysicsConfigError(f"{name} must be a number, got {v!r}") from None
    if not (f > 0 and (math.isfinite(f) or (allow_inf and f == math.inf))):
        raise PhysicsConfigError(f"{name} must be > 0 mm{' (or inf)' if allow_inf else ''}, got {v!r}")
    return f


def _material(name: str, v: Any) -> str:
    if not isinstance(v, str):
        raise PhysicsConfigError(f"{name} must be a material name, got {v!r}")
    get_material(v)  # unknown name -> PhysicsConfigError listing the known ones
    return v


@dataclass(frozen=True)
class Box:
    """Axis-aligned box: ``material``, ``center_mm`` (x, y, z) and ``size_mm`` (sx, sy, sz), mm.

    A size may be ``inf`` (an infinite slab along that axis).  ``label`` names the
    region for the figures of merit (e.g. ``"edge"``).
    """

    material: str
    center_mm: tuple[float, float, float]
    size_mm: tuple[float, float, float]
    label: str = ""

    def __post_init__(self) -> None:
        _material("Box.material", self.material)
        object.__setattr__(self, "center_mm", _vec3("Box.center_mm", self.center_mm))
        if not isinstance(self.size_mm, Sequence) or len(self.size_mm) != 3:
            raise PhysicsConfigError(f"Box.size_mm must be 3 sizes (sx, sy, sz) in mm, got {self.size_mm!r}")
        object.__setattr__(self, "size_mm", tuple(_positive("Box.size_mm", s, allow_inf=True) for s in self.size_mm))

    def contains(self, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Boolean mask of the points (object frame, mm) inside the box (faces: half-open)."""
        inside = np.ones(np.broadcast(x, y, z).shape, dtype=bool)
        for c, s, a in zip(self.center_mm, self.size_mm, (x, y, z)):
            if math.isfinite(s):
                inside &= (a >= c - s / 2) & (a < c + s / 2)
        return inside


@dataclass(frozen=True)
class Cylinder:
    """Circular cylinder along ``axis`` ("x", "y" or "z"): ``center_mm``, ``radius_mm``, ``length_mm`` (inf: infinite)."""

    material: str
    center_mm: tuple[float, float, float]
    radius_mm: float
    axis: str = "y"
    length_mm: float = math.inf
    label: str = ""

    def __post_init__(self) -> None:
        _material("Cylinder.material", self.material)
        object.__setattr__(self, "center_mm", _vec3("Cylinder.center_mm", self.center_mm))
        object.__setattr__(self, "radius_mm", _positive("Cylinder.radius_mm", self.radius_mm))
        object.__setattr__(self, "length_mm", _positive("Cylinder.length_mm", self.length_mm, allow_inf=True))
        if self.axis not in _AXES:
            raise PhysicsConfigError(f"Cylinder.axis must be one of x, y, z, got {self.axis!r}")

    def contains(self, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Boolean mask of the points inside the cylinder."""
        k = _AXES.index(self.axis)
        pts = (x, y, z)
        others = [i for i in range(3) if i != k]
        a = pts[others[0]] - self.center_mm[others[0]]
        b = pts[others[1]] - self.center_mm[others[1]]
        # broadcast over all three axes (open grids: the axis' own coordinate is not in a, b)
        inside = np.broadcast_to(a * a + b * b < self.radius_mm**2, np.broadcast(x, y, z).shape)
        if math.isfinite(self.length_mm):
            inside = inside & (np.abs(pts[k] - self.center_mm[k]) < self.length_mm / 2)
        return inside


@dataclass(frozen=True)
class Sphere:
    """Sphere: ``material``, ``center_mm``, ``radius_mm``."""

    material: str
    center_mm: tuple[float, float, float]
    radius_mm: float
    label: str = ""

    def __post_init__(self) -> None:
        _material("Sphere.material", self.material)
        object.__setattr__(self, "center_mm", _vec3("Sphere.center_mm", self.center_mm))
        object.__setattr__(self, "radius_mm", _positive("Sphere.radius_mm", self.radius_mm))

    def contains(self, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Boolean mask of the points inside the sphere."""
        cx, cy, cz = self.center_mm
        return (x - cx) ** 2 + (y - cy) ** 2 + (z - cz) ** 2 < self.radius_mm**2


@dataclass(frozen=True)
class Bars:
    """A line-pair group: ``n_bars`` bars of ``width_mm`` along x separated by gaps of the same width.

    The first bar starts at ``x_start_mm``; the bars span ``z_center_mm +- z_size_mm/2``
    in depth and are infinite in y (a group of ``1 / (2 width)`` line pairs per mm).
    """

    material: str
    x_start_mm: float
    width_mm: float
    n_bars: int
    z_center_mm: float
    z_size_mm: float
    label: str = ""

    def __post_init__(self) -> None:
        _material("Bars.material", self.material)
        object.__setattr__(self, "width_mm", _positive("Bars.width_mm", self.width_mm))
        object.__setattr__(self, "z_size_mm", _positive("Bars.z_size_mm", self.z_size_mm))
        for name in ("x_start_mm", "z_center_mm"):
            v = float(getattr(self, name))
            if not math.isfinite(v):
                raise PhysicsConfigError(f"Bars.{name} must be finite, got {v!r}")
            object.__setattr__(self, name, v)
        if isinstance(self.n_bars, bool) or not isinstance(self.n_bars, int) or self.n_bars < 1:
            raise PhysicsConfigError(f"Bars.n_bars must be a positive int, got {self.n_bars!r}")

    @property
    def line_pairs_per_cm(self) -> float:
        """Spatial frequency of the group, lp/cm (one bar + one gap = one line pair)."""
        return 10.0 / (2.0 * self.width_mm)

    @property
    def x_range_mm(self) -> tuple[float, float]:
        """(first bar's left edge, last bar's right edge), mm."""
        return self.x_start_mm, self.x_start_mm + (2 * self.n_bars - 1) * self.width_mm

    def contains(self, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Boolean mask of the points inside a bar."""
        t = (x - self.x_start_mm) / self.width_mm
        inside = (t >= 0) & (t < 2 * self.n_bars - 1) & (np.floor(t) % 2 == 0)
        return inside & (np.abs(z - self.z_center_mm) < self.z_size_mm / 2) & np.ones_like(y, dtype=bool)


Primitive = Box | Cylinder | Sphere | Bars | ForbildHead | ForbildHead3D | CTImage | CTSeries
_KINDS: dict[str, type] = {"box": Box, "cylinder": Cylinder, "sphere": Sphere, "bars": Bars, "forbild": ForbildHead,
                           "forbild3d": ForbildHead3D, "ct_image": CTImage, "ct_series": CTSeries}


def _range(name: str, v: Any) -> tuple[float, float]:
    try:
        lo, hi = (float(a) for a in v)
    except (TypeError, ValueError):
        raise PhysicsConfigError(f"{name} must be [low, high] in mm, got {v!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and hi > lo):
        raise PhysicsConfigError(f"{name} must be finite with high > low, got {v!r}")
    return lo, hi


@dataclass(frozen=True)
class VoxelPhantom:
    """A voxel phantom described by analytic primitives.

    Parameters
    ----------
    name : str
        Label (stored in the metadata of every output).
    thickness_mm : float > 0
        Beam-frame depth of the exit plane: protons enter at z = 0, exit at this depth.
    voxel_mm : float > 0
        Voxel edge, mm (the same along every axis that has a range; 0.5-1 mm typical).
    background : str
        Material filling the grid where no primitive lies.
    primitives : tuple of Primitive
        Painted in order (a later primitive overrides an earlier one).
    x_range_mm, z_range_mm : (low, high)
        Grid extent in the object frame, mm; ``z_range_mm`` defaults to (0, thickness).
    y_range_mm : (low, high) or None
        None: one voxel layer, infinite along y (a 2-D phantom).
    rotation_center_mm : (x, z)
        Axis of the CT rotation (parallel to y); default (0, thickness/2).
    description : str
        One line for listings.
    """

    name: str
    thickness_mm: float
    voxel_mm: float
    background: str
    primitives: tuple[Primitive, ...] = ()
    x_range_mm: tuple[float, float] = (-100.0, 100.0)
    z_range_mm: tuple[float, float] | None = None
    y_range_mm: tuple[float, float] | None = None
    rotation_center_mm: tuple[float, float] | None = None
    description: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise PhysicsConfigError(f"VoxelPhantom.name must be a non-empty str, got {self.name!r}")
        object.__setattr__(self, "thickness_mm", _positive("VoxelPhantom.thickness_mm", self.thickness_mm))
        object.__setattr__(self, "voxel_mm", _positive("VoxelPhantom.voxel_mm", self.voxel_mm))
        _material("VoxelPhantom.background", self.background)
        prims = tuple(self.primitives)
        for p in prims:
            if not isinstance(p, (Box, Cylinder, Sphere, Bars, ImagePrimitive)):
                raise PhysicsConfigError(f"VoxelPhantom.primitives must hold Box/Cylinder/Sphere/Bars/images, got {p!r}")
        object.__setattr__(self, "primitives", prims)
        object.__setattr__(self, "x_range_mm", _range("VoxelPhantom.x_range_mm", self.x_range_mm))
        zr = (0.0, self.thickness_mm) if self.z_range_mm is None else _range("VoxelPhantom.z_range_mm", self.z_range_mm)
        object.__setattr__(self, "z_range_mm", zr)
        if self.y_range_mm is not None:
            object.__setattr__(self, "y_range_mm", _range("VoxelPhantom.y_range_mm", self.y_range_mm))
        c = (0.0, self.thickness_mm / 2) if self.rotation_center_mm is None else tuple(self.rotation_center_mm)
        if len(c) != 2 or not all(math.isfinite(float(a)) for a in c):
            raise PhysicsConfigError(f"VoxelPhantom.rotation_center_mm must be (x, z) in mm, got {c!r}")
        object.__setattr__(self, "rotation_center_mm", (float(c[0]), float(c[1])))
        shape = self.shape
        if math.prod(shape) > 200_000_000:
            raise PhysicsConfigError(f"VoxelPhantom {self.name!r}: grid {shape} has more than 2e8 voxels")
        if len(self.material_names) > MAX_MATERIALS:
            raise PhysicsConfigError(f"VoxelPhantom {self.name!r}: more than {MAX_MATERIALS} materials")
        if not isinstance(self.description, str):
            raise PhysicsConfigError("VoxelPhantom.description must be a str")

    @property
    def material_names(self) -> tuple[str, ...]:
        """Background first, then the primitives' materials in order of first appearance."""
        mats = [m for p in self.primitives for m in (p.materials if isinstance(p, ImagePrimitive) else (p.material,))]
        return tuple(dict.fromkeys([self.background, *mats]))

    @property
    def shape(self) -> tuple[int, int, int]:
        """Grid shape (nz, ny, nx)."""
        d = self.voxel_mm

        def n(r: tuple[float, float]) -> int:
            return max(1, int(round((r[1] - r[0]) / d)))

        ny = 1 if self.y_range_mm is None else n(self.y_range_mm)
        return n(self.z_range_mm), ny, n(self.x_range_mm)

    def to_json_dict(self) -> dict:
        """JSON-able description (round trip with :meth:`from_json_dict`)."""
        prims = []
        for p in self.primitives:
            d = {"kind": next(k for k, t in _KINDS.items() if isinstance(p, t))}
            for f in p.__dataclass_fields__:
                v = getattr(p, f)
                v = [None if a == math.inf else a for a in v] if isinstance(v, tuple) else v
                d[f] = None if v == math.inf else v  # JSON has no inf: None (read back as inf)
            prims.append(d)
        return {
            "name": self.name,
            "description": self.description,
            "thickness_mm": self.thickness_mm,
            "voxel_mm": self.voxel_mm,
            "background": self.background,
            "x_range_mm": list(self.x_range_mm),
            "z_range_mm": list(self.z_range_mm),
            "y_range_mm": None if self.y_range_mm is None else list(self.y_range_mm),
            "rotation_center_mm": list(self.rotation_center_mm),
            "primitives": prims,
        }

    @classmethod
    def from_json_dict(cls, d: Mapping[str, Any]) -> VoxelPhantom:
        """Build from a mapping (TOML or JSON); malformed input -> :class:`PhysicsConfigError` naming the field."""
        if not isinstance(d, Mapping):
            raise PhysicsConfigError(f"phantom description must be a table/object, got {type(d).__name__}")
        known = {"name", "description", "thickness_mm", "voxel_mm", "background", "x_range_mm", "z_range_mm",
                 "y_range_mm", "rotation_center_mm", "primitives"}
        extra = set(d) - known
        if extra:
            raise PhysicsConfigError(f"phantom: unknown field(s) {', '.join(sorted(extra))}")
        for k in ("name", "thickness_mm", "voxel_mm", "background"):
            if k not in d:
                raise PhysicsConfigError(f"phantom: missing field {k!r}")
        prims = []
        for i, p in enumerate(d.get("primitives", ())):
            if not isinstance(p, Mapping) or p.get("kind") not in _KINDS:
                raise PhysicsConfigError(f"phantom primitives[{i}]: 'kind' must be one of {', '.join(_KINDS)}")
            kw = {k: v for k, v in p.items() if k != "kind"}
            t = _KINDS[p["kind"]]
            bad = set(kw) - set(t.__dataclass_fields__)
            if bad:
                raise PhysicsConfigError(f"phantom primitives[{i}] ({p['kind']}): unknown field(s) {', '.join(sorted(bad))}")
            try:
                prims.append(t(**kw))
            except TypeError as exc:
                raise PhysicsConfigError(f"phantom primitives[{i}] ({p['kind']}): {exc}") from None
        yr = d.get("y_range_mm")
        return cls(
            name=str(d["name"]), thickness_mm=d["thickness_mm"], voxel_mm=d["voxel_mm"], background=d["background"],
            primitives=tuple(prims), x_range_mm=tuple(d.get("x_range_mm", (-100.0, 100.0))),
            z_range_mm=None if d.get("z_range_mm") is None else tuple(d["z_range_mm"]),
            y_range_mm=None if not yr else tuple(yr),
            rotation_center_mm=None if d.get("rotation_center_mm") is None else tuple(d["rotation_center_mm"]),
            description=str(d.get("description", "")),
        )  # fmt: skip

    def with_voxel(self, voxel_mm: float) -> VoxelPhantom:
        """The same phantom on another voxel size (mm)."""
        return VoxelPhantom(self.name, self.thickness_mm, voxel_mm, self.background, self.primitives, self.x_range_mm,
                            self.z_range_mm, self.y_range_mm, self.rotation_center_mm, self.description)

    def labelled(self, prefix: str = "") -> list[Primitive]:
        """Primitives whose label starts with ``prefix`` (all labelled ones for ``""``)."""
        return [p for p in self.primitives if p.label and p.label.startswith(prefix)]


@dataclass(frozen=True)
class VoxelGrid:
    """A rasterised phantom (what the transport sees).

    Attributes
    ----------
    material_index : (nz, ny, nx) uint8
        Index into ``material_names`` of every voxel.
    material_names : tuple of str
    origin_mm : (x0, y0, z0)
        Lower corner of voxel (0, 0, 0) in the object frame, mm (y0 = 0 for a 2-D grid).
    voxel_mm : (dx, dy, dz)
        Voxel size, mm (dy = inf for a 2-D grid).
    rotation_center_mm : (x, z)
    phantom : VoxelPhantom
    """

    material_index: np.ndarray
    material_names: tuple[str, ...]
    origin_mm: tuple[float, float, float]
    voxel_mm: tuple[float, float, float]
    rotation_center_mm: tuple[float, float]
    phantom: VoxelPhantom = field(repr=False)

    @property
    def shape(self) -> tuple[int, int, int]:
        """(nz, ny, nx)."""
        return tuple(self.material_index.shape)  # type: ignore[return-value]

    def axis_centres_mm(self, axis: str) -> np.ndarray:
        """Voxel-centre coordinates along ``axis`` ("x", "y" or "z"), mm."""
        k = _AXES.index(axis)
        n = self.shape[2 - k]
        d = self.voxel_mm[k]
        if not math.isfinite(d):
            return np.zeros(1)
        return self.origin_mm[k] + (np.arange(n) + 0.5) * d

    def material_at(self, x_mm: np.ndarray, y_mm: np.ndarray, z_mm: np.ndarray) -> np.ndarray:
        """Material index at object-frame points (nearest voxel, edges extended to infinity)."""
        idx = []
        for k, a in enumerate((x_mm, y_mm, z_mm)):
            n = self.shape[2 - k]
            d = self.voxel_mm[k]
            if not math.isfinite(d):
                idx.append(np.zeros(np.shape(a), dtype=np.int64))
                continue
            i = np.floor((np.asarray(a, dtype=np.float64) - self.origin_mm[k]) / d).astype(np.int64)
            idx.append(np.clip(i, 0, n - 1))
        return self.material_index[idx[2], idx[1], idx[0]]


def rasterise(phantom: VoxelPhantom) -> VoxelGrid:
    """Rasterise ``phantom`` (voxel-centre test; the last primitive containing the centre wins)."""
    nz, ny, nx = phantom.shape
    d = phantom.voxel_mm
    x0, z0 = phantom.x_range_mm[0], phantom.z_range_mm[0]
    x = x0 + (np.arange(nx) + 0.5) * d
    z = z0 + (np.arange(nz) + 0.5) * d
    if phantom.y_range_mm is None:
        y = np.zeros(1)
        y0, dy = 0.0, math.inf
    else:
        y0, dy = phantom.y_range_mm[0], d
        y = y0 + (np.arange(ny) + 0.5) * d
    names = phantom.material_names
    idx = np.zeros((nz, ny, nx), dtype=np.uint8)
    zz, yy, xx = np.meshgrid(z, y, x, indexing="ij", sparse=True)
    for p in phantom.primitives:
        if isinstance(p, ImagePrimitive):
            lab = p.grid_labels(x, y, z)  # (nz, ny or 1, nx), -1 where the object is absent
            lut = np.array([names.index(m) for m in p.materials], dtype=np.uint8)
            idx[:] = np.where(lab >= 0, lut[np.maximum(lab, 0)], idx)
        else:
            idx[p.contains(xx, yy, zz)] = names.index(p.material)
    return VoxelGrid(idx, names, (x0, y0, z0), (d, dy, d), phantom.rotation_center_mm, phantom)


def object_to_beam(x_mm: np.ndarray, z_mm: np.ndarray, angle_rad: float,
                   center_mm: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """Beam-frame (x, z) of object-frame points after rotating the object by ``angle_rad`` about y."""
    cx, cz = center_mm
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    dx, dz = np.asarray(x_mm) - cx, np.asarray(z_mm) - cz
    return cx + c * dx - s * dz, cz + s * dx + c * dz


def beam_to_object(x_mm: np.ndarray, z_mm: np.ndarray, angle_rad: float,
                   center_mm: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """Object-frame (x, z) of beam-frame points (inverse of :func:`object_to_beam`)."""
    cx, cz = center_mm
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    dx, dz = np.asarray(x_mm) - cx, np.asarray(z_mm) - cz
    return cx + c * dx + s * dz, cz - s * dx + c * dz


def _phantom_dir():
    return resources.files("ppnn.sim.phantoms")


def shipped_phantom_names() -> tuple[str, ...]:
    """Names of the phantoms shipped under ``ppnn/sim/phantoms/`` (file stems), sorted."""
    return tuple(sorted(f.name[:-5] for f in _phantom_dir().iterdir() if f.name.endswith(".toml")))


def load_phantom_file(path: str | os.PathLike) -> VoxelPhantom:
    """Read a phantom TOML (or JSON) file; bad content -> :class:`PhysicsConfigError` naming the file."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise PhysicsConfigError(f"phantom file {p}: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise PhysicsConfigError(f"phantom file {p}: not a text file (a phantom is a shipped name, a TOML or "
                                 "JSON file, a DICOM CT file or a folder of one)") from None
    try:
        if p.suffix == ".json":
            data = json.loads(text)
        else:
            data = tomllib.loads(text)
    except ValueError as exc:
        raise PhysicsConfigError(f"phantom file {p}: not valid {p.suffix[1:] or 'TOML'}: {exc}") from None
    try:
        return VoxelPhantom.from_json_dict(data)
    except PhysicsConfigError as exc:
        raise PhysicsConfigError(f"phantom file {p}: {exc}") from None


def ct_image_phantom(path: str | os.PathLike, *, voxel_mm: float | None = None) -> VoxelPhantom:
    """A DICOM CT slice (a file or a series folder: :mod:`ppnn.sim.ct_phantom`) standing in air.

    The image is centred on the rotation axis; the entrance and exit planes lie 5 mm beyond
    the disc that the image's diagonal sweeps (``thickness_mm`` = 2 (half diagonal + 5),
    rounded up to whole mm), so every angle of a CT sees the whole image.  Voxels: the
    image's column spacing unless ``voxel_mm`` is given.
    """
    src = str(path)
    ct = CTImage(src).slice_data()
    rows, cols = ct.hu.shape
    dz, dx = ct.pixel_mm
    half = float(math.ceil(0.5 * math.hypot(rows * dz, cols * dx) + _CT_MARGIN_MM))
    prim = CTImage(src, (0.0, half))
    return VoxelPhantom(f"ct:{Path(ct.source).name}", 2 * half, voxel_mm or dx, "G4_AIR", (prim,), (-half, half),
                        (0.0, 2 * half), None, (0.0, half),
                        f"CT slice {Path(ct.source).name} ({cols} x {rows} pixels of {dx:g} x {dz:g} mm, "
                        f"sha256 {ct.sha256[:12]}), Schneider 2000 materials, in air")


def ct_series_phantom(path: str | os.PathLike, *, voxel_mm: float | None = None) -> VoxelPhantom:
    """A DICOM CT series (a folder: :func:`ppnn.sim.ct_phantom.read_ct_series`) standing in air, in 3-D.

    In x and z as :func:`ct_image_phantom`; the slices stack along y, centred on y = 0, with 5 mm of air
    beyond the first and the last (the y range rounded out to whole voxels), so the edge layers that the
    transport extends are air.  Voxels: the column spacing unless ``voxel_mm`` is given.
    """
    src = str(path)
    ct = CTSeries(src).series_data()
    rows, n_slices, cols = ct.hu.shape
    dx, dy, dz = ct.pixel_mm
    half = float(math.ceil(0.5 * math.hypot(rows * dz, cols * dx) + _CT_MARGIN_MM))
    v = float(voxel_mm or dx)
    half_y = math.ceil((0.5 * n_slices * dy + _CT_MARGIN_MM) / v - 1e-9) * v
    name = Path(ct.source).name
    return VoxelPhantom(f"{CT_SERIES_PREFIX}{name}", 2 * half, v, "G4_AIR", (CTSeries(src, (0.0, 0.0, half)),),
                        (-half, half), (0.0, 2 * half), (-half_y, half_y), (0.0, half),
                        f"CT series {name} ({n_slices} slices of {cols} x {rows} pixels of {dx:g} x {dz:g} mm, "
                        f"{dy:g} mm apart, sha256 {ct.sha256[:12]}), Schneider 2000 materials, in air")


def load_phantom(name: str, *, voxel_mm: float | None = None) -> VoxelPhantom:
    """A shipped phantom by name (see :func:`shipped_phantom_names`), a path to a TOML/JSON file, a
    DICOM CT slice (a ``.dcm`` file or a series folder: :func:`ct_image_phantom`), or a DICOM series
    in 3-D (``ct-series:FOLDER``: :func:`ct_series_phantom`).

    ``voxel_mm`` overrides the file's voxel size.
    """
    if not isinstance(name, str) or not name:
        raise PhysicsConfigError(f"phantom name must be a non-empty str, got {name!r}")
    if name.startswith(CT_SERIES_PREFIX):
        return ct_series_phantom(name[len(CT_SERIES_PREFIX):], voxel_mm=voxel_mm)
    if is_dicom_source(name):
        return ct_image_phantom(name, voxel_mm=voxel_mm)
    if name.endswith((".toml", ".json")) or os.sep in name:
        ph = load_phantom_file(name)
    else:
        names = shipped_phantom_names()
        if name not in names:
            raise PhysicsConfigError(f"unknown voxel phantom {name!r}; shipped phantoms: {', '.join(names)}")
        with resources.as_file(_phantom_dir().joinpath(f"{name}.toml")) as f:
            ph = load_phantom_file(f)
    return ph if voxel_mm is None else ph.with_voxel(voxel_mm)
