"""Proton radiographs along estimated paths (the most-likely-path radiograph of Collins-Fekete et al. 2016).

Each proton's WEPL (:func:`ppnn.imaging.wepl.wepl_mm`) is assigned to the pixel where
its estimated path crosses the plane at ``depth_mm`` (Collins-Fekete et al., Phys.
Med. Biol. 61 (2016) 8232: "bin where the path crosses the plane"); every pixel's
value is the mean WEPL of its protons after per-pixel robust 3-sigma cuts on the
WEPL and on the exit-angle changes (:mod:`ppnn.imaging.binning`).  A fine 1-D
profile along x (all rows together, for y-invariant phantoms: edges and line pairs)
is made the same way.  The ground truth is the WEPL of straight lines along the
beam through the rasterised phantom (:func:`ppnn.imaging.wepl.true_wepl_map`).

The protons come from the voxel transport (:mod:`ppnn.sim.voxel_transport`): a
parallel field over the image, the ideal scanner (entry and exit positions, angles and
energies measured exactly) by default.  With ``RadiographConfig.scanner`` the tracker
planes and the energy detector are simulated too, and the paths, the WEPL and the cuts
use what the scanner measures (:func:`ppnn.imaging.path_models.block_inputs`: the tracker lines
extrapolated to the faces, the detector's exit energy, the entry energy estimated as the
beam energy less the mean upstream loss).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import h5py
import numpy as np

from ppnn import __version__
from ppnn.core.progress import Progress
from ppnn.core.errors import PPNNError, PhysicsConfigError
from ppnn.core.jsonable import to_jsonable
from ppnn.imaging.binning import robust_bin_mean
from ppnn.imaging.h5file import read_result_h5, write_result_h5
from ppnn.imaging.hull import HullPaths, check_field_reaches_hull, check_hull_method, check_hull_mode, check_in_air, \
    phantom_hull
from ppnn.imaging.path_models import PathModel, block_inputs, path_model
from ppnn.imaging.wepl import reference_energy_MeV, true_wepl_map, wepl_mm
from ppnn.sim.dose import DoseTally, radiograph_dose
from ppnn.sim.scanner import Scanner, entry_energy_MeV, load_scanner
from ppnn.sim.voxel_phantom import VoxelPhantom, load_phantom
from ppnn.sim.voxel_transport import VoxelSimulationConfig, iterate_voxel, voxel_tables

__all__ = ["RadiographConfig", "Radiograph", "make_radiograph", "make_radiograph_multi", "write_radiograph",
           "read_radiograph",
           "RADIOGRAPH_FORMAT"]

RADIOGRAPH_FORMAT = "ppnn-radiograph"


@dataclass(frozen=True)
class RadiographConfig:
    """A radiograph.

    Parameters
    ----------
    phantom : str or VoxelPhantom
        A shipped phantom name, a TOML/JSON path, or a phantom.
    method : str
        ``"true"`` or an estimator of ``ppnn.reco.registry`` (slp, csp, mlp, ppnn, ...).
    depth_mm : float
        Depth of the binning plane (beam frame), 0 < depth < thickness.
    n_protons : int > 0
        Primaries started.
    seed : int >= 0
    energy_MeV : float
    physics : {"em", "full"}
    pixel_mm : float > 0
        Pixel size of the image (x and y), mm.
    field_x_mm, field_y_mm : (low, high)
        Beam field = image extent, mm (beam frame).
    profile_bin_mm : float > 0
        Bin of the 1-D x profile, mm.
    n_sigma : float >= 0
        Per-pixel cut width (robust sigmas; 0: no cut).
    model : str or None
        PPNN model directory (default: the shipped model for the set-up).
    chunk_size : int
    scanner : str, Scanner or None
        Scanner around the phantom (shipped name, TOML/JSON path or Scanner); None or
        ``"ideal"``: the ideal scanner (stored as None: the same radiograph bit for bit).
    hull : {"none", "known"}
        ``none``: every path runs over the whole box; ``known``: the phantom's hull (``carve`` is refused:
        one projection carves only its own lines)
        (:mod:`ppnn.imaging.hull`), for a phantom in air and the methods of
        :data:`ppnn.imaging.hull.HULL_METHODS`; recorded in the config and the metadata (``hull``,
        ``protons_missing_hull``) when not ``none``.
    """

    phantom: str | VoxelPhantom
    method: str = "mlp"
    depth_mm: float = 100.0
    n_protons: int = 1_000_000
    seed: int = 1
    energy_MeV: float = 200.0
    physics: Literal["em", "full"] = "full"
    pixel_mm: float = 0.5
    field_x_mm: tuple[float, float] = (-40.0, 70.0)
    field_y_mm: tuple[float, float] = (-2.0, 2.0)
    profile_bin_mm: float = 0.1
    n_sigma: float = 3.0
    model: str | None = None
    chunk_size: int = 100_000
    scanner: str | Scanner | None = None
    hull: str = "none"

    def __post_init__(self) -> None:
        ph = self.phantom if isinstance(self.phantom, VoxelPhantom) else load_phantom(self.phantom)
        object.__setattr__(self, "phantom", ph)
        sc = None if self.scanner is None else load_scanner(self.scanner)
        object.__setattr__(self, "scanner", None if sc is None or sc.is_ideal else sc)
        if check_hull_mode(self.hull) == "carve":
            raise PhysicsConfigError("hull carve: a radiograph's one projection carves only its own lines; "
                                     "give known or none (a CT carves: ppnn ct --hull carve)")
        if self.hull == "known":
            check_hull_method(self.method)
            check_in_air(ph)
        d = float(self.depth_mm)
        if not (0.0 < d < ph.thickness_mm):
            raise PhysicsConfigError(f"depth_mm must lie inside the phantom (0, {ph.thickness_mm:g}) mm, got {self.depth_mm!r}")
        object.__setattr__(self, "depth_mm", d)
        for name in ("pixel_mm", "profile_bin_mm"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v > 0):
                raise PhysicsConfigError(f"{name} must be > 0 mm, got {getattr(self, name)!r}")
            object.__setattr__(self, name, v)
        if not (math.isfinite(float(self.n_sigma)) and self.n_sigma >= 0):
            raise PhysicsConfigError(f"n_sigma must be >= 0, got {self.n_sigma!r}")
        for name in ("field_x_mm", "field_y_mm"):
            lo, hi = (float(a) for a in getattr(self, name))
            if not hi - lo >= float(self.pixel_mm):
                raise PhysicsConfigError(f"{name} must span at least one pixel, got {getattr(self, name)!r}")
            object.__setattr__(self, name, (lo, hi))
        self.simulation(0.0)  # validates energy, physics, protons, seed, chunk size

    def simulation(self, angle_rad: float = 0.0) -> VoxelSimulationConfig:
        """The transport of this radiograph (scoring planes at 0, ``depth_mm`` and the exit)."""
        return VoxelSimulationConfig(self.phantom, self.energy_MeV, self.physics, self.n_protons, self.seed,
                                     angle_rad=angle_rad, beam="field", field_x_mm=self.field_x_mm,
                                     field_y_mm=self.field_y_mm, plane_spacing_mm=self.depth_mm,
                                     chunk_size=self.chunk_size, scanner=self.scanner)  # fmt: skip

    def edges(self) -> tuple[np.ndarray, np.ndarray]:
        """Pixel edges (x, y), mm."""
        def e(r: tuple[float, float]) -> np.ndarray:
            n = max(1, int(round((r[1] - r[0]) / self.pixel_mm)))
            return r[0] + np.arange(n + 1) * self.pixel_mm
        return e(self.field_x_mm), e(self.field_y_mm)

    def to_json_dict(self) -> dict:
        """JSON-able description."""
        return {"phantom": self.phantom.to_json_dict(), "method": self.method, "depth_mm": self.depth_mm,
                "n_protons": self.n_protons, "seed": self.seed, "energy_MeV": self.energy_MeV,
                "physics": self.physics, "pixel_mm": self.pixel_mm, "field_x_mm": list(self.field_x_mm),
                "field_y_mm": list(self.field_y_mm), "profile_bin_mm": self.profile_bin_mm,
                "n_sigma": self.n_sigma, "model": self.model, "chunk_size": self.chunk_size,
                **({} if self.scanner is None else {"scanner": self.scanner.to_json_dict()}),
                **({} if self.hull == "none" else {"hull": self.hull})}  # fmt: skip


@dataclass(frozen=True)
class Radiograph:
    """A radiograph and its truth.

    Attributes
    ----------
    wepl_mm, wepl_true_mm, counts : (ny, nx)
        Mean WEPL after cuts (NaN in empty pixels), true WEPL, protons kept per pixel.
    x_edges_mm, y_edges_mm : (nx+1,), (ny+1,)
    profile_x_mm, profile_wepl_mm, profile_true_mm, profile_counts : (nb,)
        The fine 1-D profile along x (bin centres, mean WEPL, true WEPL, counts).
    pixel_mm, depth_mm : float
    meta : dict
        Config, estimator metadata, seed, protons, timing, software version.
    dose_mGy : (ny, nx) or None
        Mean dose of the object's column under each pixel, mGy (:func:`ppnn.sim.dose.radiograph_dose`);
        the mean over the non-air voxels and the centre voxel's dose are ``meta["dose_mean_mGy"]``
        and ``meta["dose_center_mGy"]``.  None: no dose scored (a radiograph from a track set).
    """

    wepl_mm: np.ndarray
    wepl_true_mm: np.ndarray
    counts: np.ndarray
    x_edges_mm: np.ndarray
    y_edges_mm: np.ndarray
    profile_x_mm: np.ndarray
    profile_wepl_mm: np.ndarray
    profile_true_mm: np.ndarray
    profile_counts: np.ndarray
    pixel_mm: float
    depth_mm: float
    meta: dict = field(default_factory=dict)
    dose_mGy: np.ndarray | None = None


def _profile_edges(cfg: RadiographConfig) -> np.ndarray:
    lo, hi = cfg.field_x_mm
    n = max(1, int(round((hi - lo) / cfg.profile_bin_mm)))
    return lo + np.arange(n + 1) * cfg.profile_bin_mm


def make_radiograph(config: RadiographConfig, *, progress: Progress = False,
                    paths: PathModel | None = None) -> Radiograph:
    """Simulate, estimate the paths, bin at ``config.depth_mm`` and average (see the module docstring)."""
    return make_radiograph_multi(config, [config.method], progress=progress,
                                 paths=None if paths is None else {config.method: paths})[config.method]


def make_radiograph_multi(config: RadiographConfig, methods: list[str], *, progress: Progress = False,
                          paths: dict[str, PathModel] | None = None) -> dict[str, Radiograph]:
    """One simulation binned along the paths of each of ``methods`` (``config.method`` is ignored)."""
    t0 = time.perf_counter()
    ph = config.phantom
    sim = config.simulation()
    if not methods:
        raise PPNNError("make_radiograph_multi: no method given")
    pms, cols = {}, {}
    for m in dict.fromkeys(methods):
        pm = (paths or {}).get(m) or path_model(m, sim.z_mm, energy_MeV=config.energy_MeV,
                                                thickness_mm=ph.thickness_mm, physics=config.physics,
                                                model=config.model, scanner=config.scanner,
                                                in_air=config.hull != "none")
        col = int(np.argmin(np.abs(pm.z_mm - config.depth_mm)))
        if abs(pm.z_mm[col] - config.depth_mm) > 1e-6:
            raise PPNNError(f"method {m}: its planes have no plane at {config.depth_mm:g} mm "
                            f"(nearest {pm.z_mm[col]:g} mm)")
        pms[m], cols[m] = pm, col
    xe, ye = config.edges()
    pe = _profile_edges(config)
    nx, ny, nb = xe.size - 1, ye.size - 1, pe.size - 1
    pix = {m: [] for m in pms}
    prof = {m: [] for m in pms}
    t_paths = dict.fromkeys(pms, 0.0)
    wepl, dth, dph = [], [], []
    e_in = None if config.scanner is None else entry_energy_MeV(config.scanner, config.energy_MeV)
    tables = voxel_tables(sim)
    dose = DoseTally(tables.grid)
    hps = {} if config.hull == "none" else _hull_paths(config, pms, tables.grid)
    for rows, _n in iterate_voxel(sim, progress=progress, tables=tables, dose=dose):
        if rows["energy_out_MeV"].size == 0:
            continue
        for m, pm in pms.items():
            t1 = time.perf_counter()
            if m in hps:
                px, py = (p[:, cols[m]] for p in hps[m].positions(rows, 0.0, ("x", "y")))
            else:
                px = pm.positions(rows, "x")[:, cols[m]]
                py = pm.positions(rows, "y")[:, cols[m]]
            t_paths[m] += time.perf_counter() - t1
            ix = np.floor((px - xe[0]) / config.pixel_mm).astype(np.int64)
            iy = np.floor((py - ye[0]) / config.pixel_mm).astype(np.int64)
            ib = np.floor((px - pe[0]) / config.profile_bin_mm).astype(np.int64)
            inside = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
            pix[m].append(np.where(inside, iy * nx + ix, -1))
            prof[m].append(np.where((ib >= 0) & (ib < nb), ib, -1))
        f = block_inputs(rows, config.scanner, e_in)  # what the scanner measured (ideal: the truth)
        wepl.append(wepl_mm(f["energy_in_MeV"], f["energy_out_MeV"]).astype(np.float32))
        dth.append((f["theta_out_rad"] - f["theta_in_rad"]).astype(np.float32))
        dph.append((f["phi_out_rad"] - f["phi_in_rad"]).astype(np.float32))
    w, a1, a2 = (np.concatenate(a) if a else np.zeros(0) for a in (wepl, dth, dph))
    grid = tables.grid
    e_ref = reference_energy_MeV(config.energy_MeV, ph.thickness_mm)
    truth = true_wepl_map(grid, xe, ye, energy_MeV=e_ref, thickness_mm=ph.thickness_mm)
    ptrue = true_wepl_map(grid, pe, np.array([ye[0], ye[-1]]), energy_MeV=e_ref, thickness_mm=ph.thickness_mm,
                          supersample=2)[0]
    ds = radiograph_dose(dose, xe, ye, config.field_y_mm)
    t_sim = time.perf_counter() - t0 - sum(t_paths.values())
    out = {}
    for m, pm in pms.items():
        if m in hps:
            hps[m].check_crossed()
        t1 = time.perf_counter()
        pix_i = np.concatenate(pix[m]) if pix[m] else np.zeros(0, np.int64)
        prof_i = np.concatenate(prof[m]) if prof[m] else np.zeros(0, np.int64)
        mean, cnt, _ = robust_bin_mean(pix_i, w, nx * ny, cut_variables=[a1, a2], n_sigma=config.n_sigma)
        pmean, pcnt, _ = robust_bin_mean(prof_i, w, nb, cut_variables=[a1, a2], n_sigma=config.n_sigma)
        cfg = dataclasses.replace(config, method=m)
        meta = {
            "format": RADIOGRAPH_FORMAT, "config": cfg.to_json_dict(), "estimator": to_jsonable(pm.metadata()),
            "seed": config.seed, "protons_simulated": config.n_protons, "protons_exited": int(w.size),
            "protons_in_image": int((pix_i >= 0).sum()), "protons_kept": int(cnt.sum()),
            "rsp_reference_energy_MeV": e_ref, "methods_in_run": list(pms),
            "wall_time_s": round(time.perf_counter() - t0, 3), "simulation_time_s": round(t_sim, 3),
            "path_time_s": round(t_paths[m], 3), "binning_time_s": round(time.perf_counter() - t1, 3),
            "software_version": __version__,
            "dose_mean_mGy": ds["dose_mean_mGy"], "dose_center_mGy": ds["dose_center_mGy"],
            **({} if m not in hps else hps[m].metadata()),
            "binning": "WEPL at the pixel where the estimated path crosses depth_mm (Collins-Fekete 2016); "
                       f"per-pixel robust {config.n_sigma:g} sigma cuts on WEPL and exit-angle changes",
        }  # fmt: skip
        out[m] = Radiograph(mean.reshape(ny, nx), truth, cnt.reshape(ny, nx), xe, ye, 0.5 * (pe[1:] + pe[:-1]),
                            pmean, ptrue, pcnt, config.pixel_mm, config.depth_mm, meta, ds["dose_mGy"])
    return out


def _hull_paths(config: RadiographConfig, pms: dict[str, PathModel], grid) -> dict[str, HullPaths]:
    """``hull known``: each method's :class:`~ppnn.imaging.hull.HullPaths` (angle 0) on the phantom's hull."""
    for m in pms:
        check_hull_method(m)
    ph = config.phantom
    hull = phantom_hull(ph, grid=grid)
    xe, _ = config.edges()
    check_field_reaches_hull(hull, 0.5 * (xe[1:] + xe[:-1]), np.zeros(1), center_mm=ph.rotation_center_mm,
                             z_in_mm=0.0, z_out_mm=ph.thickness_mm)
    return {m: HullPaths(pm, hull, ph.rotation_center_mm) for m, pm in pms.items()}


_DATASETS = {
    "wepl_mm": "mm", "wepl_true_mm": "mm", "counts": "1", "x_edges_mm": "mm", "y_edges_mm": "mm",
    "profile_x_mm": "mm", "profile_wepl_mm": "mm", "profile_true_mm": "mm", "profile_counts": "1",
}  # fmt: skip


def write_radiograph(path: str | os.PathLike, rad: Radiograph) -> Path:
    """Write ``rad`` to an HDF5 file (atomic): datasets with ``units``, ``pixel_mm``, ``depth_mm``, JSON ``meta``;
    with a dose, ``dose_mGy`` and the attributes ``dose_mean_mGy``, ``dose_center_mGy``; with a hull, the
    attribute ``hull`` (its mode: ``known``; absent: none)."""
    attrs = {"pixel_mm": rad.pixel_mm, "depth_mm": rad.depth_mm}
    if "hull" in rad.meta:
        attrs["hull"] = str(rad.meta["hull"]["mode"])
    dose = ()
    if rad.dose_mGy is not None:
        attrs.update({k: float(rad.meta[k]) for k in ("dose_mean_mGy", "dose_center_mGy")})
        dose = (("dose_mGy", rad.dose_mGy, "mGy"),)
    return write_result_h5(path, RADIOGRAPH_FORMAT, attrs, rad.meta,
                           (*((k, getattr(rad, k), unit) for k, unit in _DATASETS.items()), *dose))


def _read_radiograph(f: h5py.File) -> Radiograph:
    data: dict[str, Any] = {k: f[k][()] for k in _DATASETS}
    return Radiograph(**data, pixel_mm=float(f.attrs["pixel_mm"]), depth_mm=float(f.attrs["depth_mm"]),
                      meta=json.loads(f.attrs["meta"]), dose_mGy=f["dose_mGy"][()] if "dose_mGy" in f else None)


def read_radiograph(path: str | os.PathLike) -> Radiograph:
    """Read a file written by :func:`write_radiograph`; a wrong file -> :class:`PPNNError` naming it."""
    return read_result_h5(path, RADIOGRAPH_FORMAT, "radiograph", _read_radiograph)
