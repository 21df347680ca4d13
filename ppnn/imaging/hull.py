"""The object's hull for images of objects in air: hull geometry, per-proton hull entry and exit, hull paths.

An object standing in air (``ctp404-air``, ``spiral-rods``, ``forbild-head``, a DICOM CT slice)
fills only part of the box between the entrance and exit planes.  With a hull (``--hull
known``) each proton's path is the measured entry line in air up to the hull, the estimator
between the hull entry and exit points (:func:`ppnn.reco.segments.segment_paths`: SLP, CSP and
the MLP on the proton's own segment), and the measured exit line in air after it; the
positions stay at the depth planes the binning uses.  The measured WEPL is binned as before
(it includes the air's few tenths of a mm).

Hull geometry (:class:`Hull`): a 2-D convex region of the object frame's (x, z) plane,
invariant along y.  A phantom with a y range (``ctp404-3d``, ``forbild-head-3d``, a DICOM series in
3-D) gets an extruded hull: that of its non-air voxels projected along y (the layers a volume's rows
see, ``phantom_hull(y_range_mm=...)``), the same at every y - exact for a y-invariant body, and
conservative (wider than the object's own section) where the section changes with y, as a head's
does.  Kinds:

* ``ellipse`` - axis-aligned ellipse (centre, semi-axes; a circle when equal);
* ``polygon`` - convex polygon (vertices counter-clockwise in (x, z)).

:func:`phantom_hull` gives the ``known`` hull of a phantom in air: its outermost body when the
definition has one - the largest y-axis cylinder of a non-air material that holds every non-air
voxel (``ctp404-air``: the 75 mm epoxy body; ``spiral-rods``: the 100 mm water cylinder) - else
the convex hull of the non-air voxels (the corners of each row's outermost non-air voxels:
``forbild-head``, DICOM CT slices).  Air: a material below ``air_density_g_cm3`` (default
0.05 g/cm3; lung is 0.26).  A phantom whose background is not air, or that has no non-air
voxel, has no hull (:class:`PPNNError`).

Entry and exit (:func:`hull_segments`): the entry line (the measured entry position at the
entrance plane and direction ``dx/dz = tan(theta_in)``) and the exit line (exit position at
the exit plane, ``tan(theta_out)``) are taken to the object frame of the projection angle and
intersected with the hull (vectorised over protons: the quadratic of the ellipse, the
Cyrus-Beck clipping of the polygon); the hull entry depth ``z_a`` is where the entry line first
meets the hull, the hull exit depth ``z_b`` where the exit line last leaves it (beam-frame
depths, clipped to the planes).  A proton whose entry or exit line misses the hull (or with
``z_b <= z_a``) takes the straight line through the whole box (SLP from entry to exit
position); :class:`HullPaths` counts them (``protons_missing_hull`` in the images' metadata).

Space carving (``--hull carve``, CT only; Schultze et al., IEEE NSS/MIC 2014: a voxel is outside
the object if any projection's straight-line WEPL through it is about 0): a first pass over the
scan's projections (:func:`scan_air_lines`) bins every proton's WEPL by where its straight line
(entry to exit position) crosses the rotation axis' depth; a detector bin whose mean WEPL is below
:data:`CARVE_WEPL_MM` crossed only air, and every image pixel on such a line at any angle is
carved away (:func:`carve_hull`); the hull is the convex hull of the pixels left.  The object
must lie inside the reconstructed square (the pixels carving can see).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ppnn.core.errors import PPNNError
from ppnn.imaging.path_models import TRUE_PATH, PathModel, block_inputs
from ppnn.imaging.wepl import wepl_mm
from ppnn.physics.materials import get_material
from ppnn.reco.csp import lambda_factors
from ppnn.reco.segments import segment_paths
from ppnn.sim.scanner import Scanner, entry_energy_MeV
from ppnn.sim.voxel_phantom import Cylinder, VoxelGrid, VoxelPhantom, object_to_beam, rasterise
from ppnn.sim.voxel_transport import VoxelSimulationConfig, iterate_voxel

__all__ = ["HULL_MODES", "HULL_METHODS", "SEGMENT_NET", "AIR_DENSITY_G_CM3", "CARVE_WEPL_MM", "Hull", "check_hull_mode",
           "check_hull_method", "check_in_air", "phantom_hull", "scan_air_lines", "carve_hull", "hull_segments",
           "check_field_reaches_hull", "HullPaths", "hull_paths_for"]

#: the ``--hull`` choices: ``none`` (the whole box, as without a hull), ``known`` (:func:`phantom_hull`) and
#: ``carve`` (space carving from a CT's projections: :func:`carve_hull`)
HULL_MODES: tuple[str, ...] = ("none", "known", "carve")
#: the segment kind of the learned path for any object (:class:`ppnn.reco.ppnn_segment.SegmentEstimator`)
SEGMENT_NET = "segment-net"
#: ``carve``: a straight line whose mean WEPL is below this crossed only air (200 mm of air: 0.2 mm), mm
CARVE_WEPL_MM = 1.0
#: method -> the segment estimator it runs between the hull points (None: the true path, unchanged)
HULL_METHODS: dict[str, str | None] = {
    TRUE_PATH: None, "slp": "slp", "slp-meas": "slp", "csp": "csp",
    "mlp": "mlp", "mlp-reference": "mlp", "mlp-numba": "mlp", "mlp-meas": "mlp",
    "ppnn-plus": SEGMENT_NET,
}  # fmt: skip
_MIN_SEGMENT_MM = 1e-6
#: materials below this density are air for the hull (air 0.0012 g/cm3; lung, the lightest tissue, 0.26), g/cm3
AIR_DENSITY_G_CM3 = 0.05


def check_hull_mode(mode: str) -> str:
    """``mode`` if it is one of :data:`HULL_MODES`, else :class:`PPNNError` (one line)."""
    if mode not in HULL_MODES:
        raise PPNNError(f"hull: expected one of {', '.join(HULL_MODES)}, got {mode!r}")
    return mode


def check_hull_method(method: str) -> None:
    """Refuse a method that has no model on hull segments (the PPNN family, the scanner-built MLPs)."""
    if method not in HULL_METHODS:
        raise PPNNError(f"--hull: method {method} has no model for paths on a hull segment; "
                        f"methods that work: {', '.join(HULL_METHODS)}")


@dataclass(frozen=True)
class Hull:
    """A convex hull in the object frame's (x, z) plane, invariant along y (mm).

    ``kind`` "ellipse": ``center_mm`` (x, z) and ``semi_axes_mm`` (a_x, a_z); "polygon":
    ``vertices_mm`` (V, 2) of (x, z), counter-clockwise, V >= 3.  ``source``: where it comes from.
    """

    kind: str
    center_mm: tuple[float, float] = (0.0, 0.0)
    semi_axes_mm: tuple[float, float] = (1.0, 1.0)
    vertices_mm: np.ndarray | None = field(default=None, repr=False)
    source: str = ""

    def __post_init__(self) -> None:
        if self.kind == "ellipse":
            ax, az = (float(v) for v in self.semi_axes_mm)
            if not (math.isfinite(ax) and math.isfinite(az) and ax > 0 and az > 0):
                raise PPNNError(f"hull: ellipse semi-axes must be > 0 mm, got {self.semi_axes_mm!r}")
            object.__setattr__(self, "semi_axes_mm", (ax, az))
            object.__setattr__(self, "center_mm", tuple(float(v) for v in self.center_mm))
        elif self.kind == "polygon":
            v = np.asarray(self.vertices_mm, dtype=np.float64)
            if v.ndim != 2 or v.shape[1] != 2 or v.shape[0] < 3 or not np.all(np.isfinite(v)):
                raise PPNNError("hull: a polygon needs (V, 2) finite vertices (x, z), V >= 3")
            e = np.roll(v, -1, axis=0) - v
            cross = e[:, 0] * np.roll(e, -1, axis=0)[:, 1] - e[:, 1] * np.roll(e, -1, axis=0)[:, 0]
            if not np.all(cross > 0):
                raise PPNNError("hull: the polygon's vertices must be convex and counter-clockwise in (x, z)")
            object.__setattr__(self, "vertices_mm", v)
        else:
            raise PPNNError(f"hull: kind must be 'ellipse' or 'polygon', got {self.kind!r}")

    def chord(self, px: np.ndarray, pz: np.ndarray, dx: np.ndarray, dz: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Where the lines ``(px, pz) + t (dx, dz)`` (object frame, mm; (N,) each) cross the hull.

        Returns (t_lo, t_hi, hit), (N,) each: the line lies inside for ``t_lo <= t <= t_hi``
        (``hit`` False, and t NaN, where it misses or only touches the hull).
        """
        px, pz, dx, dz = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in (px, pz, dx, dz)))
        if self.kind == "ellipse":
            (ex, ez), (ax, az) = self.center_mm, self.semi_axes_mm
            x, z, ux, uz = (px - ex) / ax, (pz - ez) / az, dx / ax, dz / az
            a = ux * ux + uz * uz
            b = x * ux + z * uz  # half the linear coefficient
            c = x * x + z * z - 1.0
            disc = b * b - a * c
            hit = (disc > 0) & (a > 0)
            sq = np.sqrt(np.where(hit, disc, 0.0))
            with np.errstate(invalid="ignore", divide="ignore"):
                t_lo, t_hi = (-b - sq) / a, (-b + sq) / a
        else:
            v = self.vertices_mm
            e = np.roll(v, -1, axis=0) - v
            nx, nz = e[:, 1], -e[:, 0]  # outward normals of a counter-clockwise polygon
            g = (px[:, None] - v[None, :, 0]) * nx + (pz[:, None] - v[None, :, 1]) * nz  # (N, E): <= 0 inside
            h = dx[:, None] * nx + dz[:, None] * nz
            with np.errstate(invalid="ignore", divide="ignore"):
                t = -g / h
            t_lo = np.max(np.where(h < 0, t, -np.inf), axis=1)
            t_hi = np.min(np.where(h > 0, t, np.inf), axis=1)
            hit = np.all((h != 0) | (g <= 0), axis=1) & (t_lo < t_hi) & np.isfinite(t_lo) & np.isfinite(t_hi)
        return np.where(hit, t_lo, np.nan), np.where(hit, t_hi, np.nan), hit

    def outline_mm(self, n_points: int = 181) -> np.ndarray:
        """(V + 1, 2) closed outline (x, z) of the hull, mm (object frame): the polygon's vertices with the
        first repeated, or ``n_points`` points on the ellipse (angles 0..2 pi, the last equal to the first).
        ``n_points`` < 4 -> :class:`PPNNError`."""
        if self.kind == "polygon":
            v = self.vertices_mm
            return np.concatenate([v, v[:1]])
        if isinstance(n_points, bool) or not isinstance(n_points, int) or n_points < 4:
            raise PPNNError(f"hull outline: n_points must be an int >= 4, got {n_points!r}")
        t = np.linspace(0.0, 2 * np.pi, n_points)
        t[-1] = 0.0  # closed exactly
        (cx, cz), (ax, az) = self.center_mm, self.semi_axes_mm
        return np.stack([cx + ax * np.cos(t), cz + az * np.sin(t)], axis=1)

    @classmethod
    def from_json_dict(cls, d: dict) -> Hull:
        """The hull of :meth:`to_json_dict` (an image's ``meta["hull"]``; other keys, e.g. ``mode``, are
        ignored).  Missing or bad fields -> :class:`PPNNError`."""
        try:
            kind = str(d["kind"])
            if kind == "ellipse":
                return cls(kind, tuple(d["center_mm"]), tuple(d["semi_axes_mm"]), source=str(d.get("source", "")))
            if kind == "polygon":
                return cls(kind, vertices_mm=np.asarray(d["vertices_mm"], dtype=np.float64),
                           source=str(d.get("source", "")))
            return cls(kind)  # an unknown kind: refused by the constructor
        except (KeyError, TypeError, ValueError) as exc:
            raise PPNNError(f"hull: not a hull description ({type(exc).__name__}: {exc})") from None

    def to_json_dict(self) -> dict:
        """JSON-able description (mm)."""
        d: dict = {"kind": self.kind, "source": self.source}
        if self.kind == "ellipse":
            d.update(center_mm=list(self.center_mm), semi_axes_mm=list(self.semi_axes_mm))
        else:
            d["vertices_mm"] = np.round(self.vertices_mm, 6).tolist()
        return d


