"""Volume goals: 3-D cone-beam volumes of objects in air with the known hull, into bench/results/volume.json.

    .venv/bin/python bench/bench_volume.py                        # all three parts (about 20 min here)
    .venv/bin/python bench/bench_volume.py --parts head           # one part into the existing JSON
    .venv/bin/python bench/bench_volume.py --summarize            # summary, goals and predictions only

``module``: ``ctp404-3d`` (200 MeV, full physics, ideal scanner), a cone beam from a source 1000 mm
upstream of the axis (RTKConsortium/PCT's default) and a parallel beam, per seed one scan per beam
binned along the MLP and the learned path for any object (``ppnn-plus`` on segments), both on the
known hull (:mod:`ppnn.imaging.volume`, "Objects in air"; the same protons for both methods); the
central slice's (y = 0) mean |RSP error| over the inserts (:func:`ppnn.imaging.fom.insert_rsp_table`,
RTK's FDK); mean and Student-t 95 % CI over the seeds.  Goal: at most 0.5 % (checked at the CI's
upper bound and at the mean).

``rods``: ``spiral-rods-3d`` (the spiral-rods cylinder and rods extruded over 10 mm of y), the same cone,
one seed, 1 mm voxels, 5 rows: the blur sigma and MTF10 of each 1 mm Al rod on the central slice
(:func:`ppnn.imaging.fom.rod_fit`, as ``bench/bench_imaging.py air`` does for the slice) against
its distance from the axis, along the MLP and the learned path with the hull, and of the truth image.

``head``: ``forbild-head-3d`` at 230 MeV, cone, the MLP with the hull, the whole head in 2 mm voxels,
``ppnn ct --volume --dask-dir`` on a LocalCluster of 2 worker processes in a fresh process per proton
count: the wall time end to end (the process's), the run's own, the peak memory (the sum of the peaks
of the client - where RTK runs -, the scheduler and the workers:
:func:`ppnn.distributed.scan_job.cluster_peak_rss`, recorded by the command) and protons/s.  Then the
line through the runs (wall = fixed + N / rate) and the scaling model on this machine's 2 workers
(the larger of the two) predict 10^8 protons on this machine (goal: 60 min),
and the scaling model of ``bench/bench_dist.py`` (:func:`bench_dist.model_seconds`) predicts 10^9
protons on 16 and 128 workers.

Every run here is niced and single-threaded per process (NUMBA_NUM_THREADS=1); the 2 cores are shared
with other jobs (load averages recorded).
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
from bench_dist import model_seconds
from bench_imaging import git_commit, rod_figures

from ppnn.bench.machine import set_threads
from ppnn.imaging.ct import CTConfig
from ppnn.imaging.fom import insert_rsp_table, mean_abs_rsp_error_percent, mean_ci, rod_fit_at_bound
from ppnn.imaging.volume import VolumeConfig, centred_rows_mm, make_volume_multi, read_volume
from ppnn.io.atomic import write_json_atomic
from ppnn.sim.voxel_phantom import load_phantom

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "bench" / "results" / "volume.json"
SCHEMA = "ppnn-bench-volume/1"
PARTS = ("module", "rods", "head")
#: the learned path for any object (on each proton's hull segment) and the MLP
METHODS = ["mlp", "ppnn-plus"]
SOURCE_DISTANCE_MM = 1000.0
GOAL_RSP_PERCENT = 0.5
GOAL_1E8_MINUTES = 60.0
#: where the head's peak memory goes (measured in a fresh process: imports 176 MB, after rasterising the head
#: 1532 MB, after the voxel tables 1772 MB)
HEAD_MEMORY_NOTE = ("the client and each worker hold the 3-D head rasterised on its 256 x 255 x 256 grid and its voxel "
                    "tables (ppnn.sim.forbild_head3d paints each shape in chunks of 2^20 points, so the painting's "
                    "float64 temporaries stay near 100 MB); the sum does not grow with N")


def _ci(values: list[float]) -> dict:
    m, lo, hi = mean_ci(values)
    return {"values": values, "mean": m, "ci95": [lo, hi]}


def _central(vol) -> int:
    """The row of the volume nearest y = 0."""
    return int(np.argmin(np.abs(vol.y_centres_mm)))


def module_scan(a: argparse.Namespace, seed: int, beam: str) -> dict:
    """One seed and beam of ``ctp404-3d``: the central slice's insert table per method, the times."""
    cfg = CTConfig("ctp404-3d", "mlp", a.protons, a.angles, seed, 200.0, "full", a.pixel_mm, sart_iterations=1,
                   hull="known")
    vc = VolumeConfig(cfg, centred_rows_mm(cfg.phantom, a.pixel_mm, a.rows),
                      source_distance_mm=SOURCE_DISTANCE_MM if beam == "cone" else None)
    t0 = time.perf_counter()
    vols = make_volume_multi(vc, METHODS)
    rec = {"wall_time_s": round(time.perf_counter() - t0, 3), "shape_zyx": list(vols[METHODS[0]].rsp.shape)}
    for m, vol in vols.items():
        j = _central(vol)
        table = insert_rsp_table(vol.rsp[:, j], vol.rsp_true[:, j], vol.x_centres_mm, vol.z_centres_mm, cfg.phantom)
        rec[m] = {"mean_abs_rsp_error_percent": mean_abs_rsp_error_percent(table), "inserts": table,
                  "y_mm": float(vol.y_centres_mm[j]), "protons_kept": vol.meta["protons_kept"],
                  "protons_missing_hull": vol.meta["protons_missing_hull"],
                  "estimator": vol.meta["estimator"].get("model") or vol.meta["estimator"].get("mlp_coefficients", {}).get("source"),
                  "times": {k: v for k, v in vol.meta.items() if k.endswith("_time_s")}}
    return rec


