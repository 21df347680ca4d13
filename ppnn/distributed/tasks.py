"""The functions Dask runs on the workers: one chunk each, pure up to the files they write.

* :func:`simulate_task` - primaries of one task through the transport kernel
  (:func:`ppnn.sim.transport.run_chunk`: per-proton random streams, so the chunk is
  the same whoever runs it), written as one track-set file of the store (atomic),
  returning the chunk's exact simulation partial.
* :func:`reco_bin_task` - rows of one task read from their file inside the task,
  reconstructed and binned block by block (:mod:`ppnn.distributed.backend`); returns the
  chunk's binning partial.  Paths live one block at a time.
* :func:`scan_task` - the fused form of the two: simulate, reconstruct and bin in
  memory, nothing written (a long scan with no room for its tracks).
* :func:`saved` - a task whose partial is also written to its chunk file (atomic).
* :func:`add_task` - one node of the reduction tree (exact int64).
* :func:`worker_info` - pid, peak memory and CUDA availability of a worker.
* :func:`cached`, :func:`estimator_step` - the per-process cache and the estimator step a
  reconstructing task runs.

A task run twice (a worker lost, a job resumed) returns the same integers, and a file
it writes has the same content, so a retry never double counts.  Estimators and kernel
tables are built once per worker process and job (a small cache).
"""

from __future__ import annotations

import os
from collections import OrderedDict
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from ppnn import __version__
from ppnn.core.resources import peak_rss_MB
from ppnn.distributed.backend import device_available, make_step, torch_prepare
from ppnn.distributed.exact import INV_BITS, inv_beta2p2_fixed
from ppnn.distributed.jobs import KERNEL_PROTONS, RecoJob, SimJob
from ppnn.distributed.partials import Partial, add_partials, empty_bin_partial, save_partial
from ppnn.distributed.sources import ChunkSpec
from ppnn.io.trackset import TRACK_FIELDS, TrackSetMeta, TrackSetWriter, open_trackset
from ppnn.reco.registry import estimator_for_tracks
from ppnn.sim.transport import HIT_FIELDS, MEASURED_FIELDS, build_kernel_tables, run_chunk

__all__ = [
    "cached",
    "chunk_file_name",
    "estimator_step",
    "sim_chunk_meta",
    "simulate_task",
    "reco_bin_task",
    "scan_task",
    "saved",
    "add_task",
    "worker_info",
]

_CACHE: OrderedDict[str, Any] = OrderedDict()
_CACHE_SIZE = 4


def cached(key: str, build: Callable[[], Any]) -> Any:
    """This worker process's value for ``key``, built by ``build()`` on a miss.

    A least-recently-used cache of the last four keys (estimators, kernel tables), so a
    process that runs many tasks of one job builds them once.
    """
    if key in _CACHE:
        _CACHE.move_to_end(key)
        return _CACHE[key]
    value = build()
    _CACHE[key] = value
    while len(_CACHE) > _CACHE_SIZE:
        _CACHE.popitem(last=False)
    return value


def chunk_file_name(index: int) -> str:
    """File name of a store's chunk ``index``."""
    return f"chunk-{index:06d}.h5"


def estimator_step(job: RecoJob) -> Any:
    """A new step for one task over the process's cached estimator (and its device copy)."""
    def build() -> Any:
        est, _note = estimator_for_tracks(job.reco.method, job.header, model=job.reco.model,
                                          mlp_coeffs=job.reco.mlp_coeffs, log_factor=job.reco.log_factor,
                                          dtype=np.float32)
        prepared = None if job.backend == "cpu" else torch_prepare(est, "cuda" if job.backend == "cuda" else "cpu")
        return est, prepared

    est, prepared = cached("estimator:" + job.fingerprint, build)
    return make_step(est, job.reco.block_rows, job.backend, job.n_groups, prepared)


def _bin_rows(step: Any, fields: dict[str, np.ndarray], keys: np.ndarray, part: Partial) -> None:
    """Bin in-memory rows in blocks of ``step.block_rows``."""
    n = keys.shape[0]
    for a in range(0, n, step.block_rows):
        b = min(a + step.block_rows, n)
        step.bin_block({k: v[a:b] for k, v in fields.items()}, keys[a:b], part)


def reco_bin_task(job: RecoJob, spec: ChunkSpec) -> Partial:
    """Reconstruct and bin rows ``spec.lo:spec.hi`` of ``spec.path``; returns the binning partial."""
    step = estimator_step(job)
    part = empty_bin_partial(job.n_groups, len(job.header.z_mm))
    names = step.fields + (("event_id",) if spec.keys == "event_id" else ())
    with open_trackset(spec.path) as r:
        for a in range(spec.lo, spec.hi, step.block_rows):
            b = min(a + step.block_rows, spec.hi)
            f = r.read_fields(slice(a, b), names, row0=a)
            if spec.keys == "event_id":
                keys = f["event_id"]
            else:
                keys = np.arange(spec.key0 + a - spec.lo, spec.key0 + b - spec.lo, dtype=np.int64)
            step.bin_block(f, keys, part)
    return step.finish(part)


