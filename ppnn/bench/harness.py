"""Benchmarks of every path estimator side by side against the memory bound.

:func:`run_benchmark` times, on the same seeded synthetic entry/exit measurements of N
tracks (:func:`ppnn.sim.synthetic.synthetic_measurements`, P = 201 planes), each
estimator's ``predict(x_in, theta_in, x_out, theta_out, out=buffer)`` into the same
preallocated float32 (N, P) buffer, and the *memory bound*: the fastest way of filling
that buffer.  Every estimator writes its output at least once, so
``ratio_to_memory_bound = median(method) / median(memory bound)`` is >= ~1.  Times are
of one projection (x with theta), seconds; first touch is timed separately.

Usage::

    res = run_benchmark(BenchConfig(n_tracks=100_000, methods=("mlp", "ppnn")))
    print(format_table(res)); write_json(res, "bench.json")

``python -m ppnn bench`` is the command line (:mod:`ppnn.cli.bench_command`).  The parts
live beside this module: :mod:`.config` (methods, :class:`BenchConfig`), :mod:`.timing`,
:mod:`.machine` (threads, CPU), :mod:`.memory_bound`, :mod:`.methods` (estimator
wrappers), :mod:`.simulator_timing`, :mod:`.peak_rss`.  The JSON schema
(``ppnn-bench/1``) is in ``docs/CONTRACTS.md``, the method in ``docs/performance.md``.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from ppnn.bench.config import ALL_METHODS, REFERENCE_METHOD, STUDY_TIMES, BenchConfig, BenchMethod
from ppnn.bench.machine import environment_info, set_threads
from ppnn.bench.memory_bound import bound_summary, fill_variants
from ppnn.bench.methods import bench_method
from ppnn.bench.peak_rss import measure_peak_rss
from ppnn.bench.plus_timing import PLUS_METHODS, compute_bound
from ppnn.bench.segment_timing import segment_callables, segment_summary
from ppnn.bench.simulator_timing import time_simulator
from ppnn.bench.timing import Timing, time_repeats
from ppnn.core.jsonable import to_jsonable
from ppnn.io.atomic import write_json_atomic
from ppnn.nn.modelio import LoadedModel
from ppnn.sim.synthetic import measurement_args, synthetic_measurements

__all__ = [
    "run_benchmark",
    "format_table",
    "write_json",
]


def run_benchmark(cfg: BenchConfig, *, progress: Callable[[str], None] | None = None,
                  peak_rss: bool = False) -> dict[str, Any]:
    """Run the benchmark described by ``cfg``; returns the JSON-able result (schema ``ppnn-bench/1``, docs/CONTRACTS.md).

    ``progress(message)`` is called before each step.  Methods whose dependency
    or model is missing get ``{"error": message}`` instead of timings.
    ``peak_rss``: also run :func:`measure_peak_rss` (one subprocess per method).
    """
    say = progress or (lambda msg: None)
    threads = set_threads(cfg.threads)
    z = cfg.z_mm
    n, p = int(cfg.n_tracks), z.size
    say(f"inputs: {n} tracks x {p} planes (seed {cfg.seed})")
    data = synthetic_measurements(n, seed=cfg.seed, thickness_mm=cfg.thickness_mm)
    out = np.empty((n, p), dtype=np.float32)
    res: dict[str, Any] = {"schema": "ppnn-bench/1", "n_tracks": n, "n_planes": p,
                           "n_interior_points": p - 2, "repeats": cfg.repeats,
                           "config": to_jsonable(asdict(cfg)), "seed": cfg.seed,
                           "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                           "output": "float32 (N, P) preallocated, one projection (x, theta)",
                           "input": {"x_in": "uniform +-50 mm", "theta_in_sigma_rad": 0.002,
                                     "exit_sigma_x_mm": 3.60, "exit_sigma_theta_rad": 0.0385,
                                     "correlation": 0.80}}
    res.update(environment_info())
    res["threads"] = cfg.threads if cfg.threads is not None else threads.get("numba")
    res["threads_in_effect"] = threads
    out[...] = 0  # first touch outside every timing
    m_check = min(n, cfg.check_tracks)
    cache: dict[str, Any] = {}
    methods: dict[str, Any] = {}
    built: dict[str, BenchMethod] = {}
    quota: dict[str, int] = {}
    times: dict[str, list[float]] = {}
    fills = fill_variants(out)
    for name in cfg.methods:
        say(f"build + warm-up {name}")
        entry: dict[str, Any] = {"description": ALL_METHODS[name]}
        methods[name] = entry
        try:
            bm = bench_method(name, cfg, cache=cache)
            entry.update(bm.info)
            t0 = time.perf_counter()
            bm.predict(*measurement_args(data), out=out)
            w = time.perf_counter() - t0
            entry["warmup_s"] = w
            built[name] = bm
            quota[name] = max(1, min(cfg.repeats, int(cfg.budget_s // w))) if w > 0 else cfg.repeats
            times[name] = []
        except Exception as exc:  # noqa: BLE001 - a missing part must not stop the others
            entry["error"] = f"{type(exc).__name__}: {exc}"
    segments: dict[str, Any] = {}
    seg_info: dict[str, Any] = {}
    seg_after = None
    if cfg.segments:
        say(f"segments (>= {cfg.segment_min_mm:g} mm): build + warm-up")
        segments, seg_info, seg_after = segment_callables(cfg, data)
        for fn in segments.values():
            fn(out)
    seg_times: dict[str, list[float]] = {k: [] for k in segments}
    for fn in fills.values():
        fn()  # warm-up
    fill_times: dict[str, list[float]] = {k: [] for k in fills}
    # round robin: every repeat times the fills and each method once, so that load
    # from other processes is shared alike by the bound and the methods
    for r in range(cfg.repeats):
        say(f"round {r + 1}/{cfg.repeats}")
        for k, fn in fills.items():
            t0 = time.perf_counter()
            fn()
            fill_times[k].append(time.perf_counter() - t0)
        for name, bm in built.items():
            if len(times[name]) >= quota[name]:
                continue
            try:
                t0 = time.perf_counter()
                bm.predict(*measurement_args(data), out=out)
                times[name].append(time.perf_counter() - t0)
            except Exception as exc:  # noqa: BLE001
                methods[name]["error"] = f"{type(exc).__name__}: {exc}"
        for name, fn in segments.items():
            t0 = time.perf_counter()
            fn(out)
            seg_times[name].append(time.perf_counter() - t0)
    mb = bound_summary({k: Timing(tuple(v)) for k, v in fill_times.items()}, out,
                        cfg.repeats if cfg.first_touch else 0)
    mb["definition"] = "fastest median among the fill variants, timed in the same rounds as the methods"
    res["memory_bound"] = mb
    check_out = _method_results(cfg, data, built, times, methods, mb, m_check)
    del out
    _compare_to_references(methods, check_out, m_check)
    res["methods"] = methods
    if segments:
        if seg_after is not None:
            say("segments: the learned path's breakdown and compute bound")
        res["segments"] = segment_summary(seg_times, seg_info, mb, methods, seg_after,
                                          int(res["threads"]) if res["threads"] else 1)
    if "ppnn-plus" in cache:
        say("PPNN+: compute bound")
        res["ppnn_plus"] = _plus_summary(cfg, cache["ppnn-plus"], methods, mb, res["threads"])
    if cfg.simulator_protons > 0:
        say(f"simulator ({cfg.simulator_protons} protons, {cfg.simulator_physics})")
        try:
            res["simulator"] = time_simulator(cfg, max(1, min(cfg.repeats, 3)))
        except Exception as exc:  # noqa: BLE001
            res["simulator"] = {"error": f"{type(exc).__name__}: {exc}"}
    if peak_rss:
        say("peak RSS, one subprocess per method")
        res["peak_rss"] = measure_peak_rss(cfg)
    res["study"] = STUDY_TIMES
    res["load_average_end"] = list(os.getloadavg()) if hasattr(os, "getloadavg") else None
    res["finished_utc"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    return res



def _method_results(cfg: BenchConfig, data: dict[str, np.ndarray], built: dict[str, BenchMethod],
                    times: dict[str, list[float]], methods: dict[str, Any], mb: dict[str, Any],
                    m_check: int) -> dict[str, np.ndarray]:
    """Fill each method's entry of ``methods`` from its times (s) and the memory bound ``mb``;
    returns the float64 paths (m_check, P) of the first ``m_check`` tracks per method."""
    n = int(cfg.n_tracks)
    bound = mb["median_s"]
    check_out: dict[str, np.ndarray] = {}
    for name, bm in built.items():
        entry = methods[name]
        if "error" in entry or not times[name]:
            continue
        t = Timing(tuple(times[name]))
        entry.update(t.to_dict())
        entry["repeats"] = len(t.times_s)
        entry["ratio_to_memory_bound"] = t.median_s / bound
        entry["ratio_to_regular_store_bound"] = t.median_s / mb["regular_store"]["median_s"]
        entry["tracks_per_s"] = n / t.median_s
        try:
            if bm.after is not None:
                entry.update(to_jsonable(bm.after()))
            rows = slice(0, m_check)
            check_out[name] = np.array(bm.predict(*measurement_args(data, rows), out=None), dtype=np.float64)
            if cfg.first_touch and name in ("mlp", "mlp-numba", "ppnn-pwl"):
                entry["first_touch_s"] = time_repeats(lambda: bm.predict(*measurement_args(data)), 1, warmup=0).min_s
        except Exception as exc:  # noqa: BLE001
            entry["error"] = f"{type(exc).__name__}: {exc}"
    return check_out


def _compare_to_references(methods: dict[str, Any], check_out: dict[str, np.ndarray], m_check: int) -> None:
    """Record in ``methods`` each method's reference and its max |path difference| (mm) to it."""
    for name, entry in methods.items():
        ref = REFERENCE_METHOD.get(name)
        if ref is None or name not in check_out:
            continue
        entry["reference"] = ref
        if ref in check_out:
            entry["max_abs_dev_mm"] = float(np.max(np.abs(check_out[name] - check_out[ref])))
            entry["check_tracks"] = m_check


