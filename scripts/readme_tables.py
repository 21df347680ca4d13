"""Rewrite the generated sections of README.md and docs/*.md from the result files.

Run from the repository root: ``.venv/bin/python scripts/readme_tables.py [--check]``.
A generated section sits between ``<!-- BEGIN generated:NAME -->`` and
``<!-- END generated:NAME -->``; only the names in :data:`SECTIONS` are rewritten
(others, e.g. ``generated:reproduction`` written by ``scripts/write_reproduction.py``, are
left as they are). Every number in those sections comes from a file under
``bench/results/`` or ``docs/quality.json``; a section whose file is absent says so
in one line. ``--check`` writes nothing and exits 1 when a file is out of date.
Each file is re-read right before it is written and written atomically.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from ppnn.io.atomic import write_text_atomic

__all__ = ["SECTIONS", "TARGETS", "render", "render_section", "main"]

ROOT = Path(__file__).resolve().parents[1]
#: files (relative to the root) whose generated sections this script owns
TARGETS: tuple[str, ...] = ("README.md", "docs/performance.md")
MARKER = re.compile(r"(<!-- BEGIN generated:(?P<name>[\w.-]+) -->\n)(?P<body>.*?)(<!-- END generated:(?P=name) -->)",
                    re.S)


class Missing(Exception):
    """A result file a section needs is absent."""


def _load(root: Path, rel: str) -> Any:
    path = root / rel
    if not path.is_file():
        raise Missing(rel)
    return json.loads(path.read_text(encoding="utf-8"))


def _table(header: Iterable[str], rows: Iterable[Iterable[Any]], align: str | None = None) -> str:
    header = list(header)
    al = align or "l" + "r" * (len(header) - 1)
    sep = ["---" if a == "l" else "---:" for a in al]
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(sep) + "|"]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def _g(x: float, nd: int = 3) -> str:
    """Significant-digit format (3 by default) without exponent for ordinary values."""
    return f"{x:.{nd}g}" if abs(x) >= 1e-3 else f"{x:.1e}"


def _load_str(la: Any) -> str:
    if isinstance(la, (list, tuple)):
        return " / ".join(f"{v:.1f}" for v in la)
    return f"{la:.1f}"


def _int(n: int) -> str:
    return f"{n:,}".replace(",", " ")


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
            desc += f"; batch {_int(m['batch_size'])}"
        rows.append([f"`{name}`", desc, f"{m['median_s']:.3g}", f"{m['ratio_to_memory_bound']:.3g}",
                     f"{m['ratio_to_regular_store_bound']:.3g}", dev])
    return rows


def _ppnn_naming(d: dict) -> str:
    meth = d["methods"]
    if "ppnn-torch" not in meth and "torch" in meth.get("ppnn", {}).get("description", ""):
        return ("This run predates the rename: its `ppnn` row is the torch network; since then `ppnn` is the exact "
                "piecewise-affine form (this run's `ppnn-pwl` row) and `ppnn-torch` the torch reference.\n")
    return ""


def _pwl_row(methods: dict) -> tuple[str, dict] | None:
    """(name, row) of the piecewise-affine PPNN in a run: ``ppnn-pwl`` (runs before the rename) or ``ppnn``."""
    for name in ("ppnn-pwl", "ppnn"):
        if "n_regions" in methods.get(name, {}):
            return name, methods[name]
    return None


def section_speed(root: Path) -> str:
    """README speed table from ``bench/results/latest.json``."""
    d = _load(root, SPEED_FILE)
    models = sorted({m["model"] for m in d["methods"].values() if "model" in m})
    head = (f"`{SPEED_FILE}`: `python -m ppnn bench`, run started {d['started_utc']}, {_int(d['n_tracks'])} "
            f"synthetic tracks, {d['repeats']} repeats (medians), {d['threads']} threads, CPU \"{d['cpu_model']}\" "
            f"({d['cpu_count']} cores), torch {d.get('torch_version', '-')}, load average (1/5/15 min) "
            f"{_load_str(d['load_average'])} at the start, {_load_str(d.get('load_average_end', []))} at the end; "
            f"PPNN {', '.join(models) or 'not run'}. Output: {d['output']}.\n")
    tab = _table(["method", "what", "median (s)", "x memory bound", "x ordinary-store fill", "max deviation"],
                 _bench_method_rows(d), "llrrrl")
    return head + "\n" + tab + ("\n" + _ppnn_naming(d) if _ppnn_naming(d) else "")


def section_speed_figures(root: Path) -> str:
    """Key ratios of the speed run and the study's 16x, as bullets."""
    d = _load(root, SPEED_FILE)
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
                   f"{s['mlp_optimised_s']} s for {_int(s['n_tracks'])} tracks, {s['machine']}) compares "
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
    d = _load(root, rel)
    rss = d["peak_rss"]
    models = sorted({m["model"] for m in d["methods"].values() if "model" in m})
    over = [f"`{k}` +{v['overhead_MB']:.0f}" for k, v in rss.items() if isinstance(v, dict) and k != "floor"]
    model_dir = d["config"].get("model_dir")
    standin = bool(model_dir) and not str(model_dir).startswith(("ppnn/models", "data/models"))  # not a shipped model
    return (f"- Peak RSS, {_int(d['n_tracks'])} tracks, fresh process per method (`{rel}`, run started "
            f"{d['started_utc']}, PPNN {', '.join(models)}"
            f"{', measured with a stand-in model, not a shipped one' if standin else ''}): "
            f"inputs and output alone {rss['floor']['peak_rss_MB']:.0f} MB; added by each method (MB): "
            f"{', '.join(over)}.\n")


