"""Held-out goals of the learned path for any object (the shipped segment model) against the MLP on the same segments.

    .venv/bin/python bench/bench_segment_path.py                   # the shipped model, 3 seeds
    .venv/bin/python bench/bench_segment_path.py --model DIR --protons 20000 --seeds 1
    .venv/bin/python bench/bench_segment_path.py --summarize       # re-pool the results file's runs
    .venv/bin/python bench/bench_segment_path.py --figure docs/figures  # the ratio figure of the results file

Cases (:mod:`ppnn.analysis.segment_study`; full physics, 200 MeV, seeds never used in training):
water 50, 100, 150 and 250 mm (the segment: the whole box), ``ctp404-air`` and the FORBILD head in
air (the segment: each proton's chord of the known hull).  Per case and seed: RMSE of the MLP and
of the learned path against the Monte Carlo per depth, without and with 3-sigma cuts, and the
learned path's +-1 sigma coverage.  Goals (per case, RMSE over the seeds' pooled squares): at or
below the MLP at every depth without cuts; within 1 % of it with 3-sigma cuts; coverage
68.3 +- 2 %.  Written to ``bench/results/segment_path.json`` (atomically).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from ppnn.analysis.segment_study import case_goals, object_case, water_case
from ppnn.io.atomic import write_json_atomic
from ppnn.nn.shipped import segment_model_dir

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "segment_path.json"
WATER_MM = (50.0, 100.0, 150.0, 250.0)
#: objects in air: (phantom, field half-width mm)
OBJECTS = (("ctp404-air", 80.0), ("forbild-head", 125.0))


def pooled(runs: list[dict]) -> dict:
    """One case over its seeds: RMSE per depth from the pooled squared errors, coverage pooled by samples."""
    out = {"case": runs[0]["case"], "kind": runs[0]["kind"], "seeds": [r["seed"] for r in runs],
           "depth": runs[0]["depth"], "rmse_mm": {}}
    for key in runs[0]["rmse_mm"]:
        cnt = "samples_cut" if key.endswith("_cut") else "samples"
        sq = sum(np.square(r["rmse_mm"][key]) * np.asarray(r[cnt]) for r in runs)
        n = sum(np.asarray(r[cnt]) for r in runs)
        out["rmse_mm"][key] = np.sqrt(sq / np.maximum(n, 1)).tolist()
    out["samples"] = np.sum([r["samples"] for r in runs], axis=0).tolist()
    out["samples_cut"] = np.sum([r["samples_cut"] for r in runs], axis=0).tolist()
    w = np.array([sum(r["samples"]) for r in runs], dtype=float)
    out["coverage_1sigma"] = float(np.sum(w * [r["coverage_1sigma"] for r in runs]) / w.sum())
    out |= case_goals({k: np.asarray(v) for k, v in out["rmse_mm"].items()})
    out["coverage_goal_met"] = abs(out["coverage_1sigma"] - 0.6827) <= 0.02
    out["goal_no_cut_met"] = out["worst_ratio"] <= 1.0
    out["goal_cut_met"] = out["worst_ratio_cut"] <= 1.01
    return out


def write_ratio_figure(res: dict, out_dir: Path) -> Path:
    """The learned / MLP ratio per normalised depth of every case (:mod:`ppnn.analysis.segment_figures`)
    as ``out_dir/segment-path-ratio.png`` (kaleido) with its CSV of the curves."""
    import pandas as pd

    from ppnn.analysis.export import FigureExport, export_figure
    from ppnn.analysis.segment_figures import normalised_depth, segment_ratio_figure, segment_ratios

    cases = res["cases"]
    seeds = ", ".join(str(s) for s in res["seeds"])
    fig = segment_ratio_figure(cases, title=f"Learned path / MLP on held-out segments ({res['model']}, "
                                            f"{res['energy_MeV']:g} MeV, seeds {seeds})")
    table = pd.concat([pd.DataFrame({"case": c["case"], "depth_over_length": normalised_depth(c),
                                     "ratio": segment_ratios(c), "ratio_3sigma_cut": segment_ratios(c, cut=True)})
                       for c in cases], ignore_index=True)
    paths = export_figure(FigureExport("segment-path-ratio", fig, {"": table}), out_dir, formats=("png",), scale=1.0)
    return next(p for p in paths if p.suffix == ".png")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", default=None, help="segment model folder (default: the shipped one)")
    ap.add_argument("--protons", type=int, default=100_000, help="protons per water case and seed (default 1e5)")
    ap.add_argument("--object-protons", type=int, default=100_000,
                    help="protons per object case and seed, over its angles (default 1e5)")
    ap.add_argument("--angles", type=int, default=8, help="projection angles of an object case (default 8)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[9001, 9002, 9003])
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    ap.add_argument("--summarize", action="store_true", help="recompute the pooled cases of the results file only")
    ap.add_argument("--figure", type=Path, default=None, metavar="DIR",
                    help="only write the results file's ratio figure, DIR/segment-path-ratio.png")
    a = ap.parse_args()
    if a.figure is not None:
        print("wrote", write_ratio_figure(json.loads(a.out.read_text(encoding="utf-8")), a.figure))
        return
    if a.summarize:
        res = json.loads(a.out.read_text(encoding="utf-8"))
        res["cases"] = [pooled(v) for v in res["runs"].values()]
        write_json_atomic(a.out, res, allow_nan=True)
        print("rewrote", a.out)
        return
    model = a.model or segment_model_dir()
    if model is None:
        raise SystemExit("no shipped segment model")
    t0 = time.perf_counter()
    runs: dict[str, list[dict]] = {}
    for seed in a.seeds:
        for t in WATER_MM:
            r = water_case(model, t, n_protons=a.protons, seed=seed + int(t))
            runs.setdefault(r["case"], []).append(r)
        for name, half in OBJECTS:
            r = object_case(model, name, n_protons=a.object_protons, n_angles=a.angles, seed=seed,
                            field_half_mm=half)
            runs.setdefault(r["case"], []).append(r)
        print(f"seed {seed}: {time.perf_counter() - t0:.0f} s", flush=True)
    cases = [pooled(v) for v in runs.values()]
    for c in cases:
        print(f"{c['case']:>14}: worst {c['worst_ratio']:.3f} (cut {c['worst_ratio_cut']:.3f}) mean "
              f"{c['mean_ratio']:.3f} (cut {c['mean_ratio_cut']:.3f}) coverage {c['coverage_1sigma']:.3f}")
    res = {"schema": "ppnn-segment-path/1", "model": Path(model).name, "energy_MeV": 200.0, "physics": "full",
           "protons_per_water_case": a.protons, "protons_per_object_case": a.object_protons, "angles": a.angles,
           "seeds": a.seeds, "seconds": round(time.perf_counter() - t0, 1), "cases": cases,
           "runs": {k: v for k, v in runs.items()}}
    write_json_atomic(a.out, res, allow_nan=True)
    print("wrote", a.out)


if __name__ == "__main__":
    main()
