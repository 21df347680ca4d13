"""Imaging goals: RSP error, MTF10 and wall time per estimator, into bench/results/.

    .venv/bin/python bench/bench_imaging.py ct --protons 10000000 --angles 180 --pixel-mm 0.5
    .venv/bin/python bench/bench_imaging.py ct --protons 2000000 --seeds 101 102 103 --out bench/results/imaging_ct_seeds.json
    .venv/bin/python bench/bench_imaging.py radiograph --protons 1000000 --seeds 1 2 3

``ct``: one simulated scan of the CTP404-like phantom (200 MeV, full physics, ideal
scanner) reconstructed along the paths of every method (same protons); per method the
RSP table of the inserts, the mean |RSP error|, the MTF10 of the radial edge of the
cortical-bone insert, and the times (simulation shared; ``single_method_time_s`` =
simulation + that method's paths, binning and reconstruction).  Writes
``bench/results/imaging_ct.json`` and the slices (``--save DIR``).  With several
``--seeds`` one scan per seed (all methods on the same protons of that seed) and, per
method and algorithm, the mean and Student-t 95 % CI over the seeds of the mean |RSP
error|, each insert's RSP error and the MTF10, and the goals checked at the CI bounds.

``radiograph``: the resolution phantoms with the feature at 50, 100 and 150 mm, each
binned at its feature's depth along every method's paths; MTF10 of the Al edge per
method, mean and 95 % CI over the seeds.  Writes ``bench/results/imaging_radiograph.json``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import time
from pathlib import Path

import numpy as np

from ppnn.imaging.ct import CTConfig, make_ct_multi, read_ct, write_ct
from ppnn.imaging.fom import (
    ct_radial_esf, edge_fit_sigma_mm, gaussian_mtf10_lp_cm, insert_rsp_table, mean_abs_rsp_error_percent, mean_ci,
    mtf10_lp_cm, mtf_from_esf, radiograph_edge_esf,
)  # fmt: skip
from ppnn.imaging.radiograph import RadiographConfig, make_radiograph_multi
from ppnn.io.atomic import write_json_atomic
from ppnn.sim.voxel_phantom import VoxelPhantom

METHODS = ["true", "slp", "csp", "mlp", "ppnn", "ppnn-plus"]
#: with ``--scanner`` (default ``--methods``): the plain methods (fed the measured inputs; ``slp-meas`` and
#: ``mlp-meas`` are the plain SLP and MLP so fed) and those built for measured data
SCANNER_METHODS = ["true", "slp-meas", "csp", "csp-opt", "mlp-meas", "mlp-tracker", "mlp-energy", "ppnn", "ppnn-plus"]


def ct_mtf10(ct, phantom, material: str = "G4_BONE_CORTICAL_ICRP", image_key: str | None = None) -> dict:
    """MTF10 (lp/cm) of the radial edge of an insert: nonparametric (ESF derivative) and erf fit."""
    ins = next(p for p in phantom.labelled("insert:") if p.material == material)
    img = ct.rsp if image_key is None else ct.extra[image_key]
    r, esf = ct_radial_esf(img, ct.x_centres_mm, ct.z_centres_mm, (ins.center_mm[0], ins.center_mm[2]),
                           r_max_mm=2 * ins.radius_mm, bin_mm=0.1)
    f, m = mtf_from_esf(r, esf)
    sigma, edge = edge_fit_sigma_mm(r, esf)
    return {"mtf10_lp_cm": mtf10_lp_cm(f, m), "erf_fit_sigma_mm": sigma, "erf_fit_edge_mm": edge,
            "erf_fit_mtf10_lp_cm": gaussian_mtf10_lp_cm(sigma)}


def edge_mtf10(x, esf) -> dict:
    """MTF10 (lp/cm) of a straight edge: nonparametric and erf fit."""
    f, m = mtf_from_esf(x, esf)
    sigma, edge = edge_fit_sigma_mm(x, esf)
    return {"mtf10_lp_cm": mtf10_lp_cm(f, m), "erf_fit_sigma_mm": sigma, "erf_fit_edge_mm": edge,
            "erf_fit_mtf10_lp_cm": gaussian_mtf10_lp_cm(sigma)}


def git_commit() -> str | None:
    """The working tree's commit (None outside a git checkout)."""
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True,
                              cwd=Path(__file__).resolve().parent).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None


