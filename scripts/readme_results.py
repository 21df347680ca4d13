"""Result sections of the docs generator (``scripts/readme_tables.py``): accuracy, physics, imaging, scans.

Each ``section_*`` function takes the repository root and returns the Markdown body
of one generated section; :data:`RESULT_SECTIONS` maps section names to them.  The
numbers come from ``docs/quality.json`` (``scripts/quality.py --json``),
``docs/validation.json`` (``ppnn validate-physics --json``), ``docs/reproduction.json``
(``scripts/write_reproduction.py``) and ``bench/results/*.json``; a missing file
raises :class:`readme_format.Missing`.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
from readme_format import Missing, fmt_int, fmt_load_average, fmt_mean_ci, fmt_sig, load_result, md_table

__all__ = ["QUALITY_FILE", "VALIDATION_FILE", "REPRODUCTION_FILE", "RESULT_SECTIONS", "section_quality",
           "section_validation", "section_reproduction", "section_headline", "section_dist", "section_scanner",
           "section_gate_import", "section_imaging_ct", "section_imaging_ct_seeds", "section_imaging_scanner",
           "section_imaging_air", "section_voxel", "section_dose", "section_dose_answer",
           "section_dose_headline", "section_dose_air", "section_dose_air_answer"]

# ---------------------------------------------------------------- quality
QUALITY_FILE = "docs/quality.json"


def section_quality(root: Path) -> str:
    """README quality table from ``docs/quality.json`` (``scripts/quality.py --json``)."""
    rows = []
    try:
        seg = load_result(root, SEGMENT_FILE)
    except Missing:
        seg = {"cases": []}
    for r in load_result(root, QUALITY_FILE):
        cut = "none" if r["cut_sigma"] is None else f"{r['cut_sigma']} sigma"
        rows.append([r["dataset"], r["model"], cut, f"{100 * r['fraction_kept']:.1f} %",
                     f"{r['mlp_mean_rmse_mm']:.4f}", f"{r['ppnn_mean_rmse_mm']:.4f}",
                     f"{r['ratio_min_10_190']:.3f}..{r['ratio_max_10_190']:.3f}",
                     f"{r['mlp_peak_rmse_mm']:.3f} @ {r['mlp_peak_depth_mm']:.0f}",
                     f"{r['reduction_percent_at_150mm']:.1f} %", f"{r['reduction_percent_mean']:.1f} %"])
    srcs = sorted({str(r.get("mlp_coefficients_source")) for r in load_result(root, QUALITY_FILE)})
    tab = md_table(["data set", "PPNN model", "cut", "tracks kept", "MLP mean RMSE (mm)", "PPNN mean RMSE (mm)",
                  "PPNN/MLP at 10-190 mm (min..max)", "MLP peak (mm @ depth)", "reduction at 150 mm",
                  "mean reduction"], rows, "lllrrrrrrr")
    return tab + f"\nMLP coefficients (`mlp_coefficients_source` in `{QUALITY_FILE}`): {'; '.join(srcs)}.\n"


VALIDATION_FILE = "docs/validation.json"


def section_validation(root: Path) -> str:
    """README physics-validation table from ``docs/validation.json`` (``ppnn validate-physics --json``)."""
    d = load_result(root, VALIDATION_FILE)
    rows = [[f"{c['group']}: {c['quantity']}", f"{fmt_sig(c['simulated'], 4)} {c['unit']}",
             f"{c['reference']} {c['unit']}" if c["unit"] not in str(c["reference"]) else c["reference"],
             c["tolerance"] or "-", "PASS" if c["passed"] else "FAIL", c.get("source", "")] for c in d["checks"]]
    n_pass = sum(c["passed"] for c in d["checks"])
    head = (f"`{VALIDATION_FILE}` (`ppnn validate-physics --protons {d['n_protons']} --json`, seed {d['seed']}, "
            f"{d['seconds']:.0f} s): {n_pass}/{len(d['checks'])} checks pass.\n\n")
    return head + md_table(["quantity", "simulated", "reference", "tolerance", "result", "source"], rows, "llllll")


# ---------------------------------------------------------------- other benchmarks
def section_dist(root: Path) -> str:
    """Dask scan figures from ``bench/results/dist.json``."""
    d = load_result(root, "bench/results/dist.json")
    rows = []
    for stage, unit in (("simulate", "protons_per_s_per_worker"), ("reconstruct_bin", "tracks_per_s_per_worker")):
        for w, v in d[stage].items():
            if isinstance(v, dict) and unit in v:
                rows.append([stage, w.split("_")[0], f"{v[unit]:,.0f}".replace(",", " "),
                             f"{v['fit']['fixed_s']:.1f}"])
    tab = md_table(["stage", "workers", "per worker /s (fitted)", "fixed cost (s)"], rows)
    jobs = "; ".join(f"{fmt_int(v['protons'])} protons in {v['seconds']:.0f} s ({fmt_int(round(v['protons_per_s']))}/s, "
                     f"sum of peak RSS {v['peak_rss_MB']['sum_of_peaks_MB']:.0f} MB)"
                     for v in d.get("long_job", {}).values())
    m = d["machine"]
    return (f"`bench/results/dist.json` ({m.get('cores')} cores, load average {fmt_load_average(m['load_average_start'])} "
            f"at the start, {fmt_load_average(m.get('load_average_end', []))} at the end; {m.get('gpu', '')}):\n\n" + tab
            + (f"\nWhole scans: {jobs}.\n" if jobs else ""))


def section_scanner(root: Path) -> str:
    """Simulator with a scanner model, from ``bench/results/scanner.json``."""
    d = load_result(root, "bench/results/scanner.json")
    rows = [[phys, sc, f"{v['protons_per_s']:,.0f}".replace(",", " "), f"{v['ratio_to_none']:.2f}",
             f"{v['cpu_ratio_to_none']:.2f}"]
            for phys, per in d["physics"].items() for sc, v in per.items()]
    return (f"`bench/results/scanner.json`: {fmt_int(d['protons'])} protons, {d['energy_MeV']:.0f} MeV, {d['phantom']}, "
            f"{d['planes']} planes, {d['threads']} threads, best of {d['repeats']}, load average "
            f"{d['load_average_1min']:.1f}; goal: {d['goal']} (met on CPU time: {d.get('goal_met_cpu')}).\n\n"
            + md_table(["physics", "scanner", "protons/s", "wall x no scanner", "CPU x no scanner"], rows, "llrrr"))


def section_gate_import(root: Path) -> str:
    """GATE ROOT import speed from ``bench/results/gate_import_20000.json``."""
    d = load_result(root, "bench/results/gate_import_20000.json")
    rows = [[k, f"{v['root_MB']:.1f}", f"{v['seconds']:.2f}", f"{v['events_per_s']:,.0f}".replace(",", " ")]
            for k, v in d.items() if isinstance(v, dict) and "events_per_s" in v]
    return (f"`bench/results/gate_import_20000.json`: {fmt_int(d['events'])} events, load average "
            f"{d['load_average']:.1f}, peak RSS {d['peak_rss_MB']['VmHWM_MB']:.0f} MB.\n\n"
            + md_table(["layout", "ROOT MB", "seconds", "events/s"], rows))


def section_imaging_ct(root: Path) -> str:
    """Proton CT of the phantom per path method, from ``bench/results/imaging_ct.json``."""
    d = load_result(root, "bench/results/imaging_ct.json")
    rows = []
    for name, m in d["methods"].items():
        rows.append([name, f"{fmt_int(m['protons_kept'])} / {fmt_int(m['protons_simulated'])}",
                     *(f"{m[k]['mean_abs_rsp_error_percent']:.3f}" if k in m else "-"
                       for k in ("fbp", "fbp_central", "sart")),
                     f"{m['times']['path_time_s']:.0f}"])
    any_m = next(iter(d["methods"].values()))
    return (f"`bench/results/imaging_ct.json`: {any_m['n_angles']} angles, {any_m['pixel_mm']} mm pixels; mean "
            f"absolute RSP error of the inserts (%).\n\n"
            + md_table(["path", "protons kept / simulated", "FBP", "FBP (central)", "SART", "path time (s)"], rows))


def section_imaging_ct_seeds(root: Path) -> str:
    """CT figures of merit over independent seeds, from ``bench/results/imaging_ct_seeds.json``."""
    d = load_result(root, "bench/results/imaging_ct_seeds.json")
    rows = []
    for name, m in d["summary"].items():
        f = m["fbp"]
        ins = f["insert_error_percent"]
        worst = max(ins, key=lambda k: abs(ins[k]["mean"]))
        rows.append([name, fmt_mean_ci(f["mean_abs_rsp_error_percent"], 3), f"{worst} {fmt_mean_ci(ins[worst])}",
                     fmt_mean_ci(f["mtf10_lp_cm"]), fmt_mean_ci(f["erf_fit_mtf10_lp_cm"]), fmt_mean_ci(m["sart"]["mean_abs_rsp_error_percent"], 3)])
    g = d["goals"]
    def yn(v: bool) -> str:
        return "yes" if v else "no"

    ok = [f"{m}: RSP {yn(g[m]['rsp_error_upper_bound_le_0_5'])}, MTF10 {yn(g[m]['mtf10_lower_bound_ge_5'])} "
          f"(erf fit {yn(g[m]['erf_mtf10_lower_bound_ge_5'])})" for m in g["methods"]]
    slp = g.get("slp_mtf10_upper_bound_below_their_lower_bounds")
    slp_erf = g.get("slp_erf_mtf10_upper_bound_below_their_lower_bounds")
    return (f"`bench/results/imaging_ct_seeds.json`: {fmt_int(d['protons'])} protons per seed, seeds "
            f"{', '.join(str(s) for s in d['seeds'])} (every method on the same protons of a seed), {d['angles']} angles, "
            f"{d['pixel_mm']} mm pixels, scanner {d['scanner']}, commit {str(d.get('git_commit'))[:7]}, load average "
            f"{fmt_load_average(d['load_average_start'])} at the start. Mean and Student-t 95 % CI over the seeds (FBP; "
            f"last column SART).\n\n"
            + md_table(["path", "mean abs RSP error (%)", "largest insert error (%)", "MTF10 (lp/cm)",
                      "MTF10 erf fit (lp/cm)", "SART mean abs RSP error (%)"], rows)
            + f"\nGoals at the CI bounds (upper bound of the RSP error <= 0.5 %, lower bound of MTF10 >= 5 lp/cm): "
              f"{'; '.join(ok)}; SLP's MTF10 upper bound below their lower bounds: {yn(bool(slp))} "
              f"(erf fit {yn(bool(slp_erf))}).\n")


def section_imaging_scanner(root: Path) -> str:
    """Radiograph and CT per method on a non-ideal scanner's measurement, from ``imaging_*_silicon-strip.json``."""
    ct = load_result(root, "bench/results/imaging_ct_silicon-strip.json")
    try:
        rad = load_result(root, "bench/results/imaging_radiograph_silicon-strip.json")
    except Missing:
        rad = None
    rd = (rad or {}).get("depths", {}).get("100", {})
    rows = []
    for name, m in ct["methods"].items():
        e = m["fbp"]["bone_insert_edge"]
        r = rd.get("erf_fit_mtf10_lp_cm", {}).get(name)
        rows.append([name, f"{m['fbp']['mean_abs_rsp_error_percent']:.3f}", f"{e['mtf10_lp_cm']:.2f}",
                     f"{e['erf_fit_mtf10_lp_cm']:.2f}",
                     fmt_mean_ci({"mean": r["mean_ci95"][0], "ci95": r["mean_ci95"][1:]}) if r else "-"])
    rtxt = (f"; radiographs of `resolution_d100` binned at 100 mm: {fmt_int(rad['protons'])} protons per seed, seeds "
            f"{', '.join(str(s) for s in rad['seeds'])}, erf-fit MTF10 mean [95 % CI]" if rad else "")
    return (f"`bench/results/imaging_ct_silicon-strip.json` (scanner {ct['scanner']}): CT of ctp404 from "
            f"{fmt_int(ct['protons'])} protons, seed {ct['seed']}, {ct['angles']} angles, {ct['pixel_mm']} mm pixels, "
            f"FBP{rtxt}. Every method reads the scanner's measured entry/exit vectors and energy; `true` is the "
            f"Monte Carlo path.\n\n"
            + md_table(["path", "CT mean abs RSP error (%)", "CT MTF10 (lp/cm)", "CT MTF10 erf fit (lp/cm)",
                      "radiograph MTF10 at 100 mm, erf fit (lp/cm)"], rows))