def _plus_summary(cfg: BenchConfig, loaded: LoadedModel, methods: dict, mb: dict, threads: Any) -> dict[str, Any]:
    """The PPNN+ goal: inference time vs 10x the memory bound, next to the compute bound."""
    bound = mb["median_s"]
    out: dict[str, Any] = {"memory_bound_s": bound, "goal_s": 10 * bound,
                           "goal": "inference on N tracks at most 10x the memory bound (one projection's "
                                   "(N, P) float32 output), exact to 1e-5 mm against the torch reference"}
    for name in PLUS_METHODS:
        e = methods.get(name, {})
        if "median_s" in e:
            out[f"{name}_s"] = e["median_s"]
            out[f"{name}_ratio_to_memory_bound"] = e["median_s"] / bound
    if cfg.compute_bound:
        from ppnn.reco.ppnn_plus_fused import FusedPlus  # imports torch: only where PPNN+ is timed

        n_threads = int(threads) if threads else 1
        cb = compute_bound(FusedPlus(loaded.net), cfg.n_tracks, n_threads)
        out["compute"] = cb
        out["compute_bound_ratio_to_memory_bound"] = cb["compute_bound_s"] / bound
        out["compute_bound_paths_only_ratio_to_memory_bound"] = cb["compute_bound_paths_only_s"] / bound
        out["goal_reachable"] = bool(cb["compute_bound_s"] <= 10 * bound)
        if "ppnn-plus_s" in out:
            out["ppnn-plus_ratio_to_compute_bound"] = out["ppnn-plus_s"] / cb["compute_bound_s"]
    if "max_abs_dev_mm" in methods.get("ppnn-plus", {}):
        out["max_abs_dev_mm_vs_torch"] = methods["ppnn-plus"]["max_abs_dev_mm"]
    return out