def run_module(a: argparse.Namespace, out: dict) -> None:
    d = out.setdefault("module", {})
    d.update(phantom="ctp404-3d", energy_MeV=200.0, physics="full", scanner="ideal", protons=a.protons,
             angles=a.angles, pixel_mm=a.pixel_mm, rows=a.rows, source_distance_mm=SOURCE_DISTANCE_MM,
             methods=METHODS, hull="known", algorithm="RTK FDK (shepp-logan), central slice (y = 0)")
    per = d.setdefault("per_seed", {})
    for seed in a.seeds:
        for beam in ("cone", "parallel"):
            per.setdefault(str(seed), {})[beam] = module_scan(a, seed, beam)
            r = per[str(seed)][beam]
            print(f"module seed {seed} {beam}: " + ", ".join(f"{m} {r[m]['mean_abs_rsp_error_percent']:.3f} %"
                                                          for m in METHODS) + f" ({r['wall_time_s']:.0f} s)", flush=True)
            save(out, a.json)


def run_rods(a: argparse.Namespace, out: dict) -> None:
    ph = load_phantom("spiral-rods-3d")
    cfg = CTConfig(ph, "mlp", a.rods_protons, a.rods_angles, a.seeds[0], 200.0, "full", a.rods_pixel_mm,
                   field_half_mm=110.0, sart_iterations=1, hull="known")
    vc = VolumeConfig(cfg, centred_rows_mm(ph, a.rods_pixel_mm, a.rods_rows), source_distance_mm=SOURCE_DISTANCE_MM)
    t0 = time.perf_counter()
    vols = make_volume_multi(vc, METHODS)
    d = {"phantom": ph.name, "energy_MeV": 200.0, "physics": "full", "protons": a.rods_protons,
         "angles": a.rods_angles, "pixel_mm": a.rods_pixel_mm, "rows": a.rods_rows, "seed": a.seeds[0],
         "source_distance_mm": SOURCE_DISTANCE_MM, "wall_time_s": round(time.perf_counter() - t0, 3), "methods": {}}
    for m, vol in vols.items():
        j = _central(vol)
        d["methods"][m] = {"rods": rod_figures(vol, ph, vol.rsp[:, j]), "protons_kept": vol.meta["protons_kept"],
                           "protons_missing_hull": vol.meta["protons_missing_hull"]}
    vol = vols[METHODS[0]]
    d["truth_rods"] = rod_figures(vol, ph, vol.rsp_true[:, _central(vol)])
    out["rods"] = d
    print(f"rods: {d['wall_time_s']:.0f} s", flush=True)
    save(out, a.json)