AIR_FILE = "bench/results/imaging_air.json"
#: the rods shown per column of the spiral-rods table (their distance from the axis: 4 mm x index; rods 00 and 01,
#: 4 mm apart, lie in each other's 5 mm fit window, so neither is shown, though both count in the median)
AIR_RODS: tuple[str, ...] = ("02", "05", "10", "15", "20", "24")


def _air_ci(d: dict, nd: int = 2) -> str:
    """``mean [low, high]`` as :func:`_ci_or_dash`, and a dash for a NaN mean (no rod fit stood in any seed)."""
    m = d.get("mean")
    return "-" if m is None or m != m else _ci_or_dash(d, nd)


def _air_keys(methods: dict, order: list[str]) -> list[str]:
    """The method keys in table order: as ``order`` (the run's methods), each without then with the hull (a method
    run with the hull only, the learned path, where its key first comes)."""
    base = list(dict.fromkeys(m.removesuffix("+hull") for m in order))
    return sorted(methods, key=lambda k: (base.index(k.removesuffix("+hull")), k.endswith("+hull")))


def _air_goals(d: dict) -> str:
    """The goal sentences of ``imaging_air.json``: ctp404-air's RSP error with the MLP and the learned path, both
    with the hull; where the learned path's rod MTF10 lies above the MLP's (non-overlapping CIs), and the true
    path's median beside it."""
    g, out = d["goals"], []
    rsp = [f"{name} {'met' if g[f'ctp404-air_{m}_rsp_error_upper_bound_le_0_5'] else 'not met'} (upper bound "
           f"{g[k]:.3f} %)" for m, k, name in (("mlp+hull", "upper_bound_percent", "MLP with the hull"),
                                              ("ppnn-plus+hull", "ppnn-plus+hull_upper_bound_percent",
                                               "the learned path with the hull"))
           if g.get(k) is not None and g[k] == g[k]]
    if rsp:
        out.append(f"Goal (ctp404-air, upper 95 % bound of the mean absolute RSP error <= 0.5 %): {'; '.join(rsp)}.")
    key = "spiral-rods_ppnn-plus+hull"
    if f"{key}_mtf10_above_mlp+hull" in g:
        sp = d["summary"]["spiral-rods"]["methods"]
        where = ["the median over the rods"] if g[f"{key}_median_mtf10_above_mlp+hull"] else []
        where += [f"r {r:g} mm" for r in g[f"{key}_above_at_r_axis_mm"]]
        below = ", ".join(f"r {r:g} mm" for r in g[f"{key}_below_at_r_axis_mm"])
        med = {k: _air_ci(sp[k]["median_mtf10_lp_cm"]) for k in ("ppnn-plus+hull", "mlp+hull", "true")}
        out.append("Goal (spiral-rods, the learned path's MTF10 above the MLP's, both with the hull, non-overlapping "
                   f"95 % CIs): {'met at ' + ', '.join(where) if where else 'not met anywhere'}; the MLP's above at "
                   f"{below or 'no rod'}. Median over the rods: learned {med['ppnn-plus+hull']}, MLP "
                   f"{med['mlp+hull']}, the true path (the bound) {med['true']} lp/cm; learned minus MLP, paired "
                   f"(same seed): {_air_ci(sp['ppnn-plus+hull'].get('minus_mlp_median_mtf10_lp_cm', {}))} lp/cm.")
    return " ".join(out) + (" " if out else "")