def format_table(res: dict[str, Any]) -> str:
    """Printable table: memory bound, each method's times and ratio to the bound."""
    mb = res["memory_bound"]
    names = [*res["methods"], *res.get("segments", {}).get("methods", {})]
    nw = max([16, *(len(k) + 1 for k in names)])  # the name column
    lines = [
        f"CPU {res.get('cpu_model')}, threads {res.get('threads')}, N = {res['n_tracks']} tracks x "
        f"{res['n_planes']} planes float32 ({mb['bytes'] / 1e9:.2f} GB), repeats {res['repeats']}",
        f"{'method':<{nw}}{'min s':>9}{'median s':>10}{'max s':>9}{'x bound':>9}{'x reg.':>8}{'Mtracks/s':>11}"
        f"{'max dev mm':>12}{'peak RSS MB':>13}",
    ]
    rss = res.get("peak_rss", {})

    def rss_of(name: str) -> str:
        r = rss.get(name, {})
        return f"{r['peak_rss_MB']:.0f}" if "peak_rss_MB" in r else "-"

    reg = mb.get("regular_store", mb)
    lines.append(f"{'memory bound':<{nw}}{mb['min_s']:>9.4f}{mb['median_s']:>10.4f}{mb['max_s']:>9.4f}"
                 f"{1.0:>9.2f}{mb['median_s'] / reg['median_s']:>8.2f}{res['n_tracks'] / mb['median_s'] / 1e6:>11.1f}"
                 f"{'':>12}{rss_of('floor'):>13}   ({mb['variant']}, {mb['GB_per_s']:.1f} GB/s)")
    if "regular_store" in mb:
        lines.append(f"{'  regular store':<{nw}}{reg['min_s']:>9.4f}{reg['median_s']:>10.4f}{reg['max_s']:>9.4f}"
                     f"{reg['median_s'] / mb['median_s']:>9.2f}{1.0:>8.2f}   ({reg['variant']})")
    if "first_touch" in mb:
        ft = mb["first_touch"]
        lines.append(f"{'  first touch':<{nw}}{ft['min_s']:>9.4f}{ft['median_s']:>10.4f}{ft['max_s']:>9.4f}"
                     f"{ft['median_s'] / mb['median_s']:>9.2f}")
    for name, e in res["methods"].items():
        if "error" in e:
            lines.append(f"{name:<{nw}}  n/a: {e['error'][:90]}")
            continue
        dev = f"{e['max_abs_dev_mm']:.2e}" if "max_abs_dev_mm" in e else "-"
        lines.append(f"{name:<{nw}}{e['min_s']:>9.4f}{e['median_s']:>10.4f}{e['max_s']:>9.4f}"
                     f"{e['ratio_to_memory_bound']:>9.2f}{e.get('ratio_to_regular_store_bound', float('nan')):>8.2f}"
                     f"{e['tracks_per_s'] / 1e6:>11.2f}{dev:>12}{rss_of(name):>13}")
    seg = res.get("segments")
    if seg:
        lines.append(f"segments ({seg['length_mm']['min_requested']:g}-{seg['length_mm']['max_requested']:g} mm, "
                     f"mean {seg['length_mm']['mean']:.0f} mm, seed {seg['seed']}):{'x mlp':>13}")
        for name, e in seg["methods"].items():
            lines.append(f"{name:<{nw}}{e['min_s']:>9.4f}{e['median_s']:>10.4f}{e['max_s']:>9.4f}"
                         f"{e['ratio_to_memory_bound']:>9.2f}{e['ratio_to_regular_store_bound']:>8.2f}"
                         f"{res['n_tracks'] / e['median_s'] / 1e6:>11.2f}{e.get('ratio_to_mlp', float('nan')):>12.2f}")
        dev = seg["full_box_max_abs_dev_mm"]
        lines.append("  full-box segments vs the plain estimators, max dev mm: "
                     + ", ".join(f"{k} {v:.1e}" for k, v in dev.items()))
        lines.extend(_learned_lines(seg.get("learned", {})))
    sim = res.get("simulator")
    if sim:
        if "error" in sim:
            lines.append(f"simulator: n/a: {sim['error'][:100]}")
        else:
            lines.append(f"simulator ({sim['physics']}, {sim['n_protons']} protons): median {sim['median_s']:.2f} s, "
                         f"{sim['protons_per_s']:.0f} protons/s")
    ms = res["methods"]
    if all(k in ms and "median_s" in ms[k] for k in ("mlp", "mlp-reference")):
        lines.append(f"mlp-reference / mlp = {ms['mlp-reference']['median_s'] / ms['mlp']['median_s']:.1f}x")
    if all(k in ms and "median_s" in ms[k] for k in ("mlp-numba", "mlp-reference")):
        lines.append(f"mlp-reference / mlp-numba = "
                     f"{ms['mlp-reference']['median_s'] / ms['mlp-numba']['median_s']:.1f}x")
    pp = res.get("ppnn_plus")
    if pp and "compute" in pp:
        c = pp["compute"]
        got = f"ppnn-plus {pp['ppnn-plus_s']:.3f} s = {pp['ppnn-plus_ratio_to_memory_bound']:.1f}x the bound; " \
            if "ppnn-plus_s" in pp else ""
        lines.append(f"PPNN+: {got}goal 10x = {pp['goal_s']:.3f} s; compute bound {c['compute_bound_s']:.3f} s "
                     f"= {pp['compute_bound_ratio_to_memory_bound']:.1f}x ({c['flops_per_path']} FLOP/path, "
                     f"{max(c['gemm_rate_network_GFLOP_s'], c['gemm_rate_square_GFLOP_s']):.1f} GFLOP/s on "
                     f"{c['threads']} threads)")
    st = res.get("study", STUDY_TIMES)
    lines.append(f"study ({st['machine']}, 1.6 M tracks): PPNN {st['ppnn_s']} s, optimised MLP "
                 f"{st['mlp_optimised_s']} s")
    return "\n".join(lines)


