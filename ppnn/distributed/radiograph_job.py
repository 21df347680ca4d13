"""Radiograph partial sums on Dask: the voxel scan of :mod:`ppnn.imaging.radiograph`, chunk by chunk.

Each task transports its primaries through the voxel phantom
(:func:`ppnn.sim.voxel_transport.run_voxel_chunk`: per-proton random streams), takes the
estimated path's crossing of the binning depth (:func:`ppnn.imaging.path_models.path_model`),
and adds each proton's WEPL (:func:`ppnn.imaging.wepl.wepl_mm`, stored as float32 as the
radiograph does) to its pixel and to its bin of the fine x profile, as exact fixed-point
integers (:data:`WEPL_BITS` for the WEPL, :data:`WEPL2_BITS` for its square) with the
counts.  The partials add exactly, so the image is the same for any cluster and any
chunking; it equals :func:`ppnn.imaging.radiograph.make_radiograph` with ``n_sigma = 0``
(no cut) to rounding.

Limitation: the robust per-pixel cuts of the radiograph (median and MAD) are not
additive and are refused here (``n_sigma`` must be 0); the two-pass form they need
(per-pixel integer histograms, then sums within the cuts) is described in docs/dist.md.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from distributed import Client
from numba import njit

from ppnn import __version__
from ppnn.core.errors import PPNNError
from ppnn.core.jsonable import to_jsonable
from ppnn.distributed.exact import MAX_ROWS_PER_TASK, Q_MAX
from ppnn.distributed.jobs import KERNEL_PROTONS
from ppnn.distributed.partials import Partial, save_partial
from ppnn.distributed.stages import (PARTIALS_DIR, Progress, StageStats, partial_path, reduce_partials, reusable_partials,
                                     run_chunks, update_manifest)
from ppnn.distributed.sources import canonical_sha256
from ppnn.distributed.tasks import cached, saved
from ppnn.imaging.path_models import path_model
from ppnn.imaging.radiograph import RADIOGRAPH_FORMAT, Radiograph, RadiographConfig
from ppnn.imaging.wepl import reference_energy_MeV, true_wepl_map, wepl_mm
from ppnn.sim.voxel_transport import run_voxel_chunk, voxel_tables

__all__ = ["WEPL_BITS", "WEPL2_BITS", "RadiographJob", "radiograph_task", "radiograph_from_partial",
           "run_radiograph"]

WEPL_BITS = 28  #: fixed-point bits of a WEPL in mm (3.7e-9 mm; 330 mm is 8.9e10 units < 2^40)
WEPL2_BITS = 20  #: fixed-point bits of a squared WEPL in mm^2 (9.5e-7 mm^2; (330 mm)^2 is 1.1e11 units)
_MAX_WEPL_MM = math.sqrt(Q_MAX / 2.0**WEPL2_BITS)  # 1024 mm: the cap of both encodings


@njit(nogil=True, cache=True)
def _wepl_kernel(index, w, n_bins, s1_scale, s2_scale, cnt, s1, s2):  # pragma: no cover - compiled
    for i in range(index.shape[0]):
        b = index[i]
        if b < 0 or b >= n_bins:
            continue
        v = np.float64(w[i])
        if not (v >= 0.0 and v < 1024.0):
            return i
        cnt[b] += 1
        s1[b] += np.int64(math.floor(v * s1_scale + 0.5))
        s2[b] += np.int64(math.floor(v * v * s2_scale + 0.5))
    return -1


def _add_wepl(part: Partial, prefix: str, index: np.ndarray, w: np.ndarray) -> None:
    n = part[f"{prefix}_count"].shape[0]
    bad = _wepl_kernel(np.ascontiguousarray(index, np.int64), np.ascontiguousarray(w, np.float32), np.int64(n),
                       float(2.0**WEPL_BITS), float(2.0**WEPL2_BITS), part[f"{prefix}_count"],
                       part[f"{prefix}_wepl_fixed"], part[f"{prefix}_wepl2_fixed"])
    if bad >= 0:
        raise PPNNError(f"WEPL {float(w[bad])!r} mm outside [0, {_MAX_WEPL_MM:g}) mm")


def _profile_edges(cfg: RadiographConfig) -> np.ndarray:
    """The fine x-profile bin edges of :func:`ppnn.imaging.radiograph.make_radiograph`, mm."""
    lo, hi = cfg.field_x_mm
    n = max(1, int(round((hi - lo) / cfg.profile_bin_mm)))
    return lo + np.arange(n + 1) * cfg.profile_bin_mm


@dataclass(frozen=True, eq=False)
class RadiographJob:
    """A radiograph cut into tasks of ``protons_per_task`` primaries (picklable)."""

    config: RadiographConfig
    protons_per_task: int
    fingerprint: str

    @staticmethod
    def make(config: RadiographConfig, protons_per_task: int) -> RadiographJob:
        """Validate (no cuts, a plane at the depth) and fingerprint."""
        if not isinstance(config, RadiographConfig):
            raise PPNNError(f"radiograph: expected a RadiographConfig, got {type(config).__name__}")
        if config.n_sigma != 0:
            raise PPNNError("the distributed radiograph sums without robust cuts: n_sigma must be 0 "
                            f"(got {config.n_sigma:g}; the per-pixel medians are not additive)")
        if config.scanner is not None:
            raise PPNNError(f"the distributed radiograph simulates the ideal scanner only, got scanner "
                            f"{config.scanner.name!r} (use ppnn.imaging.radiograph.make_radiograph)")
        if config.hull != "none":
            raise PPNNError(f"the distributed radiograph has no hull yet, got hull {config.hull!r} "
                            "(use ppnn.imaging.radiograph.make_radiograph)")
        if isinstance(protons_per_task, bool) or not isinstance(protons_per_task, int) \
                or not 1 <= protons_per_task <= MAX_ROWS_PER_TASK:
            raise PPNNError(f"protons per task: expected an int in [1, {MAX_ROWS_PER_TASK}], got {protons_per_task!r}")
        job = RadiographJob(config, protons_per_task, canonical_sha256(
            {"stage": "radiograph", "config": config.to_json_dict(), "protons_per_task": protons_per_task,
             "bits": [WEPL_BITS, WEPL2_BITS], "version": __version__}))
        job.plane()  # the estimator has a plane at the depth
        return job

    @property
    def n_tasks(self) -> int:
        """Tasks of the job."""
        return -(-self.config.n_protons // self.protons_per_task)

    def _model(self) -> Any:
        cfg = self.config
        sim = cfg.simulation()
        return sim, path_model(cfg.method, sim.z_mm, energy_MeV=cfg.energy_MeV, thickness_mm=cfg.phantom.thickness_mm,
                               physics=cfg.physics, model=cfg.model)

    def plane(self) -> int:
        """Column of the estimator's planes at the binning depth."""
        _sim, pm = self._model()
        col = int(np.argmin(np.abs(pm.z_mm - self.config.depth_mm)))
        if abs(pm.z_mm[col] - self.config.depth_mm) > 1e-6:
            raise PPNNError(f"method {self.config.method}: its planes have no plane at {self.config.depth_mm:g} mm "
                            f"(nearest {pm.z_mm[col]:g} mm)")
        return col


