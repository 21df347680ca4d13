"""Imaging goals: RSP error, MTF10 and wall time per estimator, into bench/results/.

    .venv/bin/python bench/bench_imaging.py ct --protons 10000000 --angles 180 --pixel-mm 0.5
    .venv/bin/python bench/bench_imaging.py ct --protons 2000000 --seeds 101 102 103 --out bench/results/imaging_ct_seeds.json
    .venv/bin/python bench/bench_imaging.py radiograph --protons 1000000 --seeds 1 2 3
    .venv/bin/python bench/bench_imaging.py air --protons 1000000 --angles 180 --pixel-mm 0.5 --seeds 1 2 3
    .venv/bin/python bench/bench_imaging.py air --protons 1000000 --angles 180 --pixel-mm 0.5 --seeds 1 2 3 \
        --methods ppnn-plus --merge

``ct``: one simulated scan of the CTP404-like phantom (200 MeV, full physics, ideal
scanner) reconstructed along the paths of every method (same protons); per method the
RSP table of the inserts, the mean |RSP error|, the MTF10 of the radial edge of the
cortical-bone insert, and the times (simulation shared; ``single_method_time_s`` =
simulation + that method's paths, binning and reconstruction).  Writes
``bench/results/imaging_ct.json`` and the slices (``--save DIR``).  With several
``--seeds`` one scan per seed (all methods on the same protons of that seed) and, per
method and algorithm, the mean and Student-t 95 % CI over the seeds of the mean |RSP
error|, each insert's RSP error and the MTF10, and the goals checked at the CI bounds.

``air``: objects in air (``ctp404-air``, ``spiral-rods``, ``forbild-head`` at 230 MeV, where 200 MeV
protons stop): per seed one scan per phantom, reconstructed along SLP, CSP and MLP with the
phantom's hull (``hull="known"``: ``slp+hull``, ...) and without (``hull="none"``), along the
learned path with the hull only (``ppnn-plus+hull``: the shipped segment model; the PPNN family
has no form for an object in air without a hull) and along the true path; the hull and no-hull
images come from two runs of the same seed (the same protons: the true-path images of the two
runs are checked to be equal).  Per method the mean |RSP error| of
the ctp404-air inserts, the blur sigma and MTF10 of each 1 mm Al rod of ``spiral-rods``
(:func:`ppnn.imaging.fom.rod_fit`) against its distance from the axis, the RSP error in the
head's brain and skull (:func:`ppnn.imaging.fom.uniform_roi_error`) and the head's error-map
figure; mean and Student-t 95 % CI over the seeds.  Writes ``bench/results/imaging_air.json`` after
every phantom.  ``--merge``: run only ``--methods`` for the results file's seeds and phantoms and add
them to its records (:mod:`ppnn.analysis.air_study`: the configuration must be the file's and the
true path's figures the stored ones, the same protons; else nothing is written).

``radiograph``: the resolution phantoms with the feature at 50, 100 and 150 mm, each
binned at its feature's depth along every method's paths; MTF10 of the Al edge per
method, mean and 95 % CI over the seeds.  Writes ``bench/results/imaging_radiograph.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import time
from pathlib import Path

import numpy as np

from ppnn.analysis.air_study import (
    AIR_HULL_ONLY, air_goals, air_method_keys, air_summary, check_air_merge, merge_air_record, rods_median,
)  # fmt: skip
from ppnn.core.errors import PPNNError
from ppnn.imaging.ct import CTConfig, make_ct_multi, read_ct, write_ct
from ppnn.imaging.fom import (
    ct_radial_esf, edge_fit_sigma_mm, gaussian_mtf10_lp_cm, insert_rsp_table, mean_abs_rsp_error_percent, mean_ci,
    mean_ci_record, mtf10_lp_cm, mtf_from_esf, radiograph_edge_esf, rod_fit, uniform_roi_error,
)  # fmt: skip
from ppnn.imaging.path_models import TRUE_PATH, PathModel
from ppnn.imaging.radiograph import RadiographConfig, make_radiograph_multi
from ppnn.io.atomic import write_json_atomic, write_text_atomic
from ppnn.reco.mlp_coefficients import box_coefficients
from ppnn.reco.registry import make_estimator
from ppnn.sim.transport_config import plane_depths_mm
from ppnn.sim.voxel_phantom import VoxelPhantom, load_phantom

METHODS = ["true", "slp", "csp", "mlp", "ppnn", "ppnn-plus"]
#: with ``--scanner`` (default ``--methods``): the plain methods (fed the measured inputs; ``slp-meas`` and
#: ``mlp-meas`` are the plain SLP and MLP so fed) and those built for measured data
SCANNER_METHODS = ["true", "slp-meas", "csp", "csp-opt", "mlp-meas", "mlp-tracker", "mlp-energy", "ppnn", "ppnn-plus"]
#: ``air``: phantom -> (beam energy MeV, field half-width mm); the head needs 230 MeV (200 MeV protons stop in it)
AIR_PHANTOMS: dict[str, tuple[float, float]] = {"ctp404-air": (200.0, 80.0), "spiral-rods": (200.0, 110.0),
                                                "forbild-head": (230.0, 125.0)}
#: ``air``: the methods, each run with ``hull="known"`` (``<m>+hull``) and, but those of AIR_HULL_ONLY, ``hull="none"``
AIR_METHODS = ["slp", "csp", "mlp", "ppnn-plus"]
AIR_LEARNED_PATH = ("learned path: ppnn-plus+hull, the shipped segment model (ppnn-plus-segment-full) on each "
                    "proton's hull segment; no ppnn-plus without the hull: the PPNN family has no form for an object "
                    "in air without a hull (its other models are trained on water filling the box)")
AIR_FILE = "bench/results/imaging_air.json"
#: ``air``: the head error figure's panels (one per method key)
HEAD_FIGURE_PANELS = (TRUE_PATH, "slp", "mlp", "slp+hull", "mlp+hull", "ppnn-plus+hull")
#: ``air``: head ROIs, truth RSP ranges [lo, hi) and the margin from their edges in pixels
HEAD_ROIS: dict[str, tuple[float, float, int]] = {"brain": (0.9, 1.3, 2), "skull": (1.3, 2.5, 1)}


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


def ct_seed_summary(per_seed: dict) -> dict:
    """Mean and t-based 95 % CI over seeds, per method and algorithm, of the figures of :func:`ct_figures`."""
    seeds = list(per_seed)
    out: dict = {}
    for m in per_seed[seeds[0]]:
        out[m] = {}
        for key in ("fbp", "fbp_central", "sart"):
            rows = [per_seed[s][m][key] for s in seeds]
            inserts = {r["insert"]: mean_ci_record([rr["inserts"][i]["error_percent"] for rr in rows])
                       for i, r in enumerate(rows[0]["inserts"])}
            out[m][key] = {
                "mean_abs_rsp_error_percent": mean_ci_record([r["mean_abs_rsp_error_percent"] for r in rows]),
                "mtf10_lp_cm": mean_ci_record([r["bone_insert_edge"]["mtf10_lp_cm"] for r in rows]),
                "erf_fit_mtf10_lp_cm": mean_ci_record([r["bone_insert_edge"]["erf_fit_mtf10_lp_cm"] for r in rows]),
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


def air_mlp_path(phantom: VoxelPhantom, energy_MeV: float, plane_mm: float = 1.0) -> tuple[PathModel, str]:
    """The MLP path model over the phantom's whole box (the CT's 1 mm planes) and its coefficients' source.

    The built-in water set for the energy where it covers the box (``ctp404-air``: 200 mm), else a
    fit to 1/(beta^2 p^2) of the CSDA energy in water over the box (``spiral-rods``: 220 mm,
    ``forbild-head``: 256 mm): :func:`ppnn.reco.mlp_coefficients.box_coefficients`.
    """
    planes = plane_depths_mm(phantom.thickness_mm, plane_mm)
    c = box_coefficients(energy_MeV, planes)  # what path_model(..., in_air=True) gives the MLP
    return PathModel("mlp", planes, make_estimator("mlp", planes, energy_MeV=energy_MeV, mlp_coefficients=c)), c.source


def rod_figures(ct, ph: VoxelPhantom, image: np.ndarray) -> list[dict]:
    """Per ``rod:*`` cylinder of ``ph``: its distance from the axis and :func:`rod_fit` of ``image`` (NaN: no fit)."""
    rows = []
    cx, cz = ph.rotation_center_mm
    for rod in ph.labelled("rod:"):
        c = (rod.center_mm[0], rod.center_mm[2])
        row = {"rod": rod.label.split(":", 1)[1], "r_axis_mm": round(float(np.hypot(c[0] - cx, c[1] - cz)), 3)}
        try:
            row.update(rod_fit(image, ct.x_centres_mm, ct.z_centres_mm, c, rod.radius_mm))
        except PPNNError as e:
            row.update({"sigma_mm": float("nan"), "mtf10_lp_cm": float("nan"), "error": str(e)})
        rows.append(row)
    return rows


def air_figures(name: str, ct, ph: VoxelPhantom) -> dict:
    """The figures of one image of an object in air (FBP): ctp404-air inserts, spiral-rods rods, head ROIs."""
    row = {"protons_kept": ct.meta["protons_kept"], "protons_missing_hull": ct.meta.get("protons_missing_hull")}
    if ph.labelled("insert:"):
        table = insert_rsp_table(ct.rsp, ct.rsp_true, ct.x_centres_mm, ct.z_centres_mm, ph)
        row.update(mean_abs_rsp_error_percent=mean_abs_rsp_error_percent(table), inserts=table)
    if ph.labelled("rod:"):
        row["rods"] = rod_figures(ct, ph, ct.rsp)
    if name == "forbild-head":
        row["rois"] = {k: uniform_roi_error(ct.rsp, ct.rsp_true, lo, hi, margin_px=m)
                       for k, (lo, hi, m) in HEAD_ROIS.items()}
    return row


def air_scan(a: argparse.Namespace, name: str, seed: int, methods: list[str] | None = None) -> tuple[dict, dict]:
    """One seed of one phantom, ``methods`` (default ``a.methods``) and the true path: the hull and no-hull
    runs (same protons; no no-hull run when every method is of :data:`AIR_HULL_ONLY`); (images by method key,
    record; ``same_protons_checked`` None without a no-hull run)."""
    methods = a.methods if methods is None else methods
    ph = load_phantom(name)
    energy, half = AIR_PHANTOMS[name]
    pixel = a.head_pixel_mm if name == "forbild-head" else a.pixel_mm
    mlp_pm, mlp_source = air_mlp_path(ph, energy)
    images, true_runs = {}, []
    rec = {"energy_MeV": energy, "field_half_mm": half, "pixel_mm": pixel, "mlp_coefficients": mlp_source,
           "wall_time_s": {}, "times": {}}
    for hull in ("known", "none"):
        run = [m for m in methods if hull == "known" or m not in AIR_HULL_ONLY]
        if not run:
            continue
        cfg = CTConfig(ph, "mlp", a.protons, a.angles, seed, energy, "full", pixel, field_half_mm=half,
                       sart_iterations=1, chunk_size=a.chunk, hull=hull)
        t0 = time.perf_counter()
        out = make_ct_multi(cfg, [TRUE_PATH, *run], paths={"mlp": mlp_pm} if "mlp" in run else None)
        rec["wall_time_s"][hull] = round(time.perf_counter() - t0, 3)
        rec["times"][hull] = {m: {k: v for k, v in ct.meta.items() if k.endswith("_s")} for m, ct in out.items()}
        true_runs.append(out[TRUE_PATH].rsp)
        images.update({m if m == TRUE_PATH or hull == "none" else f"{m}+hull": ct for m, ct in out.items()})
    # the two runs simulate the same protons: their true-path images are the same, bit for bit
    rec["same_protons_checked"] = bool(np.array_equal(*true_runs)) if len(true_runs) == 2 else None
    rec["methods"] = {m: air_figures(name, ct, ph) for m, ct in images.items()}
    if ph.labelled("rod:"):
        rec["truth_rods"] = rod_figures(images[TRUE_PATH], ph, images[TRUE_PATH].rsp_true)
    rec["dose_mean_mGy"] = images[TRUE_PATH].meta["dose_mean_mGy"]
    return images, rec


def head_error_figure(images: dict, out_dir: str) -> str:
    """The head's RSP error maps (image - truth; one panel per key of :data:`HEAD_FIGURE_PANELS` in ``images``) as
    ``<out_dir>/air-head-rsp-error.png`` (kaleido), or ``.html`` where static export is unavailable."""
    from ppnn.analysis.export import FigureExport, check_export_available, export_figure
    from ppnn.analysis.imaging_figures import images_figure

    ct = images[TRUE_PATH]
    panels = {k: images[k].rsp for k in HEAD_FIGURE_PANELS if k in images}
    fig = images_figure(panels, ct.x_centres_mm, ct.z_centres_mm, truth=ct.rsp_true, difference=True,
                        zrange=(-0.2, 0.2), colorbar_title="RSP error",
                        title=f"forbild-head, {ct.meta['config']['energy_MeV']:g} MeV: reconstructed minus true RSP")
    fig.update_layout(width=320 * len(panels) + 120, height=420)
    if check_export_available() is None:
        return str(export_figure(FigureExport("air-head-rsp-error", fig), out_dir, formats=("png",), scale=1.0)[0])
    return str(write_text_atomic(Path(out_dir) / "air-head-rsp-error.html", fig.to_html(include_plotlyjs="cdn")))


def _print_air(seed: int, name: str, rec: dict) -> None:
    figs = {}
    for m, r in rec["methods"].items():
        if "mean_abs_rsp_error_percent" in r:
            figs[m] = round(r["mean_abs_rsp_error_percent"], 3)
        elif "rods" in r:
            figs[m] = round(rods_median(r["rods"]), 2)
        elif "rois" in r:
            figs[m] = {k: round(v["error_percent"], 2) for k, v in r["rois"].items()}
    print(f"seed {seed} {name}", figs, rec["wall_time_s"], "same protons:", rec["same_protons_checked"], flush=True)


def run_air_merge(a: argparse.Namespace) -> None:
    """``air --merge``: ``--methods`` for the results file's seeds and ``--phantoms``, merged into its records
    (:func:`ppnn.analysis.air_study.merge_air_record`; the head figure's missing panel methods run with the
    first seed's head, compared, not merged), the summary and goals recomputed; the file rewritten
    (atomically) after every phantom."""
    path = Path(a.out or AIR_FILE)
    res = json.loads(path.read_text(encoding="utf-8"))
    phantoms = {p: {"energy_MeV": AIR_PHANTOMS[p][0], "field_half_mm": AIR_PHANTOMS[p][1]} for p in a.phantoms}
    check_air_merge(res, {"protons": a.protons, "angles": a.angles, "pixel_mm": a.pixel_mm, "physics": "full",
                          "head_pixel_mm": a.head_pixel_mm, "seeds": a.seeds, "seeds_done": a.seeds,
                          "scanner": "ideal", "phantoms": phantoms})
    keys, load0, t_all = air_method_keys(a.methods), list(os.getloadavg()), time.perf_counter()
    merge = {"methods": keys, "git_commit": git_commit(), "threads": os.environ.get("NUMBA_NUM_THREADS"),
             "load_average_start": load0, "complete": False}
    res.update(methods=[*res["methods"], *(k for k in keys if k not in res["methods"])],
               learned_path=AIR_LEARNED_PATH, merges=[*res.get("merges", []), merge])
    panels = {k.removesuffix("+hull") for k in HEAD_FIGURE_PANELS} - {TRUE_PATH}
    figure = bool(a.figure_dir) and "forbild-head" in a.phantoms
    for seed in a.seeds:
        for name in a.phantoms:
            extra = sorted(panels - set(a.methods)) if figure and name == "forbild-head" else []
            images, rec = air_scan(a, name, seed, [*a.methods, *extra])
            _print_air(seed, name, rec)
            per = res["per_seed"][str(seed)]
            per[name] = merge_air_record(per[name], rec, a.methods)
            print("recomputed figures equal the stored ones:", per[name]["merges"][-1]["recomputed_equal"], flush=True)
            if figure and name == "forbild-head":
                res["head_error_figure"], figure = head_error_figure(images, a.figure_dir), False
            merge.update(load_average_end=list(os.getloadavg()), complete=(seed, name) == (a.seeds[-1], a.phantoms[-1]),
                         wall_time_total_s=round(time.perf_counter() - t_all, 3))
            res["summary"] = air_summary(res["per_seed"])
            res["goals"] = air_goals(res["summary"])
            write_json_atomic(path, res, allow_nan=True)
    print(res["goals"], f"{merge['wall_time_total_s']:.0f} s", flush=True)


def run_air(a: argparse.Namespace) -> None:
    if a.merge:
        return run_air_merge(a)
    if a.summary_only:  # the summary and goals of a results file's per-seed records, with this code
        path = Path(a.out or AIR_FILE)
        res = json.loads(path.read_text(encoding="utf-8"))
        res["summary"] = air_summary(res["per_seed"])
        res.update(goals=air_goals(res["summary"]), summary_git_commit=git_commit())
        write_json_atomic(path, res, allow_nan=True)
        print(res["goals"])
        return
    seeds = a.seeds or [1, 2, 3]
    load0, commit, t_all = list(os.getloadavg()), git_commit(), time.perf_counter()
    per_seed: dict = {}
    figure = None
    print(AIR_LEARNED_PATH, flush=True)
    for seed in seeds:
        per_seed[str(seed)] = {}
        for name in a.phantoms:
            images, rec = air_scan(a, name, seed)
            per_seed[str(seed)][name] = rec
            _print_air(seed, name, rec)
            if name == "forbild-head" and figure is None and a.figure_dir:
                figure = head_error_figure(images, a.figure_dir)
            summary = air_summary(per_seed)
            done = [s for s, v in per_seed.items() if len(v) == len(a.phantoms)]
            res = {"schema": "ppnn-bench-imaging-air/1", "protons": a.protons, "angles": a.angles,
                   "pixel_mm": a.pixel_mm, "head_pixel_mm": a.head_pixel_mm, "physics": "full", "scanner": "ideal",
                   "phantoms": {p: {"energy_MeV": AIR_PHANTOMS[p][0], "field_half_mm": AIR_PHANTOMS[p][1]}
                                for p in a.phantoms},
                   "methods": [TRUE_PATH, *air_method_keys(a.methods)],
                   "algorithm": "fbp (distance-driven); sart_iterations 1 (not reported)", "seeds": seeds,
                   "seeds_done": [int(s) for s in done], "complete": len(done) == len(seeds),
                   "learned_path": AIR_LEARNED_PATH, "head_error_figure": figure,
                   "note": "per seed and phantom two runs (hull known, hull none) of the same protons; "
                           "CI: Student t over the seeds",
                   "git_commit": commit, "threads": os.environ.get("NUMBA_NUM_THREADS"), "cpu_count": os.cpu_count(),
                   "load_average_start": load0, "load_average_end": list(os.getloadavg()),
                   "wall_time_total_s": round(time.perf_counter() - t_all, 3),
                   "summary": summary, "goals": air_goals(summary), "per_seed": per_seed}
            write_json_atomic(Path(a.out or AIR_FILE), res, allow_nan=True)
    print(res["goals"], f"{res['wall_time_total_s']:.0f} s", flush=True)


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
    w = sub.add_parser("air", help="objects in air: SLP, CSP, MLP with and without the hull, the learned path with "
                                   "it, the true path")
    w.add_argument("--protons", type=int, default=1_000_000)
    w.add_argument("--angles", type=int, default=180)
    w.add_argument("--pixel-mm", type=float, default=0.5)
    w.add_argument("--head-pixel-mm", type=float, default=1.0, help="forbild-head's pixels, mm")
    w.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    w.add_argument("--phantoms", nargs="+", default=list(AIR_PHANTOMS), choices=list(AIR_PHANTOMS))
    w.add_argument("--figure-dir", default="docs/figures", help="the head's error map (empty: none)")
    w.add_argument("--summary-only", action="store_true",
                   help="recompute the summary and goals of --out's per-seed records (no scan)")
    w.add_argument("--merge", action="store_true",
                   help="run --methods for --out's seeds and merge them into its records (same configuration, "
                        "same protons: checked)")
    for p in (c, r, f, w):
        p.add_argument("--methods", nargs="+", default=None, help="default: METHODS, with --scanner SCANNER_METHODS")
        p.add_argument("--chunk", type=int, default=100_000)
        p.add_argument("--out", default=None)
    a = ap.parse_args()
    if a.methods is None:
        a.methods = AIR_METHODS if a.what == "air" else SCANNER_METHODS if getattr(a, "scanner", None) else METHODS
    if getattr(a, "save", None):
        Path(a.save).mkdir(parents=True, exist_ok=True)
    {"ct": run_ct, "radiograph": run_radiograph, "ct-files": run_ct_files, "air": run_air}[a.what](a)


if __name__ == "__main__":
    main()