def _non_air(grid: VoxelGrid, air_density_g_cm3: float, y_range_mm: tuple[float, float] | None) -> np.ndarray:
    """(nz, nx) mask of the columns of the grid's (x, z) plane holding a non-air voxel in a layer whose y extent
    meets ``y_range_mm`` (None, or a grid invariant in y: every layer)."""
    dense = np.array([get_material(m).density_g_cm3 >= air_density_g_cm3 for m in grid.material_names])
    index = grid.material_index
    dy = grid.voxel_mm[1]
    if y_range_mm is not None and math.isfinite(dy):
        lo = grid.origin_mm[1] + np.arange(index.shape[1]) * dy  # each layer's lower edge (the edge layers extend)
        meets = (lo < y_range_mm[1]) & (lo + dy > y_range_mm[0])
        meets[0] |= y_range_mm[0] < lo[0]
        meets[-1] |= y_range_mm[1] > lo[-1] + dy
        index = index[:, meets]
    return dense[index].any(axis=1)


def check_in_air(phantom: VoxelPhantom, air_density_g_cm3: float = AIR_DENSITY_G_CM3) -> None:
    """Refuse (:class:`PPNNError`, one line) a phantom whose background is not air: it has no hull."""
    bg = get_material(phantom.background)
    if bg.density_g_cm3 >= air_density_g_cm3:
        raise PPNNError(f"--hull: phantom {phantom.name} stands in {phantom.background} "
                        f"({bg.density_g_cm3:g} g/cm3), not in air: it has no hull (use --hull none)")


