"""The 3-D FORBILD head as a voxel-phantom primitive: the head's ellipsoids, spheres, elliptic cylinders and cones.

The shapes are those of the 3-D FORBILD head (Lauritsch and Bruder; the analytic description
RTKConsortium/Forbild ships as ``HeadPhantom.pha``), in its order, with its densities (g/cm3) and
its units (cm): the skull (5), brain (6), a ventricle (12), the sinus (7), the eyes (1, 2), the two
small contrast spheres (3, 4), the bones 14, 15, 8, 9, 10, 11, the blood ellipsoid (13), the two bone
cones at the back (16, 17) and, with ``ear``, the inner ear on the right (an ellipsoid cut at
x < 9.1 cm) and its 317 air cells (spheres of 0.15 cm on seven levels 0.2 sqrt(3) cm apart).  The
left side's resolution pattern (ellipsoids of 0.2 mm and less, below a voxel) is left out, as in the
2-D head (:mod:`ppnn.sim.forbild_head`, ``resolution=False``).  A point takes the density of the last
shape that holds it, in the order of definition (at z = 0 this gives ODL's additive 2-D head but for
the edge pixels below); the surfaces are in (``<= 1``), the end planes and cuts out (``<``), as ODL
draws the 2-D head.

Shape conventions (RTK's ``rtk::ForbildPhantomFileReader``): an ellipsoid has semi-axes ``dx, dy, dz``
(``Ellipsoid_free``: along ``a_x``, ``a_z`` and ``a_y = a_z x a_x``); an ``Ellipt_Cyl`` has semi-axes
``dx, dy`` along ``a_x``, ``a_y`` and its full length ``l`` along ``achse`` (the missing one of
``a_x = a_y x achse`` or ``a_y = achse x a_x``); ``Cone_y`` runs along y over ``l`` centred on its
centre, radius ``r1`` at the low end, ``r2`` at the high end.

Frames: FORBILD x -> object x, FORBILD y -> object z (downstream, as the 2-D head), FORBILD z ->
object y (the rotation axis: a head lying along the couch), about ``center_mm`` (x, y, z).  The
primitive fills the 256 mm cube about its centre (air where no shape lies); outside it it is absent.

At FORBILD z = 0 (object y = the centre's y) the head is the 2-D FORBILD head, ODL's image on
``pixel_mm`` pixels (the 2-D phantom ``forbild-head``, the very bytes at 0.5 mm): the 2-D definition
(Yu et al. 2012, ODL's table) is the 3-D one's z = 0 slice with its cross-sections rounded to five
digits, so the 3-D shapes evaluated at z = 0 differ from it on a few edge pixels
(:func:`forbild3d_slice_labels`: 6 of 512 x 512 at 0.5 mm, at the bone cones and the edges of bones 8
and 9; none at 1 mm); a grid whose voxel centres lie on z = 0 takes that layer from the 2-D image.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ppnn.core.errors import PhysicsConfigError
from ppnn.sim.forbild_head import FORBILD_DENSITIES, FORBILD_SIZE_MM, ForbildHead, forbild_material
from ppnn.sim.label_map import OUTSIDE, ImagePrimitive

__all__ = ["ForbildHead3D", "forbild3d_shapes", "forbild3d_slice_labels", "FORBILD_AIR_CELLS"]

#: the inner ear's air cells (spheres of 0.15 cm) of the 3-D definition
FORBILD_AIR_CELLS = 317
_SHA = 0.2 * math.sqrt(3.0)  # cm: spacing of the air cells' rows and levels
_CM = 10.0  # mm per cm


def _c(deg: float) -> float:
    return math.cos(math.radians(deg))


def _s(deg: float) -> float:
    return math.sin(math.radians(deg))


def _unit(v) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64)
    return a / np.linalg.norm(a)


@dataclass(frozen=True, eq=False)
class _Shape:
    """One FORBILD shape (cm): ``kind`` "ellipsoid" (semi-axes), "cylinder" (semi-axes along local x, y and
    the half length along local z) or "cone_y" (``axes`` = (r1, r2, half length)); ``rot`` (3, 3) holds the
    local axes as columns; ``x_below``: a cut x < value (cm, FORBILD frame)."""

    kind: str
    density: float
    center: np.ndarray
    axes: np.ndarray
    rot: np.ndarray
    x_below: float | None = None

    @property
    def reach_cm(self) -> float:
        """Radius of a sphere about the centre that holds the shape, cm."""
        if self.kind == "cone_y":
            return math.hypot(max(self.axes[0], self.axes[1]), self.axes[2])
        return float(np.linalg.norm(self.axes))

    def inside(self, p: np.ndarray) -> np.ndarray:
        """(...,) bool: the FORBILD-frame points ``p`` (..., 3), cm, inside the shape."""
        q = (p - self.center) @ self.rot  # local coordinates
        if self.kind == "ellipsoid":
            m = ((q / self.axes) ** 2).sum(axis=-1) <= 1.0
        elif self.kind == "cylinder":
            m = ((q[..., :2] / self.axes[:2]) ** 2).sum(axis=-1) <= 1.0
            m &= np.abs(q[..., 2]) < self.axes[2]
        else:  # cone along y: radius r1 at y = -h, r2 at y = +h
            r1, r2, h = self.axes
            t = q[..., 1]
            r = r1 + (r2 - r1) * (t + h) / (2 * h)
            m = (np.abs(t) < h) & (q[..., 0] ** 2 + q[..., 2] ** 2 <= r * r)
        if self.x_below is not None:
            m &= p[..., 0] < self.x_below
        return m


def _ellipsoid(d, c, axes, rot=None, x_below=None) -> _Shape:
    return _Shape("ellipsoid", d, np.asarray(c, float), np.asarray(axes, float),
                  np.eye(3) if rot is None else rot, x_below)


def _free(a_x, a_z) -> np.ndarray:
    """Rotation of an ``Ellipsoid_free`` (a_x, a_z given): columns a_x, a_z x a_x, a_z."""
    ax, az = _unit(a_x), _unit(a_z)
    return np.stack([ax, np.cross(az, ax), az], axis=1)


def _cyl(d, c, a1, a2, length, *, axis, a_x=None, a_y=None) -> _Shape:
    az = _unit(axis)
    if a_y is not None:
        ay = _unit(a_y)
        ax = np.cross(ay, az)
    else:
        ax = _unit(a_x)
        ay = np.cross(az, ax)
    return _Shape("cylinder", d, np.asarray(c, float), np.array([a1, a2, 0.5 * length]), np.stack([ax, ay, az], axis=1))


def _air_cells() -> list[tuple[float, float, float]]:
    """Centres (x, y, z), cm, of the inner ear's air cells, in the definition's order: levels z = 0, then
    +-k SHA (k = 1, 2, 3); per level rows y = 0, +-SHA, +-2 SHA, +-3 SHA."""
    rows_mid = {r: np.round(x0 - 0.4 * np.arange(n), 10) for r, (x0, n) in enumerate(((8.8, 9), (8.6, 8), (8.8, 8), (8.6, 6)))}
    cells = []
    for level in (0, 1, -1, 2, -2, 3, -3):
        k = abs(level)
        for row in (0, 1, 2, 3, -1, -2, -3):
            xs = _level_row(k, abs(row), rows_mid)
            cells += [(float(x), row * _SHA, level * _SHA) for x in xs]
    return cells


def _level_row(level: int, row: int, mid: dict) -> np.ndarray:
    """x positions (cm) of the air cells of row |y| = ``row`` SHA on level |z| = ``level`` SHA: the rows of
    the mid level shifted by 0.2 cm on odd (level + row) and shortened by two per step of level + row > 3."""
    if level == 0:
        return mid[row]
    start = 8.6 if (level + row) % 2 else 8.8
    n = {(1, 0): 8, (1, 1): 8, (1, 2): 7, (1, 3): 6, (2, 0): 8, (2, 1): 7, (2, 2): 7, (2, 3): 5,
         (3, 0): 6, (3, 1): 6, (3, 2): 5, (3, 3): 4}[(level, row)]
    return np.round(start - 0.4 * np.arange(n), 10)


@lru_cache(maxsize=2)
def forbild3d_shapes(ear: bool = True) -> tuple[_Shape, ...]:
    """The head's shapes in the definition's order (module docstring), FORBILD frame, cm."""
    i3 = np.eye(3)
    shapes = [
        _ellipsoid(1.8, (0, 0, 0), (9.6, 12.0, 12.5)),  # 5: skull
        _ellipsoid(1.05, (0, 0, 0), (9.0, 11.4, 11.9)),  # 6: brain
        _ellipsoid(1.045, (0, -3.6, 0), (1.8, 3.6, 3.6)),  # 12: ventricle
        _ellipsoid(0.0, (0, 8.4, 0), (1.8, 3.0, 3.0)),  # 7: sinus (air)
        _ellipsoid(1.06, (-4.7, 4.3, 0.872), (2.0, 2.0, 2.0)),  # 1: eye
        _ellipsoid(1.06, (4.7, 4.3, 0.872), (2.0, 2.0, 2.0)),  # 2: eye
        _ellipsoid(1.0525, (-1.08, -9, 0), (0.4, 0.4, 0.4)),  # 3
        _ellipsoid(1.0475, (1.08, -9, 0), (0.4, 0.4, 0.4)),  # 4
        _cyl(1.8, (0, 3.6, 0), 1.2, 4.0, 0.5 * _c(15), axis=(0, -_c(30), _s(30)), a_y=(0, _s(30), _c(30))),  # 14
        _cyl(1.8, (0, 9.6, 0), 0.525561, 2.0, 0.4, axis=(1, 0, 0), a_y=(0, -_s(30), _c(30))),  # 15
        _ellipsoid(1.8, (-1.9, 5.4, 0), (1.206483 * _c(15), 0.420276 * _c(15), 3.0),
                   _free((_c(15) * _c(120), _s(120), -_s(15) * _c(120)), (_s(15), 0, _c(15)))),  # 8
        _ellipsoid(1.8, (1.9, 5.4, 0), (1.2 * _c(15), 0.42 * _c(15), 3.0),
                   _free((_c(15) * _c(60), _s(60), _s(15) * _c(60)), (-_s(15), 0, _c(15)))),  # 9
        _cyl(1.8, (-4.3, 6.8, -1.0), 1.8, 0.24, 4.0, axis=(0, 0, 1), a_x=(_c(150), _s(150), 0)),  # 10
        _cyl(1.8, (4.3, 6.8, -1.0), 1.8, 0.24, 4.0, axis=(0, 0, 1), a_x=(_c(30), _s(30), 0)),  # 11
        _ellipsoid(1.055, (6.393945, -6.393945, 0), (1.2, 0.42, 1.2),
                   _free((_c(58.1), _s(58.1), 0), (0, 0, 1))),  # 13: blood
        _Shape("cone_y", 1.8, np.array([0, -11.15, -0.2]), np.array([0.5, 0.2, 0.75]), i3),  # 16
        _Shape("cone_y", 1.8, np.array([0, -11.15, 0.2]), np.array([0.5, 0.2, 0.75]), i3),  # 17
    ]
    if ear:
        shapes.append(_ellipsoid(1.8, (9.1, 0, 0), (4.2, 1.8, 1.8), x_below=9.1))
        shapes += [_ellipsoid(0.0, c, (0.15, 0.15, 0.15)) for c in _air_cells()]
    return tuple(shapes)


def _density_label(d: float) -> int:
    return int(np.argmin(np.abs(np.array(FORBILD_DENSITIES) - d)))


#: points per chunk of a shape's bounding box in :func:`_inside_mask` (bounds its float64 temporaries,
#: about 100 bytes per point, to some 100 MB whatever the grid)
_CHUNK_POINTS = 1 << 20


def _inside_mask(sh: _Shape, xs: np.ndarray, ys: np.ndarray, zs: np.ndarray) -> np.ndarray:
    """(len(zs), len(ys), len(xs)) bool: the open grid's points inside ``sh``, in chunks of x columns of at
    most :data:`_CHUNK_POINTS` points (each point's arithmetic is the same as in one piece)."""
    m = np.empty((zs.size, ys.size, xs.size), dtype=bool)
    step = max(1, _CHUNK_POINTS // max(1, ys.size * zs.size))
    for a in range(0, xs.size, step):
        p = np.stack(np.meshgrid(xs[a:a + step], ys, zs, indexing="ij"), axis=-1)  # (nx', ny', nz', 3)
        m[:, :, a:a + step] = sh.inside(p).transpose(2, 1, 0)
    return m


def _paint(xf: np.ndarray, yf: np.ndarray, zf: np.ndarray, shapes: tuple[_Shape, ...]) -> np.ndarray:
    """(len(zf), len(yf), len(xf)) int16 labels on the open grid of FORBILD axes (cm): air, then each shape
    in order over the part of the grid its bounding sphere covers."""
    out = np.full((zf.size, yf.size, xf.size), _density_label(0.0), dtype=np.int16)
    axes = (xf, yf, zf)
    order = [np.argsort(a, kind="stable") for a in axes]
    for sh in shapes:
        r = sh.reach_cm
        sel = []
        for a, o, c in zip(axes, order, sh.center):
            lo, hi = np.searchsorted(a[o], [c - r, c + r], side="left")
            sel.append(o[lo:hi + 1] if hi < a.size else o[lo:hi])
        if any(s.size == 0 for s in sel):
            continue
        ix, iy, iz = sel
        m = _inside_mask(sh, xf[ix], yf[iy], zf[iz])  # (nz', ny', nx')
        block = out[np.ix_(iz, iy, ix)]
        block[m] = _density_label(sh.density)
        out[np.ix_(iz, iy, ix)] = block
    return out


def forbild3d_slice_labels(pixel_mm: float, ear: bool = True) -> np.ndarray:
    """(n, n) labels of the 3-D shapes at FORBILD z = 0 on the 2-D head's pixel centres (``pixel_mm`` over
    256 mm, rows along FORBILD y), indexes of :data:`~ppnn.sim.forbild_head.FORBILD_DENSITIES`: the slice
    that the 2-D definition rounds."""
    n = int(round(FORBILD_SIZE_MM / pixel_mm))
    c = (-FORBILD_SIZE_MM / 2 + (np.arange(n) + 0.5) * pixel_mm) / _CM
    return _paint(c, c, np.zeros(1), forbild3d_shapes(ear))[0]


@dataclass(frozen=True)
class ForbildHead3D(ImagePrimitive):
    """The 3-D FORBILD head centred on ``center_mm`` (x, y, z) (module docstring); ``pixel_mm``: the pixels of
    the 2-D image that gives the layer at FORBILD z = 0; ``ear``: the inner ear and its air cells."""

    center_mm: tuple[float, float, float] = (0.0, 0.0, 128.0)
    pixel_mm: float = 1.0
    ear: bool = True
    label: str = "head"

    def __post_init__(self) -> None:
        c = tuple(float(v) for v in self.center_mm)
        if len(c) != 3 or not all(math.isfinite(v) for v in c):
            raise PhysicsConfigError(f"ForbildHead3D.center_mm must be (x, y, z) in mm, got {self.center_mm!r}")
        object.__setattr__(self, "center_mm", c)
        ForbildHead((c[0], c[2]), self.pixel_mm, self.ear)  # the same pixel and ear checks
        object.__setattr__(self, "pixel_mm", float(self.pixel_mm))

    @property
    def materials(self) -> tuple[str, ...]:
        """One material per density of :data:`~ppnn.sim.forbild_head.FORBILD_DENSITIES`."""
        return tuple(forbild_material(d) for d in FORBILD_DENSITIES)  # type: ignore[misc]

    def image(self):  # pragma: no cover - computed per grid, not stored
        """Not stored: the head is evaluated on each grid (:meth:`grid_labels`)."""
        raise PhysicsConfigError("ForbildHead3D has no stored image: use grid_labels or contains")

    def _slice(self) -> ForbildHead:
        return ForbildHead((self.center_mm[0], self.center_mm[2]), self.pixel_mm, self.ear)

    def grid_labels(self, x_mm: np.ndarray, y_mm: np.ndarray, z_mm: np.ndarray) -> np.ndarray:
        """(nz, ny, nx) labels at a grid's voxel centres (1-D axes, mm); -1 outside the 256 mm cube."""
        cx, cy, cz = self.center_mm
        x, y, z = (np.asarray(a, dtype=np.float64) for a in (x_mm, y_mm, z_mm))
        out = _paint((x - cx) / _CM, (z - cz) / _CM, (y - cy) / _CM, forbild3d_shapes(self.ear))  # (ny, nz, nx)
        out = np.ascontiguousarray(out.transpose(1, 0, 2))  # FORBILD (z, y, x) = object (y, z, x) -> (nz, ny, nx)
        plane = np.flatnonzero(y == cy)
        if plane.size:
            out[:, plane, :] = self._slice().image().label_at(x[None, :], z[:, None])[:, None, :]
        half = FORBILD_SIZE_MM / 2
        out[~((z >= cz - half) & (z < cz + half)), :, :] = OUTSIDE
        out[:, ~((y >= cy - half) & (y < cy + half)), :] = OUTSIDE
        out[:, :, ~((x >= cx - half) & (x < cx + half))] = OUTSIDE
        return out

    def contains(self, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Boolean mask of the points (broadcast, mm) inside the 256 mm cube (air included: the primitive fills it)."""
        half = FORBILD_SIZE_MM / 2
        cx, cy, cz = self.center_mm
        return ((x >= cx - half) & (x < cx + half) & (y >= cy - half) & (y < cy + half)
                & (z >= cz - half) & (z < cz + half))
