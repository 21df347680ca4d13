"""Distributed scans (ppnn.distributed on Dask): throughput per worker, HDF5 vs Zarr, a long job, a scaling model.

    .venv/bin/python bench/bench_dist.py [--long 1000000,10000000] [--json bench/results/dist.json]

Every scan runs as ``python -m ppnn scan`` in a fresh process with its own embedded
LocalCluster (worker processes, one thread each), and its figures are read from the
``run.json`` it writes, so peak memory (the sum of the peaks of the client, the
scheduler and the workers) is that job's own.

1. **simulate** (full physics, 200 MeV, 200 mm water, 201 planes, tracks kept) at two
   sizes with 1 and 2 workers: the slope of the stage time is the cost per proton,
   the intercept the fixed cost (worker start, JIT cache loading, scheduling);
2. **reconstruct+bin** (mlp-numba) of synthetic track files (201 planes,
   :func:`ppnn.bench.streaming.write_synthetic_trackset`) at two sizes
   with 1 and 2 workers, likewise;
3. **HDF5 vs Zarr** as the chunked store read inside the tasks (same tasks, same
   cluster, the HDF5 file converted to a Zarr v3 store with the same row chunks);
4. **scheduling and reduction**: 2000 no-op tasks; the reduction tree of 64 partials;
5. **long job** (fused simulate+reconstruct+bin, 2 workers) at the ``--long`` sizes:
   wall time and peak memory, which must be constant in N;
6. **CPU cost per item** inside the tasks on one worker (what a dedicated core pays,
   whatever the load here);
7. **scaling model** (per-chunk costs + scheduling + reduction) checked against every
   measured 1- and 2-worker run and used to predict 10^9 protons on 16 and 128 workers.

``--only zarr,cpu`` remeasures those sections into the existing JSON and recomputes the model.

The machine has 2 cores shared with other jobs (load average recorded): per-worker
figures with 2 workers include that contention.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from distributed import as_completed

from ppnn.bench.streaming import write_synthetic_trackset
from ppnn.distributed.cluster import ClusterConfig, connect
from ppnn.distributed.jobs import RecoJob, RecoSpec
from ppnn.distributed.partials import add_partials, empty_bin_partial
from ppnn.distributed.stages import reduce_partials
from ppnn.distributed.sources import open_source
from ppnn.distributed.tasks import estimator_step, reco_bin_task

ROOT = Path(__file__).resolve().parents[1]

PY = sys.executable


def scan(out: Path, *args: str, workers: int) -> dict:
    """``python -m ppnn scan`` in a fresh process; its run.json."""
    cmd = [PY, "-m", "ppnn", "scan", "--out", str(out), "--workers", str(workers), "--fresh", "--no-progress", *args]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
    run = json.loads((out / "run.json").read_text())
    run["process_seconds"] = time.perf_counter() - t0
    return run


def stage(run: dict, name: str) -> dict:
    return next(s for s in run["stages"] if s["stage"] == name)


def fit(sizes: list[int], seconds: list[float]) -> dict:
    """Least-squares line seconds = a + b N (two points: exact)."""
    b, a = np.polyfit(np.asarray(sizes, float), np.asarray(seconds, float), 1)
    return {"fixed_s": float(a), "s_per_item": float(b), "items_per_s": float(1 / b) if b > 0 else None}


# ----------------------------------------------------------------------------- Zarr vs HDF5
def zarr_task(job: RecoJob, path: str, lo: int, hi: int) -> dict:
    """:func:`ppnn.distributed.tasks.reco_bin_task` reading a Zarr store instead of the HDF5 file."""
    import zarr  # bench-only dependency

    step = estimator_step(job)
    part = empty_bin_partial(job.n_groups, len(job.header.z_mm))
    g = zarr.open_group(path, mode="r")
    for a in range(lo, hi, step.block_rows):
        b = min(a + step.block_rows, hi)
        f = {k: g[k][a:b] for k in step.fields}
        step.bin_block(f, np.arange(a, b, dtype=np.int64), part)
    return step.finish(part)


def h5_raw_task(job: RecoJob, path: str, lo: int, hi: int) -> dict:
    """The same reading the HDF5 file with h5py directly (no value validation), for a fair comparison."""
    import h5py

    step = estimator_step(job)
    part = empty_bin_partial(job.n_groups, len(job.header.z_mm))
    with h5py.File(path, "r") as f:
        for a in range(lo, hi, step.block_rows):
            b = min(a + step.block_rows, hi)
            step.bin_block({k: f[k][a:b] for k in step.fields}, np.arange(a, b, dtype=np.int64), part)
    return step.finish(part)


def to_zarr(h5: Path, out: Path, rows: int) -> None:
    import zarr

    from ppnn.io.trackset import open_trackset

    g = zarr.open_group(str(out), mode="w")
    with open_trackset(h5) as r:
        n, p = r.n_tracks, r.n_planes
        for k in ("x_mm", "y_mm"):
            g.create_array(k, shape=(n, p), chunks=(rows, p), dtype="float32", compressors=None)
        for k in ("theta_in_rad", "theta_out_rad", "phi_in_rad", "phi_out_rad"):
            g.create_array(k, shape=(n,), chunks=(65_536,), dtype="float32", compressors=None)
        for lo in range(0, n, 100_000):
            hi = min(lo + 100_000, n)
            f = r.read_fields(slice(lo, hi), ["x_mm", "y_mm", "theta_in_rad", "theta_out_rad", "phi_in_rad",
                                              "phi_out_rad"])
            for k, v in f.items():
                g[k][lo:hi] = v


def h5_vs_zarr(h5: Path, tmp: Path, rows_per_task: int) -> dict:
    try:
        import zarr
    except ImportError:
        return {"skipped": "zarr is not installed"}
    zpath = tmp / "tracks.zarr"
    t0 = time.perf_counter()
    to_zarr(h5, zpath, 4096)
    conv = time.perf_counter() - t0
    src = open_source(h5)
    job = RecoJob.make(RecoSpec(device="cpu"), 256, src.header, "cpu", src.identity, {}, rows_per_task)
    plan = src.plan(rows_per_task)
    res: dict = {"zarr_version": zarr.__version__, "conversion_s": conv, "rows_per_task": rows_per_task,
                 "zarr_chunk_rows": 4096, "hdf5_chunk_rows": "ppnn.io.trackset default (1304 rows at 201 planes)",
                 "compression": "none (both)"}
    for w in (1, 2):
        with connect(ClusterConfig(workers=w, dashboard=False)) as (client, _info):
            client.run(lambda: None)
            # warm both paths (estimator, JIT caches) on every worker
            client.gather([client.submit(reco_bin_task, job, plan[0], pure=False) for _ in range(w)])
            client.gather([client.submit(zarr_task, job, str(zpath), 0, 1000, pure=False) for _ in range(w)])
            client.gather([client.submit(h5_raw_task, job, str(h5), 0, 1000, pure=False) for _ in range(w)])
            for name, sub in (("hdf5", lambda s: client.submit(reco_bin_task, job, s, pure=False)),
                              ("hdf5_raw", lambda s: client.submit(h5_raw_task, job, s.path, s.lo, s.hi, pure=False)),
                              ("zarr", lambda s: client.submit(zarr_task, job, str(zpath), s.lo, s.hi, pure=False))):
                best = math.inf
                for _rep in range(2):
                    t0 = time.perf_counter()
                    parts = client.gather([sub(s) for s in plan])
                    best = min(best, time.perf_counter() - t0)
                total = parts[0]
                for p in parts[1:]:
                    total = add_partials(total, p)
                res.setdefault(name, {})[f"{w}_workers"] = {"seconds": best, "tracks_per_s": src.header.n_tracks / best}
                res.setdefault("sums", {})[name] = int(total["sq_fixed"].sum())
    res["same_sums"] = len(set(res["sums"].values())) == 1
    res["fastest_raw_read"] = min(("hdf5_raw", "zarr"), key=lambda k: res[k]["2_workers"]["seconds"])
    res["note"] = ("hdf5: ppnn.io.trackset reader (structure and value validation per block), as the tasks read; "
                   "hdf5_raw and zarr: plain slicing, no validation")
    return res


# ----------------------------------------------------------------------------- overheads
def overheads() -> dict:
    with connect(ClusterConfig(workers=2, dashboard=False)) as (client, _info):
        client.run(lambda: None)
        t0 = time.perf_counter()
        futs = [client.submit(int, i, pure=False) for i in range(2000)]
        for _f in as_completed(futs):
            pass
        per_task = (time.perf_counter() - t0) / 2000
        parts = client.scatter([{"sq_fixed": np.ones((256, 201), np.int64), "count": np.ones(256, np.int64)}
                                for _ in range(64)])
        t0 = time.perf_counter()
        reduce_partials(client, parts, "bench", None)
        red = time.perf_counter() - t0
    return {"scheduling_s_per_task": per_task, "reduce_64_partials_s": red, "reduce_s_per_node": red / 63,
            "partial_bytes": 256 * 201 * 8 + 256 * 8}


# ----------------------------------------------------------------------------- CPU cost per item
def _timed(task, *args):
    """``task(*args)`` and the CPU seconds of this worker process meanwhile (one task at a time)."""
    c0, t0 = time.process_time(), time.perf_counter()
    task(*args)
    return time.process_time() - c0, time.perf_counter() - t0


def cpu_costs(tmp: Path) -> dict:
    """CPU seconds per proton (simulate, fused scan) and per track (reconstruct+bin) inside the tasks,
    on one single-threaded worker: the cost a dedicated core pays, whatever the load of this machine."""
    from ppnn.distributed.jobs import SimJob
    from ppnn.distributed.sources import SourceHeader
    from ppnn.distributed.tasks import scan_task, simulate_task
    from ppnn.io.trackset import TrackSetMeta
    from ppnn.sim.phantom import get_phantom
    from ppnn.sim.transport import SimulationConfig

    cfg = SimulationConfig(phantom=get_phantom("water"), energy_MeV=200.0, physics="full", n_protons=200_000,
                           seed=7, plane_spacing_mm=1.0)
    store = tmp / "cpu_store"
    store.mkdir()
    sim = SimJob.make(cfg, 50_000, str(store))
    h5 = write_synthetic_trackset(tmp / "cpu_reco.h5", 200_000, seed=2, progress=False)
    src = open_source(h5)
    job = RecoJob.make(RecoSpec(device="cpu"), 256, src.header, "cpu", src.identity, {}, 50_000)
    z = src.header.z_mm
    meta = TrackSetMeta(phantom=cfg.phantom.to_json_dict(), energy_MeV=200.0, physics="full", seed=7,
                        protons_simulated=cfg.n_protons, software_version="bench")
    fjob = RecoJob.make(RecoSpec(device="cpu"), 256, SourceHeader(z, meta, None, 0), "cpu", {"bench": 1}, {}, 50_000)
    out: dict = {}
    with connect(ClusterConfig(workers=1, dashboard=False)) as (client, _info):
        client.gather([client.submit(_timed, simulate_task, sim, 0, pure=False)])  # warm (JIT caches, tables)
        client.gather([client.submit(_timed, reco_bin_task, job, src.plan(50_000)[0], pure=False)])
        client.gather([client.submit(_timed, scan_task, sim, fjob, 0, pure=False)])
        for name, calls, items in (
                ("simulate_s_per_proton", [(simulate_task, sim, i) for i in (1, 2, 3)], 150_000),
                ("reco_bin_s_per_track", [(reco_bin_task, job, s) for s in src.plan(50_000)], 200_000),
                ("fused_s_per_proton", [(scan_task, sim, fjob, i) for i in (1, 2, 3)], 150_000)):
            res = client.gather([client.submit(_timed, *c, pure=False) for c in calls])
            cpu, wall = sum(r[0] for r in res), sum(r[1] for r in res)
            out[name] = {"cpu": cpu / items, "wall": wall / items, "items": items}
    out["load_average"] = os.getloadavg()
    return out


# ----------------------------------------------------------------------------- model
def model_seconds(n: int, workers: int, *, s_per_item: float, fixed_s: float, per_task: int, sched_s: float,
                  reduce_node_s: float) -> float:
    """Predicted wall time of a job of ``n`` items in tasks of ``per_task`` on ``workers`` workers.

    ``s_per_item`` is the cost of one item on one worker (measured with that many workers busy);
    tasks run in waves of ``workers``; the scheduler handles tasks one after another
    (``sched_s`` each); the reduction tree has ceil(log2 tasks) levels of one add each on the
    critical path; ``fixed_s``: start-up (cluster, imports, JIT caches).
    """
    tasks = math.ceil(n / per_task)
    waves = math.ceil(tasks / workers)
    compute = waves * per_task * s_per_item if tasks >= workers else per_task * s_per_item
    return fixed_s + max(compute, tasks * sched_s) + math.ceil(math.log2(max(tasks, 2))) * reduce_node_s


def model_section(out: dict) -> dict:
    """The scaling model, checked against every measured run, and its 10^9-proton predictions."""
    sim, reco, ov, long = out["simulate"], out["reconstruct_bin"], out["overheads"], out["long_job"]
    cpu = out.get("cpu_cost")
    kw = {"sched_s": ov["scheduling_s_per_task"], "reduce_node_s": ov["reduce_s_per_node"]}
    check = []

    def row(kind: str, n: int, w: int, per_task: int, wall_cost: float, fixed: float, cpu_cost: float | None,
            measured: float) -> None:
        r = {"stage": kind, "items": n, "workers": w, "measured_s": measured,
             "model_wall_cost_s": model_seconds(n, w, s_per_item=wall_cost, fixed_s=fixed, per_task=per_task, **kw)}
        if cpu_cost is not None:
            r["model_dedicated_cores_s"] = model_seconds(n, w, s_per_item=cpu_cost, fixed_s=fixed, per_task=per_task, **kw)
            r["measured_over_dedicated"] = measured / r["model_dedicated_cores_s"]
        check.append(r)

    for w in (1, 2):
        f = sim[f"{w}_workers"]["fit"]
        for run in sim[f"{w}_workers"]["runs"]:
            row("simulate", run["protons"], w, 50_000, f["s_per_item"] * w, f["fixed_s"],
                cpu and cpu["simulate_s_per_proton"]["cpu"], run["simulate_s"])
        f = reco[f"{w}_workers"]["fit"]
        for run in reco[f"{w}_workers"]["runs"]:
            row("reconstruct+bin", run["tracks"], w, 125_000, f["s_per_item"] * w, f["fixed_s"],
                cpu and cpu["reco_bin_s_per_track"]["cpu"], run["reco_bin_s"])
    fused_wall = (sim["2_workers"]["fit"]["s_per_item"] + reco["2_workers"]["fit"]["s_per_item"]) * 2
    fixed2 = sim["2_workers"]["fit"]["fixed_s"]
    for v in long.values():
        row("simulate+reconstruct+bin", v["protons"], 2, 250_000, fused_wall, fixed2,
            cpu and cpu["fused_s_per_proton"]["cpu"], v["fused_stage_s"])
    c = cpu["fused_s_per_proton"]["cpu"] if cpu else fused_wall / 2
    pred = {f"{w}_workers_{ppt}_per_task": model_seconds(10**9, w, s_per_item=c, fixed_s=fixed2, per_task=ppt, **kw)
            for w in (16, 128) for ppt in (250_000, 1_000_000)}
    return {
        "formula": "T = fixed + max(ceil(tasks / W) * per_task * c, tasks * sched) + ceil(log2 tasks) * reduce_node",
        "c_fused_s_per_proton_dedicated_core": c, "c_fused_s_per_proton_wall_here_2_workers": fused_wall,
        "fixed_s": fixed2, "sched_s_per_task": kw["sched_s"], "reduce_node_s": kw["reduce_node_s"], "check": check,
        "predicted_1e9_protons_s": pred,
        "assumptions": "W dedicated cores (one single-threaded worker each) at the CPU cost per proton measured "
                       "inside the tasks; the one scheduler handles 1/sched tasks per second; the reduction's "
                       "critical path is one add per tree level; shared storage keeps up (the fused scan writes "
                       "only its 412 kB partials). 'measured_over_dedicated' is the slowdown of this shared "
                       "machine (load average in 'machine')"}


def long_job(out: Path, n: int) -> dict:
    """The fused simulate+reconstruct+bin job of ``n`` full-physics protons on 2 workers, tracks not kept."""
    r = scan(out, "--physics", "full", "--protons", str(n), "--no-keep-tracks",
             "--protons-per-task", "250000", workers=2)
    return {"protons": n, "seconds": r["seconds"], "process_seconds": r["process_seconds"],
            "fused_stage_s": stage(r, "simulate+reconstruct+bin")["seconds"],
            "peak_rss_MB": r["peak_rss"], "protons_per_s": n / r["seconds"]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sim", default="100000,400000", help="simulate sizes (protons)")
    ap.add_argument("--reco", default="250000,1000000", help="reconstruct+bin sizes (tracks)")
    ap.add_argument("--long", default="1000000,10000000", help="long fused job sizes (protons)")
    ap.add_argument("--only", default=None, help="comma list of sections to (re)measure into the existing JSON: "
                                                   "zarr (HDF5 vs Zarr), cpu (CPU cost per item), long (the --long jobs, "
                                                   "added to the existing ones); the model is always recomputed")
    ap.add_argument("--work-dir", default=None, help="with --only long: keep the long jobs' chunk files here "
                                                      "(default: a temporary folder)")
    ap.add_argument("--json", default=str(ROOT / "bench" / "results" / "dist.json"))
    args = ap.parse_args()
    if args.only:
        out = json.loads(Path(args.json).read_text())
        with tempfile.TemporaryDirectory(prefix="bench_dist_") as td:
            if "zarr" in args.only.split(","):
                h5 = write_synthetic_trackset(Path(td) / "reco.h5", int(args.reco.split(",")[-1]), seed=1,
                                              progress=False)
                out["hdf5_vs_zarr"] = h5_vs_zarr(h5, Path(td), 125_000)
                h5.unlink()
            if "cpu" in args.only.split(","):
                out["cpu_cost"] = cpu_costs(Path(td))
            if "long" in args.only.split(","):
                work = Path(args.work_dir) if args.work_dir else Path(td)
                for n in (int(v) for v in args.long.split(",")):
                    load0 = os.getloadavg()
                    out.setdefault("long_job", {})[str(n)] = long_job(work / f"long_{n}", n)
                    out["long_job"][str(n)]["load_average_start_end"] = [load0, os.getloadavg()]
        out["scaling_model"] = model_section(out)
        Path(args.json).write_text(json.dumps(out, indent=1) + "\n")
        print(json.dumps({"cpu_cost": out.get("cpu_cost"), "pred_1e9": out["scaling_model"]["predicted_1e9_protons_s"]},
                         indent=1))
        return 0
    sims = [int(v) for v in args.sim.split(",")]
    recos = [int(v) for v in args.reco.split(",")]
    longs = [int(v) for v in args.long.split(",")]
    out: dict = {"machine": {"cores": os.cpu_count(), "load_average_start": os.getloadavg(),
                             "note": "2 cores shared with other agents' jobs; workers are processes with 1 thread",
                             "gpu": "none on this machine: the CUDA backend was not measured"}}
    with tempfile.TemporaryDirectory(prefix="bench_dist_") as td:
        tmp = Path(td)
        sim_args = ["--physics", "full", "--energy-MeV", "200", "--plane-spacing-mm", "1", "--seed", "3",
                    "--protons-per-task", "50000", "--rows-per-task", "50000"]
        sim: dict = {}
        for w in (1, 2):
            runs = [scan(tmp / f"sim{w}_{n}", *sim_args, "--protons", str(n), workers=w) for n in sims]
            sim[f"{w}_workers"] = {"runs": [{"protons": n, "simulate_s": stage(r, "simulate")["seconds"],
                                             "reco_bin_s": stage(r, "reconstruct+bin")["seconds"],
                                             "peak_rss_MB": r["peak_rss"]["sum_of_peaks_MB"]}
                                            for n, r in zip(sims, runs)],
                                   "fit": fit(sims, [stage(r, "simulate")["seconds"] for r in runs])}
            sim[f"{w}_workers"]["protons_per_s_per_worker"] = sim[f"{w}_workers"]["fit"]["items_per_s"] / w
        out["simulate"] = sim
        # synthetic measurements whose "true" interior is their MLP path (ppnn.bench.streaming): a
        # throughput fixture (the binning does the same work whatever the errors are)
        files = {n: write_synthetic_trackset(tmp / f"reco_{n}.h5", n, seed=1, progress=False) for n in recos}
        reco: dict = {}
        for w in (1, 2):
            runs = [scan(tmp / f"reco{w}_{n}", "--tracks", str(files[n]), "--rows-per-task", "125000",
                         workers=w) for n in recos]
            reco[f"{w}_workers"] = {"runs": [{"tracks": n, "reco_bin_s": stage(r, "reconstruct+bin")["seconds"],
                                              "reduce_s": stage(r, "reduce")["seconds"]} for n, r in zip(recos, runs)],
                                    "fit": fit(recos, [stage(r, "reconstruct+bin")["seconds"] for r in runs])}
            reco[f"{w}_workers"]["tracks_per_s_per_worker"] = reco[f"{w}_workers"]["fit"]["items_per_s"] / w
        same = {(tmp / f"reco{w}_{recos[-1]}" / "result.safetensors").read_bytes() for w in (1, 2)}
        reco["result_bytes_identical_1_vs_2_workers"] = len(same) == 1
        out["reconstruct_bin"] = reco
        out["hdf5_vs_zarr"] = h5_vs_zarr(files[recos[-1]], tmp, 125_000)
        for f in files.values():
            f.unlink()
        out["overheads"] = overheads()
        long = {str(n): long_job(tmp / f"long_{n}", n) for n in longs}
        out["long_job"] = long
        out["cpu_cost"] = cpu_costs(tmp)
    out["scaling_model"] = model_section(out)
    out["machine"]["load_average_end"] = os.getloadavg()
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps({"simulate": {k: v.get("protons_per_s_per_worker") for k, v in sim.items()},
                      "reco_bin": {k: v.get("tracks_per_s_per_worker") for k, v in reco.items() if isinstance(v, dict)},
                      "long": {k: (v["seconds"], v["peak_rss_MB"]["sum_of_peaks_MB"]) for k, v in long.items()},
                      "pred_1e9": out["scaling_model"]["predicted_1e9_protons_s"]}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