def _air_merges(d: dict) -> str:
    """The later runs merged into ``imaging_air.json`` (``bench_imaging.py air --merge``), one sentence each."""
    out = []
    for m in d.get("merges", []):
        checks = [x["recomputed_equal"]["true"] for v in d["per_seed"].values() for rec in v.values()
                  for x in rec.get("merges", []) if x["methods"] == m["methods"]]
        same = bool(checks) and all(checks)
        out.append(f"{', '.join(f'`{k}`' for k in m['methods'])}: a later run of the same seeds merged in (commit "
                   f"{str(m.get('git_commit'))[:7]}, load average {fmt_load_average(m['load_average_start'])} at the "
                   f"start, {m['wall_time_total_s'] / 60:.0f} min{'' if m.get('complete') else ', not complete'}); "
                   f"its true-path figures equal the first run's: {'yes' if same else 'no'}. ")
    return "".join(out)


def section_imaging_air(root: Path) -> str:
    """CT of objects in air with and without the hull, over seeds, from ``bench/results/imaging_air.json``."""
    d = load_result(root, AIR_FILE)
    s, parts = d["summary"], []
    head = next(iter(d["per_seed"].values()))
    if "ctp404-air" in s:
        ms = s["ctp404-air"]["methods"]
        rows = []
        for k in _air_keys(ms, d['methods']):
            ins = ms[k]["insert_error_percent"]
            worst = max(ins, key=lambda i: abs(ins[i]["mean"]))
            rows.append([k, _air_ci(ms[k]["mean_abs_rsp_error_percent"], 3), f"{worst} {_air_ci(ins[worst])}"])
        parts.append("**ctp404-air** (mean absolute RSP error of the six inserts):\n\n"
                     + md_table(["path", "mean abs RSP error (%)", "largest insert error (%)"], rows))
    if "spiral-rods" in s:
        sp = s["spiral-rods"]
        ms = {**{k: sp["methods"][k] for k in _air_keys(sp['methods'], d['methods'])}, "truth image": {"rods": sp["truth_rods"]}}
        radii = {r["rod"]: r["r_axis_mm"] for r in sp["truth_rods"]}
        rows = []
        for k, m in ms.items():
            by = {r["rod"]: r["mtf10_lp_cm"] for r in m["rods"]}
            bad = sum(r["fits_at_bound"] for r in m["rods"])
            rows.append([k, *(_air_ci(by[r], 1) for r in AIR_RODS if r in by),
                         _air_ci(m["median_mtf10_lp_cm"], 2) if "median_mtf10_lp_cm" in m else "-",
                         _air_ci(m["hull_gain_median_mtf10_lp_cm"], 2) if "hull_gain_median_mtf10_lp_cm" in m else "-",
                         str(bad)])
        parts.append("**spiral-rods** (MTF10 in lp/cm of the Gaussian blur fitted to each 1 mm Al rod, by its distance "
                     "from the axis; the truth image: the pixels' own blur; a fit stopped at a bound is left out and "
                     "counted):\n\n"
                     + md_table(["path", *(f"r {radii[r]:g} mm" for r in AIR_RODS if r in radii),
                                 f"median over the {len(radii)} rods", "hull gain in the median (paired)",
                                 "fits at a bound"], rows))
    if "forbild-head" in s:
        ms = s["forbild-head"]["methods"]
        rows = [[k, *(_air_ci(ms[k]["rois"][roi][f]) for roi in ("brain", "skull")
                      for f in ("error_percent", "mean_abs_error_percent"))] for k in _air_keys(ms, d['methods'])]
        fig = d.get("head_error_figure")
        parts.append(f"**forbild-head** at {d['phantoms']['forbild-head']['energy_MeV']:g} MeV, "
                     f"{d['head_pixel_mm']:g} mm pixels (RSP error in the brain and the skull away from their edges: "
                     f"of the ROI mean, and the mean of each pixel's absolute error){'; error maps: `' + fig + '`' if fig else ''}:"
                     "\n\n" + md_table(["path", "brain error (%)", "brain mean abs error (%)", "skull error (%)",
                                           "skull mean abs error (%)"], rows))
    goal = _air_goals(d)
    same = all(r["same_protons_checked"] for v in d["per_seed"].values() for r in v.values())
    coeffs = "; ".join(f"{n}: {r['mlp_coefficients']}" for n, r in head.items())
    return (f"`{AIR_FILE}`: {fmt_int(d['protons'])} protons per scan, {d['angles']} angles, {d['pixel_mm']:g} mm "
            f"pixels, {d['physics']} physics, scanner {d['scanner']}, seeds {', '.join(str(x) for x in d['seeds_done'])}"
            f"{'' if d['complete'] else ' (run not complete)'}, commit {str(d.get('git_commit'))[:7]}, load average "
            f"{fmt_load_average(d['load_average_start'])} at the start, {d['wall_time_total_s'] / 60:.0f} min in all. "
            f"Per seed and phantom one set of protons, reconstructed (FBP) with the hull (`+hull`) and without; "
            f"the two runs' true-path images equal: {'yes' if same else 'no'}. {_air_merges(d)}MLP coefficients: "
            f"{coeffs}. "
            f"Mean and Student-t 95 % CI over the seeds.\n\n" + "\n".join(parts)
            + f"\n{goal}The {d['learned_path']}.\n")