def _learned_lines(lr: dict[str, Any]) -> list[str]:
    """The table's lines on the learned path on segments: its compute bound, ratio and breakdown."""
    if "error" in lr:
        return [f"  segment-ppnn-plus: n/a: {lr['error'][:100]}"]
    lines = []
    if "compute" in lr:
        c = lr["compute"]
        lines.append(f"  learned path: compute bound {c['compute_bound_paths_only_s']:.3f} s (with sigma "
                     f"{c['compute_bound_s']:.3f} s; {c['flops_per_path_paths_only']} FLOP/path, "
                     f"{max(c['gemm_rate_network_GFLOP_s'], c['gemm_rate_square_GFLOP_s']):.1f} GFLOP/s), "
                     f"measured / bound {lr['ratio_to_compute_bound']:.2f} (with sigma "
                     f"{lr['sigma_ratio_to_compute_bound']:.2f}); goal 2: {'met' if lr['goal_met'] else 'not met'}")
    if "breakdown" in lr:
        st = lr["breakdown"]["steps_s"]
        lines.append("  learned path steps s: " + ", ".join(f"{k} {v:.3f}" for k, v in st.items()))
    return lines


def write_json(res: dict[str, Any], path: str | os.PathLike) -> Path:
    """Write ``res`` as JSON atomically (:func:`ppnn.io.atomic.write_json_atomic`)."""
    return write_json_atomic(path, to_jsonable(res), indent=2)
