"""Imaging goals (issue 13, item 8): RSP error, MTF10 and wall time per estimator, into bench/results/.

    .venv/bin/python bench/bench_imaging.py ct --protons 10000000 --angles 180 --pixel-mm 0.5
    .venv/bin/python bench/bench_imaging.py radiograph --protons 1000000 --seeds 1 2 3

``ct``: one simulated scan of the CTP404-like phantom (200 MeV, full physics, ideal
scanner) reconstructed along the paths of every method (same protons); per method the
RSP table of the inserts, the mean |RSP error|, the MTF10 of the radial edge of the
cortical-bone insert, and the times (simulation shared; ``single_method_time_s`` =
simulation + that method's paths, binning and reconstruction).  Writes
``bench/results/imaging_ct.json`` and the slices (``--save DIR``).

``radiograph``: the resolution phantoms with the feature at 50, 100 and 150 mm, each
binned at its feature's depth along every method's paths; MTF10 of the Al edge per
method, mean and 95 % CI over the seeds.  Writes ``bench/results/imaging_radiograph.json``.
"""

from __future__ import annotations

import argparse
import os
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

METHODS = ["true", "slp", "csp", "mlp", "ppnn"]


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


def run_ct(a: argparse.Namespace) -> None:
    cfg = CTConfig("ctp404", "mlp", a.protons, a.angles, a.seed, 200.0, "full", a.pixel_mm, chunk_size=a.chunk)
    ph = cfg.phantom
    t0 = time.perf_counter()
    cts = make_ct_multi(cfg, a.methods, progress=True)
    wall = time.perf_counter() - t0
    res = {"schema": "ppnn-bench-imaging-ct/1", "protons": a.protons, "angles": a.angles, "pixel_mm": a.pixel_mm,
           "seed": a.seed, "threads": os.environ.get("PPNN_THREADS"), "cpu_count": os.cpu_count(),
           "load_average": list(os.getloadavg()), "wall_time_all_methods_s": wall, "methods": {}}
    for m, ct in cts.items():
        row = {"times": {k: v for k, v in ct.meta.items() if k.endswith("_s")}, "protons_kept": ct.meta["protons_kept"]}
        for key, img in (("fbp", ct.rsp), ("fbp_central", ct.extra["rsp_fbp_central"]), ("sart", ct.extra["rsp_sart"])):
            table = insert_rsp_table(img, ct.rsp_true, ct.x_centres_mm, ct.z_centres_mm, ph)
            row[key] = {"mean_abs_rsp_error_percent": mean_abs_rsp_error_percent(table), "inserts": table,
                        "bone_insert_edge": ct_mtf10(ct, ph, image_key=None if key == "fbp" else f"rsp_{key}")}
        res["methods"][m] = row
        print(m, {k: (round(row[k]["mean_abs_rsp_error_percent"], 3), round(row[k]["bone_insert_edge"]["mtf10_lp_cm"], 2),
                      round(row[k]["bone_insert_edge"]["erf_fit_mtf10_lp_cm"], 2)) for k in ("fbp", "fbp_central", "sart")},
              f"single-method {ct.meta['single_method_time_s']:.0f} s")
        if a.save:
            write_ct(Path(a.save) / f"ct_{m}.h5", ct)
    write_json_atomic(Path(a.out or "bench/results/imaging_ct.json"), res, allow_nan=True)


def run_radiograph(a: argparse.Namespace) -> None:
    res = {"schema": "ppnn-bench-imaging-radiograph/1", "protons": a.protons, "seeds": a.seeds,
           "threads": os.environ.get("PPNN_THREADS"), "load_average": list(os.getloadavg()), "depths": {}}
    for depth in (50, 100, 150):
        per = {m: [] for m in a.methods}
        times = []
        for seed in a.seeds:
            cfg = RadiographConfig(f"resolution_d{depth}", "mlp", float(depth), a.protons, seed, physics="full",
                                   field_x_mm=(-40.0, 70.0), field_y_mm=(-2.0, 2.0), pixel_mm=0.5,
                                   profile_bin_mm=0.1, chunk_size=a.chunk)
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
        }
        print(depth, {m: (round(float(np.mean([d["mtf10_lp_cm"] for d in v])), 2),
                          round(float(np.mean([d["erf_fit_mtf10_lp_cm"] for d in v])), 2)) for m, v in per.items()}, times)
    write_json_atomic(Path(a.out or "bench/results/imaging_radiograph.json"), res, allow_nan=True)


def run_ct_files(a: argparse.Namespace) -> None:
    res = {"schema": "ppnn-bench-imaging-ct/1", "methods": {}}
    for path in sorted(Path(a.dir).glob("ct_*.h5")):
        ct = read_ct(path)
        m = ct.meta["config"]["method"]
        ph = VoxelPhantom.from_json_dict(ct.meta["config"]["phantom"])
        row = {"times": {k: v for k, v in ct.meta.items() if k.endswith("_s")}, "protons_kept": ct.meta["protons_kept"],
               "protons_simulated": ct.meta["protons_simulated"], "n_angles": ct.meta["config"]["n_angles"],
               "pixel_mm": ct.pixel_mm}
        for key, img in (("fbp", ct.rsp), ("fbp_central", ct.extra["rsp_fbp_central"]), ("sart", ct.extra["rsp_sart"])):
            table = insert_rsp_table(img, ct.rsp_true, ct.x_centres_mm, ct.z_centres_mm, ph)
            row[key] = {"mean_abs_rsp_error_percent": mean_abs_rsp_error_percent(table), "inserts": table,
                        "bone_insert_edge": ct_mtf10(ct, ph, image_key=None if key == "fbp" else f"rsp_{key}")}
        res["methods"][m] = row
        print(m, {k: (round(row[k]["mean_abs_rsp_error_percent"], 3), round(row[k]["bone_insert_edge"]["mtf10_lp_cm"], 2),
                      round(row[k]["bone_insert_edge"]["erf_fit_mtf10_lp_cm"], 2)) for k in ("fbp", "fbp_central", "sart")},
              f"single-method {ct.meta['single_method_time_s']:.0f} s")
    write_json_atomic(Path(a.out or "bench/results/imaging_ct.json"), res, allow_nan=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="what", required=True)
    c = sub.add_parser("ct")
    c.add_argument("--protons", type=int, default=10_000_000)
    c.add_argument("--angles", type=int, default=180)
    c.add_argument("--pixel-mm", type=float, default=0.5)
    c.add_argument("--seed", type=int, default=1)
    c.add_argument("--save", default=None)
    r = sub.add_parser("radiograph")
    r.add_argument("--protons", type=int, default=1_000_000)
    r.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    f = sub.add_parser("ct-files", help="figures of merit of saved slices (ct --save DIR)")
    f.add_argument("dir")
    for p in (c, r, f):
        p.add_argument("--methods", nargs="+", default=METHODS)
        p.add_argument("--chunk", type=int, default=100_000)
        p.add_argument("--out", default=None)
    a = ap.parse_args()
    if getattr(a, "save", None):
        Path(a.save).mkdir(parents=True, exist_ok=True)
    {"ct": run_ct, "radiograph": run_radiograph, "ct-files": run_ct_files}[a.what](a)


if __name__ == "__main__":
    main()