def section_bench_run(rel: str) -> Callable[[Path], str]:
    """docs/performance.md: the full table of one bench file."""
    def render_run(root: Path) -> str:
        d = _load(root, rel)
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
            label = name + (f" (batch {_int(m['batch_size'])})" if "batch_size" in m else "")
            rows.append([label, f"{m['min_s']:.3f}", f"{m['median_s']:.3f}", f"{m['max_s']:.3f}",
                         f"{m['ratio_to_memory_bound']:.2f}", f"{m['ratio_to_regular_store_bound']:.2f}",
                         f"{m['tracks_per_s'] / 1e6:.2f}", dev])
        models = sorted({m["model"] for m in d["methods"].values() if "model" in m})
        head = (f"`{rel}`: run started {d['started_utc']}, {_int(d['n_tracks'])} tracks, {d['repeats']} repeats, "
                f"{d['threads']} threads, load average {_load_str(d['load_average'])} at the start; "
                f"PPNN {', '.join(models)}.\n\n")
        tab = _table(["method", "min s", "median s", "max s", "x memory bound", "x regular-store fill",
                      "Mtracks/s", "max dev (mm)"], rows)
        tail = "".join(f"\n{n}\n" for n in notes)
        return head + tab + tail + ("\n" + _ppnn_naming(d) if _ppnn_naming(d) else "")
    return render_run


# ---------------------------------------------------------------- quality
QUALITY_FILE = "docs/quality.json"


def section_quality(root: Path) -> str:
    """README quality table from ``docs/quality.json`` (``scripts/quality.py --json``)."""
    rows = []
    for r in _load(root, QUALITY_FILE):
        cut = "none" if r["cut_sigma"] is None else f"{r['cut_sigma']} sigma"
        rows.append([r["dataset"], r["model"], cut, f"{100 * r['fraction_kept']:.1f} %",
                     f"{r['mlp_mean_rmse_mm']:.4f}", f"{r['ppnn_mean_rmse_mm']:.4f}",
                     f"{r['ratio_min_10_190']:.3f}..{r['ratio_max_10_190']:.3f}",
                     f"{r['mlp_peak_rmse_mm']:.3f} @ {r['mlp_peak_depth_mm']:.0f}",
                     f"{r['reduction_percent_at_150mm']:.1f} %", f"{r['reduction_percent_mean']:.1f} %"])
    srcs = sorted({str(r.get("mlp_coefficients_source")) for r in _load(root, QUALITY_FILE)})
    tab = _table(["data set", "PPNN model", "cut", "tracks kept", "MLP mean RMSE (mm)", "PPNN mean RMSE (mm)",
                  "PPNN/MLP at 10-190 mm (min..max)", "MLP peak (mm @ depth)", "reduction at 150 mm",
                  "mean reduction"], rows, "lllrrrrrrr")
    return tab + f"\nMLP coefficients (`mlp_coefficients_source` in `{QUALITY_FILE}`): {'; '.join(srcs)}.\n"