def _empty(job: RadiographJob, n_started: int) -> Partial:
    xe, ye = job.config.edges()
    n_pix = (xe.size - 1) * (ye.size - 1)
    n_prof = _profile_edges(job.config).size - 1
    part: Partial = {"n_started": np.array([n_started], np.int64), "n_exited": np.zeros(1, np.int64)}
    for prefix, n in (("pixel", n_pix), ("profile", n_prof)):
        for k in ("count", "wepl_fixed", "wepl2_fixed"):
            part[f"{prefix}_{k}"] = np.zeros(n, np.int64)
    return part


def radiograph_task(job: RadiographJob, index: int) -> Partial:
    """Transport task ``index`` and add its protons to the pixel and profile sums."""
    cfg = job.config
    sim, pm = cached("radiograph-model:" + job.fingerprint, job._model)
    tables = cached("radiograph-tables:" + job.fingerprint, lambda: voxel_tables(sim))
    col = cached("radiograph-plane:" + job.fingerprint, job.plane)
    xe, ye = cfg.edges()
    pe = _profile_edges(cfg)
    nx, ny, nb = xe.size - 1, ye.size - 1, pe.size - 1
    lo = index * job.protons_per_task
    n = min(job.protons_per_task, cfg.n_protons - lo)
    part = _empty(job, n)
    for s in range(0, n, KERNEL_PROTONS):
        out = run_voxel_chunk(sim, tables, lo + s, min(KERNEL_PROTONS, n - s))
        alive = out["alive"]
        rows = {k: out[k][alive] for k in ("x_mm", "y_mm", "theta_in_rad", "theta_out_rad", "phi_in_rad",
                                           "phi_out_rad", "energy_in_MeV", "energy_out_MeV", "nuclear")}
        if rows["energy_out_MeV"].size == 0:
            continue
        part["n_exited"] += rows["energy_out_MeV"].size
        px = pm.positions(rows, "x")[:, col]
        py = pm.positions(rows, "y")[:, col]
        ix = np.floor((px - xe[0]) / cfg.pixel_mm).astype(np.int64)
        iy = np.floor((py - ye[0]) / cfg.pixel_mm).astype(np.int64)
        ib = np.floor((px - pe[0]) / cfg.profile_bin_mm).astype(np.int64)
        inside = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
        w = wepl_mm(rows["energy_in_MeV"], rows["energy_out_MeV"]).astype(np.float32)
        _add_wepl(part, "pixel", np.where(inside, iy * nx + ix, -1), w)
        _add_wepl(part, "profile", np.where((ib >= 0) & (ib < nb), ib, -1), w)
    return part