def section_voxel(root: Path) -> str:
    """Voxel vs slab simulator kernel, from ``bench/results/voxel.json``."""
    d = load_result(root, "bench/results/voxel.json")
    rows = [[k, f"{v['median_s']:.2f}", f"{v['protons_per_s']:,.0f}".replace(",", " ")]
            for k, v in d["speed"].items()]
    ratios = "; ".join(f"{k.replace('_', ' ')}: {v:.2f}" for k, v in d.get("ratio", {}).items())
    return (f"`bench/results/voxel.json`: {fmt_int(d['protons'])} protons, {d['repeats']} repeats, {d['threads']} "
            f"threads, load average {fmt_load_average(d['load_average'])}.\n\n"
            + md_table(["run", "median s", "protons/s"], rows) + (f"\nRatios: {ratios}.\n" if ratios else ""))


# ---------------------------------------------------------------- the study's claims beside ours
REPRODUCTION_FILE = "docs/reproduction.json"


def section_reproduction(root: Path) -> str:
    """The reproduction table (each claim of the study under four cut definitions) from ``docs/reproduction.json``."""
    import pandas as pd  # heavy: only when this section is rendered

    from ppnn.analysis.reproduction_table import reproduction_markdown
    from ppnn.eval.reproduction import REPRODUCTION_COLUMNS

    result = load_result(root, REPRODUCTION_FILE)
    table = pd.DataFrame(result["rows"], columns=REPRODUCTION_COLUMNS)
    table = table.astype({"value": float, "ci_lo": float, "ci_hi": float})
    meta = result["meta"]
    sets = ", ".join(f"{k} {v['n_tracks']:,} tracks (PPNN {v['model']})" for k, v in meta["inputs"].items())
    return (
        "Each quantitative claim of the study beside our number under the four cut definitions "
        "(`--cut-sigma core|rms` x `--cut-vars all|study`: sigma of the fitted core Gaussian or the "
        "standard deviation of the whole distribution; the exit energy and both angles, or the exit energy "
        "and the angle of the projection evaluated). Brackets: "
        f"{100 * meta['ci']:g} % intervals (paired Poisson bootstrap over tracks, {meta['n_boot']} replicates, "
        f"seed {meta['seed']}; the fit's standard error for the sigma of dtheta; the extreme repeats "
        "for the speed ratios). Fractions are of the x and y projections pooled.\n\n"
        + reproduction_markdown(table, result["sentence"]).rstrip() + "\n\n"
        + f"Data: {sets}; speed from `{meta['bench']}`. Raw numbers: `{REPRODUCTION_FILE}`.\n")