VALIDATION_FILE = "docs/validation.json"


def section_validation(root: Path) -> str:
    """README physics-validation table from ``docs/validation.json`` (``ppnn validate-physics --json``)."""
    d = _load(root, VALIDATION_FILE)
    rows = [[f"{c['group']}: {c['quantity']}", f"{_g(c['simulated'], 4)} {c['unit']}",
             f"{c['reference']} {c['unit']}" if c["unit"] not in str(c["reference"]) else c["reference"],
             c["tolerance"] or "-", "PASS" if c["passed"] else "FAIL", c.get("source", "")] for c in d["checks"]]
    n_pass = sum(c["passed"] for c in d["checks"])
    head = (f"`{VALIDATION_FILE}` (`ppnn validate-physics --protons {d['n_protons']} --json`, seed {d['seed']}, "
            f"{d['seconds']:.0f} s): {n_pass}/{len(d['checks'])} checks pass.\n\n")
    return head + _table(["quantity", "simulated", "reference", "tolerance", "result", "source"], rows, "llllll")


# ---------------------------------------------------------------- other benchmarks
def section_dist(root: Path) -> str:
    """Dask scan figures from ``bench/results/dist.json``."""
    d = _load(root, "bench/results/dist.json")
    rows = []
    for stage, unit in (("simulate", "protons_per_s_per_worker"), ("reconstruct_bin", "tracks_per_s_per_worker")):
        for w, v in d[stage].items():
            if isinstance(v, dict) and unit in v:
                rows.append([stage, w.split("_")[0], f"{v[unit]:,.0f}".replace(",", " "),
                             f"{v['fit']['fixed_s']:.1f}"])
    tab = _table(["stage", "workers", "per worker /s (fitted)", "fixed cost (s)"], rows)
    jobs = "; ".join(f"{_int(v['protons'])} protons in {v['seconds']:.0f} s ({_int(round(v['protons_per_s']))}/s, "
                     f"sum of peak RSS {v['peak_rss_MB']['sum_of_peaks_MB']:.0f} MB)"
                     for v in d.get("long_job", {}).values())
    m = d["machine"]
    return (f"`bench/results/dist.json` ({m.get('cores')} cores, load average {_load_str(m['load_average_start'])} "
            f"at the start, {_load_str(m.get('load_average_end', []))} at the end; {m.get('gpu', '')}):\n\n" + tab
            + (f"\nWhole scans: {jobs}.\n" if jobs else ""))


def section_scanner(root: Path) -> str:
    """Simulator with a scanner model, from ``bench/results/scanner.json``."""
    d = _load(root, "bench/results/scanner.json")
    rows = [[phys, sc, f"{v['protons_per_s']:,.0f}".replace(",", " "), f"{v['ratio_to_none']:.2f}",
             f"{v['cpu_ratio_to_none']:.2f}"]
            for phys, per in d["physics"].items() for sc, v in per.items()]
    return (f"`bench/results/scanner.json`: {_int(d['protons'])} protons, {d['energy_MeV']:.0f} MeV, {d['phantom']}, "
            f"{d['planes']} planes, {d['threads']} threads, best of {d['repeats']}, load average "
            f"{d['load_average_1min']:.1f}; goal: {d['goal']} (met on CPU time: {d.get('goal_met_cpu')}).\n\n"
            + _table(["physics", "scanner", "protons/s", "wall x no scanner", "CPU x no scanner"], rows, "llrrr"))