def phantom_hull(phantom: VoxelPhantom, *, grid: VoxelGrid | None = None,
                 air_density_g_cm3: float = AIR_DENSITY_G_CM3, y_range_mm: tuple[float, float] | None = None) -> Hull:
    """The known hull of a phantom in air (module docstring): its outermost y-axis cylinder when that
    holds every non-air voxel, else the convex hull of the non-air voxels (their corners).

    ``grid``: the phantom rasterised (default :func:`~ppnn.sim.voxel_phantom.rasterise`).  A 3-D grid's
    non-air voxels are projected along y onto the (x, z) plane, over the layers that meet ``y_range_mm``
    (low, high; mm; None: every layer; a grid invariant in y ignores it): the hull is y-invariant, the
    extrusion of the widest section over those layers, so conservative for an object whose section
    changes with y (a head).  A background that is not air, or no non-air voxel (in those layers) ->
    :class:`PPNNError` (one line).
    """
    check_in_air(phantom, air_density_g_cm3)
    grid = rasterise(phantom) if grid is None else grid
    mask = _non_air(grid, air_density_g_cm3, y_range_mm)
    if not mask.any():
        where = "" if y_range_mm is None else f" at y {y_range_mm[0]:g}..{y_range_mm[1]:g} mm"
        raise PPNNError(f"--hull known: phantom {phantom.name} has no voxel denser than air{where}: no hull")
    zc, xc = grid.axis_centres_mm("z"), grid.axis_centres_mm("x")
    iz, ix = np.nonzero(mask)
    cyl = [p for p in phantom.primitives if isinstance(p, Cylinder) and p.axis == "y"
           and get_material(p.material).density_g_cm3 >= air_density_g_cm3]
    if cyl:
        body = max(cyl, key=lambda p: p.radius_mm)
        cx, cz = body.center_mm[0], body.center_mm[2]
        reach = np.hypot(xc[ix] - cx, zc[iz] - cz).max()
        if reach <= body.radius_mm + 0.5 * math.sqrt(2) * phantom.voxel_mm:
            name = f" {body.label!r}" if body.label else ""
            return Hull("ellipse", (cx, cz), (body.radius_mm, body.radius_mm),
                        source=f"cylinder{name} of the phantom definition (radius {body.radius_mm:g} mm)")
    return _mask_hull(mask, xc, zc, grid.voxel_mm[0], grid.voxel_mm[2],
                      f"convex hull of the non-air voxels (density >= {air_density_g_cm3:g} g/cm3)")


