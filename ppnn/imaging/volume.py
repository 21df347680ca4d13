"""Proton CT volumes: projections binned along estimated paths, reconstructed by RTK (parallel or cone beam).

Acquisition as for a slice (:mod:`ppnn.imaging.ct`: the same :class:`~ppnn.imaging.ct.CTConfig`,
the same angles, seeds and transport), but the parallel field covers ``n_v`` rows in y
(``VolumeConfig.y_range_mm``) as well as the ``n_u`` columns in x.  Per proton: its WEPL
(:func:`ppnn.imaging.wepl.wepl_mm`) and its estimated path in x and y (any registered
estimator, :func:`ppnn.imaging.path_models.path_model`, as the slice uses it).

Binning (ours): each proton goes to the detector pixel ``(v, u)`` where its estimated
path crosses the plane through the rotation axis (the depth plane nearest to it); per pixel
the robust cuts of the slice (WEPL and exit-angle changes at ``n_sigma`` robust sigmas,
:func:`ppnn.imaging.binning.robust_keep`), then the mean WEPL less the background's
(:func:`ppnn.imaging.distance_driven.mean_projection`).  The binning is the slice's
:func:`ppnn.imaging.distance_driven.bin_along_paths` on that one plane, called once per row: a row of
the volume is binned exactly as the slice's central sinogram (u clipped into the edge
columns for the cut statistics; protons crossing outside the rows are left out).

Reconstruction (RTK's): the stack of projections is an ``itk.Image[itk.F, 3]`` of size
(n_u, n_v, n_angles) with its ``rtk.ThreeDCircularProjectionGeometry`` (one gantry angle
per projection, source-to-detector distance 0: a parallel beam), reconstructed by
``rtk.FDKConeBeamReconstructionFilter`` (the ramp of :data:`ppnn.imaging.distance_driven.FILTERS`, RTK's
windows at cut frequency 1, the Nyquist frequency) and ``rtk.SARTConeBeamReconstructionFilter``
(Joseph forward and back projectors).  Both give ``RSP - RSP_background``; the background
is added back as for the slice.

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
the entrance field shrunk to it (:func:`scan_simulation`).  The binning is the parallel beam's
(the crossing of the axis plane is the detector coordinate); the background is subtracted along
each pixel's ray (:func:`background_wepl_mm`).  RTK: ``AddProjection(D, 2 D, phi + 180 deg)``
with the pixels scaled by 2 and the columns reversed (:func:`rtk_geometry`), the rows padded
for the cone's magnification (:func:`cone_pad_rows`); RTK's FDK applies the cone weights.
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
from ppnn.imaging.path_models import TRUE_PATH, PathModel, block_inputs, path_model
from ppnn.imaging.wepl import reference_energy_MeV, rsp_of_material, true_rsp_map, wepl_mm
from ppnn.io.atomic import atomic_path
from ppnn.sim.scanner import entry_energy_MeV
from ppnn.sim.voxel_phantom import VoxelPhantom
from ppnn.sim.voxel_transport import VoxelSimulationConfig, VoxelTables, iterate_voxel, voxel_tables

__all__ = ["VOLUME_FORMAT", "DEFAULT_ROWS", "SART_LAMBDA", "CONE_MARGIN_MM", "CONE_DETECTOR_MAGNIFICATION",
           "VolumeConfig", "CTVolume", "bin_central_pixels", "rtk_geometry", "cone_pad_rows", "scan_simulation",
           "background_wepl_mm", "rtk_image", "rtk_reconstructions", "centred_rows_mm", "VolumeSetup", "volume_setup",
           "volume_projection", "add_projection_book", "make_volume", "make_volume_multi", "volume_from_projections",
           "write_volume", "read_volume", "write_volume_mha"]

VOLUME_FORMAT = "ppnn-ct-volume"
#: rows in y of a volume of a phantom invariant in y (no y range) when none are given
DEFAULT_ROWS = 8
#: relaxation of RTK's SART
SART_LAMBDA = 0.3
#: source-to-isocentre distance handed to RTK for a parallel beam (the rays' start, mm; any value
#: outside the object serves: with a source-to-detector distance of 0 the rays are parallel)
_PARALLEL_SID_MM = 10_000.0
#: a cone's source must lie this far beyond the phantom's half-thickness and the reconstructed
#: square's half-diagonal (mm)
CONE_MARGIN_MM = 10.0
#: a cone's detector handed to RTK: source-to-detector distance / source-to-isocentre distance (RTK's
#: Joseph forward projector integrates from the source to the detector only: a detector at the axis
#: would see half the object; ours, at the axis, is this plane's image scaled down by it)
CONE_DETECTOR_MAGNIFICATION = 2.0
#: RTK's ramp windows for our filter names (each at cut frequency 1)
_RTK_WINDOWS = {"ramp": None, "shepp-logan": "SetSheppLoganCutFrequency", "cosine": "SetCosineCutFrequency",
                "hann": "SetHannCutFrequency"}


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
        ``pixel_mm`` (must divide).  None: the phantom's y range, or ``DEFAULT_ROWS`` rows
        centred on y = 0 for a phantom invariant in y.
    source_distance_mm : float or None
        None: a parallel beam.  D (mm): a cone beam from a point source D upstream of the
        rotation axis (module docstring, "Cone beam"); D must exceed the phantom's
        half-thickness (either side of the axis) and the reconstructed square's half-diagonal
        by ``CONE_MARGIN_MM`` (else :class:`PPNNError`).
    sart_lambda : float in (0, 2)
        Relaxation of RTK's SART.
    """

    ct: CTConfig
    y_range_mm: tuple[float, float] | None = None
    source_distance_mm: float | None = None
    sart_lambda: float = SART_LAMBDA

    def __post_init__(self) -> None:
        if not isinstance(self.ct, CTConfig):
            raise PhysicsConfigError(f"VolumeConfig.ct must be a CTConfig, got {type(self.ct).__name__}")
        if self.source_distance_mm is not None:
            object.__setattr__(self, "source_distance_mm", self._checked_source_distance())
        if self.ct.hull != "none":
            raise PPNNError(f"hull {self.ct.hull}: not yet for a volume (a slice takes it: ppnn.imaging.ct)")
        d = self.ct.pixel_mm
        yr = self.y_range_mm
        if yr is None:
            ph = self.ct.phantom
            yr = ph.y_range_mm if ph.y_range_mm is not None else (-DEFAULT_ROWS * d / 2, DEFAULT_ROWS * d / 2)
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
        return {"ct": self.ct.to_json_dict(), "y_range_mm": list(self.y_range_mm),
                "source_distance_mm": self.source_distance_mm, "sart_lambda": self.sart_lambda}