def section_gate_import(root: Path) -> str:
    """GATE ROOT import speed from ``bench/results/gate_import_20000.json``."""
    d = _load(root, "bench/results/gate_import_20000.json")
    rows = [[k, f"{v['root_MB']:.1f}", f"{v['seconds']:.2f}", f"{v['events_per_s']:,.0f}".replace(",", " ")]
            for k, v in d.items() if isinstance(v, dict) and "events_per_s" in v]
    return (f"`bench/results/gate_import_20000.json`: {_int(d['events'])} events, load average "
            f"{d['load_average']:.1f}, peak RSS {d['peak_rss_MB']['VmHWM_MB']:.0f} MB.\n\n"
            + _table(["layout", "ROOT MB", "seconds", "events/s"], rows))


def section_imaging_ct(root: Path) -> str:
    """Proton CT of the phantom per path method, from ``bench/results/imaging_ct.json``."""
    d = _load(root, "bench/results/imaging_ct.json")
    rows = []
    for name, m in d["methods"].items():
        rows.append([name, f"{_int(m['protons_kept'])} / {_int(m['protons_simulated'])}",
                     *(f"{m[k]['mean_abs_rsp_error_percent']:.3f}" if k in m else "-"
                       for k in ("fbp", "fbp_central", "sart")),
                     f"{m['times']['path_time_s']:.0f}"])
    any_m = next(iter(d["methods"].values()))
    return (f"`bench/results/imaging_ct.json`: {any_m['n_angles']} angles, {any_m['pixel_mm']} mm pixels; mean "
            f"absolute RSP error of the inserts (%).\n\n"
            + _table(["path", "protons kept / simulated", "FBP", "FBP (central)", "SART", "path time (s)"], rows))


def _mci(d: dict, nd: int = 2) -> str:
    """``mean [low, high]`` of a ``{"mean", "ci95"}`` entry of the imaging benchmark."""
    lo, hi = d["ci95"]
    return f"{d['mean']:.{nd}f} [{lo:.{nd}f}, {hi:.{nd}f}]"


def section_imaging_ct_seeds(root: Path) -> str:
    """CT figures of merit over independent seeds, from ``bench/results/imaging_ct_seeds.json``."""
    d = _load(root, "bench/results/imaging_ct_seeds.json")
    rows = []
    for name, m in d["summary"].items():
        f = m["fbp"]
        ins = f["insert_error_percent"]
        worst = max(ins, key=lambda k: abs(ins[k]["mean"]))
        rows.append([name, _mci(f["mean_abs_rsp_error_percent"], 3), f"{worst} {_mci(ins[worst])}",
                     _mci(f["mtf10_lp_cm"]), _mci(f["erf_fit_mtf10_lp_cm"]), _mci(m["sart"]["mean_abs_rsp_error_percent"], 3)])
    g = d["goals"]
    def yn(v: bool) -> str:
        return "yes" if v else "no"

    ok = [f"{m}: RSP {yn(g[m]['rsp_error_upper_bound_le_0_5'])}, MTF10 {yn(g[m]['mtf10_lower_bound_ge_5'])} "
          f"(erf fit {yn(g[m]['erf_mtf10_lower_bound_ge_5'])})" for m in g["methods"]]
    slp = g.get("slp_mtf10_upper_bound_below_their_lower_bounds")
    slp_erf = g.get("slp_erf_mtf10_upper_bound_below_their_lower_bounds")
    return (f"`bench/results/imaging_ct_seeds.json`: {_int(d['protons'])} protons per seed, seeds "
            f"{', '.join(str(s) for s in d['seeds'])} (every method on the same protons of a seed), {d['angles']} angles, "
            f"{d['pixel_mm']} mm pixels, scanner {d['scanner']}, commit {str(d.get('git_commit'))[:7]}, load average "
            f"{_load_str(d['load_average_start'])} at the start. Mean and Student-t 95 % CI over the seeds (FBP; "
            f"last column SART).\n\n"
            + _table(["path", "mean abs RSP error (%)", "largest insert error (%)", "MTF10 (lp/cm)",
                      "MTF10 erf fit (lp/cm)", "SART mean abs RSP error (%)"], rows)
            + f"\nGoals at the CI bounds (upper bound of the RSP error <= 0.5 %, lower bound of MTF10 >= 5 lp/cm): "
              f"{'; '.join(ok)}; SLP's MTF10 upper bound below their lower bounds: {yn(bool(slp))} "
              f"(erf fit {yn(bool(slp_erf))}).\n")