def _mask_hull(mask: np.ndarray, xc: np.ndarray, zc: np.ndarray, dx: float, dz: float, source: str) -> Hull:
    """The convex polygon around the cells of ``mask`` (nz, nx) (centres ``xc``, ``zc``, size ``dx`` x ``dz``, mm):
    the corners of each row's outermost cells."""
    from scipy.spatial import ConvexHull  # scipy loads here: only a voxel hull needs it

    iz, ix = np.nonzero(mask)
    lo = np.full(zc.size, np.inf)
    hi = np.full(zc.size, -np.inf)
    np.minimum.at(lo, iz, xc[ix])
    np.maximum.at(hi, iz, xc[ix])
    rows = np.nonzero(np.isfinite(lo))[0]
    pts = np.concatenate([np.stack([x, zc[rows] + s * dz / 2], axis=1)
                          for x in (lo[rows] - dx / 2, hi[rows] + dx / 2) for s in (-1, 1)])
    ch = ConvexHull(pts)
    return Hull("polygon", vertices_mm=pts[ch.vertices], source=f"{source}, {len(ch.vertices)} vertices")


def scan_air_lines(simulations: list[VoxelSimulationConfig], tables, u_edges_mm: np.ndarray, *, depth_mm: float,
                   scanner: Scanner | None = None, energy_in_MeV: float | None = None) -> np.ndarray:
    """(n_angles, n_u) True where a detector bin's straight lines crossed only air (``carve``'s first pass).

    Each projection's protons (``simulations``, one per angle, transported with ``tables``) are binned
    by where the straight line from the entry to the exit position crosses ``depth_mm`` (mm, the
    rotation axis' depth) into the bins ``u_edges_mm`` (n_u + 1,); a bin whose mean measured WEPL
    (:func:`ppnn.imaging.path_models.block_inputs` with ``scanner``) is below :data:`CARVE_WEPL_MM`
    is air; a bin without protons is not (nothing says so).
    """
    n_u = u_edges_mm.size - 1
    du = float(u_edges_mm[1] - u_edges_mm[0])
    out = np.zeros((len(simulations), n_u), dtype=bool)
    for k, sim in enumerate(simulations):
        s_w, s_n = np.zeros(n_u), np.zeros(n_u)
        frac = depth_mm / sim.phantom.thickness_mm
        for rows, _n in iterate_voxel(sim, tables=tables):
            if rows["energy_out_MeV"].size == 0:
                continue
            f = block_inputs(rows, scanner, energy_in_MeV)
            u = f["x_in_mm"] + (f["x_out_mm"] - f["x_in_mm"]) * frac
            j = np.floor((u - u_edges_mm[0]) / du).astype(np.int64)
            ok = (j >= 0) & (j < n_u)
            s_w += np.bincount(j[ok], wepl_mm(f["energy_in_MeV"], f["energy_out_MeV"])[ok], n_u)
            s_n += np.bincount(j[ok], minlength=n_u)
        with np.errstate(invalid="ignore"):
            out[k] = (s_n > 0) & (s_w / np.maximum(s_n, 1) < CARVE_WEPL_MM)
    return out