def _mean_std(part: Partial, prefix: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    cnt = part[f"{prefix}_count"]
    s1 = np.array([float(int(v)) for v in part[f"{prefix}_wepl_fixed"]]) / 2.0**WEPL_BITS
    s2 = np.array([float(int(v)) for v in part[f"{prefix}_wepl2_fixed"]]) / 2.0**WEPL2_BITS
    c = cnt.astype(np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(cnt > 0, s1 / c, np.nan)
        var = np.where(cnt > 1, (s2 - c * mean * mean) / (c - 1), np.nan)
    return mean, cnt, np.sqrt(np.maximum(var, 0.0))


def radiograph_from_partial(job: RadiographJob, total: Partial) -> Radiograph:
    """The :class:`ppnn.imaging.radiograph.Radiograph` of the reduced sums (truth as ``make_radiograph``)."""
    cfg = job.config
    sim, pm = job._model()
    grid = voxel_tables(sim).grid
    xe, ye = cfg.edges()
    pe = _profile_edges(cfg)
    nx, ny = xe.size - 1, ye.size - 1
    mean, cnt, _std = _mean_std(total, "pixel")
    pmean, pcnt, _pstd = _mean_std(total, "profile")
    e_ref = reference_energy_MeV(cfg.energy_MeV, cfg.phantom.thickness_mm)
    truth = true_wepl_map(grid, xe, ye, energy_MeV=e_ref, thickness_mm=cfg.phantom.thickness_mm)
    ptrue = true_wepl_map(grid, pe, np.array([ye[0], ye[-1]]), energy_MeV=e_ref,
                          thickness_mm=cfg.phantom.thickness_mm, supersample=2)[0]
    meta = {"format": RADIOGRAPH_FORMAT, "config": cfg.to_json_dict(), "estimator": to_jsonable(pm.metadata()),
            "seed": cfg.seed, "protons_simulated": int(total["n_started"][0]),
            "protons_exited": int(total["n_exited"][0]), "protons_in_image": int(cnt.sum()),
            "protons_kept": int(cnt.sum()), "rsp_reference_energy_MeV": e_ref, "software_version": __version__,
            "binning": "WEPL at the pixel where the estimated path crosses depth_mm (Collins-Fekete 2016); "
                       "no cuts; exact fixed-point sums over Dask tasks (ppnn.distributed.radiograph_job)"}
    return Radiograph(mean.reshape(ny, nx), truth, cnt.reshape(ny, nx), xe, ye, 0.5 * (pe[1:] + pe[:-1]), pmean,
                      ptrue, pcnt, cfg.pixel_mm, cfg.depth_mm, meta)


def run_radiograph(client: Client, config: RadiographConfig, out: str | Path, *, protons_per_task: int = 250_000,
                   resume: bool = True, progress: Progress | None = None
                   ) -> tuple[Radiograph, Partial, list[StageStats]]:
    """The radiograph of ``config`` on ``client``: chunk partials in ``out/partials``, the exact
    total in ``out/radiograph.safetensors``; returns (radiograph, total partial, stage figures)."""
    t0 = time.perf_counter()
    job = RadiographJob.make(config, protons_per_task)
    out = Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    folder = out / PARTIALS_DIR
    folder.mkdir(exist_ok=True)
    reused = reusable_partials(folder, job.fingerprint, job.n_tasks, resume)
    entry = {"fingerprint": job.fingerprint, "n_chunks": job.n_tasks, "protons_per_task": protons_per_task}
    update_manifest(out, "radiograph", {"status": "running", **entry})

    def submit(i: int) -> Any:
        return client.submit(saved, radiograph_task, str(partial_path(folder, i)),
                             {"job": job.fingerprint, "chunk": i}, job, i, key=f"radiograph-{job.fingerprint[:12]}-{i:06d}")

    futures = run_chunks(client, "radiograph", job.n_tasks, reused, submit, progress)
    t1 = time.perf_counter()
    total = reduce_partials(client, futures, job.fingerprint[:12], progress)
    t2 = time.perf_counter()
    rad = radiograph_from_partial(job, total)
    save_partial(out / "radiograph.safetensors", total, {"format": RADIOGRAPH_FORMAT + "-sums",
                                                         "config": config.to_json_dict(),
                                                         "bits": [WEPL_BITS, WEPL2_BITS], "version": __version__})
    update_manifest(out, "radiograph", {"status": "done", **entry})
    n = job.n_tasks
    return rad, total, [StageStats("radiograph", n, n - len(reused), len(reused), t1 - t0, config.n_protons),
                        StageStats("reduce", max(n - 1, 0), max(n - 1, 0), 0, t2 - t1, n)]