def ct_figures(ct, ph) -> dict:
    """Per algorithm (fbp, fbp_central, sart): the insert table, mean |RSP error| and the bone-edge MTF10."""
    row = {}
    for key, img in (("fbp", ct.rsp), ("fbp_central", ct.extra["rsp_fbp_central"]), ("sart", ct.extra["rsp_sart"])):
        table = insert_rsp_table(img, ct.rsp_true, ct.x_centres_mm, ct.z_centres_mm, ph)
        row[key] = {"mean_abs_rsp_error_percent": mean_abs_rsp_error_percent(table), "inserts": table,
                    "bone_insert_edge": ct_mtf10(ct, ph, image_key=None if key == "fbp" else f"rsp_{key}")}
    return row


def _ci(values: list[float]) -> dict:
    m, lo, hi = mean_ci(values)
    return {"values": values, "mean": m, "ci95": [lo, hi]}


def ct_seed_summary(per_seed: dict) -> dict:
    """Mean and t-based 95 % CI over seeds, per method and algorithm, of the figures of :func:`ct_figures`."""
    seeds = list(per_seed)
    out: dict = {}
    for m in per_seed[seeds[0]]:
        out[m] = {}
        for key in ("fbp", "fbp_central", "sart"):
            rows = [per_seed[s][m][key] for s in seeds]
            inserts = {r["insert"]: _ci([rr["inserts"][i]["error_percent"] for rr in rows])
                       for i, r in enumerate(rows[0]["inserts"])}
            out[m][key] = {
                "mean_abs_rsp_error_percent": _ci([r["mean_abs_rsp_error_percent"] for r in rows]),
                "mtf10_lp_cm": _ci([r["bone_insert_edge"]["mtf10_lp_cm"] for r in rows]),
                "erf_fit_mtf10_lp_cm": _ci([r["bone_insert_edge"]["erf_fit_mtf10_lp_cm"] for r in rows]),
                "insert_error_percent": inserts,
            }
    return out


def ct_goals(summary: dict, key: str = "fbp") -> dict:
    """The CT goals at the 95 % CI bounds: mean |RSP error| <= 0.5 % and MTF10 >= 5 lp/cm with
    MLP-like or PPNN paths (upper / lower bound), SLP below (its upper bound under their lower bounds)."""
    good = [m for m in summary if m.startswith(("mlp", "ppnn"))]
    res = {"algorithm": key, "methods": good}
    for m in good:
        s = summary[m][key]
        res[m] = {"rsp_error_upper_bound_le_0_5": bool(s["mean_abs_rsp_error_percent"]["ci95"][1] <= 0.5),
                  "mtf10_lower_bound_ge_5": bool(s["mtf10_lp_cm"]["ci95"][0] >= 5.0),
                  "erf_mtf10_lower_bound_ge_5": bool(s["erf_fit_mtf10_lp_cm"]["ci95"][0] >= 5.0)}
    slp = next((m for m in ("slp", "slp-meas") if m in summary), None)
    if slp is not None and good:
        for fig, name in (("mtf10_lp_cm", "slp_mtf10"), ("erf_fit_mtf10_lp_cm", "slp_erf_mtf10")):
            lo = min(summary[m][key][fig]["ci95"][0] for m in good)
            res[f"{name}_upper_bound_below_their_lower_bounds"] = bool(summary[slp][key][fig]["ci95"][1] < lo)
    return res


def _print_ct(m: str, row: dict, ct) -> None:
    print(m, {k: (round(row[k]["mean_abs_rsp_error_percent"], 3), round(row[k]["bone_insert_edge"]["mtf10_lp_cm"], 2),
                  round(row[k]["bone_insert_edge"]["erf_fit_mtf10_lp_cm"], 2)) for k in ("fbp", "fbp_central", "sart")},
          f"single-method {ct.meta['single_method_time_s']:.0f} s", flush=True)


