"""Drive a scan on a Dask cluster: simulate, reconstruct+bin, reduce, result; resumable.

Stages (each a set of Dask tasks, :mod:`ppnn.distributed.tasks`):

* **simulate** (:func:`run_simulate`) - tasks of ``protons_per_task`` primaries write
  the chunk files of a track store (``<out>/tracks``); ``store.json`` is written last
  (the stage's completion mark);
* **reconstruct+bin** (:func:`run_reco_bin`) - tasks of ``rows_per_task`` tracks of a
  file or store; each writes its exact partial to ``<out>/partials/chunk-<i>.safetensors``
  (atomic) and returns it;
* **reduce** - a pairwise tree of Dask tasks over the partials in chunk order
  (:func:`ppnn.distributed.stages.reduce_partials`);
* **result** - :func:`ppnn.distributed.result.finalize` on the client: ``result.safetensors``
  and ``result.json`` (deterministic), then ``run.json`` (timings, cluster, reuse).

:func:`run_scan` chains them; with ``keep_tracks=False`` simulate and reconstruct+bin
run fused, one task per chunk, and nothing but the partials is written.

Resuming (:mod:`ppnn.distributed.stages`).  ``<out>/manifest.json`` records each stage's fingerprint and plan.  A stage
reuses the chunk files of an earlier, interrupted run with its own fingerprint and
submits only the missing chunks; a lost worker's tasks are rerun by Dask.  Each chunk
counts once whatever happened: the reduction takes exactly one partial per chunk index
and a rerun returns the same integers.  Workers write the chunk files, so ``out`` must
be on storage that every worker sees (as the input tracks must be).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from distributed import Client, as_completed

from ppnn import __version__
from ppnn.core.errors import PPNNError
from ppnn.core.resources import peak_rss_MB
from ppnn.distributed.backend import device_available, torch_capable
from ppnn.distributed.cluster import ClusterConfig, ClusterInfo, connect
from ppnn.distributed.exact import INV_BITS, MAX_ROWS_PER_TASK, tree_sum
from ppnn.distributed.jobs import BinSpec, RecoJob, RecoSpec, SimJob
from ppnn.distributed.partials import Partial, add_partials
from ppnn.distributed.result import ScanResult, finalize
from ppnn.distributed.sources import (STORE_FORMAT, STORE_MANIFEST, ChunkedTrackStore, SourceHeader, TrackFileSource,
                                      content_description, meta_dict, open_source)
from ppnn.distributed.stages import (PARTIALS_DIR, Progress, StageStats, chunk_meta, notify, partial_path,
                                     reduce_partials, reusable_partials, run_chunks, update_manifest)
from ppnn.distributed.tasks import chunk_file_name, reco_bin_task, saved, scan_task, simulate_task, worker_info
from ppnn.io.atomic import write_json_atomic
from ppnn.io.trackset import TrackSetError, TrackSetMeta, open_trackset
from ppnn.reco.base import estimator_metadata
from ppnn.reco.registry import estimator_for_tracks
from ppnn.sim.transport import SimulationConfig, plane_depths_mm

__all__ = ["Progress", "StageStats", "ScanReport", "resolve_backend", "run_simulate", "run_reco_bin",
           "run_fused", "cluster_peak_rss", "run_scan"]
# Progress and StageStats are defined in ppnn.distributed.stages; they are part of this
# module's interface (run_scan's progress argument, ScanReport.stages).


@dataclass(frozen=True, eq=False)
class ScanReport:
    """What :func:`run_scan` returns: the result, the stages and the cluster."""

    result: ScanResult
    stages: list[StageStats]
    cluster: ClusterInfo
    out: Path
    run: dict[str, Any] = field(default_factory=dict)


def resolve_backend(client: Client, device: str, estimator: Any) -> str:
    """One backend for every worker: ``cuda`` when asked or ``auto`` and all workers see CUDA."""
    if device == "cpu":
        return "cpu"
    infos = client.run(worker_info)
    all_cuda = bool(infos) and all(i["cuda"] for i in infos.values())
    if device == "cuda":
        if not all_cuda:
            raise PPNNError("device cuda: not every worker's torch sees a CUDA device (use --device auto or cpu)")
        if not torch_capable(estimator):
            raise PPNNError(f"device cuda: method {estimator.name} has no torch form (slp, mlp, mlp-numba and ppnn have)")
        return "cuda"
    return "cuda" if all_cuda and torch_capable(estimator) else "cpu"


# ----------------------------------------------------------------------------- simulate
def _reusable_sim_chunk(path: Path, job: SimJob, index: int) -> Partial | None:
    try:
        with open_trackset(path) as r:
            d = r.meta.extra.get("dist", {})
    except (TrackSetError, OSError):
        return None
    if d.get("job") != job.fingerprint or d.get("chunk") != index or "partial" not in d:
        return None
    return {k: np.asarray(v, np.int64) for k, v in d["partial"].items()}


def _sim_meta(config: SimulationConfig, total: Partial, extra: dict[str, Any]) -> TrackSetMeta:
    """Metadata of a whole simulated scan (store or fused)."""
    k = int(total["n_kept"][0])
    ex = {"simulation": config.to_json_dict(), "beam": config.beam.to_json_dict(), "protons_kept": k,
          "fraction_kept": k / config.n_protons,
          "nuclear_code_counts": {str(c): int(v) for c, v in enumerate(total["nuclear"])}, **extra}
    return TrackSetMeta(phantom=config.phantom.to_json_dict(), energy_MeV=config.energy_MeV, physics=config.physics,
                        seed=config.seed, protons_simulated=config.n_protons, software_version=__version__,
                        source="ppnn-simulator", extra=ex)


def run_simulate(client: Client, config: SimulationConfig, store: str | Path, *, protons_per_task: int = 250_000,
                 resume: bool = True, progress: Progress | None = None) -> tuple[ChunkedTrackStore, StageStats]:
    """Simulate ``config`` into the track store folder ``store``.

    Returns
    -------
    (ChunkedTrackStore, StageStats)
    """
    t0 = time.perf_counter()
    store = Path(store).resolve()
    store.mkdir(parents=True, exist_ok=True)
    job = SimJob.make(config, protons_per_task, str(store))
    (store / STORE_MANIFEST).unlink(missing_ok=True)  # written again when every chunk is there
    for tmp in store.glob(".chunk-*"):
        tmp.unlink(missing_ok=True)
    parts: dict[int, Partial] = {}
    if resume:
        for i in range(job.n_tasks):
            p = store / chunk_file_name(i)
            part = _reusable_sim_chunk(p, job, i) if p.is_file() else None
            if part is not None:
                parts[i] = part
    n_reused = len(parts)
    missing = [i for i in range(job.n_tasks) if i not in parts]
    futs = {i: client.submit(simulate_task, job, i, key=f"simulate-{job.fingerprint[:12]}-{i:06d}") for i in missing}
    index = {f.key: i for i, f in futs.items()}
    try:
        notify(progress, "simulate", n_reused, job.n_tasks)
        for done, f in enumerate(as_completed(list(futs.values())), n_reused + 1):
            parts[index[f.key]] = f.result()
            notify(progress, "simulate", done, job.n_tasks)
    except BaseException:
        client.cancel(list(futs.values()))
        raise
    total = tree_sum([parts[i] for i in range(job.n_tasks)], add_partials)
    k = int(total["n_kept"][0])
    if k == 0:
        raise PPNNError(f"0 of {config.n_protons} protons reached the exit plane at {config.phantom.thickness_mm:g} mm")
    z = plane_depths_mm(config.phantom.thickness_mm, config.plane_spacing_mm)
    beta = [float(v) / 2.0**INV_BITS / k for v in total["inv_fixed"]]
    meta = _sim_meta(config, total, {"dist": {"job": job.fingerprint, "protons_per_task": job.protons_per_task}})
    chunks = []
    for i in range(job.n_tasks):
        lo, n = job.task_range(i)
        chunks.append({"file": chunk_file_name(i), "index": i, "first_primary": lo, "n_primaries": n,
                       "n_kept": int(parts[i]["n_kept"][0])})
    manifest = {"format": STORE_FORMAT, "version": 1, "z_mm": [float(v) for v in z], "meta": meta_dict(meta),
                "mean_inv_beta2p2_MeV2": beta, "chunks": chunks, "inv_bits": INV_BITS,
                "totals": {kk: [int(v) for v in a] for kk, a in total.items()}}
    write_json_atomic(store / STORE_MANIFEST, manifest, sort_keys=True)
    stats = StageStats("simulate", job.n_tasks, len(missing), n_reused, time.perf_counter() - t0, config.n_protons)
    return ChunkedTrackStore(store), stats


# ----------------------------------------------------------------------------- reconstruct + bin
def _estimator(reco: RecoSpec, header: SourceHeader) -> tuple[Any, str | None]:
    """The estimator built on the client (checks method, model and calibration before any task)."""
    return estimator_for_tracks(reco.method, header, model=reco.model, mlp_coeffs=reco.mlp_coeffs,
                                log_factor=reco.log_factor, dtype=np.float32)


def _result_meta(description: dict[str, Any], reco: RecoSpec, est: Any, note: str | None, backend: str
                 ) -> dict[str, Any]:
    return {"source": description, "method": reco.method, "estimator": estimator_metadata(est),
            "mlp_calibration": note, "backend": backend, "software_version": __version__}


def run_reco_bin(client: Client, source: TrackFileSource | ChunkedTrackStore, out: str | Path, *,
                 reco: RecoSpec = RecoSpec(), bins: BinSpec = BinSpec(), rows_per_task: int = 250_000,
                 resume: bool = True, progress: Progress | None = None) -> tuple[ScanResult, list[StageStats]]:
    """Reconstruct and bin every track of ``source``; write and return the result.

    Returns
    -------
    (ScanResult, [StageStats of reconstruct+bin, reduce (the tree) and result (bootstrap, files)])
    """
    t0 = time.perf_counter()
    out = Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    header = source.header
    est, note = _estimator(reco, header)
    backend = resolve_backend(client, reco.device, est)
    job = RecoJob.make(reco, bins.n_groups, header, backend, source.identity, estimator_metadata(est), rows_per_task)
    plan = source.plan(rows_per_task)
    folder = out / PARTIALS_DIR
    folder.mkdir(exist_ok=True)
    reused = reusable_partials(folder, job.fingerprint, len(plan), resume)
    update_manifest(out, "reconstruct+bin", {"status": "running", "fingerprint": job.fingerprint,
                                              "n_chunks": len(plan), "rows_per_task": rows_per_task,
                                              "source": source.identity, "partials": PARTIALS_DIR})

    def submit(i: int) -> Any:
        s = plan[i]
        meta = chunk_meta(job.fingerprint, i, {"path": s.path, "lo": s.lo, "hi": s.hi})
        return client.submit(saved, reco_bin_task, str(partial_path(folder, i)), meta, job, s,
                             key=f"reco-bin-{job.fingerprint[:12]}-{i:06d}")

    futures = run_chunks(client, "reconstruct+bin", len(plan), reused, submit, progress)
    t1 = time.perf_counter()
    total = reduce_partials(client, futures, job.fingerprint[:12], progress)
    t2 = time.perf_counter()
    if isinstance(source, ChunkedTrackStore):  # the simulation totals travel with the result
        total.update({k: np.asarray(v, np.int64) for k, v in source.manifest["totals"].items()})
    result = finalize(total, header.z_mm, bins, _result_meta(source.description, reco, est, note, backend))
    result.save(out)
    t3 = time.perf_counter()
    update_manifest(out, "reconstruct+bin", {"status": "done", "fingerprint": job.fingerprint, "n_chunks": len(plan),
                                              "rows_per_task": rows_per_task, "source": source.identity,
                                              "partials": PARTIALS_DIR})
    return result, [StageStats("reconstruct+bin", len(plan), len(plan) - len(reused), len(reused), t1 - t0,
                               header.n_tracks),
                    StageStats("reduce", max(len(plan) - 1, 0), max(len(plan) - 1, 0), 0, t2 - t1, len(plan)),
                    StageStats("result", 1, 1, 0, t3 - t2, header.n_tracks)]


def run_fused(client: Client, config: SimulationConfig, out: str | Path, *, reco: RecoSpec = RecoSpec(),
              bins: BinSpec = BinSpec(), protons_per_task: int = 250_000, resume: bool = True,
              progress: Progress | None = None) -> tuple[ScanResult, list[StageStats]]:
    """Simulate, reconstruct and bin in one task per chunk (no tracks written); the same result as
    :func:`run_simulate` then :func:`run_reco_bin` of the store."""
    t0 = time.perf_counter()
    out = Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    sim = SimJob.make(config, protons_per_task, None)
    z = plane_depths_mm(config.phantom.thickness_mm, config.plane_spacing_mm)
    empty = {"n_kept": np.zeros(1, np.int64), "nuclear": np.zeros(3, np.int64)}
    header = SourceHeader(z, _sim_meta(config, empty, {}), None, 0)
    est, note = _estimator(reco, header)
    backend = resolve_backend(client, reco.device, est)
    identity = {"kind": "simulation", "simulation": sim.fingerprint}
    job = RecoJob.make(reco, bins.n_groups, header, backend, identity, estimator_metadata(est), protons_per_task)
    folder = out / PARTIALS_DIR
    folder.mkdir(exist_ok=True)
    reused = reusable_partials(folder, job.fingerprint, sim.n_tasks, resume)
    entry = {"fingerprint": job.fingerprint, "n_chunks": sim.n_tasks, "protons_per_task": protons_per_task,
             "source": identity, "partials": PARTIALS_DIR}
    update_manifest(out, "simulate+reconstruct+bin", {"status": "running", **entry})

    def submit(i: int) -> Any:
        lo, n = sim.task_range(i)
        meta = chunk_meta(job.fingerprint, i, {"first_primary": lo, "n_primaries": n})
        return client.submit(saved, scan_task, str(partial_path(folder, i)), meta, sim, job, i,
                             key=f"scan-{job.fingerprint[:12]}-{i:06d}")

    futures = run_chunks(client, "simulate+reconstruct+bin", sim.n_tasks, reused, submit, progress)
    t1 = time.perf_counter()
    total = reduce_partials(client, futures, job.fingerprint[:12], progress)
    t2 = time.perf_counter()
    k = int(total["n_kept"][0])
    if k == 0:
        raise PPNNError(f"0 of {config.n_protons} protons reached the exit plane at {config.phantom.thickness_mm:g} mm")
    description = content_description(_sim_meta(config, total, {}), k, z)
    result = finalize(total, z, bins, _result_meta(description, reco, est, note, backend))
    result.save(out)
    t3 = time.perf_counter()
    update_manifest(out, "simulate+reconstruct+bin", {"status": "done", **entry})
    return result, [StageStats("simulate+reconstruct+bin", sim.n_tasks, sim.n_tasks - len(reused), len(reused),
                               t1 - t0, config.n_protons),
                    StageStats("reduce", max(sim.n_tasks - 1, 0), max(sim.n_tasks - 1, 0), 0, t2 - t1, sim.n_tasks),
                    StageStats("result", 1, 1, 0, t3 - t2, k)]


# ----------------------------------------------------------------------------- the whole scan
def cluster_peak_rss(client: Client, info: ClusterInfo) -> dict[str, Any]:
    """Peak resident memory (MB) of this process, the workers and the scheduler; ``sum_of_peaks_MB``
    adds each distinct process once (an upper bound of the peak of the sum)."""
    import os

    d = peak_rss_MB()
    procs = {os.getpid(): float(d.get("VmHWM_MB", d["ru_maxrss_MB"]))}
    workers = client.run(worker_info)
    for i in workers.values():
        procs[i["pid"]] = i["peak_rss_MB"]
    sched = client.run_on_scheduler(worker_info) if info.embedded else None
    if sched is not None:
        procs[sched["pid"]] = sched["peak_rss_MB"]
    return {"client_MB": procs[os.getpid()], "workers_MB": {a: i["peak_rss_MB"] for a, i in workers.items()},
            "scheduler_MB": None if sched is None else sched["peak_rss_MB"], "processes": len(procs),
            "sum_of_peaks_MB": sum(procs.values())}


def run_scan(out: str | Path, *, cluster: ClusterConfig = ClusterConfig(), tracks: str | Path | None = None,
             simulation: SimulationConfig | None = None, keep_tracks: bool = True, reco: RecoSpec = RecoSpec(),
             bins: BinSpec = BinSpec(), rows_per_task: int = 250_000, protons_per_task: int = 250_000,
             resume: bool = True, progress: Progress | None = None,
             on_connect: Callable[[Client, ClusterInfo], None] | None = None) -> ScanReport:
    """A whole scan into the folder ``out`` on ``cluster``.

    Parameters
    ----------
    out : path-like
        Output folder (shared by the workers): ``tracks/`` (simulated store),
        ``partials/``, ``manifest.json``, ``result.safetensors``, ``result.json``, ``run.json``.
    cluster : ClusterConfig
        Embedded LocalCluster (default, sized to the machine) or a scheduler address.
    tracks : path-like, optional
        A track-set file or a track store to reconstruct (no simulation).
    simulation : SimulationConfig, optional
        Simulate the scan instead (``keep_tracks``: into ``out/tracks``, else fused).
    reco, bins : RecoSpec, BinSpec
        Estimator step and accumulators.
    rows_per_task, protons_per_task : int
        Tracks per reconstruct+bin task, primaries per simulate task.
    resume : bool
        Reuse the chunk files of an interrupted run of the same job (default).
    progress : callable(stage, done, total), optional
        :data:`Progress`, called in the calling thread as chunks of a stage finish (the
        CLI's bars and the app's Scan page draw from it).
    on_connect : callable(client, info), optional
        Called once the cluster is up (e.g. to show the dashboard link).

    Returns
    -------
    ScanReport
    """
    if (tracks is None) == (simulation is None):
        raise PPNNError("scan: give either tracks (a file or store to reconstruct) or a simulation, not both")
    out = Path(out)
    t0 = time.perf_counter()
    # every input is checked before a cluster starts or anything is written
    source = open_source(tracks) if tracks is not None else None
    if source is not None:
        est, _ = _estimator(reco, source.header)
    else:
        if not isinstance(simulation, SimulationConfig):
            raise PPNNError(f"scan: simulation must be a SimulationConfig, got {type(simulation).__name__}")
        empty = {"n_kept": np.zeros(1, np.int64), "nuclear": np.zeros(3, np.int64)}
        z = plane_depths_mm(simulation.phantom.thickness_mm, simulation.plane_spacing_mm)
        est, _ = _estimator(reco, SourceHeader(z, _sim_meta(simulation, empty, {}), None, 0))
        SimJob.make(simulation, protons_per_task, None)
    if not (1 <= rows_per_task <= MAX_ROWS_PER_TASK):
        raise PPNNError(f"rows per task: expected an int in [1, {MAX_ROWS_PER_TASK}], got {rows_per_task!r}")
    if reco.device == "cuda":  # refused before a cluster starts where that can be known here
        if not torch_capable(est):
            raise PPNNError(f"device cuda: method {est.name} has no torch form (slp, mlp, mlp-numba and ppnn have)")
        if cluster.scheduler is None and not device_available():  # the embedded workers see this machine's devices
            raise PPNNError("device cuda: torch sees no CUDA device on this machine (use --device auto or cpu)")
    with connect(cluster) as (client, info):
        if on_connect is not None:
            on_connect(client, info)
        resolve_backend(client, reco.device, est)  # every worker's devices, before any stage writes
        stages: list[StageStats] = []
        if simulation is not None and not keep_tracks:
            result, st = run_fused(client, simulation, out, reco=reco, bins=bins, protons_per_task=protons_per_task,
                                   resume=resume, progress=progress)
            stages += st
        else:
            if simulation is not None:
                update_manifest(out.resolve(), "simulate", {"status": "running", "store": "tracks"})
                source, st = run_simulate(client, simulation, out / "tracks", protons_per_task=protons_per_task,
                                          resume=resume, progress=progress)
                update_manifest(out.resolve(), "simulate", {"status": "done", "store": "tracks",
                                                             "identity": source.identity})
                stages.append(st)
            result, st2 = run_reco_bin(client, source, out, reco=reco, bins=bins, rows_per_task=rows_per_task,
                                       resume=resume, progress=progress)
            stages += st2
        rss = cluster_peak_rss(client, info)
    run = {"cluster": info.to_json_dict(), "stages": [s.to_json_dict() for s in stages],
           "seconds": time.perf_counter() - t0, "peak_rss": rss, "rows_per_task": rows_per_task,
           "protons_per_task": protons_per_task, "software_version": __version__}
    write_json_atomic(out / "run.json", run, sort_keys=True)
    return ScanReport(result, stages, info, out.resolve(), run)