def head_run(a: argparse.Namespace, n: int, work: Path) -> dict:
    """``ppnn ct --volume --dask-dir`` of the head with ``n`` protons in a fresh process (as niced as this one),
    2 workers."""
    out = work / f"head_{n}.h5"
    cmd = [sys.executable, "-m", "ppnn", "ct", "--volume", "--phantom", "forbild-head-3d", "--method", "mlp",
           "--hull", "known", "--energy-MeV", "230", "--protons", str(n), "--angles", str(a.head_angles),
           "--pixel-mm", str(a.head_pixel_mm), "--field-half-mm", "128", "--source-distance-mm",
           str(SOURCE_DISTANCE_MM), "--sart-iterations", "1", "--seed", "1", "--dask-dir", str(work / f"dask_{n}"),
           "--workers", "2", "--no-progress", "--out", str(out)]
    env = {**os.environ, "NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    load0, t0 = os.getloadavg(), time.perf_counter()
    subprocess.run(cmd, check=True, cwd=ROOT, env=env, stdout=subprocess.DEVNULL)  # niced as this process
    seconds = time.perf_counter() - t0
    vol = read_volume(out)
    m = vol.meta
    return {"protons": n, "process_seconds": round(seconds, 3), "run_wall_time_s": m["wall_time_s"],
            "simulation_time_s": m["simulation_time_s"], "binning_time_s": m["binning_time_s"],
            "rtk_time_s": m["rtk_time_s"], "protons_per_s": n / seconds, "protons_kept": m["protons_kept"],
            "protons_missing_hull": m["protons_missing_hull"], "peak_rss_MB": m["dask"]["peak_rss"],
            "tasks": m["dask"]["tasks"], "workers": m["dask"]["workers"], "shape_zyx": list(vol.rsp.shape),
            "load_average_start_end": [load0, os.getloadavg()]}


def run_head(a: argparse.Namespace, out: dict) -> None:
    d = out.setdefault("head", {})
    d.update(phantom="forbild-head-3d", energy_MeV=230.0, physics="full", method="mlp", hull="known",
             angles=a.head_angles, pixel_mm=a.head_pixel_mm, source_distance_mm=SOURCE_DISTANCE_MM, workers=2,
             angles_per_task=1, command="ppnn ct --volume --dask-dir --workers 2 (a fresh process per run)",
             memory_note=HEAD_MEMORY_NOTE)
    runs = d.setdefault("runs", {})
    with tempfile.TemporaryDirectory(prefix="bench_volume_") as td:
        for n in a.head_protons:
            runs[str(n)] = head_run(a, n, Path(td))
            r = runs[str(n)]
            print(f"head {n}: {r['process_seconds']:.0f} s, {r['peak_rss_MB']['sum_of_peaks_MB']:.0f} MB", flush=True)
            save(out, a.json)


def module_summary(d: dict) -> dict:
    """Per beam and method: the central slice's mean |RSP error| and each insert's error over the seeds."""
    seeds = list(d["per_seed"])
    out: dict = {}
    for beam in ("cone", "parallel"):
        out[beam] = {}
        for m in d["methods"]:
            rows = [d["per_seed"][s][beam][m] for s in seeds if beam in d["per_seed"][s]]
            if not rows:
                continue
            out[beam][m] = {"mean_abs_rsp_error_percent": _ci([r["mean_abs_rsp_error_percent"] for r in rows]),
                            "insert_error_percent": {t["insert"]: _ci([r["inserts"][i]["error_percent"] for r in rows])
                                                     for i, t in enumerate(rows[0]["inserts"])}}
    return out


def rods_summary(d: dict) -> dict:
    """Per method (and the truth image) the median MTF10 over the rods whose fit stands and the fits at a bound."""
    out = {}
    for name, rods in [*((m, v["rods"]) for m, v in d["methods"].items()), ("truth image", d["truth_rods"])]:
        for r in rods:  # marked in the record: a fit that failed or stopped at a bound (1 mm rods)
            r["at_bound"] = not math.isfinite(r["sigma_mm"]) or rod_fit_at_bound(r, 1.0)
        ok = [r for r in rods if not r["at_bound"]]
        out[name] = {"median_mtf10_lp_cm": float(np.median([r["mtf10_lp_cm"] for r in ok])) if ok else float("nan"),
                     "fits_at_bound": len(rods) - len(ok), "rods": len(rods)}
    return out


def head_predictions(d: dict) -> dict:
    """The line through the head runs (process seconds against protons), its 10^8-proton prediction, and the
    scaling model of bench/bench_dist.py for 10^9 protons on 16 and 128 workers."""
    runs = sorted(d["runs"].values(), key=lambda r: r["protons"])
    n = np.array([r["protons"] for r in runs], float)
    t = np.array([r["process_seconds"] for r in runs], float)
    b, fixed = np.polyfit(n, t, 1) if n.size >= 2 else (t[0] / n[0], 0.0)
    big = runs[-1]
    # the cost of one proton on one worker: the tasks' own simulation and binning seconds (with both workers busy)
    c = (big["simulation_time_s"] + big["binning_time_s"]) / big["protons"]
    try:
        sched = json.loads((ROOT / "bench" / "results" / "dist.json").read_text())["overheads"]["scheduling_s_per_task"]
    except (OSError, KeyError, ValueError):
        sched = 0.003
    t8_line = float(fixed + b * 1e8)
    # this machine: the same model on its 2 workers (the line through two runs under varying load can
    # understate the slope: the tasks' own seconds per proton do not depend on the other runs' load history)
    t8 = max(t8_line, model_seconds(10**8, 2, s_per_item=c, fixed_s=float(fixed),
                                    per_task=math.ceil(1e8 / int(d["angles"])), sched_s=sched, reduce_node_s=0.0))
    model = {}
    for angles in sorted({int(d["angles"]), 360}):
        for w in (16, 128):
            model[f"{w}_workers_{angles}_angles"] = model_seconds(10**9, w, s_per_item=c, fixed_s=float(fixed),
                                                                  per_task=math.ceil(1e9 / angles), sched_s=sched,
                                                                  reduce_node_s=0.0)
    return {"fit": {"fixed_s": float(fixed), "s_per_proton": float(b), "protons_per_s": float(1 / b) if b > 0 else None},
            "predicted_1e8_s": t8, "predicted_1e8_min": t8 / 60, "line_1e8_s": t8_line, "goal_1e8_min": GOAL_1E8_MINUTES,
            "goal_1e8_met": bool(t8 <= 60 * GOAL_1E8_MINUTES),
            "peak_rss_sum_MB": {str(r["protons"]): r["peak_rss_MB"]["sum_of_peaks_MB"] for r in runs},
            "model": {"c_s_per_proton_per_worker": c, "fixed_s": float(fixed), "sched_s_per_task": sched,
                      "reduce_node_s": 0.0, "predicted_1e9_s": model,
                      "assumptions": "one projection angle per task (10^9 / angles protons each); the per-proton "
                                     "cost c of one worker measured inside the tasks of the largest run here (2 "
                                     "workers busy on 2 shared cores); the fixed cost the line's intercept (process, "
                                     "cluster, head raster, RTK); scheduling as measured by bench/bench_dist.py; no "
                                     "reduction tree (each projection goes to its place in the stack); RTK's FDK "
                                     "of the same volume once, in the fixed cost"}}


def summarize(out: dict) -> dict:
    """Summary, goals and predictions from the per-run records in ``out`` (in place; also returned)."""
    out["summary"], goals = {}, {}
    if "module" in out and out["module"].get("per_seed"):
        s = out["summary"]["module"] = module_summary(out["module"])
        for m, v in s.get("cone", {}).items():
            e = v["mean_abs_rsp_error_percent"]
            goals[f"cone_{m}_rsp_error_upper_bound_le_0_5"] = bool(e["ci95"][1] <= GOAL_RSP_PERCENT)
            goals[f"cone_{m}_rsp_error_mean_le_0_5"] = bool(e["mean"] <= GOAL_RSP_PERCENT)
    if "rods" in out:
        out["summary"]["rods"] = rods_summary(out["rods"])
    if "head" in out and out["head"].get("runs"):
        out["summary"]["head"] = head_predictions(out["head"])
        goals["head_1e8_within_60_min"] = out["summary"]["head"]["goal_1e8_met"]
    out["goals"] = goals
    loads = [la[0] for pair in out.get("part_load_average", {}).values() for la in pair]
    loads += [la[0] for r in out.get("head", {}).get("runs", {}).values() for la in r["load_average_start_end"]]
    out["load_average_max_1min"] = max(loads, default=None)
    return out


def save(out: dict, path: str | Path, *, measured: bool = True) -> None:
    """Write ``out`` with its summary (atomic); ``measured``: after a run (its load average is the end's)."""
    if measured:
        out["load_average_end"] = list(os.getloadavg())
    write_json_atomic(path, summarize(out), allow_nan=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--parts", default=",".join(PARTS), help=f"comma list of {', '.join(PARTS)} (default all)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--protons", type=int, default=2_000_000, help="module: protons per scan (default 2000000)")
    ap.add_argument("--angles", type=int, default=90, help="module: projections (default 90)")
    ap.add_argument("--pixel-mm", type=float, default=2.0, help="module: voxel edge, mm (default 2)")
    ap.add_argument("--rows", type=int, default=3, help="module: rows about y = 0 (default 3)")
    ap.add_argument("--rods-protons", type=int, default=4_000_000)
    ap.add_argument("--rods-angles", type=int, default=90)
    ap.add_argument("--rods-pixel-mm", type=float, default=1.0)
    ap.add_argument("--rods-rows", type=int, default=5, help="rods: rows about y = 0 (default 5)")
    ap.add_argument("--head-protons", type=int, nargs="+", default=[1_000_000, 4_000_000])
    ap.add_argument("--head-angles", type=int, default=90)
    ap.add_argument("--head-pixel-mm", type=float, default=2.0)
    ap.add_argument("--json", default=str(OUT))
    ap.add_argument("--summarize", action="store_true", help="recompute the summary, goals and predictions only")
    a = ap.parse_args()
    path = Path(a.json)
    out = json.loads(path.read_text()) if path.exists() else {}
    if a.summarize:
        save(out, path, measured=False)
        print(json.dumps({"goals": out["goals"], "head": out["summary"].get("head", {}).get("predicted_1e8_min")}))
        return 0
    parts = [p for p in a.parts.split(",") if p]
    bad = [p for p in parts if p not in PARTS]
    if bad:
        ap.error(f"--parts: unknown {', '.join(bad)} (known: {', '.join(PARTS)})")
    set_threads(1)
    t0 = time.perf_counter()
    out.setdefault("git_commit", git_commit())  # the first run's; a part rerun records its own
    out.setdefault("load_average_start", list(os.getloadavg()))
    out.update(schema=SCHEMA, cpu_count=os.cpu_count(), threads=1,
               note="2 cores shared with other jobs; every run niced; one thread per process")
    for p in parts:
        t1, load0 = time.perf_counter(), list(os.getloadavg())
        {"module": run_module, "rods": run_rods, "head": run_head}[p](a, out)
        out[p]["git_commit"] = git_commit()
        out.setdefault("part_wall_time_s", {})[p] = round(time.perf_counter() - t1, 1)
        out.setdefault("part_load_average", {})[p] = [load0, list(os.getloadavg())]
    out["wall_time_total_s"] = round(sum(out["part_wall_time_s"].values()), 1)
    out["last_run_wall_time_s"] = round(time.perf_counter() - t0, 1)
    save(out, path)
    print(json.dumps(out["goals"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