def run_ct(a: argparse.Namespace) -> None:
    seeds = a.seeds or [a.seed]
    load0, commit = list(os.getloadavg()), git_commit()
    per_seed, times, kept = {}, {}, {}
    t_all = time.perf_counter()
    for seed in seeds:
        cfg = CTConfig("ctp404", "mlp", a.protons, a.angles, seed, 200.0, "full", a.pixel_mm, chunk_size=a.chunk,
                       **({"scanner": a.scanner} if a.scanner else {}))
        ph = cfg.phantom
        t0 = time.perf_counter()
        cts = make_ct_multi(cfg, a.methods, progress=True)
        times[seed] = {"wall_time_all_methods_s": round(time.perf_counter() - t0, 3),
                       **{m: {k: v for k, v in ct.meta.items() if k.endswith("_s")} for m, ct in cts.items()}}
        kept[seed] = {m: ct.meta["protons_kept"] for m, ct in cts.items()}
        per_seed[seed] = {}
        for m, ct in cts.items():
            per_seed[seed][m] = ct_figures(ct, ph)
            _print_ct(f"seed {seed} {m}", per_seed[seed][m], ct)
            if a.save:
                write_ct(Path(a.save) / f"ct_{m}_seed{seed}.h5", ct)
    common = {"protons": a.protons, "angles": a.angles, "pixel_mm": a.pixel_mm, "energy_MeV": 200.0,
              "physics": "full", "phantom": "ctp404", "scanner": a.scanner or "ideal",
              "threads": os.environ.get("PPNN_THREADS"), "cpu_count": os.cpu_count(), "git_commit": commit,
              "load_average_start": load0, "load_average_end": list(os.getloadavg()),
              "wall_time_total_s": round(time.perf_counter() - t_all, 3)}
    if len(seeds) == 1:
        seed = seeds[0]
        res = {"schema": "ppnn-bench-imaging-ct/1", **common, "seed": seed, "load_average": load0,
               "wall_time_all_methods_s": times[seed]["wall_time_all_methods_s"], "methods": {}}
        for m, row in per_seed[seed].items():
            res["methods"][m] = {"times": times[seed][m], "protons_kept": kept[seed][m],
                                 "protons_simulated": a.protons, "n_angles": a.angles, "pixel_mm": a.pixel_mm, **row}
        default = "imaging_ct.json" if not a.scanner else f"imaging_ct_{Path(a.scanner).stem}.json"
        write_json_atomic(Path(a.out or f"bench/results/{default}"), res, allow_nan=True)
        return
    summary = ct_seed_summary(per_seed)
    res = {"schema": "ppnn-bench-imaging-ct-seeds/1", **common, "seeds": seeds,
           "note": "one scan per seed, every method on that seed's protons; CI: Student t over the seeds",
           "summary": summary, "goals": ct_goals(summary), "times": {str(k): v for k, v in times.items()},
           "protons_kept": {str(k): v for k, v in kept.items()},
           "per_seed": {str(k): v for k, v in per_seed.items()}}
    for m, s in summary.items():
        f = s["fbp"]
        print(m, "mean|err| %.3f [%.3f, %.3f]" % (f["mean_abs_rsp_error_percent"]["mean"],
                                                  *f["mean_abs_rsp_error_percent"]["ci95"]),
              "MTF10 %.2f [%.2f, %.2f]" % (f["mtf10_lp_cm"]["mean"], *f["mtf10_lp_cm"]["ci95"]))
    print(res["goals"])
    write_json_atomic(Path(a.out or "bench/results/imaging_ct_seeds.json"), res, allow_nan=True)