def section_imaging_scanner(root: Path) -> str:
    """Radiograph and CT per method on a non-ideal scanner's measurement, from ``imaging_*_silicon-strip.json``."""
    ct = _load(root, "bench/results/imaging_ct_silicon-strip.json")
    try:
        rad = _load(root, "bench/results/imaging_radiograph_silicon-strip.json")
    except Missing:
        rad = None
    rd = (rad or {}).get("depths", {}).get("100", {})
    rows = []
    for name, m in ct["methods"].items():
        e = m["fbp"]["bone_insert_edge"]
        r = rd.get("erf_fit_mtf10_lp_cm", {}).get(name)
        rows.append([name, f"{m['fbp']['mean_abs_rsp_error_percent']:.3f}", f"{e['mtf10_lp_cm']:.2f}",
                     f"{e['erf_fit_mtf10_lp_cm']:.2f}",
                     _mci({"mean": r["mean_ci95"][0], "ci95": r["mean_ci95"][1:]}) if r else "-"])
    rtxt = (f"; radiographs of `resolution_d100` binned at 100 mm: {_int(rad['protons'])} protons per seed, seeds "
            f"{', '.join(str(s) for s in rad['seeds'])}, erf-fit MTF10 mean [95 % CI]" if rad else "")
    return (f"`bench/results/imaging_ct_silicon-strip.json` (scanner {ct['scanner']}): CT of ctp404 from "
            f"{_int(ct['protons'])} protons, seed {ct['seed']}, {ct['angles']} angles, {ct['pixel_mm']} mm pixels, "
            f"FBP{rtxt}. Every method reads the scanner's measured entry/exit vectors and energy; `true` is the "
            f"Monte Carlo path.\n\n"
            + _table(["path", "CT mean abs RSP error (%)", "CT MTF10 (lp/cm)", "CT MTF10 erf fit (lp/cm)",
                      "radiograph MTF10 at 100 mm, erf fit (lp/cm)"], rows))


def section_voxel(root: Path) -> str:
    """Voxel vs slab simulator kernel, from ``bench/results/voxel.json``."""
    d = _load(root, "bench/results/voxel.json")
    rows = [[k, f"{v['median_s']:.2f}", f"{v['protons_per_s']:,.0f}".replace(",", " ")]
            for k, v in d["speed"].items()]
    ratios = "; ".join(f"{k.replace('_', ' ')}: {v:.2f}" for k, v in d.get("ratio", {}).items())
    return (f"`bench/results/voxel.json`: {_int(d['protons'])} protons, {d['repeats']} repeats, {d['threads']} "
            f"threads, load average {_load_str(d['load_average'])}.\n\n"
            + _table(["run", "median s", "protons/s"], rows) + (f"\nRatios: {ratios}.\n" if ratios else ""))