#: the data set / model pairs of the study (the README's headline rows) and the cuts shown there
HEADLINE_PAIRS: tuple[tuple[str, str], ...] = (("water200_em", "ppnn-water200-full"),
                                               ("water200_full", "ppnn-water200-full"),
                                               ("water230_full", "ppnn-water230-full"),
                                               ("slab230_full", "ppnn-water230-full"))
HEADLINE_CUTS: tuple[int | None, ...] = (None, 3)


def section_headline(root: Path) -> str:
    """README: mean RMSE of MLP and PPNN on the study's four set-ups, no cut and 3 sigma, from ``docs/quality.json``."""
    rows = []
    try:
        seg = load_result(root, SEGMENT_FILE)
    except Missing:
        seg = {"cases": []}
    for r in load_result(root, QUALITY_FILE):
        if (r["dataset"], r["model"]) in HEADLINE_PAIRS and r["cut_sigma"] in HEADLINE_CUTS:
            cut = "none" if r["cut_sigma"] is None else f"{r['cut_sigma']} sigma"
            rows.append([r["dataset"], cut, f"{100 * r['fraction_kept']:.1f} %", f"{r['mlp_mean_rmse_mm']:.3f}",
                         f"{r['ppnn_mean_rmse_mm']:.3f}", f"{r['reduction_percent_mean']:.1f} %",
                         f"{r['reduction_percent_at_150mm']:.1f} %"])
    for c in seg["cases"]:
        if c["kind"] != "object in air":
            continue
        for cut, key, kept in (("none", "", 1.0), ("3 sigma", "_cut", sum(c["samples_cut"]) / sum(c["samples"]))):
            m, n = np.mean(c["rmse_mm"]["mlp" + key]), np.mean(c["rmse_mm"]["learned" + key])
            rows.append([f"{c['case']} in air, hull", cut, f"{100 * kept:.1f} %", f"{m:.3f}", f"{n:.3f} (learned)",
                         f"{100 * (1 - n / m):.1f} %", "-"])
    tab = md_table(["data set", "cut", "tracks kept", "MLP mean RMSE (mm)", "PPNN mean RMSE (mm)",
                    "mean reduction", "reduction at 150 mm"], rows, "llrrrrr")
    try:
        val = load_result(root, VALIDATION_FILE)
        n_pass = sum(c["passed"] for c in val["checks"])
        val_line = f" The simulator passes {n_pass} of {len(val['checks'])} physics checks (`{VALIDATION_FILE}`)."
    except Missing:
        val_line = ""
    text = (f"`{QUALITY_FILE}`: the study's PPNN and MLP on the default evaluation sets (about 300 000 tracks "
            f"each, x and y pooled), without a cut and with a 3 sigma cut on the exit energy and angles."
            f"{val_line}" + (f" Objects in air (`{SEGMENT_FILE}`, 200 MeV, full physics, held-out seeds): the MLP and "
                             f"the learned path for any object (`{seg['model']}`) on each proton's hull segment; "
                             f"other thicknesses in [docs/imaging.md](docs/imaging.md)." if seg["cases"] else "")
            + _images_sentence(root) + "\n\n" + tab)
    return text


