"""Proton CT volumes: projections binned along estimated paths, reconstructed by RTK (parallel or cone beam).

Acquisition as for a slice (:mod:`ppnn.imaging.ct`: the same :class:`~ppnn.imaging.ct.CTConfig`,
the same angles, seeds and transport), but the parallel field covers ``n_v`` rows in y
(``VolumeConfig.y_range_mm``) as well as the ``n_u`` columns in x.  Per proton: its WEPL
(:func:`ppnn.imaging.wepl.wepl_mm`) and its estimated path in x and y (any registered
estimator, :func:`ppnn.imaging.path_models.path_model`, as the slice uses it).

Binning (ours, :func:`bin_volume_block`: :func:`ppnn.imaging.distance_driven.bin_along_paths` in 3-D,
with the paths in x and y from the same estimator on the two projections; ``VolumeConfig.binning``):

* ``"axis"`` (default): each proton goes to the detector pixel ``(v, u)`` where its estimated path
  crosses the plane through the rotation axis (the depth plane nearest to it); per pixel the robust
  cuts of the slice (WEPL and exit-angle changes at ``n_sigma`` robust sigmas,
  :func:`ppnn.imaging.binning.robust_keep`), then the mean WEPL less the background's
  (:func:`ppnn.imaging.distance_driven.mean_projection`).  Row by row this is the slice's binning on
  that one plane: a row of the volume is binned exactly as the slice's central sinogram (u clipped
  into the edge columns for the cut statistics; protons crossing outside the rows are left out).
* ``"depth"`` (distance-driven, PCT's ``pctbinning`` idea, Rit et al., Med. Phys. 40 (2013) 031103):
  the WEPL goes to the pixel the path crosses at every depth plane of the method (for a cone, the
  point's image from the source on the detector, :func:`detector_positions_mm`), with the weights of
  the axis binning (its cuts); the projection is the mean over the planes: per pixel the sum over
  planes and protons of weight x WEPL over the sum of weights (each proton counts once per plane it
  crosses the pixel at), less the background's.  A proton whose path stays in one pixel counts as in
  ``"axis"``; the two differ where paths cross pixel edges, so even a 2-D phantom's parallel scan
  gives other bytes than ``"axis"``.

Reconstruction (RTK's): the stack of projections is an ``itk.Image[itk.F, 3]`` of size
(n_u, n_v, n_angles) with its ``rtk.ThreeDCircularProjectionGeometry`` (one gantry angle
per projection, source-to-detector distance 0: a parallel beam), reconstructed by
``rtk.FDKConeBeamReconstructionFilter`` (the ramp of :data:`ppnn.imaging.distance_driven.FILTERS`, RTK's
windows at cut frequency 1, the Nyquist frequency) and ``rtk.SARTConeBeamReconstructionFilter``
(Joseph forward and back projectors), in :mod:`ppnn.imaging.rtk_volume`.  Both give
``RSP - RSP_background``; the background is added back as for the slice.

Geometry conventions: RTK rotates about its y axis through its origin and, at gantry angle
``theta``, projects ``u = x cos(theta) - z sin(theta)`` along its rotated z, ``v = y``.  Our
object rotated by ``phi`` shows the point ``(x, z)`` at beam-frame
``u - c_x = (x - c_x) cos(phi) - (z - c_z) sin(phi)`` (:func:`ppnn.sim.voxel_phantom.object_to_beam`),
so ``theta = phi`` (degrees) and RTK's frame is ours shifted by the rotation centre
``(c_x, 0, c_z)``.  The returned volume is in our object frame: arrays (nz, ny, nx), voxel
centres ``x_centres_mm`` etc., identity direction.

Several methods: :func:`make_volume_multi` bins one simulated scan along each method's paths
(as :func:`ppnn.imaging.ct.make_ct_multi` does for slices); :func:`make_volume` is that
function with one method, so the CLI (``ppnn ct --volume``) and the app's volume share one path.

Cone beam (``VolumeConfig.source_distance_mm`` D): a point source at beam-frame
``(c_x, 0, c_z - D)`` (:class:`ppnn.sim.voxel_transport.VoxelSimulationConfig`, beam "cone")
lights the detector, a virtual flat panel at the axis plane (pixels in isocentre units), through
the entrance field shrunk to it (:func:`scan_simulation`).  The axis binning is the parallel beam's
(the crossing of the axis plane is the detector coordinate; the depth binning magnifies each plane's
points onto it); the background is subtracted along
each pixel's ray (:func:`background_wepl_mm`).  RTK: ``AddProjection(D, 2 D, phi + 180 deg)``
with the pixels scaled by 2 and the columns reversed (:func:`ppnn.imaging.rtk_volume.rtk_geometry`), the
rows padded for the cone's magnification (:func:`ppnn.imaging.rtk_volume.cone_pad_rows`); RTK's FDK
applies the cone weights.

Objects in air (``CTConfig.hull`` ``"known"``, :mod:`ppnn.imaging.hull`): the hull is the phantom's, extruded
along y - the (x, z) hull of its non-air voxels in the layers that the rows' rays cross (for a cone the rows
widened by its magnification at the faces, :func:`hull_y_range_mm`) - so every proton's hull segment comes
from its x-z entry and exit lines alone, and the same segment carries its path in x and in y
(:meth:`ppnn.imaging.hull.HullPaths.positions` at the projection's angle; the estimator's segment model
inside, straight lines in air); both binnings use those paths.  The hull is y-invariant: conservative for
an object whose section changes with y (a head: its widest section over the rows).  The metadata record the
hull and ``protons_missing_hull`` as a slice's do.  ``"carve"`` is refused: the slice's carving bins
parallel straight lines at one depth over one row, and a volume's lines (a cone's diverge) cross several
rows whose air must be tested row by row.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np
from tqdm import tqdm

from ppnn import __version__
from ppnn.core.errors import PPNNError, PhysicsConfigError
from ppnn.core.jsonable import to_jsonable
from ppnn.core.progress import Progress
from ppnn.imaging.ct import CTConfig
from ppnn.imaging.distance_driven import bin_along_paths, mean_projection
from ppnn.imaging.h5file import read_result_h5, write_result_h5
from ppnn.imaging.hull import HullPaths, hull_paths_for
from ppnn.imaging.path_models import TRUE_PATH, PathModel, block_inputs, path_model
from ppnn.imaging.rtk_volume import SART_LAMBDA, rtk_image, rtk_reconstructions
from ppnn.imaging.wepl import reference_energy_MeV, rsp_of_material, true_rsp_map, wepl_mm
from ppnn.io.atomic import atomic_path
from ppnn.sim.scanner import entry_energy_MeV
from ppnn.sim.voxel_phantom import VoxelPhantom
from ppnn.sim.voxel_transport import VoxelSimulationConfig, VoxelTables, iterate_voxel, voxel_tables

__all__ = ["VOLUME_FORMAT", "DEFAULT_ROWS", "CONE_MARGIN_MM", "BINNINGS", "VolumeConfig", "CTVolume",
           "detector_positions_mm", "bin_volume_block", "scan_simulation", "background_wepl_mm", "centred_rows_mm",
           "hull_y_range_mm", "VolumeSetup", "volume_tables", "volume_setup", "volume_projection", "add_projection_book", "make_volume", "make_volume_multi",
           "volume_from_projections", "write_volume", "read_volume", "write_volume_mha"]

VOLUME_FORMAT = "ppnn-ct-volume"
#: rows in y of a volume of a phantom invariant in y (no y range) when none are given
DEFAULT_ROWS = 8
#: a cone's source must lie this far beyond the phantom's half-thickness and the reconstructed
#: square's half-diagonal (mm)
CONE_MARGIN_MM = 10.0
#: ways of binning a proton into the detector (``VolumeConfig.binning``, module docstring)
BINNINGS: tuple[str, ...] = ("axis", "depth")


@dataclass(frozen=True)
class VolumeConfig:
    """A volume scan: a slice's scan and reconstruction settings plus the rows in y.

    Parameters
    ----------
    ct : CTConfig
        Phantom, method, protons (over all angles and rows), angles, seed, beam, pixel (the
        voxel edge in x, y and z), field half width in x, cuts, filter, SART iterations.
    y_range_mm : (low, high) or None
        The rows (object frame y, mm): ``n_v = (high - low) / pixel_mm`` rows of
        ``pixel_mm`` (must divide).  None: the phantom's y range (a 3-D phantom; the fewest rows
        that cover it, centred on it, where ``pixel_mm`` does not divide it), or ``DEFAULT_ROWS``
        rows centred on y = 0 for a phantom invariant in y.
    source_distance_mm : float or None
        None: a parallel beam.  D (mm): a cone beam from a point source D upstream of the
        rotation axis (module docstring, "Cone beam"); D must exceed the phantom's
        half-thickness (either side of the axis) and the reconstructed square's half-diagonal
        by ``CONE_MARGIN_MM`` (else :class:`PPNNError`).
    sart_lambda : float in (0, 2)
        Relaxation of RTK's SART.
    binning : {"axis", "depth"}
        ``"axis"``: each proton into the pixel where its path crosses the plane nearest the rotation
        axis; ``"depth"``: into the pixel its path crosses at every depth plane, averaged over the
        planes (module docstring, "Binning").  Recorded in the config when not ``"axis"``.

    ``ct.hull``: ``"none"`` or ``"known"`` (the phantom's hull extruded along y: module docstring, "Objects
    in air"); ``"carve"`` -> :class:`PPNNError`.
    """

    ct: CTConfig
    y_range_mm: tuple[float, float] | None = None
    source_distance_mm: float | None = None
    sart_lambda: float = SART_LAMBDA
    binning: str = "axis"

    def __post_init__(self) -> None:
        if not isinstance(self.ct, CTConfig):
            raise PhysicsConfigError(f"VolumeConfig.ct must be a CTConfig, got {type(self.ct).__name__}")
        if self.source_distance_mm is not None:
            object.__setattr__(self, "source_distance_mm", self._checked_source_distance())
        if self.ct.hull == "carve":
            raise PPNNError("hull carve: not for a volume (its lines cross several rows; a slice carves: "
                            "ppnn ct without --volume); give known or none")
        d = self.ct.pixel_mm
        if self.binning not in BINNINGS:
            raise PhysicsConfigError(f"binning must be one of {', '.join(BINNINGS)}, got {self.binning!r}")
        yr = self.y_range_mm
        if yr is None:
            ph = self.ct.phantom
            yr = (-DEFAULT_ROWS * d / 2, DEFAULT_ROWS * d / 2) if ph.y_range_mm is None else _covering_rows(ph, d)
        try:
            lo, hi = (float(a) for a in yr)
        except (TypeError, ValueError):
            raise PhysicsConfigError(f"y_range_mm must be (low, high) in mm, got {yr!r}") from None
        n = (hi - lo) / d
        if not (math.isfinite(lo) and math.isfinite(hi) and hi > lo) or abs(n - round(n)) > 1e-6:
            raise PhysicsConfigError(f"y_range_mm must be finite, high > low, a whole number of {d:g} mm rows; "
                                     f"got {yr!r}")
        object.__setattr__(self, "y_range_mm", (lo, hi))
        if not (0 < float(self.sart_lambda) < 2):
            raise PhysicsConfigError(f"sart_lambda must be in (0, 2), got {self.sart_lambda!r}")

    def _checked_source_distance(self) -> float:
        try:
            dist = float(self.source_distance_mm)
        except (TypeError, ValueError):
            raise PPNNError(f"source_distance_mm must be a number of mm, got {self.source_distance_mm!r}") from None
        ph = self.ct.phantom
        cz = ph.rotation_center_mm[1]
        d_min = max(cz, ph.thickness_mm - cz, math.sqrt(2.0) * self.ct.n_u / 2 * self.ct.pixel_mm) + CONE_MARGIN_MM
        if not (math.isfinite(dist) and dist > d_min):
            raise PPNNError(f"source_distance_mm must exceed {d_min:g} mm for phantom {ph.name!r} (its half-thickness "
                            f"and the reconstructed square's half-diagonal + {CONE_MARGIN_MM:g} mm), got {dist:g}")
        return dist

    @property
    def n_v(self) -> int:
        """Detector rows (y)."""
        lo, hi = self.y_range_mm
        return int(round((hi - lo) / self.ct.pixel_mm))

    @property
    def v_centres_mm(self) -> np.ndarray:
        """(n_v,) row centres (object and beam frame y: the rotation keeps y), mm."""
        return self.y_range_mm[0] + (np.arange(self.n_v) + 0.5) * self.ct.pixel_mm

    def to_json_dict(self) -> dict:
        """JSON-able description."""
        d = {"ct": self.ct.to_json_dict(), "y_range_mm": list(self.y_range_mm),
             "source_distance_mm": self.source_distance_mm, "sart_lambda": self.sart_lambda}
        return d if self.binning == "axis" else {**d, "binning": self.binning}


def _covering_rows(phantom: VoxelPhantom, pixel_mm: float) -> tuple[float, float]:
    """The phantom's y range, or the fewest whole rows of ``pixel_mm`` that cover it, centred on it, mm."""
    lo, hi = phantom.y_range_mm
    n = math.ceil((hi - lo) / pixel_mm - 1e-6)
    if abs((hi - lo) / pixel_mm - n) <= 1e-6:
        return lo, hi
    mid = 0.5 * (lo + hi)
    return mid - 0.5 * n * pixel_mm, mid + 0.5 * n * pixel_mm


@dataclass(frozen=True)
class CTVolume:
    """A reconstructed volume (object frame, arrays indexed (z, y, x)).

    Attributes
    ----------
    rsp, rsp_true : (nz, ny, nx)
        RTK's FDK and the truth (the phantom's RSP averaged over each voxel's x-z square at
        the row's centre y: a 3-D phantom's own layer there).
    extra : dict of (nz, ny, nx) arrays
        ``rsp_sart`` (RTK's SART).
    projections_mm : (n_angles, n_v, n_u)
        Mean WEPL less the background's (binned at the plane through the axis, or over the depth
        planes), mm.
    x_centres_mm, y_centres_mm, z_centres_mm : voxel centres, mm
    pixel_mm : float
        Voxel edge (x, y and z), mm.
    meta : dict
    """

    rsp: np.ndarray
    rsp_true: np.ndarray
    extra: dict
    projections_mm: np.ndarray
    x_centres_mm: np.ndarray
    y_centres_mm: np.ndarray
    z_centres_mm: np.ndarray
    pixel_mm: float
    meta: dict = field(default_factory=dict)

    @property
    def origin_mm(self) -> tuple[float, float, float]:
        """Centre of voxel (0, 0, 0) as (x, y, z), mm (ITK's order)."""
        return float(self.x_centres_mm[0]), float(self.y_centres_mm[0]), float(self.z_centres_mm[0])


def detector_positions_mm(xs: np.ndarray, ys: np.ndarray, z_mm: np.ndarray, center_mm: tuple[float, float],
                          source_distance_mm: float | None) -> tuple[np.ndarray, np.ndarray]:
    """Where the paths' points (beam frame, ``xs``, ``ys`` (m, P) at depths ``z_mm`` (P,), mm) fall on the
    detector at the axis plane: themselves for a parallel beam; for a cone, their images from the source at
    ``(c_x, 0, c_z - D)``: ``c_x + (x - c_x) D / (D + z - c_z)`` and ``y D / (D + z - c_z)``."""
    if source_distance_mm is None:
        return xs, ys
    dist = float(source_distance_mm)
    cx, cz = center_mm
    f = dist / (dist + np.asarray(z_mm, dtype=np.float64) - cz)
    return xs + (xs - cx) * (f - 1.0), ys * f


def bin_volume_block(setup: VolumeSetup, method: str, rows: dict[str, np.ndarray], w: np.ndarray,
                     cuts: list[np.ndarray], s_w: np.ndarray, s_n: np.ndarray, *, hull: HullPaths | None = None,
                     angle_rad: float = 0.0) -> int:
    """Bin one block of protons along ``method``'s paths in x and y into ``s_w``, ``s_n`` in place
    (:func:`ppnn.imaging.distance_driven.bin_along_paths` in 3-D); returns the protons kept.

    ``rows``: the transport's rows; ``w`` (m,) WEPL, mm; ``cuts`` the (m,) variables cut per pixel.
    ``hull``: the method's paths on the hull (:class:`~ppnn.imaging.hull.HullPaths`, at the projection's
    ``angle_rad``; it counts the protons that miss it) for both x and y; None: over the whole box.
    Binning ``"axis"``: the paths at the plane nearest the axis (``s_w`` (1, n_v, n_u)); ``"depth"``: at
    every plane of the method, their images on the detector (:func:`detector_positions_mm`), ``s_w``
    (P, n_v, n_u); the cuts in both at the axis plane.
    """
    config = setup.config
    pm, d_c = setup.paths[method], setup.d_c[method]
    if hull is None:
        xs, ys = pm.positions(rows, "x"), pm.positions(rows, "y")
    else:
        xs, ys = hull.positions(rows, angle_rad, axes=("x", "y"))
    if config.binning == "axis":
        xs, ys, d_c = xs[:, d_c:d_c + 1], ys[:, d_c:d_c + 1], 0
    else:
        xs, ys = detector_positions_mm(xs, ys, pm.z_mm, config.ct.phantom.rotation_center_mm, config.source_distance_mm)
    return bin_along_paths(xs, w, cuts, d_c, setup.u0_mm, config.ct.pixel_mm, config.ct.n_sigma, s_w, s_n,
                           policy=config.ct.policy, ys=ys, v0_mm=config.y_range_mm[0])


def scan_simulation(config: VolumeConfig, k: int, *, mc_planes: bool):
    """The transport of projection ``k``: the slice's (:meth:`ppnn.imaging.ct.CTConfig.simulation`) with the
    rows' field in y; a cone lights the same detector at the axis from its source at beam-frame
    ``(c_x, 0, c_z - D)``, so its entrance field (z = 0) is the detector shrunk by ``(D - c_z) / D``
    towards the source."""
    sim = config.ct.simulation(k, mc_planes=mc_planes)
    if config.source_distance_mm is None:
        return dataclasses.replace(sim, field_y_mm=config.y_range_mm)
    dist = config.source_distance_mm
    cx, cz = config.ct.phantom.rotation_center_mm
    f = (dist - cz) / dist
    (x0, x1), (y0, y1) = sim.field_x_mm, config.y_range_mm
    return dataclasses.replace(sim, beam="cone", source_distance_mm=dist, field_x_mm=(cx + f * (x0 - cx), cx + f * (x1 - cx)),
                               field_y_mm=(f * y0, f * y1))


def background_wepl_mm(config: VolumeConfig, background_rsp: float) -> float | np.ndarray:
    """The background's WEPL between the faces along each pixel's ray, mm: ``b L`` (parallel), or
    (n_v, n_u) ``b L sqrt(1 + (u^2 + v^2) / D^2)`` for a cone (the ray from the source through the
    pixel centre (u, v) at the axis; u from the axis, v = y)."""
    L = config.ct.phantom.thickness_mm
    if config.source_distance_mm is None:
        return background_rsp * L
    u = config.ct.u_centres_mm[None, :]
    v = config.v_centres_mm[:, None]
    return background_rsp * L * np.sqrt(1.0 + (u**2 + v**2) / config.source_distance_mm**2)


def centred_rows_mm(phantom: VoxelPhantom, pixel_mm: float, n_rows: int) -> tuple[float, float]:
    """The y range (low, high), mm, of ``n_rows`` rows of ``pixel_mm`` centred on the phantom's y range
    (on y = 0 for a phantom invariant in y): the ``y_range_mm`` of a :class:`VolumeConfig` of a few
    slices.  ``n_rows`` < 1 -> :class:`PhysicsConfigError`."""
    if isinstance(n_rows, bool) or not isinstance(n_rows, (int, np.integer)) or n_rows < 1:
        raise PhysicsConfigError(f"n_rows must be a whole number >= 1, got {n_rows!r}")
    yr = phantom.y_range_mm
    mid = 0.0 if yr is None else 0.5 * (float(yr[0]) + float(yr[1]))
    half = 0.5 * int(n_rows) * float(pixel_mm)
    return mid - half, mid + half


def hull_y_range_mm(config: VolumeConfig) -> tuple[float, float]:
    """The y range (low, high), mm, that the rays through the rows cross between the faces: the rows'
    (parallel beam); a cone's ray to row height v at the axis has ``y = v (D + z - c_z) / D`` at depth z,
    so the rows widened to the extremes of ``(D - c_z) / D`` and ``(D + L - c_z) / D`` times their edges."""
    lo, hi = config.y_range_mm
    if config.source_distance_mm is None:
        return lo, hi
    dist, ph = config.source_distance_mm, config.ct.phantom
    cz = ph.rotation_center_mm[1]
    ends = [v * f for v in (lo, hi) for f in ((dist - cz) / dist, (dist + ph.thickness_mm - cz) / dist)]
    return min(ends), max(ends)


@dataclass(frozen=True, eq=False)
class VolumeSetup:
    """What every projection of a volume scan shares (:func:`volume_setup`): per method its path model
    (``paths``) and its plane ``d_c`` nearest the rotation axis, ``mc_planes`` (method ``true``), the
    scanner's entry energy ``e_in`` (MeV, None: ideal), the first detector column's lower edge ``u0_mm``,
    ``background_rsp`` and per method its paths on the hull (``hull_paths``; None: ``hull`` none; their
    counts stay 0: each projection counts on its own copy, :func:`volume_projection`)."""

    config: VolumeConfig
    paths: dict[str, PathModel]
    d_c: dict[str, int]
    mc_planes: bool
    e_in: float | None
    u0_mm: float
    background_rsp: float
    hull_paths: dict[str, HullPaths] | None = None

    def simulation(self, k: int) -> VoxelSimulationConfig:
        """The transport of projection ``k``: the slice's, its field over the rows."""
        return scan_simulation(self.config, k, mc_planes=self.mc_planes)


def volume_tables(config: VolumeConfig, methods: list[str] | None = None) -> VoxelTables:
    """The voxel kernel tables every projection of ``config``'s scan for ``methods`` (default its ``ct.method``)
    uses (the Monte Carlo scores the depth planes when one is ``true``)."""
    return voxel_tables(scan_simulation(config, 0, mc_planes=TRUE_PATH in (methods or [config.ct.method])))


def volume_setup(config: VolumeConfig, methods: list[str] | None = None, *,
                 tables: VoxelTables | None = None, paths: dict[str, PathModel] | None = None) -> VolumeSetup:
    """The :class:`VolumeSetup` of ``config`` for ``methods`` (default: its ``ct.method``); none -> PPNNError.
    With a hull, its paths on the phantom's hull over :func:`hull_y_range_mm` (``tables``: the scan's
    :func:`volume_tables`, whose grid it takes; default: built here).  ``paths``: path models already
    built for these planes (as the slice's ``make_ct_multi`` takes them); the others are built here."""
    methods = list(dict.fromkeys(methods or [config.ct.method]))
    if not methods:
        raise PPNNError("make_volume_multi: no method given")
    cfg = config.ct
    ph = cfg.phantom
    L = ph.thickness_mm
    planes = np.linspace(0.0, L, int(round(L / cfg.plane_mm)) + 1)
    given = paths or {}
    pms = {m: given[m] if m in given else path_model(m, planes, energy_MeV=cfg.energy_MeV, thickness_mm=L,
                                                     physics=cfg.physics, model=cfg.model, scanner=cfg.scanner,
                                                     in_air=cfg.hull != "none") for m in methods}
    d_c = {m: int(np.argmin(np.abs(pm.z_mm - ph.rotation_center_mm[1]))) for m, pm in pms.items()}
    hulls = None
    if cfg.hull != "none":
        tables = volume_tables(config, methods) if tables is None else tables
        hulls = hull_paths_for(cfg, pms, tables, TRUE_PATH in pms, y_range_mm=hull_y_range_mm(config))
    return VolumeSetup(config, pms, d_c, TRUE_PATH in pms,
                       None if cfg.scanner is None else entry_energy_MeV(cfg.scanner, cfg.energy_MeV),
                       float(ph.rotation_center_mm[0] + cfg.u_centres_mm[0] - 0.5 * cfg.pixel_mm),
                       rsp_of_material(ph.background, reference_energy_MeV(cfg.energy_MeV, L)), hulls)


def volume_projection(setup: VolumeSetup, k: int, tables: VoxelTables) -> tuple[dict[str, np.ndarray], dict]:
    """Simulate projection ``k`` and bin it along each method's paths (:func:`bin_volume_block`): per method
    its (n_v, n_u) mean WEPL (over the planes, binning ``"depth"``) less the background's, mm, and the bookkeeping ``protons_exited``,
    ``simulation_time_s`` and per method ``protons_kept``, ``binning_time_s``, ``protons_missing_hull`` (0
    without a hull; counted on this projection's own copy of the hull paths)."""
    config = setup.config
    cfg = config.ct
    angle = float(cfg.angles_rad[k])
    hulls = {m: None if setup.hull_paths is None else dataclasses.replace(setup.hull_paths[m], protons_missing=0,
                                                                          protons_seen=0) for m in setup.paths}
    planes = {m: 1 if config.binning == "axis" else pm.z_mm.size for m, pm in setup.paths.items()}
    sums = {m: (np.zeros((planes[m], config.n_v, cfg.n_u)), np.zeros((planes[m], config.n_v, cfg.n_u)))
            for m in setup.paths}
    book = {"protons_exited": 0, "simulation_time_s": 0.0, "protons_kept": dict.fromkeys(setup.paths, 0),
            "binning_time_s": dict.fromkeys(setup.paths, 0.0)}
    t1 = time.perf_counter()
    for rows, _n in iterate_voxel(setup.simulation(k), tables=tables):
        book["simulation_time_s"] += time.perf_counter() - t1
        book["protons_exited"] += rows["energy_out_MeV"].size
        if rows["energy_out_MeV"].size:
            f = block_inputs(rows, cfg.scanner, setup.e_in)
            w = wepl_mm(f["energy_in_MeV"], f["energy_out_MeV"])
            cuts = [w, f["theta_out_rad"] - f["theta_in_rad"], f["phi_out_rad"] - f["phi_in_rad"]]
            for m in setup.paths:
                t2 = time.perf_counter()
                book["protons_kept"][m] += bin_volume_block(setup, m, rows, w, cuts, *sums[m], hull=hulls[m],
                                                            angle_rad=angle)
                book["binning_time_s"][m] += time.perf_counter() - t2
        t1 = time.perf_counter()
    book["protons_missing_hull"] = {m: 0 if h is None else h.protons_missing for m, h in hulls.items()}
    b_wepl = background_wepl_mm(config, setup.background_rsp)
    return {m: mean_projection(s_w.sum(axis=0), s_n.sum(axis=0), b_wepl) for m, (s_w, s_n) in sums.items()}, book


def _scan_projections(setup: VolumeSetup, tables: VoxelTables, progress: Progress) -> tuple[dict, dict]:
    """Every projection of the scan (:func:`volume_projection`): ({method: stack}, the summed bookkeeping)."""
    cfg = setup.config.ct
    stacks = {m: np.zeros((cfg.n_angles, setup.config.n_v, cfg.n_u)) for m in setup.paths}
    book = {"protons_exited": 0, "simulation_time_s": 0.0, "protons_kept": dict.fromkeys(setup.paths, 0),
            "binning_time_s": dict.fromkeys(setup.paths, 0.0), "protons_missing_hull": dict.fromkeys(setup.paths, 0),
            "grid": tables.grid}
    bar = None
    if progress is True:
        bar = tqdm(total=cfg.n_angles, unit="proj", desc=f"volume {','.join(setup.paths)}", leave=False)
    for k in range(cfg.n_angles):
        proj, b = volume_projection(setup, k, tables)
        add_projection_book(book, b)
        for m, p in proj.items():
            stacks[m][k] = p
        if bar is not None:
            bar.update(1)
        elif callable(progress):
            progress(k + 1, cfg.n_angles)
    if bar is not None:
        bar.close()
    return stacks, book


def add_projection_book(book: dict, b: dict) -> None:
    """Add one projection's bookkeeping (:func:`volume_projection`) to the scan's ``book`` in place."""
    book["protons_exited"] += b["protons_exited"]
    book["simulation_time_s"] += b["simulation_time_s"]
    for m in b["protons_kept"]:
        book["protons_kept"][m] += b["protons_kept"][m]
        book["binning_time_s"][m] += b["binning_time_s"][m]
        book["protons_missing_hull"][m] += b["protons_missing_hull"][m]


def make_volume(config: VolumeConfig, *, progress: Progress = False) -> CTVolume:
    """Simulate the scan, bin along ``config.ct.method``'s paths, reconstruct with RTK (module docstring):
    :func:`make_volume_multi` with that one method."""
    return make_volume_multi(config, [config.ct.method], progress=progress)[config.ct.method]


def make_volume_multi(config: VolumeConfig, methods: list[str], *, progress: Progress = False,
                      paths: dict[str, PathModel] | None = None) -> dict[str, CTVolume]:
    """One simulated scan binned along the paths of each of ``methods`` and reconstructed with RTK per method
    (the same protons and per-pixel cuts as :func:`make_volume` of each; ``config.ct.method`` is ignored).

    Returns ``{method: CTVolume}`` in the order given (duplicates once); each volume's ``meta`` records its
    own method in ``config``, its protons kept and its binning and RTK times, and the shared simulation time.
    No method -> :class:`PPNNError`; an unknown one -> the registry's error.  ``paths``: as
    :func:`volume_setup` takes them.
    """
    t0 = time.perf_counter()
    if not list(methods):
        raise PPNNError("make_volume_multi: no method given")
    tables = volume_tables(config, list(methods))
    setup = volume_setup(config, list(methods), tables=tables, paths=paths)
    stacks, book = _scan_projections(setup, tables, progress)
    return volume_from_projections(setup, stacks, book, t0)


def volume_from_projections(setup: VolumeSetup, stacks: dict[str, np.ndarray], book: dict,
                            t0: float) -> dict[str, CTVolume]:
    """Per method the RTK reconstructions of its projections ``stacks[m]`` (n_angles, n_v, n_u), mm, with the
    truth on ``book["grid"]`` and ``book``'s counts and times in the metadata (``t0``: the run's start); with a
    hull, its description and ``protons_missing_hull`` (every exited proton missed it -> :class:`PPNNError`)."""
    config = setup.config
    cfg = config.ct
    ph = cfg.phantom
    cx, cz = ph.rotation_center_mm
    b = setup.background_rsp
    u_c = cfg.u_centres_mm
    edges = (np.arange(cfg.n_u + 1) - cfg.n_u / 2) * cfg.pixel_mm
    e_ref = reference_energy_MeV(cfg.energy_MeV, ph.thickness_mm)
    y_c = config.v_centres_mm
    truth = np.stack([true_rsp_map(book["grid"], cx + edges, cz + edges, energy_MeV=e_ref, y_mm=float(y))
                      for y in y_c], axis=1)
    out = {}
    for m, stack in stacks.items():
        hull = {}
        if setup.hull_paths is not None:
            hp = dataclasses.replace(setup.hull_paths[m], protons_missing=book["protons_missing_hull"][m],
                                     protons_seen=book["protons_exited"])
            hp.check_crossed()
            hull = hp.metadata()
        t1 = time.perf_counter()
        fdk, sart = rtk_reconstructions(stack, cfg.angles_rad, cfg.pixel_mm, float(y_c[0]), cfg.filter_name,
                                        cfg.sart_iterations, config.sart_lambda,
                                        source_distance_mm=config.source_distance_mm)
        t_rtk = time.perf_counter() - t1
        own = dataclasses.replace(config, ct=dataclasses.replace(cfg, method=m))
        meta = {
            "format": VOLUME_FORMAT, "config": to_jsonable(own.to_json_dict()),
            "estimator": to_jsonable(setup.paths[m].metadata()),
            "seed": cfg.seed, "angle_seeds": "seed * 2^20 + k", "protons_simulated": cfg.n_protons,
            "protons_exited": book["protons_exited"], "protons_kept": book["protons_kept"][m],
            "rsp_reference_energy_MeV": e_ref, "background_rsp": b,
            "geometry": "parallel" if config.source_distance_mm is None else "cone",
            **({} if config.source_distance_mm is None else {"source_beam_frame_mm": [cx, 0.0,
                                                                                       cz - config.source_distance_mm]}),
            "algorithm": "RTK FDKConeBeamReconstructionFilter (rsp), SARTConeBeamReconstructionFilter (rsp_sart)",
            "methods_of_the_scan": list(setup.paths), "simulation_time_s": round(book["simulation_time_s"], 3),
            "binning_time_s": round(book["binning_time_s"][m], 3), "rtk_time_s": round(t_rtk, 3),
            "software_version": __version__, **hull,
        }  # fmt: skip
        out[m] = CTVolume(fdk + b, truth, {"rsp_sart": sart + b}, stack.astype(np.float32), cx + u_c, y_c, cz + u_c,
                          cfg.pixel_mm, meta)
    wall = round(time.perf_counter() - t0, 3)
    for v in out.values():
        v.meta["wall_time_s"] = wall
    return out


def write_volume(path: str | os.PathLike, vol: CTVolume) -> Path:
    """Write ``vol`` to HDF5 (atomic): ``rsp``, ``rsp_true``, ``rsp_sart`` (nz, ny, nx), the projections and
    the voxel centres; attributes ``spacing_mm`` and ``origin_mm`` (first voxel's centre), both (z, y, x), and
    with a hull ``hull`` (its mode)."""
    d = vol.pixel_mm
    attrs = {"pixel_mm": d, "spacing_mm": [d, d, d], "origin_mm": list(vol.origin_mm[::-1]), "axes": "z, y, x",
             **({"hull": str(vol.meta["hull"]["mode"])} if "hull" in vol.meta else {})}
    return write_result_h5(
        path, VOLUME_FORMAT, attrs, vol.meta,
        (("rsp", vol.rsp, "1"), ("rsp_true", vol.rsp_true, "1"), *((k, v, "1") for k, v in vol.extra.items()),
         ("projections_mm", vol.projections_mm, "mm"), ("x_centres_mm", vol.x_centres_mm, "mm"),
         ("y_centres_mm", vol.y_centres_mm, "mm"), ("z_centres_mm", vol.z_centres_mm, "mm")),
    )


def _read_volume(f: h5py.File) -> CTVolume:
    return CTVolume(f["rsp"][()], f["rsp_true"][()], {k: f[k][()] for k in ("rsp_sart",) if k in f},
                    f["projections_mm"][()], f["x_centres_mm"][()], f["y_centres_mm"][()], f["z_centres_mm"][()],
                    float(f.attrs["pixel_mm"]), json.loads(f.attrs["meta"]))


def read_volume(path: str | os.PathLike) -> CTVolume:
    """Read a file of :func:`write_volume`; a wrong file -> :class:`PPNNError` naming it."""
    return read_result_h5(path, VOLUME_FORMAT, "CT volume", _read_volume)


def write_volume_mha(path: str | os.PathLike, vol: CTVolume, image: str = "rsp") -> Path:
    """Write ``image`` (``"rsp"``, ``"rsp_true"`` or an extra) as a MetaImage with ITK (atomic).

    Spacing ``pixel_mm``, origin the first voxel's centre in our object frame (x, y, z), identity
    direction.
    """
    import itk

    arrays = {"rsp": vol.rsp, "rsp_true": vol.rsp_true, **vol.extra}
    if image not in arrays:
        raise PPNNError(f"write_volume_mha: no image {image!r} (one of {', '.join(arrays)})")
    img = rtk_image(arrays[image], (vol.pixel_mm,) * 3, vol.origin_mm)
    path = Path(path)
    if path.suffix.lower() != ".mha":
        raise PPNNError(f"{path}: a MetaImage volume file must end in .mha")
    with atomic_path(path, suffix=".mha") as tmp:
        itk.imwrite(img, str(tmp))
    return path
