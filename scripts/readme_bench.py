"""Benchmark sections of the docs generator (``scripts/readme_tables.py``): speed, memory, streaming, the app.

Each ``section_*`` function takes the repository root (where ``bench/results/`` lies)
and returns the Markdown body of one generated section; :data:`BENCH_SECTIONS` maps
section names to them.  Every number comes from a file under ``bench/results/``; a
missing file raises :class:`readme_format.Missing`.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

from readme_format import Missing, fmt_hhmm, fmt_int, fmt_load_average, fmt_mean_ci, load_result, md_table

__all__ = ["SPEED_FILE", "QUIET_FILE", "APP_SIDE_RUNS", "BENCH_SECTIONS", "section_speed", "section_speed_figures",
           "section_peak_rss", "section_bench_run", "section_streaming", "section_simulator", "section_app_speed",
           "section_bench_latest_head", "section_bench_latest_pwl", "section_bench_quiet", "SEGMENTS_FILE",
           "section_speed_segments", "VOLUME_FILE", "VOLUME_RODS", "section_volume"]

# ---------------------------------------------------------------- speed (ppnn bench)
SPEED_FILE = "bench/results/latest.json"


def _bench_method_rows(d: dict) -> list[list[str]]:
    bound = d["memory_bound"]
    rows = [[f"memory bound: {bound['variant']} ({bound['GB_per_s']:.1f} GB/s)", "", f"{bound['median_s']:.3f}",
             "1.00", f"{bound['median_s'] / bound['regular_store']['median_s']:.2f}", ""]]
    for name, m in d["methods"].items():
        if "median_s" not in m:
            rows.append([f"`{name}`", m.get("description", ""), "failed", "", "", m.get("error", "")])
            continue
        dev = f"{m['max_abs_dev_mm']:.1e} mm vs `{m['reference']}`" if "max_abs_dev_mm" in m else ""
        desc = m.get("description", "").split(" (owner")[0]
        if "batch_size" in m:
            desc += f"; batch {fmt_int(m['batch_size'])}"
        rows.append([f"`{name}`", desc, f"{m['median_s']:.3g}", f"{m['ratio_to_memory_bound']:.3g}",
                     f"{m['ratio_to_regular_store_bound']:.3g}", dev])
    return rows


def _ppnn_naming(d: dict) -> str:
    meth = d["methods"]
    if "ppnn-torch" not in meth and "torch" in meth.get("ppnn", {}).get("description", ""):
        return ("In this file the row `ppnn` is the torch network (the registry's `ppnn-torch`) and `ppnn-pwl` the "
                "exact piecewise-affine form (the registry's `ppnn`).\n")
    return ""


def _pwl_row(methods: dict) -> tuple[str, dict] | None:
    """(name, row) of the piecewise-affine PPNN in a run: ``ppnn-pwl`` (runs before the rename) or ``ppnn``."""
    for name in ("ppnn-pwl", "ppnn"):
        if "n_regions" in methods.get(name, {}):
            return name, methods[name]
    return None


def section_speed(root: Path) -> str:
    """README speed table from ``bench/results/latest.json``."""
    d = load_result(root, SPEED_FILE)
    models = sorted({m["model"] for m in d["methods"].values() if "model" in m})
    head = (f"`{SPEED_FILE}`: `python -m ppnn bench`, run started {d['started_utc']}, {fmt_int(d['n_tracks'])} "
            f"synthetic tracks, {d['repeats']} repeats (medians), {d['threads']} threads, CPU \"{d['cpu_model']}\" "
            f"({d['cpu_count']} cores), torch {d.get('torch_version', '-')}, load average (1/5/15 min) "
            f"{fmt_load_average(d['load_average'])} at the start, {fmt_load_average(d.get('load_average_end', []))} at the end; "
            f"PPNN {', '.join(models) or 'not run'}. Output: {d['output']}.\n")
    tab = md_table(["method", "what", "median (s)", "x memory bound", "x ordinary-store fill", "max deviation"],
                 _bench_method_rows(d), "llrrrl")
    return head + "\n" + tab + ("\n" + _ppnn_naming(d) if _ppnn_naming(d) else "")


def section_speed_figures(root: Path) -> str:
    """Key ratios of the speed run and the study's 16x, as bullets."""
    d = load_result(root, SPEED_FILE)
    m, bound = d["methods"], d["memory_bound"]
    out = []
    if "mlp" in m and "mlp-reference" in m:
        out.append(f"- `mlp` is {m['mlp-reference']['median_s'] / m['mlp']['median_s']:.0f}x faster than "
                   f"`mlp-reference` and at {m['mlp']['ratio_to_memory_bound']:.2f}x the memory bound. A fresh "
                   f"(first-touch) buffer costs {bound['first_touch']['median_s']:.3f} s alone "
                   f"({bound['first_touch']['median_s'] / bound['median_s']:.1f}x the bound).")
    named = _pwl_row(m)
    if named and "max_abs_dev_mm" in named[1]:
        pwl = named[1]
        out.append(f"- `{named[0]}` (piecewise-affine) reproduces the torch network to {pwl['max_abs_dev_mm']:.1e} mm at "
                   f"{pwl['ratio_to_memory_bound']:.2f}x the memory bound "
                   f"({pwl['ratio_to_regular_store_bound']:.2f}x an ordinary-store fill); its tables take "
                   f"{pwl['build_s']:.1f} s to build and {pwl['table_bytes'] / 1e6:.0f} MB.")
    if "ppnn-bf16" in m and "max_abs_dev_mm" in m["ppnn-bf16"]:
        out.append(f"- bfloat16 moves paths by up to {m['ppnn-bf16']['max_abs_dev_mm']:.2f} mm: not used.")
    s = d.get("study")
    if s and "mlp-reference" in m:
        out.append(f"- The study's speed claim ({s['mlp_optimised_s'] / s['ppnn_s']:.1f}x: PPNN {s['ppnn_s']} s vs optimised MLP "
                   f"{s['mlp_optimised_s']} s for {fmt_int(s['n_tracks'])} tracks, {s['machine']}) compares "
                   f"implementations; here `mlp-reference` (the per-depth formula) is "
                   f"{m['mlp-reference']['ratio_to_memory_bound']:.0f}x the memory bound, `mlp` "
                   f"{m['mlp']['ratio_to_memory_bound']:.2f}x.")
    return "\n".join(out) + "\n"