def carve_hull(air_lines: np.ndarray, u_edges_mm: np.ndarray, angles_rad: np.ndarray, *,
               center_mm: tuple[float, float], x_mm: np.ndarray, z_mm: np.ndarray) -> Hull:
    """Space carving (module docstring): the convex hull of the image pixels (centres ``x_mm`` (nx,),
    ``z_mm`` (nz,), object frame, equally spaced) that lie on no air line of ``air_lines``
    (n_angles, n_u) at ``angles_rad`` (bins ``u_edges_mm``, beam frame) and inside the field at every
    angle (the disc the scan sees).  Nothing left -> :class:`PPNNError`."""
    Z, X = np.meshgrid(z_mm, x_mm, indexing="ij")
    du = float(u_edges_mm[1] - u_edges_mm[0])
    n_u = u_edges_mm.size - 1
    inside = np.ones(X.shape, dtype=bool)
    for k, a in enumerate(np.asarray(angles_rad, dtype=np.float64)):  # a loop over angles, not protons
        ub, _ = object_to_beam(X, Z, float(a), center_mm)
        j = np.floor((ub - u_edges_mm[0]) / du).astype(np.int64)
        ok = (j >= 0) & (j < n_u)
        inside &= ok & ~air_lines[k, np.clip(j, 0, n_u - 1)]  # outside the field at an angle: not scanned
    if not inside.any():
        raise PPNNError("--hull carve: every pixel lies on a line of air (mean WEPL below "
                        f"{CARVE_WEPL_MM:g} mm): the hull contains no proton")
    return _mask_hull(inside, x_mm, z_mm, float(x_mm[1] - x_mm[0]), float(z_mm[1] - z_mm[0]),
                      f"space carving of {air_lines.shape[0]} projections (lines of mean WEPL below "
                      f"{CARVE_WEPL_MM:g} mm are air)")