def _images_sentence(root: Path) -> str:
    """One sentence on the images of objects in air (``imaging_air.json``) and the 3-D volumes
    (``volume.json``), each where its file is present: mean and 95 % CI over the seeds."""
    out = ""
    try:
        air = load_result(root, AIR_FILE)["summary"]
        ins, rods = air["ctp404-air"]["methods"], air["spiral-rods"]["methods"]
        out += (" Images in air (`" + AIR_FILE + "`, 3 seeds, slice FBP on the known hull): ctp404-air mean |RSP error| "
                f"over the inserts MLP {fmt_mean_ci(ins['mlp+hull']['mean_abs_rsp_error_percent'])} %, learned path "
                f"{fmt_mean_ci(ins['ppnn-plus+hull']['mean_abs_rsp_error_percent'])} %; spiral rods' median MTF10 MLP "
                f"{rods['mlp+hull']['median_mtf10_lp_cm']['mean']:.2f}, learned "
                f"{rods['ppnn-plus+hull']['median_mtf10_lp_cm']['mean']:.2f}, true path "
                f"{rods['true']['median_mtf10_lp_cm']['mean']:.2f} lp/cm.")
    except (Missing, KeyError):
        pass
    try:
        d = load_result(root, "bench/results/volume.json")
        cone, head = d["summary"]["module"]["cone"], d["summary"]["head"]
        run = d["head"]["runs"].get(str(10**8))
        if run is not None:  # the 10^8-proton volume as run, else its prediction
            head_text = (f"the FORBILD head from 10^8 protons took {run['process_seconds'] / 60:.0f} min end to end "
                         f"on 2 Dask workers here, peak memory {run['peak_rss_MB']['sum_of_peaks_MB'] / 1024:.1f} GB")
        else:
            peak = max(head["peak_rss_sum_MB"].values()) / 1024
            head_text = (f"the FORBILD head from 10^8 protons predicted {head['predicted_1e8_min']:.0f} min end to "
                         f"end on 2 Dask workers here, peak memory {peak:.1f} GB")
        out += (" 3-D cone-beam volumes (`bench/results/volume.json`, RTK FDK, source 1000 mm): ctp404-3d central "
                f"slice MLP {fmt_mean_ci(cone['mlp']['mean_abs_rsp_error_percent'])} %, learned path "
                f"{fmt_mean_ci(cone['ppnn-plus']['mean_abs_rsp_error_percent'])} %; {head_text}.")
    except (Missing, KeyError):
        pass
    return out