@dataclass(frozen=True)
class CTVolume:
    """A reconstructed volume (object frame, arrays indexed (z, y, x)).

    Attributes
    ----------
    rsp, rsp_true : (nz, ny, nx)
        RTK's FDK and the truth (the phantom's RSP averaged over each voxel's x-z square at
        the row's centre y).
    extra : dict of (nz, ny, nx) arrays
        ``rsp_sart`` (RTK's SART).
    projections_mm : (n_angles, n_v, n_u)
        Mean WEPL less the background's at the plane through the axis, mm.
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


def bin_central_pixels(u_mm: np.ndarray, v_mm: np.ndarray, w: np.ndarray, cuts: list[np.ndarray], u0_mm: float,
                       v0_mm: float, d_mm: float, n_sigma: float, s_w: np.ndarray, s_n: np.ndarray, *,
                       policy: str | None = None) -> int:
    """Bin one block of protons into the pixels ``(v, u)`` where their paths cross the central plane.

    ``u_mm``, ``v_mm`` (m,) crossing positions (beam-frame x and y, mm); ``w`` (m,) WEPL, mm;
    ``cuts`` (m,) variables cut per pixel; pixels ``d_mm`` square from ``(v0_mm, u0_mm)``.  Each
    row is binned by :func:`ppnn.imaging.distance_driven.bin_along_paths` on that one plane (``policy``: its
    selection or weighting policy; None: the ``n_sigma`` cut).  Adds to ``s_w``,
    ``s_n`` (n_v, n_u) in place; returns the protons kept.
    """
    n_v = s_w.shape[0]
    iv = np.floor((np.asarray(v_mm) - v0_mm) / d_mm).astype(np.int64)
    kept = 0
    u = np.asarray(u_mm, dtype=np.float64)[:, None]
    for r in np.unique(iv[(iv >= 0) & (iv < n_v)]):
        sel = iv == r
        kept += bin_along_paths(u[sel], w[sel], [c[sel] for c in cuts], 0, u0_mm, d_mm, n_sigma,
                                s_w[r:r + 1], s_n[r:r + 1], policy=policy)
    return kept


def rtk_geometry(angles_rad: np.ndarray, source_distance_mm: float | None = None):
    """RTK's geometry: one projection per angle (degrees).

    None: a parallel beam, gantry angle = our rotation.  ``source_distance_mm`` D: a cone beam
    with source-to-isocentre distance D, source-to-detector distance ``CONE_DETECTOR_MAGNIFICATION``
    D (the detector beyond the object; its pixels are ours at the axis magnified) and gantry angle
    = our rotation + 180 degrees (RTK's source is on its rotated +z side, ours upstream on -z; the
    detector's u axis is then our -u: the projections' columns are reversed, :func:`rtk_reconstructions`).
    """
    from itk import RTK as rtk

    g = rtk.ThreeDCircularProjectionGeometry.New()
    for a in np.asarray(angles_rad, dtype=np.float64):
        if source_distance_mm is None:
            g.AddProjection(_PARALLEL_SID_MM, 0.0, math.degrees(float(a)))
        else:
            d = float(source_distance_mm)
            g.AddProjection(d, CONE_DETECTOR_MAGNIFICATION * d, math.degrees(float(a)) + 180.0)
    return g


def cone_pad_rows(n_u: int, n_v: int, pixel_mm: float, v0_mm: float, source_distance_mm: float | None) -> int:
    """Detector rows added on each side of a stack (its edge rows repeated) so that every voxel of the
    (n_u, n_v, n_u) volume projects inside the padded detector: 1 for a parallel beam (RTK leaves the
    voxels on the outer row centres at 0); a cone magnifies a voxel at depth ``s`` towards the source
    by ``D / (D - s)``, ``s`` up to the square's half-diagonal (mm)."""
    if source_distance_mm is None:
        return 1
    d = float(source_distance_mm)
    s_max = math.sqrt(2.0) * n_u / 2 * pixel_mm
    y_max = max(abs(v0_mm), abs(v0_mm + n_v * pixel_mm))
    return 1 + int(math.ceil(y_max * (d / (d - s_max) - 1.0) / pixel_mm))