def run_radiograph(a: argparse.Namespace) -> None:
    res = {"schema": "ppnn-bench-imaging-radiograph/1", "protons": a.protons, "seeds": a.seeds,
           "scanner": a.scanner or "ideal", "git_commit": git_commit(), "threads": os.environ.get("PPNN_THREADS"),
           "cpu_count": os.cpu_count(), "load_average": list(os.getloadavg()), "depths": {}}
    for depth in a.depths:
        per = {m: [] for m in a.methods}
        times = []
        for seed in a.seeds:
            cfg = RadiographConfig(f"resolution_d{depth}", "mlp", float(depth), a.protons, seed, physics="full",
                                   field_x_mm=(-40.0, 70.0), field_y_mm=(-2.0, 2.0), pixel_mm=0.5,
                                   profile_bin_mm=0.1, chunk_size=a.chunk, scanner=a.scanner)
            rads = make_radiograph_multi(cfg, a.methods)
            times.append(next(iter(rads.values())).meta["wall_time_s"])
            for m, r in rads.items():
                x, esf = radiograph_edge_esf(r.profile_x_mm, r.profile_wepl_mm, -20.0, 8.0)
                per[m].append(edge_mtf10(x, esf))
        res["depths"][str(depth)] = {
            "wall_time_s_per_seed": times,
            "mtf10_lp_cm": {m: {"values": [d["mtf10_lp_cm"] for d in v],
                                "mean_ci95": mean_ci([d["mtf10_lp_cm"] for d in v])} for m, v in per.items()},
            "erf_fit_mtf10_lp_cm": {m: {"values": [d["erf_fit_mtf10_lp_cm"] for d in v],
                                        "mean_ci95": mean_ci([d["erf_fit_mtf10_lp_cm"] for d in v])}
                                    for m, v in per.items()},
            "protons_kept": {m: r.meta["protons_kept"] for m, r in rads.items()},
        }
        print(depth, {m: (round(float(np.mean([d["mtf10_lp_cm"] for d in v])), 2),
                          round(float(np.mean([d["erf_fit_mtf10_lp_cm"] for d in v])), 2)) for m, v in per.items()}, times)
    res["load_average_end"] = list(os.getloadavg())
    default = "imaging_radiograph.json" if not a.scanner else f"imaging_radiograph_{Path(a.scanner).stem}.json"
    write_json_atomic(Path(a.out or f"bench/results/{default}"), res, allow_nan=True)


def run_ct_files(a: argparse.Namespace) -> None:
    res = {"schema": "ppnn-bench-imaging-ct/1", "methods": {}}
    for path in sorted(Path(a.dir).glob("ct_*.h5")):
        ct = read_ct(path)
        m = ct.meta["config"]["method"]
        ph = VoxelPhantom.from_json_dict(ct.meta["config"]["phantom"])
        row = {"times": {k: v for k, v in ct.meta.items() if k.endswith("_s")}, "protons_kept": ct.meta["protons_kept"],
               "protons_simulated": ct.meta["protons_simulated"], "n_angles": ct.meta["config"]["n_angles"],
               "pixel_mm": ct.pixel_mm, **ct_figures(ct, ph)}
        res["methods"][m] = row
        _print_ct(m, row, ct)
    write_json_atomic(Path(a.out or "bench/results/imaging_ct.json"), res, allow_nan=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="what", required=True)
    c = sub.add_parser("ct")
    c.add_argument("--protons", type=int, default=10_000_000)
    c.add_argument("--angles", type=int, default=180)
    c.add_argument("--pixel-mm", type=float, default=0.5)
    c.add_argument("--seed", type=int, default=1)
    c.add_argument("--seeds", type=int, nargs="+", default=None,
                   help="several independent seeds: mean and 95 %% CI per method (default out imaging_ct_seeds.json)")
    c.add_argument("--scanner", default=None, help="scanner name or TOML/JSON (default: ideal)")
    c.add_argument("--save", default=None)
    r = sub.add_parser("radiograph")
    r.add_argument("--protons", type=int, default=1_000_000)
    r.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    r.add_argument("--depths", type=int, nargs="+", default=[50, 100, 150], choices=[50, 100, 150],
                   help="feature depths (phantoms resolution_d50/d100/d150), mm")
    r.add_argument("--scanner", default=None, help="scanner name or TOML/JSON (default: ideal)")
    f = sub.add_parser("ct-files", help="figures of merit of saved slices (ct --save DIR)")
    f.add_argument("dir")
    for p in (c, r, f):
        p.add_argument("--methods", nargs="+", default=None, help="default: METHODS, with --scanner SCANNER_METHODS")
        p.add_argument("--chunk", type=int, default=100_000)
        p.add_argument("--out", default=None)
    a = ap.parse_args()
    if a.methods is None:
        a.methods = SCANNER_METHODS if getattr(a, "scanner", None) else METHODS
    if getattr(a, "save", None):
        Path(a.save).mkdir(parents=True, exist_ok=True)
    {"ct": run_ct, "radiograph": run_radiograph, "ct-files": run_ct_files}[a.what](a)


if __name__ == "__main__":
    main()