# ---------------------------------------------------------------- the learned path for any object
SEGMENT_FILE = "bench/results/segment_path.json"


def _segment_rows(d: dict) -> list[list[str]]:
    rows = []
    for c in d["cases"]:
        r = c["rmse_mm"]
        mid = len(r["mlp"]) // 2
        rows.append([c["case"], f"{r['mlp'][mid]:.3f} / {r['learned'][mid]:.3f}",
                     f"{c['mean_ratio']:.3f} ({c['worst_ratio']:.3f})",
                     f"{c['mean_ratio_cut']:.3f} ({c['worst_ratio_cut']:.3f})", f"{100 * c['coverage_1sigma']:.1f} %"])
    return rows


def section_segment_path(root: Path) -> str:
    """The learned path for any object against the MLP on the same segments, from ``bench/results/segment_path.json``."""
    d = load_result(root, SEGMENT_FILE)
    met = {k: [c["case"] for c in d["cases"] if not c[k]] for k in ("goal_no_cut_met", "goal_cut_met",
                                                                     "coverage_goal_met")}
    tab = md_table(["case", "RMSE at mid-depth, MLP / learned (mm)", "learned / MLP, mean (worst depth), no cut",
                    "same, 3 sigma cuts", "+-1 sigma coverage"], _segment_rows(d), "lrrrr")
    lines = [f"`{SEGMENT_FILE}`: model `{d['model']}`, {d['physics']} physics, {d['energy_MeV']:g} MeV, seeds "
             f"{', '.join(str(s) for s in d['seeds'])} (never trained on); {d['protons_per_water_case']} protons per "
             f"water case and seed, {d['protons_per_object_case']} per object in air over {d['angles']} angles; RMSE "
             f"against the Monte Carlo inside each proton's segment, pooled over the seeds.\n", tab,
             "Goals not met: " + "; ".join(f"{k.replace('_met', '').replace('_', ' ')}: {', '.join(v) or 'none'}"
                                            for k, v in met.items()) + "."]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------- dose
DOSE_FILE = "bench/results/dose.json"


def _ci_or_dash(d: dict, nd: int = 2) -> str:
    """``mean [low, high]``; a dash for an infinite or missing mean, ``mean`` alone without a CI."""
    m, (lo, hi) = d.get("mean"), d.get("ci95", (None, None))
    if m is None:
        return "-"
    if lo is None or hi is None or lo != lo or hi != hi:
        return f"{m:.{nd}f}"
    return fmt_mean_ci(d, nd)


DOSE_AIR_FILE = "bench/results/dose_ctp404-air.json"


def section_dose_air(root: Path) -> str:
    """The equal-dose benchmark of the CTP404 module in air (the paths on its known hull)."""
    return section_dose(root, DOSE_AIR_FILE)


def section_dose_air_answer(root: Path) -> str:
    """The answer sentence of the CTP404 module in air."""
    return load_result(root, DOSE_AIR_FILE)["answer"] + "\n"