def section_streaming(root: Path) -> str:
    """Streaming reconstruction from ``bench/results/streaming.json`` and ``streaming_file_1e7.json``."""
    runs = []
    for rel in ("bench/results/streaming.json", "bench/results/streaming_file_1e7.json"):
        try:
            runs += [(rel, r) for r in _load(root, rel)["runs"]]
        except Missing:
            continue
    if not runs:
        raise Missing("bench/results/streaming.json")
    rows = [[f"`{Path(rel).name}`", r["kind"], r["method"], _int(r["n_tracks"]), _int(r["chunk_size"]),
             f"{r['seconds']:.1f}", f"{r['tracks_per_s'] / 1e3:,.0f} k".replace(",", " "), f"{r['peak_rss_MB']:.0f}"]
            for rel, r in runs]
    return _table(["file", "kind", "method", "tracks", "chunk", "seconds", "tracks/s", "peak RSS (MB)"], rows,
                  "lllrrrrr")


def section_simulator(root: Path) -> str:
    """One line from ``bench/results/simulator_1e6.json``."""
    d = _load(root, "bench/results/simulator_1e6.json")
    parts = [f"{p} {_int(round(d[p]['simulate_protons_per_s']))} protons/s ({_int(d['protons'])} in "
             f"{d[p]['seconds']:.1f} s, {_int(d[p]['kept'])} kept)" for p in ("em", "full") if p in d]
    return (f"- Simulator (`bench/results/simulator_1e6.json`, {d['planes']} planes, {d['threads']} threads, load "
            f"average {d['load_average_1min']:.1f}, warm numba cache: {not d.get('cold_cache')}): "
            f"{'; '.join(parts)}.\n")


def section_app_speed(root: Path) -> str:
    """App timings in Chromium from ``bench/results/app.json`` (``bench/bench_app.py``)."""
    d = _load(root, "bench/results/app.json")
    rows = [["Home", "-", ", ".join(f"{x['cut']}: {x['seconds']:.2f}" for x in d.get("home_cut_changes", []))]]
    rows += [[p["page"], f"{p['open_s']:.2f}", ", ".join(f"{x['cut']}: {x['seconds']:.2f}" for x in p["cut_changes"])]
             for p in d.get("pages", [])]
    return (f"`bench/results/app.json` (`bench/bench_app.py`, run started {d['started_utc']}, default data sets, "
            f"{d['n_boot']} bootstrap replicates, load average {_load_str(d['load_average'])} at the start, "
            f"{_load_str(d.get('load_average_end', []))} at the end on {d['cpu_count']} cores; {d['note']}). "
            f"{d['definition'][0].upper() + d['definition'][1:]}. {_first_evaluation(d)}\n\n"
            + _first_evaluation_comparison(root, d)
            + _table(["page", "open (s)", "re-render after the sidebar cut change to (s)"], rows, "lrl"))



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


#: the app benchmark's side runs: the plain `streamlit run app.py`, and the app before the first-evaluation work
APP_SIDE_RUNS = (("bench/results/app_no_warmup.json", "without the warm-up"),
                 ("bench/results/app_before_5d4da49.json", "the app before this work (commit 5d4da49)"))


def _first_evaluation_comparison(root: Path, d: dict) -> str:
    """Bullets: the first evaluation of each side run of :data:`APP_SIDE_RUNS` that exists, with its ratio."""
    lines = []
    for rel, what in APP_SIDE_RUNS:
        if not (root / rel).is_file():
            continue
        o = _load(root, rel)
        lo, hi = o["first_evaluation_range_s"]
        lines.append(f"- {what[0].upper() + what[1:]} (`{rel}`, launched as `{o['launch']}`, run started "
                     f"{o['started_utc']}): first evaluation median {o['first_evaluation_s']:.1f} s of "
                     f"{len(o['first_evaluation_samples'])} (range {lo:.1f}-{hi:.1f} s, server CPU "
                     f"{o['first_evaluation_cpu_s']:.1f} s); {o['first_evaluation_s'] / d['first_evaluation_s']:.1f}x "
                     f"the time above.")
    return "\n".join(lines) + ("\n\n" if lines else "")


def _hhmm(utc: str) -> str:
    """``HH:MM`` of an ISO UTC time stamp (``-`` when absent)."""
    return utc[11:16] if len(utc) >= 16 else "-"