def _peak_rss_file(root: Path) -> str:
    """The newest bench file holding a peak-RSS block (by its own start time)."""
    best: tuple[str, str] | None = None
    for p in sorted((root / "bench/results").glob("*.json")):
        try:
            d = json.loads(p.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue
        # a block pasted from another run (a ``peak_rss_note``) is not this run's measurement
        if isinstance(d, dict) and isinstance(d.get("peak_rss"), dict) and "started_utc" in d \
                and "peak_rss_note" not in d:
            if best is None or d["started_utc"] > best[0]:
                best = (d["started_utc"], str(p.relative_to(root)))
    if best is None:
        raise Missing("bench/results/*.json with a peak_rss block")
    return best[1]


def section_peak_rss(root: Path) -> str:
    """One line: peak RSS per method, labelled with the run (and model) that measured it."""
    rel = _peak_rss_file(root)
    d = load_result(root, rel)
    rss = d["peak_rss"]
    models = sorted({m["model"] for m in d["methods"].values() if "model" in m})
    over = [f"`{k}` +{v['overhead_MB']:.0f}" for k, v in rss.items() if isinstance(v, dict) and k != "floor"]
    model_dir = d["config"].get("model_dir")
    standin = bool(model_dir) and not str(model_dir).startswith(("ppnn/models", "data/models"))  # not a shipped model
    return (f"- Peak RSS, {fmt_int(d['n_tracks'])} tracks, fresh process per method (`{rel}`, run started "
            f"{d['started_utc']}, PPNN {', '.join(models)}"
            f"{', measured with a stand-in model, not a shipped one' if standin else ''}): "
            f"inputs and output alone {rss['floor']['peak_rss_MB']:.0f} MB; added by each method (MB): "
            f"{', '.join(over)}.\n")


def section_bench_run(rel: str) -> Callable[[Path], str]:
    """docs/performance.md: the full table of one bench file."""
    def render_run(root: Path) -> str:
        d = load_result(root, rel)
        b = d["memory_bound"]
        rows = [[f"memory bound ({b['variant']}, {b['GB_per_s']:.1f} GB/s)", f"{b['min_s']:.3f}", f"{b['median_s']:.3f}",
                 f"{b['max_s']:.3f}", "1.00", f"{b['median_s'] / b['regular_store']['median_s']:.2f}",
                 f"{d['n_tracks'] / b['median_s'] / 1e6:.1f}", "-"],
                [f"regular-store fill ({b['regular_store']['variant']})", f"{b['regular_store']['min_s']:.3f}",
                 f"{b['regular_store']['median_s']:.3f}", f"{b['regular_store']['max_s']:.3f}",
                 f"{b['regular_store']['median_s'] / b['median_s']:.2f}", "1.00", "-", "-"],
                [f"first touch ({b['first_touch']['variant']})", f"{b['first_touch']['min_s']:.3f}",
                 f"{b['first_touch']['median_s']:.3f}", f"{b['first_touch']['max_s']:.3f}",
                 f"{b['first_touch']['median_s'] / b['median_s']:.2f}", "-", "-", "-"]]
        notes: list[str] = []
        for name, m in d["methods"].items():
            if "median_s" not in m:
                continue
            dev = f"{m['max_abs_dev_mm']:.1e} vs {m['reference']}" if "max_abs_dev_mm" in m else "-"
            if "note" in m:
                dev += " (*)"
                notes.append(f"(*) `{name}`: {m['note']}.")
            label = name + (f" (batch {fmt_int(m['batch_size'])})" if "batch_size" in m else "")
            rows.append([label, f"{m['min_s']:.3f}", f"{m['median_s']:.3f}", f"{m['max_s']:.3f}",
                         f"{m['ratio_to_memory_bound']:.2f}", f"{m['ratio_to_regular_store_bound']:.2f}",
                         f"{m['tracks_per_s'] / 1e6:.2f}", dev])
        models = sorted({m["model"] for m in d["methods"].values() if "model" in m})
        head = (f"`{rel}`: run started {d['started_utc']}, {fmt_int(d['n_tracks'])} tracks, {d['repeats']} repeats, "
                f"{d['threads']} threads, load average {fmt_load_average(d['load_average'])} at the start; "
                f"PPNN {', '.join(models)}.\n\n")
        tab = md_table(["method", "min s", "median s", "max s", "x memory bound", "x regular-store fill",
                      "Mtracks/s", "max dev (mm)"], rows)
        tail = "".join(f"\n{n}\n" for n in notes)
        return head + tab + tail + ("\n" + _ppnn_naming(d) if _ppnn_naming(d) else "")
    return render_run

def section_streaming(root: Path) -> str:
    """Streaming reconstruction from ``bench/results/streaming.json`` and ``streaming_file_1e7.json``."""
    runs = []
    for rel in ("bench/results/streaming.json", "bench/results/streaming_file_1e7.json"):
        try:
            runs += [(rel, r) for r in load_result(root, rel)["runs"]]
        except Missing:
            continue
    if not runs:
        raise Missing("bench/results/streaming.json")
    rows = [[f"`{Path(rel).name}`", r["kind"], r["method"], fmt_int(r["n_tracks"]), fmt_int(r["chunk_size"]),
             f"{r['seconds']:.1f}", f"{r['tracks_per_s'] / 1e3:,.0f} k".replace(",", " "), f"{r['peak_rss_MB']:.0f}"]
            for rel, r in runs]
    return md_table(["file", "kind", "method", "tracks", "chunk", "seconds", "tracks/s", "peak RSS (MB)"], rows,
                  "lllrrrrr")


def section_simulator(root: Path) -> str:
    """One line from ``bench/results/simulator_1e6.json``."""
    d = load_result(root, "bench/results/simulator_1e6.json")
    parts = [f"{p} {fmt_int(round(d[p]['simulate_protons_per_s']))} protons/s ({fmt_int(d['protons'])} in "
             f"{d[p]['seconds']:.1f} s, {fmt_int(d[p]['kept'])} kept)" for p in ("em", "full") if p in d]
    return (f"- Simulator (`bench/results/simulator_1e6.json`, {d['planes']} planes, {d['threads']} threads, load "
            f"average {d['load_average_1min']:.1f}, warm numba cache: {not d.get('cold_cache')}): "
            f"{'; '.join(parts)}.\n")

def section_app_speed(root: Path) -> str:
    """App timings in Chromium from ``bench/results/app.json`` (``bench/bench_app.py``)."""
    d = load_result(root, "bench/results/app.json")
    rows = [["Home", "-", ", ".join(f"{x['cut']}: {x['seconds']:.2f}" for x in d.get("home_cut_changes", []))]]
    rows += [[p["page"], f"{p['open_s']:.2f}", ", ".join(f"{x['cut']}: {x['seconds']:.2f}" for x in p["cut_changes"])]
             for p in d.get("pages", [])]
    return (f"`bench/results/app.json` (`bench/bench_app.py`, run started {d['started_utc']}, default data sets, "
            f"{d['n_boot']} bootstrap replicates, load average {fmt_load_average(d['load_average'])} at the start, "
            f"{fmt_load_average(d.get('load_average_end', []))} at the end on {d['cpu_count']} cores; {d['note']}). "
            f"{d['definition'][0].upper() + d['definition'][1:]}. {_first_evaluation(d)}\n\n"
            + _first_evaluation_comparison(root, d)
            + md_table(["page", "open (s)", "re-render after the sidebar cut change to (s)"], rows, "lrl"))


def _first_evaluation(d: dict) -> str:
    """The sentence on the first evaluation of one app benchmark result (older results: one sample)."""
    samples = d.get("first_evaluation_samples")
    if not samples:
        return f"First evaluation (Home on a fresh server): {d['first_evaluation_s']:.1f} s."
    lo, hi = d["first_evaluation_range_s"]
    return (f"First evaluation (Home on a fresh server and a fresh browser; launched as `{d['launch']}`): median "
            f"{d['first_evaluation_s']:.1f} s of {len(samples)} servers (range {lo:.1f}-{hi:.1f} s; server CPU "
            f"{d['first_evaluation_cpu_s']:.1f} s, Chromium's own CPU {d['first_evaluation_chromium_cpu_s']:.1f} s "
            f"on the same cores); the server answered its health check {d['server_start_s']:.1f} s after the launch.")


#: the app benchmark's side runs: the plain `streamlit run app.py`, and the app at an earlier commit
APP_SIDE_RUNS = (("bench/results/app_no_warmup.json", "without the warm-up"),
                 ("bench/results/app_before_5d4da49.json", "the app at commit 5d4da49"))


def _first_evaluation_comparison(root: Path, d: dict) -> str:
    """Bullets: the first evaluation of each side run of :data:`APP_SIDE_RUNS` that exists, with its ratio."""
    lines = []
    for rel, what in APP_SIDE_RUNS:
        if not (root / rel).is_file():
            continue
        o = load_result(root, rel)
        lo, hi = o["first_evaluation_range_s"]
        lines.append(f"- {what[0].upper() + what[1:]} (`{rel}`, launched as `{o['launch']}`, run started "
                     f"{o['started_utc']}): first evaluation median {o['first_evaluation_s']:.1f} s of "
                     f"{len(o['first_evaluation_samples'])} (range {lo:.1f}-{hi:.1f} s, server CPU "
                     f"{o['first_evaluation_cpu_s']:.1f} s); {o['first_evaluation_s'] / d['first_evaluation_s']:.1f}x "
                     f"the time above.")
    return "\n".join(lines) + ("\n\n" if lines else "")

def section_bench_latest_head(root: Path) -> str:
    """docs/performance.md: the line above the latest run's table (model, time, load)."""
    d = load_result(root, SPEED_FILE)
    models = sorted({m["model"] for m in d["methods"].values() if "model" in m})
    end = d.get("load_average_end") or [float("nan")]
    return (f"Shipped model `{', '.join(models) or '-'}` ({fmt_hhmm(d['started_utc'])}-{fmt_hhmm(d.get('finished_utc', ''))}"
            f" UTC, load average {d['load_average'][0]:.1f} / {end[0]:.1f} at the start / end):\n")


def section_bench_latest_pwl(root: Path) -> str:
    """docs/performance.md: the ``ppnn-pwl`` tables of the latest run (regions, mixed cells, fallback, build)."""
    named = _pwl_row(load_result(root, SPEED_FILE)["methods"])
    if named is None:
        raise Missing(f"{SPEED_FILE} with a piecewise-affine PPNN row (ppnn or ppnn-pwl)")
    name, m = named
    return (f"`{name}` (piecewise-affine) on this model: {m['n_regions']} linear regions on the grid, {m['n_mixed_cells']} of "
            f"{fmt_int(int(m['grid']) ** 2)} coarse cells mixed, {100 * m['last_fallback_fraction']:.2f} % of the "
            f"tracks through the dense fallback, build {m['build_s']:.1f} s, {m['table_bytes'] / 1e6:.0f} MB of "
            f"tables.\n")


#: the isolated quiet run: (key, label) in table order; the buffer it fills (1.6 M x 201 float32)
QUIET_FILE = "bench/results/isolated_quiet_1600000.json"
_QUIET_ROWS = (("memset-2", "libc memset, 2 threads"), ("numba-fill", "numba parallel fill"),
               ("numpy-fill", "numpy `out[...] = 0`"), ("mlp", "`mlp` (owner, BLAS)"),
               ("mlp-numba", "`mlp-numba`"), ("ppnn-pwl", "`ppnn-pwl`"))
_QUIET_BYTES = 1_600_000 * 201 * 4


def section_bench_quiet(root: Path) -> str:
    """docs/performance.md: the fills and the three fast methods alone, from ``isolated_quiet_1600000.json``."""
    d = load_result(root, QUIET_FILE)
    numba = d["numba-fill"]["median_s"]
    rows = []
    for key, label in _QUIET_ROWS:
        r = d[key]
        if key == "memset-2":
            label += f" ({_QUIET_BYTES / r['median_s'] / 1e9:.1f} GB/s)"
        rows.append([label, f"{r['median_s']:.3f}", f"{r['ratio_memset']:.2f}", f"{r['median_s'] / numba:.2f}",
                     f"{r['ratio_regular']:.2f}"])
    la = d.get("load_average") or [float("nan")]
    return (f"`{QUIET_FILE}` (load average {la[0]:.1f} at the start), medians:\n\n"
            + md_table(["", "median s", "x memory bound (memset, 2 threads)", "x numba fill", "x numpy fill"], rows))


#: the run with the segment rows (``python -m ppnn bench --segments``)
SEGMENTS_FILE = "bench/results/segments_1600000.json"


def section_speed_segments(root: Path) -> str:
    """docs/benchmarks.md: fixed-grid and segment estimators side by side, ratios to the ordinary-store
    fill, the memory bound and ``mlp`` (medians and the fastest round), with the goals checked."""
    d = load_result(root, SEGMENTS_FILE)
    seg, mb, meth = d["segments"], d["memory_bound"], d["methods"]
    reg, mlp = mb["regular_store"], meth["mlp"]
    rows = [[f"ordinary-store fill ({reg['variant']})", "", f"{reg['median_s']:.3f}", f"{reg['min_s']:.3f}", "1.00",
             f"{reg['median_s'] / mb['median_s']:.2f}", f"{reg['median_s'] / mlp['median_s']:.2f}"]]
    entries = [(f"`{k}`", "fixed planes", e) for k, e in meth.items() if "median_s" in e]
    entries += [(f"`{k}`", "own segment", e) for k, e in seg["methods"].items()]
    for name, where, e in entries:
        rows.append([name, where, f"{e['median_s']:.3f}", f"{e['min_s']:.3f}",
                     f"{e['ratio_to_regular_store_bound']:.2f}", f"{e['ratio_to_memory_bound']:.2f}",
                     f"{e['median_s'] / mlp['median_s']:.2f}"])
    ln = seg["length_mm"]
    head = (f"`{SEGMENTS_FILE}`: `python -m ppnn bench --segments`, run started {d['started_utc']}, "
            f"{fmt_int(d['n_tracks'])} synthetic tracks, {d['repeats']} rounds, {d['threads']} threads, load average "
            f"{fmt_load_average(d['load_average'])} at the start, {fmt_load_average(d.get('load_average_end', []))} at "
            f"the end. Segments: lengths uniform in {ln['min_requested']:g}-{ln['max_requested']:g} mm (mean "
            f"{ln['mean']:.0f} mm, {seg['interior_planes_per_track_mean']:.0f} planes inside on average), seed "
            f"{seg['seed']}; every row fills the same float32 (N, {d['n_planes']}) buffer.\n")
    tab = md_table(["method", "planes", "median (s)", "fastest (s)", "x ordinary-store fill", "x memory bound",
                    "x `mlp`"], rows, "llrrrrr")
    notes = []
    if "ppnn" in meth and "median_s" in meth["ppnn"]:
        pp = meth["ppnn"]
        notes.append(f"- `ppnn` / `mlp`: {pp['median_s'] / mlp['median_s']:.2f} (medians), "
                     f"{pp['min_s'] / mlp['min_s']:.2f} (fastest rounds); goal 1.5.")
    over = [f"`{k}` {e['ratio_to_regular_store_bound']:.1f}x" for k, e in seg["methods"].items()
            if e["kind"] != "ppnn-plus"]
    notes.append(f"- Analytic segment rows against the ordinary-store fill (goal 3x): {', '.join(over)}.")
    dev = seg["full_box_max_abs_dev_mm"]
    notes.append("- On full-box segments the segment estimators give the plain ones' float64 paths to "
                 + ", ".join(f"{v:.1e} mm ({k})" for k, v in dev.items()) + ".")
    notes += _learned_notes(seg.get("learned", {}), seg["methods"])
    return head + "\n" + tab + "\n" + "\n".join(notes) + "\n"


# ---------------------------------------------------------------- 3-D volumes of objects in air
VOLUME_FILE = "bench/results/volume.json"
#: the rods shown in the volume's table (their distance from the axis: 4 mm x index)
VOLUME_RODS: tuple[str, ...] = ("02", "05", "10", "15", "20", "24")


def _ci_text(d: dict, nd: int) -> str:
    """``mean [low, high]``, or the mean alone where there is no interval (fewer than 2 values)."""
    lo, hi = d["ci95"]
    return fmt_mean_ci(d, nd) if lo == lo and hi == hi else f"{d['mean']:.{nd}f}"


def _volume_module(d: dict) -> str:
    m, s = d["module"], d["summary"]["module"]
    rows = []
    for beam in ("cone", "parallel"):
        for name, v in s.get(beam, {}).items():
            ins = v["insert_error_percent"]
            worst = max(ins, key=lambda i: abs(ins[i]["mean"]))
            e = v["mean_abs_rsp_error_percent"]
            goal = "-" if beam != "cone" else ("met" if e["ci95"][1] <= 0.5 else
                                               "mean only" if e["mean"] <= 0.5 else "not met")
            rows.append([beam, f"{name}+hull", _ci_text(e, 3), f"{worst} {_ci_text(ins[worst], 2)}", goal])
    return (f"**{m['phantom']}** ({fmt_int(m['protons'])} protons per scan, {m['angles']} angles, {m['pixel_mm']:g} mm "
            f"voxels, {m['rows']} rows about y = 0, {m['energy_MeV']:g} MeV, {m['physics']} physics; cone: source "
            f"{m['source_distance_mm']:g} mm upstream of the axis; seeds {', '.join(m['per_seed'])}; the central "
            f"slice's mean absolute RSP error over the inserts, FDK; goal: at most 0.5 % at the upper 95 % bound):\n\n"
            + md_table(["beam", "path", "mean abs RSP error (%)", "largest insert error (%)", "goal"], rows, "lllll"))


def _volume_rods(d: dict) -> str:
    r, s = d["rods"], d["summary"]["rods"]
    lists = {f"{k}+hull": v["rods"] for k, v in r["methods"].items()} | {"truth image": r["truth_rods"]}
    radii = {x["rod"]: x["r_axis_mm"] for x in r["truth_rods"]}
    rows = []
    for name, rods in lists.items():
        by = {x["rod"]: x for x in rods}
        cells = ["-" if by[k].get("at_bound") else f"{by[k]['mtf10_lp_cm']:.1f}" for k in VOLUME_RODS if k in by]
        key = name.removesuffix("+hull")
        rows.append([name, *cells, f"{s[key]['median_mtf10_lp_cm']:.2f}", str(s[key]["fits_at_bound"])])
    return (f"**{r['phantom']}** (cone, {fmt_int(r['protons'])} protons, {r['angles']} angles, {r['pixel_mm']:g} mm "
            f"voxels, {r['rows']} rows, seed {r['seed']}; MTF10 in lp/cm of the Gaussian blur fitted to each 1 mm Al "
            f"rod on the central slice, by its distance from the axis; a dash: the fit stopped at a bound; the "
            f"median over the others):\n\n"
            + md_table(["path", *(f"r {radii[k]:g} mm" for k in VOLUME_RODS if k in radii), "median (lp/cm)",
                        "fits at a bound"], rows))


def _run_1e8_text(h: dict) -> str:
    """Whether the 10^8-proton head volume was run: its wall time and peak memory, or "predicted, not run"."""
    r = h["runs"].get(str(10**8))
    if r is None:
        return "predicted, not run"
    return (f"run end to end: {r['process_seconds']:.0f} s = {r['process_seconds'] / 60:.0f} min, peak memory "
            f"{r['peak_rss_MB']['sum_of_peaks_MB']:.0f} MB, goal at most 4 GB "
            f"{'met' if r['peak_rss_MB']['sum_of_peaks_MB'] <= 4096 else 'not met'}")


def _volume_head(d: dict) -> str:
    h, s = d["head"], d["summary"]["head"]
    runs = sorted(h["runs"].values(), key=lambda r: r["protons"])
    nz, ny, nx = runs[0]["shape_zyx"]
    rows = [[fmt_int(r["protons"]), f"{r['process_seconds']:.0f}", f"{r['run_wall_time_s']:.0f}",
             f"{r['simulation_time_s'] + r['binning_time_s']:.0f}", f"{r['rtk_time_s']:.0f}",
             fmt_int(round(r["protons_per_s"])), f"{r['peak_rss_MB']['sum_of_peaks_MB']:.0f}"] for r in runs]
    f, mdl = s["fit"], s["model"]["predicted_1e9_s"]
    pred = "; ".join(f"{k.split('_')[0]} workers, {k.split('_')[2]} angles: {v / 60:.0f} min" for k, v in mdl.items())
    return (f"**{h['phantom']}** ({h['energy_MeV']:g} MeV, {h['physics']} physics, {h['method']} on the hull, cone, "
            f"{h['angles']} angles, {h['pixel_mm']:g} mm voxels: {nx} x {ny} x {nz}; `{h['command']}`):\n\n"
            + md_table(["protons", "wall, end to end (s)", "wall, the run (s)", "tasks' simulation + binning (s)",
                        "RTK (s)", "protons/s (end to end)", "peak memory, sum of the processes (MB)"], rows)
            + f"\nThe line through the runs: {f['fixed_s']:.0f} s + N / {fmt_int(round(f['protons_per_s'] or 0))} "
              f"per s ({s.get('line_1e8_s', s['predicted_1e8_s']) / 60:.0f} min for 10^8 protons); the scaling model "
              f"below on this machine's 2 workers, the larger of the two: 10^8 protons would take "
              f"{s['predicted_1e8_min']:.0f} min end to end: the 60-minute goal is "
              f"{'met' if s['goal_1e8_met'] else 'not met'} ({_run_1e8_text(h)}). The scaling model of "
              f"`bench/bench_dist.py` (`model_seconds`; {s['model']['c_s_per_proton_per_worker'] * 1e6:.0f} us per "
              f"proton on one worker, inside the tasks) for 10^9 protons: {pred}. Memory: {h.get('memory_note', '-')}.\n")


def section_volume(root: Path) -> str:
    """3-D cone-beam volumes of objects in air with the hull, from ``bench/results/volume.json``."""
    d = load_result(root, VOLUME_FILE)
    parts = [fn(d) for key, fn in (("module", _volume_module), ("rods", _volume_rods), ("head", _volume_head))
             if key in d.get("summary", {})]
    commits = sorted({str(d[k].get("git_commit") or d.get("git_commit"))[:7] for k in ("module", "rods", "head") if k in d})
    rejected = d.get("rods_rejected_attempt")
    again = f" The rods' first attempt is on record ({rejected['why']})." if rejected else ""
    return (f"`{VOLUME_FILE}` (`bench/bench_volume.py`): commit {', '.join(commits)}, {d['cpu_count']} cores "
            f"shared, load average {fmt_load_average(d['load_average_start'])} at the start, up to "
            f"{d.get('load_average_max_1min') or 0:.1f} (1 min) during the runs, {d['wall_time_total_s'] / 60:.0f} min in "
            f"all; every path on the known hull (extruded along y); mean and Student-t 95 % CI over the seeds.{again}\n\n"
            + "\n".join(parts))


def _learned_notes(lr: dict, rows: dict) -> list[str]:
    """The learned path's lines of the segments section: its compute bound, the 2x goal, where the time goes."""
    if not lr or "error" in lr or "compute" not in lr:
        return [f"- Learned path: not timed ({lr.get('error', 'no compute bound')})."] if lr else []
    c, ck, st = lr["compute"], lr["check"], lr["breakdown"]["steps_s"]
    rate = max(c["gemm_rate_network_GFLOP_s"], c["gemm_rate_square_GFLOP_s"])
    paths = rows["segment-ppnn-plus"]["median_s"]
    out = [f"- Learned path (`segment-ppnn-plus`, model `{lr['model']}`, {lr['engine']} evaluation, batch "
           f"{fmt_int(lr['batch_size'])} x {lr['workers']} workers): the network's {fmt_int(c['flops_per_path_paths_only'])} "
           f"FLOP per path ({fmt_int(c['flops_per_path'])} with the sigma head) x N at the measured {rate:.0f} GFLOP/s "
           f"(float32 matrix products, {c['threads']} threads) is a compute bound of {c['compute_bound_paths_only_s']:.3f} s "
           f"({c['compute_bound_s']:.3f} s with sigma); measured {paths:.3f} s = "
           f"**{lr['ratio_to_compute_bound']:.2f}x** (fastest round {lr['fastest_ratio_to_compute_bound']:.2f}x), with "
           f"sigma {lr['sigma_ratio_to_compute_bound']:.2f}x. Goal 2x: {'met' if lr['goal_met'] else 'not met'}."]
    total = lr["breakdown"]["sum_s"]
    parts = ", ".join(f"{name} {st[key]:.3f} s ({100 * st[key] / total:.0f} %)" for name, key in (
        ("features", "features"), ("segment MLP baseline", "baseline_mlp"), ("network", "network"),
        ("interpolation to the planes", "interpolation")))
    out.append(f"- Where the learned path's time goes (each step alone on all tracks, medians of "
               f"{lr['breakdown']['repeats']}): {parts}; sum {total:.3f} s. The segment MLP baseline alone is "
               f"{lr['baseline_mlp_ratio_to_compute_bound']:.2f}x the network's compute bound.")
    out.append(f"- Learned path check ({fmt_int(ck['check_tracks'])} tracks): finite, on the measured lines in air to "
               f"{ck['air_lines_max_abs_dev_mm']:.1e} mm (sigma 0 there), the fused evaluation against the torch "
               f"reference {ck['vs_torch_reference_max_abs_dev_mm']:.1e} mm (sigmas "
               f"{ck['sigma_vs_torch_reference_max_rel_dev']:.1e} relative), the float32 output "
               f"{ck['float32_out_max_abs_dev_mm']:.1e} mm from the float64 one.")
    return out


#: generated section name -> renderer (the repository root -> Markdown body)
BENCH_SECTIONS: dict[str, Callable[[Path], str]] = {
    "speed": section_speed,
    "speed-figures": section_speed_figures,
    "peak-rss": section_peak_rss,
    "streaming": section_streaming,
    "simulator": section_simulator,
    "app-speed": section_app_speed,
    "bench-latest": section_bench_run("bench/results/latest.json"),
    "bench-standin": section_bench_run("bench/results/bench_1600000_standin_model.json"),
    "bench-latest-head": section_bench_latest_head,
    "bench-latest-pwl": section_bench_latest_pwl,
    "bench-quiet": section_bench_quiet,
    "speed-segments": section_speed_segments,
    "volume": section_volume,
}