def rtk_image(array: np.ndarray, spacing_xyz: tuple[float, float, float], origin_xyz: tuple[float, float, float]):
    """An ``itk.Image[itk.F, 3]`` of ``array`` (indexed (z, y, x)), spacing and origin (x, y, z), mm."""
    import itk

    img = itk.GetImageFromArray(np.ascontiguousarray(array, dtype=np.float32))
    img.SetSpacing([float(s) for s in spacing_xyz])
    img.SetOrigin([float(o) for o in origin_xyz])
    return img


def rtk_reconstructions(projections_mm: np.ndarray, angles_rad: np.ndarray, pixel_mm: float, v0_mm: float,
                        filter_name: str, sart_iterations: int, sart_lambda: float = SART_LAMBDA, *,
                        source_distance_mm: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """RTK's FDK and SART of a stack ``projections_mm`` (n_angles, n_v, n_u), mm.

    The detector columns are centred on the axis (u = 0 at column (n_u - 1)/2), row 0 at
    ``v0_mm`` (our beam-frame u, v; a cone's detector at the axis, :func:`rtk_geometry`);
    ``source_distance_mm``: None parallel, else a cone from that distance.  The volume is
    (n_u, n_v, n_u) voxels of ``pixel_mm`` centred on the axis (RTK's frame); returns
    (fdk, sart), each (nz, ny, nx) of the line integrals' function.
    """
    import itk
    from itk import RTK as rtk

    if filter_name not in _RTK_WINDOWS:
        raise PhysicsConfigError(f"filter_name must be one of {', '.join(_RTK_WINDOWS)}, got {filter_name!r}")
    n_a, n_v, n_u = projections_mm.shape
    c0 = -(n_u - 1) / 2 * pixel_mm
    i3 = itk.Image[itk.F, 3]
    geometry = rtk_geometry(angles_rad, source_distance_mm)
    # p rows more on each side of the projections and the volume (the edge rows repeated), cropped
    # after: RTK's back-projection leaves the voxels whose centre projects onto the detector's outer
    # row centres at 0; in a parallel beam the rows are independent, so one padded row changes no
    # other row; a cone's outer voxels project further out (cone_pad_rows), and SART fits the
    # padded rows with the padded volume's
    p = cone_pad_rows(n_u, n_v, pixel_mm, v0_mm, source_distance_mm)
    st = projections_mm if source_distance_mm is None else projections_mm[:, :, ::-1]  # a cone's RTK u = our -u
    padded = np.concatenate([np.repeat(st[:, :1], p, axis=1), st, np.repeat(st[:, -1:], p, axis=1)], axis=1)
    v_pad = v0_mm - p * pixel_mm
    m = 1.0 if source_distance_mm is None else CONE_DETECTOR_MAGNIFICATION
    proj = rtk_image(padded, (m * pixel_mm, m * pixel_mm, 1.0), (m * c0, m * v_pad, 0.0))

    def blank():
        return rtk_image(np.zeros((n_u, n_v + 2 * p, n_u)), (pixel_mm,) * 3, (c0, v_pad, c0))

    fdk = rtk.FDKConeBeamReconstructionFilter[i3].New()
    fdk.SetInput(0, blank())
    fdk.SetInput(1, proj)
    fdk.SetGeometry(geometry)
    ramp = fdk.GetRampFilter()
    ramp.SetTruncationCorrection(0.0)
    if _RTK_WINDOWS[filter_name] is not None:
        getattr(ramp, _RTK_WINDOWS[filter_name])(1.0)
    fdk.Update()
    sart = rtk.SARTConeBeamReconstructionFilter[i3, i3].New()
    sart.SetInput(0, blank())
    sart.SetInput(1, proj)
    sart.SetGeometry(geometry)
    # the projectors are named: RTK's default choice fails on a parallel geometry
    sart.SetForwardProjectionFilter(sart.ForwardProjectionType_FP_JOSEPH)
    sart.SetBackProjectionFilter(sart.BackProjectionType_BP_JOSEPH)
    sart.SetNumberOfIterations(int(sart_iterations))
    sart.SetLambda(float(sart_lambda))
    sart.Update()
    return (np.array(itk.GetArrayFromImage(fdk.GetOutput())[:, p:-p], dtype=np.float64),
            np.array(itk.GetArrayFromImage(sart.GetOutput())[:, p:-p], dtype=np.float64))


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


@dataclass(frozen=True, eq=False)
class VolumeSetup:
    """What every projection of a volume scan shares (:func:`volume_setup`): per method its path model
    (``paths``) and its plane ``d_c`` nearest the rotation axis, ``mc_planes`` (method ``true``), the
    scanner's entry energy ``e_in`` (MeV, None: ideal), the first detector column's lower edge ``u0_mm``
    and ``background_rsp``."""

    config: VolumeConfig
    paths: dict[str, PathModel]
    d_c: dict[str, int]
    mc_planes: bool
    e_in: float | None
    u0_mm: float
    background_rsp: float

    def simulation(self, k: int) -> VoxelSimulationConfig:
        """The transport of projection ``k``: the slice's, its field over the rows."""
        return scan_simulation(self.config, k, mc_planes=self.mc_planes)


def volume_setup(config: VolumeConfig, methods: list[str] | None = None) -> VolumeSetup:
    """The :class:`VolumeSetup` of ``config`` for ``methods`` (default: its ``ct.method``); none -> PPNNError."""
    methods = list(dict.fromkeys(methods or [config.ct.method]))
    if not methods:
        raise PPNNError("make_volume_multi: no method given")
    cfg = config.ct
    ph = cfg.phantom
    L = ph.thickness_mm
    planes = np.linspace(0.0, L, int(round(L / cfg.plane_mm)) + 1)
    pms = {m: path_model(m, planes, energy_MeV=cfg.energy_MeV, thickness_mm=L, physics=cfg.physics,
                         model=cfg.model, scanner=cfg.scanner) for m in methods}
    d_c = {m: int(np.argmin(np.abs(pm.z_mm - ph.rotation_center_mm[1]))) for m, pm in pms.items()}
    return VolumeSetup(config, pms, d_c, TRUE_PATH in pms,
                       None if cfg.scanner is None else entry_energy_MeV(cfg.scanner, cfg.energy_MeV),
                       float(ph.rotation_center_mm[0] + cfg.u_centres_mm[0] - 0.5 * cfg.pixel_mm),
                       rsp_of_material(ph.background, reference_energy_MeV(cfg.energy_MeV, L)))


def volume_projection(setup: VolumeSetup, k: int, tables: VoxelTables) -> tuple[dict[str, np.ndarray], dict]:
    """Simulate projection ``k`` and bin it along each method's paths (:func:`bin_central_pixels`): per method
    its (n_v, n_u) mean WEPL less the background's, mm, and the bookkeeping ``protons_exited``,
    ``simulation_time_s`` and per method ``protons_kept``, ``binning_time_s``."""
    config = setup.config
    cfg = config.ct
    sums = {m: (np.zeros((config.n_v, cfg.n_u)), np.zeros((config.n_v, cfg.n_u))) for m in setup.paths}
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
            for m, pm in setup.paths.items():
                t2 = time.perf_counter()
                u = pm.positions(rows, "x")[:, setup.d_c[m]]
                v = pm.positions(rows, "y")[:, setup.d_c[m]]
                book["protons_kept"][m] += bin_central_pixels(u, v, w, cuts, setup.u0_mm, config.y_range_mm[0],
                                                              cfg.pixel_mm, cfg.n_sigma, *sums[m], policy=cfg.policy)
                book["binning_time_s"][m] += time.perf_counter() - t2
        t1 = time.perf_counter()
    b_wepl = background_wepl_mm(config, setup.background_rsp)
    return {m: mean_projection(s_w, s_n, b_wepl) for m, (s_w, s_n) in sums.items()}, book


def _scan_projections(setup: VolumeSetup, progress: Progress) -> tuple[dict, dict]:
    """Every projection of the scan (:func:`volume_projection`): ({method: stack}, the summed bookkeeping)."""
    cfg = setup.config.ct
    tables = voxel_tables(setup.simulation(0))
    stacks = {m: np.zeros((cfg.n_angles, setup.config.n_v, cfg.n_u)) for m in setup.paths}
    book = {"protons_exited": 0, "simulation_time_s": 0.0, "protons_kept": dict.fromkeys(setup.paths, 0),
            "binning_time_s": dict.fromkeys(setup.paths, 0.0), "grid": tables.grid}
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


def make_volume(config: VolumeConfig, *, progress: Progress = False) -> CTVolume:
    """Simulate the scan, bin along ``config.ct.method``'s paths, reconstruct with RTK (module docstring):
    :func:`make_volume_multi` with that one method."""
    return make_volume_multi(config, [config.ct.method], progress=progress)[config.ct.method]


def make_volume_multi(config: VolumeConfig, methods: list[str], *, progress: Progress = False) -> dict[str, CTVolume]:
    """One simulated scan binned along the paths of each of ``methods`` and reconstructed with RTK per method
    (the same protons and per-pixel cuts as :func:`make_volume` of each; ``config.ct.method`` is ignored).

    Returns ``{method: CTVolume}`` in the order given (duplicates once); each volume's ``meta`` records its
    own method in ``config``, its protons kept and its binning and RTK times, and the shared simulation time.
    No method -> :class:`PPNNError`; an unknown one -> the registry's error.
    """
    t0 = time.perf_counter()
    if not list(methods):
        raise PPNNError("make_volume_multi: no method given")
    setup = volume_setup(config, list(methods))
    stacks, book = _scan_projections(setup, progress)
    return volume_from_projections(setup, stacks, book, t0)


def volume_from_projections(setup: VolumeSetup, stacks: dict[str, np.ndarray], book: dict,
                            t0: float) -> dict[str, CTVolume]:
    """Per method the RTK reconstructions of its projections ``stacks[m]`` (n_angles, n_v, n_u), mm, with the
    truth on ``book["grid"]`` and ``book``'s counts and times in the metadata (``t0``: the run's start)."""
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
            "software_version": __version__,
        }  # fmt: skip
        out[m] = CTVolume(fdk + b, truth, {"rsp_sart": sart + b}, stack.astype(np.float32), cx + u_c, y_c, cz + u_c,
                          cfg.pixel_mm, meta)
    wall = round(time.perf_counter() - t0, 3)
    for v in out.values():
        v.meta["wall_time_s"] = wall
    return out


def write_volume(path: str | os.PathLike, vol: CTVolume) -> Path:
    """Write ``vol`` to HDF5 (atomic): ``rsp``, ``rsp_true``, ``rsp_sart`` (nz, ny, nx), the projections and
    the voxel centres; attributes ``spacing_mm`` and ``origin_mm`` (first voxel's centre), both (z, y, x)."""
    d = vol.pixel_mm
    attrs = {"pixel_mm": d, "spacing_mm": [d, d, d], "origin_mm": list(vol.origin_mm[::-1]), "axes": "z, y, x"}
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