def hull_segments(hull: Hull, x_in_mm: np.ndarray, theta_in_rad: np.ndarray, x_out_mm: np.ndarray,
                  theta_out_rad: np.ndarray, *, angle_rad: float, center_mm: tuple[float, float],
                  z_in_mm: float, z_out_mm: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-proton hull entry and exit depths (beam frame, mm) from the measured entry and exit lines.

    ``x_in_mm``, ``theta_in_rad`` at the entrance plane ``z_in_mm``, ``x_out_mm``, ``theta_out_rad``
    at the exit plane ``z_out_mm`` ((N,) each, beam frame); the object is rotated by ``angle_rad``
    about ``center_mm`` (x, z) (:func:`ppnn.sim.voxel_phantom.object_to_beam`).  Returns
    ``(z_a, z_b, hit)``: where the entry line first meets the hull and the exit line last leaves
    it, clipped to [z_in, z_out]; ``hit`` False (and z_a, z_b the planes) where a line misses the
    hull or ``z_b - z_a`` is below 1e-6 mm.
    """
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    cx, cz = center_mm

    def chord(x: np.ndarray, theta: np.ndarray, z0: float):
        ddx, ddz = np.tan(np.asarray(theta, dtype=np.float64)), 1.0  # beam frame: a unit step in depth
        bx, bz = np.asarray(x, dtype=np.float64) - cx, z0 - cz
        return hull.chord(cx + c * bx + s * bz, cz - s * bx + c * bz, c * ddx + s * ddz, -s * ddx + c * ddz)

    t_a, _, hit_a = chord(x_in_mm, theta_in_rad, z_in_mm)
    _, t_b, hit_b = chord(x_out_mm, theta_out_rad, z_out_mm)
    z_a = np.clip(z_in_mm + np.where(hit_a, t_a, 0.0), z_in_mm, z_out_mm)
    z_b = np.clip(z_out_mm + np.where(hit_b, t_b, 0.0), z_in_mm, z_out_mm)
    hit = hit_a & hit_b & (z_b - z_a > _MIN_SEGMENT_MM)
    return np.where(hit, z_a, z_in_mm), np.where(hit, z_b, z_out_mm), hit


def check_field_reaches_hull(hull: Hull, u_mm: np.ndarray, angles_rad: np.ndarray, *, center_mm: tuple[float, float],
                             z_in_mm: float, z_out_mm: float) -> None:
    """Refuse (:class:`PPNNError`, one line) a hull that no straight beam line of the field (lateral
    positions ``u_mm``, beam frame) crosses at any of ``angles_rad``: no proton would cross it."""
    u = np.asarray(u_mm, dtype=np.float64)
    zero = np.zeros_like(u)
    for a in np.asarray(angles_rad, dtype=np.float64):
        if hull_segments(hull, u, zero, u, zero, angle_rad=float(a), center_mm=center_mm, z_in_mm=z_in_mm,
                         z_out_mm=z_out_mm)[2].any():
            return
    raise PPNNError(f"--hull: no line of the field ({u.min():g} .. {u.max():g} mm) crosses the hull "
                    f"({hull.source}): it contains no proton")


@dataclass
class HullPaths:
    """The paths of a :class:`~ppnn.imaging.path_models.PathModel` with a hull: air lines outside,
    the estimator's segment model inside (:data:`HULL_METHODS`); counts the protons that miss it.

    ``pm.z_mm`` must run from the entrance plane (``z_mm[0]``) to the exit plane (``z_mm[-1]``).
    """

    pm: PathModel
    hull: Hull
    center_mm: tuple[float, float]
    mode: str = "known"
    protons_missing: int = 0
    protons_seen: int = 0

    def __post_init__(self) -> None:
        check_hull_method(self.pm.method)

    @property
    def kind(self) -> str | None:
        """The segment estimator (None: the true path)."""
        return HULL_METHODS[self.pm.method]

    def _segments(self, rows: dict[str, np.ndarray], angle_rad: float
                  ) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray]:
        """The block's estimator inputs and hull segments ``(f, z_a, z_b, hit)``; adds the block to the counts."""
        f = self.pm.inputs(rows)
        z = self.pm.z_mm
        z_a, z_b, hit = hull_segments(self.hull, f["x_in_mm"], f["theta_in_rad"], f["x_out_mm"], f["theta_out_rad"],
                                      angle_rad=angle_rad, center_mm=self.center_mm, z_in_mm=float(z[0]),
                                      z_out_mm=float(z[-1]))
        self.protons_seen += int(hit.size)
        self.protons_missing += int(np.count_nonzero(~hit))
        return f, z_a, z_b, hit

    def positions(self, rows: dict[str, np.ndarray], angle_rad: float, axes: tuple[str, ...] = ("x",),
                  ) -> list[np.ndarray]:
        """(N, P) positions (mm) at ``pm.z_mm`` along each of ``axes`` ("x", "y") of a block of the
        transport's rows at projection angle ``angle_rad``; adds the block to the counts."""
        f, z_a, z_b, hit = self._segments(rows, angle_rad)
        z = self.pm.z_mm
        if self.kind is None:
            return [self.pm.positions(rows, a) for a in axes]
        if self.kind == SEGMENT_NET:
            return [self.segment_net_paths(f, z_a, z_b, hit, a)[0] for a in axes]
        opts: dict = {}
        est = self.pm.estimator
        if self.kind == "csp":
            opts["lambdas"] = lambda_factors(est.track_wepl_mm(f["energy_in_MeV"], f["energy_out_MeV"]), est.r0_mm)
            opts["newton_iterations"] = est.newton_iterations
        elif self.kind == "mlp":
            opts["coefficients"] = est.coefficients
        out = []
        for axis in axes:
            p, ang = ("x", "theta") if axis == "x" else ("y", "phi")
            args = (f[f"{p}_in_mm"], f[f"{ang}_in_rad"], f[f"{p}_out_mm"], f[f"{ang}_out_rad"])
            xs = segment_paths(self.kind, z, *args, z_a, z_b, **opts)
            if not hit.all():  # the protons that miss the hull: SLP through the whole box
                miss = ~hit
                xs[miss] = segment_paths("slp", z, *(a[miss] for a in args), z_a[miss], z_b[miss])
            out.append(xs)
        return out

    def positions_and_variance(self, rows: dict[str, np.ndarray], angle_rad: float, axis: str = "x"
                               ) -> tuple[np.ndarray, np.ndarray]:
        """(N, P) positions as :meth:`positions` and (N,) the mean predicted variance (mm^2) over the
        planes inside each proton's segment (the learned path only: :class:`PPNNError` otherwise)."""
        if self.kind != SEGMENT_NET:
            raise PPNNError(f"method {self.pm.method}: predicts no path uncertainty on hull segments (ppnn-plus does)")
        f, z_a, z_b, hit = self._segments(rows, angle_rad)
        z = self.pm.z_mm
        pos, sig = self.segment_net_paths(f, z_a, z_b, hit, axis, with_sigma=True)
        inside = (z[None, :] > z_a[:, None]) & (z[None, :] < z_b[:, None])
        var = np.sum(np.where(inside, sig * sig, 0.0), axis=1) / np.maximum(np.count_nonzero(inside, axis=1), 1)
        return pos, var

    def segment_net_paths(self, f: dict[str, np.ndarray], z_a: np.ndarray, z_b: np.ndarray, hit: np.ndarray, axis: str,
                     with_sigma: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
        """The learned path on the segments (the protons that miss the hull: the SLP through the box, sigma 0)."""
        a, o = ("x", "theta"), ("y", "phi")
        (p, ang), (p2, ang2) = (a, o) if axis == "x" else (o, a)
        own = (f[f"{p}_in_mm"], f[f"{ang}_in_rad"], f[f"{p}_out_mm"], f[f"{ang}_out_rad"])
        other = (f[f"{p2}_in_mm"], f[f"{ang2}_in_rad"], f[f"{p2}_out_mm"], f[f"{ang2}_out_rad"])
        z = self.pm.z_mm
        pos = segment_paths("slp", z, *own, np.full(hit.size, z[0]), np.full(hit.size, z[-1]))
        sig = np.zeros_like(pos) if with_sigma else None
        if hit.any():
            hp, hs = self.pm.estimator.segment(tuple(v[hit] for v in own), tuple(v[hit] for v in other),
                                               f["energy_out_MeV"][hit], z_a[hit], z_b[hit], with_sigma=with_sigma)
            pos[hit] = hp
            if with_sigma:
                sig[hit] = hs
        return pos, sig

    def check_crossed(self) -> None:
        """Refuse (:class:`PPNNError`, one line) a run in which every proton missed the hull."""
        if self.protons_seen and self.protons_missing == self.protons_seen:
            raise PPNNError(f"--hull {self.mode}: all {self.protons_seen} protons missed the hull ({self.hull.source}): "
                            "it contains no proton")

    def metadata(self) -> dict:
        """``hull`` (its description) and ``protons_missing_hull`` for an image's metadata."""
        return {"hull": {"mode": self.mode, **self.hull.to_json_dict()}, "protons_missing_hull": self.protons_missing}


def hull_paths_for(config: Any, paths: dict[str, PathModel], tables: Any, mc_planes: bool, *,
                   y_range_mm: tuple[float, float] | None = None) -> dict[str, HullPaths]:
    """Per method its :class:`HullPaths` on the hull of a CT scan's ``config`` (a
    :class:`~ppnn.imaging.ct.CTConfig` with ``hull`` known or carve): the phantom's hull (of its layers
    that meet ``y_range_mm``, mm: a volume's rows, :func:`phantom_hull`), or the one carved from a first
    pass over the projections.  Refused (:class:`PPNNError`) for a method without a segment model, or a
    hull that no line of the field crosses."""
    for m in paths:
        check_hull_method(m)
    ph = config.phantom
    if config.hull == "known":
        hull = phantom_hull(ph, grid=tables.grid, y_range_mm=y_range_mm)
    else:
        u_edges = ph.rotation_center_mm[0] + (np.arange(config.n_u + 1) - config.n_u / 2) * config.pixel_mm
        e_in = None if config.scanner is None else entry_energy_MeV(config.scanner, config.energy_MeV)
        air = scan_air_lines([config.simulation(k, mc_planes=mc_planes) for k in range(config.n_angles)], tables,
                             u_edges, depth_mm=ph.rotation_center_mm[1], scanner=config.scanner, energy_in_MeV=e_in)
        hull = carve_hull(air, u_edges, config.angles_rad, center_mm=ph.rotation_center_mm,
                          x_mm=ph.rotation_center_mm[0] + config.u_centres_mm,
                          z_mm=ph.rotation_center_mm[1] + config.u_centres_mm)
    check_field_reaches_hull(hull, ph.rotation_center_mm[0] + config.u_centres_mm, config.angles_rad,
                             center_mm=ph.rotation_center_mm, z_in_mm=0.0, z_out_mm=ph.thickness_mm)
    return {m: HullPaths(pm, hull, ph.rotation_center_mm, config.hull) for m, pm in paths.items()}