def section_dose(root: Path, rel: str = DOSE_FILE) -> str:
    """The equal-dose benchmark's headline table, from ``bench/results/dose.json`` (``bench/bench_dose.py``)."""
    d = load_result(root, rel)
    s, first = d["summary"], d["series"][0]
    rows = []
    for r in s["rows"]:
        flag = "not reachable" if not r["reachable"] else "extrapolated" if r["extrapolated"] else ""
        rows.append([r["method"], r["policy"], _ci_or_dash(r["dose_needed_mGy"]), _ci_or_dash(r["dose_change_percent"], 1),
                     _ci_or_dash(r["mtf10_lp_cm"]), _ci_or_dash(r["smoothing_mm"]), _ci_or_dash(r["kept_fraction"], 3),
                     _ci_or_dash(r["mean_abs_rsp_error_percent"]), _ci_or_dash(r["noise_exponent"]), flag])
    counts = ", ".join(fmt_int(c) for c in first["counts"])
    hull = (first.get("config") or {}).get("hull") or first.get("hull")
    return (f"`{rel}`: phantom {first['phantom']}{'' if not hull or hull == 'none' else f' (paths on its {hull} hull)'}, {first['energy_MeV']:g} MeV, {first['physics']} physics, "
            f"{first['angles']} angles, {first['pixel_mm']:g} mm pixels; one scan of {fmt_int(first['protons'])} protons "
            f"per seed (seeds {', '.join(str(x['seed']) for x in d['series'])}; full-scan mean dose "
            f"{first['dose_mean_mGy']:.3f} mGy), images from nested random subsets of {counts} protons. Needed dose: "
            f"RSP noise (std in a {first['noise_roi_mm']:g} mm disc at the centre) at most "
            f"{s['target_noise_percent']:g} % after the Gaussian smoothing that brings the edge of the insert of "
            f"{first.get('edge_material', 'G4_BONE_CORTICAL_ICRP')} to MTF10 "
            f"{s['target_mtf10_lp_cm']:g} lp/cm. Change against {s['reference'][0]} x {s['reference'][1]}, paired by "
            f"seed. Mean and Student-t 95 % CI over the seeds.\n\n"
            + md_table(["path", "policy", "dose needed (mGy)", "change (%)", "native MTF10 (lp/cm)", "smoothing (mm)",
                        "kept fraction", "mean abs RSP error (%)", "noise-dose slope", "note"], rows, "ll" + "r" * 7 + "l"))


def section_dose_headline(root: Path) -> str:
    """README's short dose table: per path its best realistic policy (least dose), the reference and the bound."""
    d = load_result(root, DOSE_FILE)
    s = d["summary"]
    ref = tuple(s["reference"])
    rows, seen = [], []
    for r in sorted(s["rows"], key=lambda r: (r["dose_needed_mGy"]["mean"] is None, r["dose_needed_mGy"]["mean"] or 0)):
        ok = r["realistic"] or r["method"] == "true"
        if (r["method"], r["policy"]) == ref or (ok and r["method"] not in seen and r["reachable"]):
            seen.append(r["method"])
            rows.append([r["method"], r["policy"], _ci_or_dash(r["dose_needed_mGy"]),
                         _ci_or_dash(r["dose_change_percent"], 1), _ci_or_dash(r["mtf10_lp_cm"])])
    return (f"Per path its least-dose policy (the true path: any policy, a bound), mean and 95 % CI over seeds "
            f"{', '.join(str(x['seed']) for x in d['series'])}; `{DOSE_FILE}`.\n\n"
            + md_table(["path", "policy", "dose for 1 % noise at MTF10 5 lp/cm (mGy)", "change vs MLP sigma-3 (%)",
                        "native MTF10 (lp/cm)"], rows, "llrrr"))


def section_dose_answer(root: Path) -> str:
    """The equal-dose benchmark's answer sentence, from ``bench/results/dose.json``."""
    return load_result(root, DOSE_FILE)["answer"] + "\n"


#: generated section name -> renderer (the repository root -> Markdown body)
RESULT_SECTIONS: dict[str, Callable[[Path], str]] = {
    "headline": section_headline,
    "quality": section_quality,
    "validation": section_validation,
    "reproduction": section_reproduction,
    "dist": section_dist,
    "scanner": section_scanner,
    "gate-import": section_gate_import,
    "imaging-ct": section_imaging_ct,
    "imaging-ct-seeds": section_imaging_ct_seeds,
    "imaging-scanner": section_imaging_scanner,
    "imaging-air": section_imaging_air,
    "segment-path": section_segment_path,
    "voxel": section_voxel,
    "dose": section_dose,
    "dose-answer": section_dose_answer,
    "dose-headline": section_dose_headline,
    "dose-air": section_dose_air,
    "dose-air-answer": section_dose_air_answer,
}