# ----------------------------------------------------------------------------- simulation
def _sim_blocks(job: SimJob, index: int) -> Iterator[tuple[dict[str, np.ndarray], np.ndarray]]:
    """Kept rows (with ``event_id``, the primary index) and exact 1/(beta^2 p^2) sums per kernel block."""
    tables = cached("tables:" + job.fingerprint, lambda: build_kernel_tables(job.config))
    names = TRACK_FIELDS + (MEASURED_FIELDS + HIT_FIELDS if tables.scan else ())
    lo, n = job.task_range(index)
    for s in range(0, n, KERNEL_PROTONS):
        m = min(KERNEL_PROTONS, n - s)
        out = run_chunk(job.config, tables, lo + s, m)
        alive = out["alive"]
        rows = {k: out[k][alive] for k in names}
        rows["event_id"] = (lo + s + np.flatnonzero(alive)).astype(np.int64)
        yield rows, inv_beta2p2_fixed(out["e_plane"], alive)


def _sim_partial(n_started: int, n_planes: int) -> Partial:
    return {"n_started": np.array([n_started], np.int64), "n_kept": np.zeros(1, np.int64),
            "nuclear": np.zeros(3, np.int64), "inv_fixed": np.zeros(n_planes, np.int64)}


def _add_block(part: Partial, rows: dict[str, np.ndarray], inv: np.ndarray) -> None:
    part["n_kept"] += rows["event_id"].shape[0]
    part["nuclear"] += np.bincount(rows["nuclear"].astype(np.int64), minlength=3)[:3]
    part["inv_fixed"] += inv


def sim_chunk_meta(job: SimJob, index: int, partial: Partial | None = None) -> TrackSetMeta:
    """Metadata of chunk ``index``'s file (its exact partial in ``extra["dist"]``)."""
    cfg = job.config
    lo, n = job.task_range(index)
    dist: dict[str, Any] = {"job": job.fingerprint, "chunk": index, "first_primary": lo, "n_primaries": n}
    if partial is not None:
        dist["partial"] = {k: [int(v) for v in a] for k, a in partial.items()}
    return TrackSetMeta(phantom=cfg.phantom.to_json_dict(), energy_MeV=cfg.energy_MeV, physics=cfg.physics,
                        seed=cfg.seed, protons_simulated=n, software_version=__version__, source="ppnn-simulator",
                        extra={"simulation": cfg.to_json_dict(), "dist": dist})


def simulate_task(job: SimJob, index: int) -> Partial:
    """Simulate task ``index`` into ``<store>/chunk-<index>.h5`` (atomic); returns its simulation partial."""
    tables = cached("tables:" + job.fingerprint, lambda: build_kernel_tables(job.config))
    lo, n = job.task_range(index)
    part = _sim_partial(n, tables.z_mm.size)
    path = Path(job.store) / chunk_file_name(index)
    with TrackSetWriter(path, tables.z_mm, sim_chunk_meta(job, index)) as w:
        for rows, inv in _sim_blocks(job, index):
            w.append(rows)
            _add_block(part, rows, inv)
        k = int(part["n_kept"][0])
        beta = part["inv_fixed"].astype(np.float64) / 2.0**INV_BITS / k if k else None
        w.close({"extra": sim_chunk_meta(job, index, part).extra}, mean_inv_beta2p2_MeV2=beta)
    return part


def scan_task(sim: SimJob, job: RecoJob, index: int) -> Partial:
    """Simulate, reconstruct and bin task ``index`` in memory; returns both partials in one dict."""
    step = estimator_step(job)
    lo, n = sim.task_range(index)
    part = {**_sim_partial(n, len(job.header.z_mm)), **empty_bin_partial(job.n_groups, len(job.header.z_mm))}
    for rows, inv in _sim_blocks(sim, index):
        _add_block(part, rows, inv)
        _bin_rows(step, rows, rows["event_id"], part)
    return step.finish(part)


def saved(task: Callable[..., Partial], path: str, meta: dict[str, Any], *args: Any) -> Partial:
    """Run ``task(*args)`` and write its partial to ``path`` (atomic) before returning it.

    The file is the chunk's record for a resumed job; a rerun writes the same content.
    """
    part = task(*args)
    save_partial(path, part, meta)
    return part


def add_task(a: Partial, b: Partial) -> Partial:
    """One node of the reduction tree."""
    return add_partials(a, b)


def worker_info() -> dict[str, Any]:
    """This process: pid, peak resident memory (MB), whether torch sees CUDA."""
    d = peak_rss_MB()
    return {"pid": os.getpid(), "peak_rss_MB": float(d.get("VmHWM_MB", d["ru_maxrss_MB"])),
            "cuda": device_available()}