def section_bench_latest_head(root: Path) -> str:
    """docs/performance.md: the line above the latest run's table (model, time, load)."""
    d = _load(root, SPEED_FILE)
    models = sorted({m["model"] for m in d["methods"].values() if "model" in m})
    end = d.get("load_average_end") or [float("nan")]
    return (f"Shipped model `{', '.join(models) or '-'}` ({_hhmm(d['started_utc'])}-{_hhmm(d.get('finished_utc', ''))}"
            f" UTC, load average {d['load_average'][0]:.1f} / {end[0]:.1f} at the start / end):\n")


def section_bench_latest_pwl(root: Path) -> str:
    """docs/performance.md: the ``ppnn-pwl`` tables of the latest run (regions, mixed cells, fallback, build)."""
    named = _pwl_row(_load(root, SPEED_FILE)["methods"])
    if named is None:
        raise Missing(f"{SPEED_FILE} with a piecewise-affine PPNN row (ppnn or ppnn-pwl)")
    name, m = named
    return (f"`{name}` (piecewise-affine) on this model: {m['n_regions']} linear regions on the grid, {m['n_mixed_cells']} of "
            f"{_int(int(m['grid']) ** 2)} coarse cells mixed, {100 * m['last_fallback_fraction']:.2f} % of the "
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
    d = _load(root, QUIET_FILE)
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
            + _table(["", "median s", "x memory bound (memset, 2 threads)", "x numba fill", "x numpy fill"], rows))


#: generated section name -> renderer (the result root -> markdown body)
SECTIONS: dict[str, Callable[[Path], str]] = {
    "speed": section_speed,
    "speed-figures": section_speed_figures,
    "peak-rss": section_peak_rss,
    "streaming": section_streaming,
    "simulator": section_simulator,
    "quality": section_quality,
    "validation": section_validation,
    "dist": section_dist,
    "scanner": section_scanner,
    "gate-import": section_gate_import,
    "imaging-ct": section_imaging_ct,
    "imaging-ct-seeds": section_imaging_ct_seeds,
    "imaging-scanner": section_imaging_scanner,
    "voxel": section_voxel,
    "app-speed": section_app_speed,
    "bench-latest": section_bench_run("bench/results/latest.json"),
    "bench-standin": section_bench_run("bench/results/bench_1600000_standin_model.json"),
    "bench-latest-head": section_bench_latest_head,
    "bench-latest-pwl": section_bench_latest_pwl,
    "bench-quiet": section_bench_quiet,
}


def render_section(name: str, root: Path) -> str:
    """The body of section ``name`` (a line saying so when its file is absent)."""
    try:
        return SECTIONS[name](root)
    except Missing as exc:
        return f"_(`{exc.args[0]}` is absent: section `{name}` not generated.)_\n"


def render(text: str, root: Path) -> str:
    """``text`` with every known generated section rewritten from the files under ``root``."""
    def sub(m: re.Match) -> str:
        name = m.group("name")
        if name not in SECTIONS:
            return m.group(0)
        return m.group(1) + render_section(name, root) + m.group(4)
    return MARKER.sub(sub, text)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", type=Path, default=ROOT, help="where bench/results and docs/quality.json are")
    ap.add_argument("--check", action="store_true", help="write nothing; exit 1 if a file is out of date")
    ap.add_argument("files", nargs="*", type=Path, help=f"markdown files (default: {', '.join(TARGETS)})")
    args = ap.parse_args(argv)
    files = args.files or [args.root / t for t in TARGETS]
    stale = []
    for f in files:
        if not f.is_file():
            print(f"{f}: no such file", file=sys.stderr)
            return 2
        text = f.read_text(encoding="utf-8")  # re-read right before writing: others edit the prose
        new = render(text, args.root)
        if new != text:
            stale.append(f)
            if not args.check:
                write_text_atomic(f, new)
    for f in stale:
        print(f"{'out of date' if args.check else 'rewrote'}: {f}")
    return 1 if (args.check and stale) else 0


if __name__ == "__main__":
    raise SystemExit(main())
