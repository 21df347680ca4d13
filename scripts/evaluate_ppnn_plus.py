"""Measure the goals of PPNN+ (accuracy, calibration, filtering) on a held-out evaluation set; write JSON and CSV tables.

Usage::

    .venv/bin/python scripts/evaluate_ppnn_plus.py --tracks data/tracks/water200_full.h5 \
        --plus ppnn/models/ppnn-plus-water200-full --out ppnn/models/ppnn-plus-water200-full/evaluation

What it runs (all on the same tracks, paired Poisson bootstrap, seed recorded):

* the project's one evaluation (:func:`ppnn.eval.evaluation.evaluate_trackset`) of the MLP,
  the shipped PPNNs (linear-baseline form and the study's form) and PPNN+: RMSE per depth,
  mean RMSE reduction vs the MLP with its 95 % CI, and per depth the ratio to the MLP and
  to the PPNN with the bootstrap upper bound;
* efficiency curves (:func:`ppnn.eval.efficiency.efficiency_curves`): MLP and PPNN with
  k-sigma cuts (core and rms sigma), PPNN+ with its own uncertainty; the fraction PPNN+
  keeps at the mean RMSE of the MLP's 3-sigma core cut (paired CI);
* calibration (:func:`ppnn.eval.calibration.calibration`): coverage of +-1 predicted sigma
  per depth (10-190 mm) and the reliability table.

Outputs in ``--out``: ``goals.json``, ``rmse_vs_depth.csv``, ``efficiency.csv``, ``calibration.csv``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from ppnn.core.jsonable import to_jsonable
from ppnn.eval.calibration import ONE_SIGMA, calibration
from ppnn.eval.efficiency import efficiency_curves, fraction_at_rmse
from ppnn.eval.evaluation import evaluate_trackset
from ppnn.io.atomic import write_json_atomic, write_text_atomic
from ppnn.io.trackset import read_trackset
from ppnn.nn.shipped import select_shipped_model
from ppnn.reco.ppnn_estimator import PPNNEstimator
from ppnn.reco.ppnn_plus import PPNNPlusEstimator
from ppnn.reco.registry import estimator_for_tracks


def _ratio_stats(reps: dict, dataset: str, a: str, b: str, cut: str, point_a: np.ndarray, point_b: np.ndarray) -> dict:
    """Per-depth ratio a/b (interior planes) with the paired bootstrap 95 % interval."""
    ra, rb = reps[(dataset, a, cut)][:, 1:-1], reps[(dataset, b, cut)][:, 1:-1]
    ratio_reps = ra / rb
    lo, hi = np.quantile(ratio_reps, 0.025, axis=0), np.quantile(ratio_reps, 0.975, axis=0)
    ratio = point_a / point_b
    red_reps = 1 - ra.mean(axis=1) / rb.mean(axis=1)
    return {
        "mean_reduction": float(1 - point_a.mean() / point_b.mean()),
        "mean_reduction_ci": [float(np.quantile(red_reps, 0.025)), float(np.quantile(red_reps, 0.975))],
        "ratio_max": float(ratio.max()), "ratio_max_index": int(ratio.argmax()),
        "ratio_min": float(ratio.min()),
        "ratio_ci_hi_max": float(hi.max()), "ratio_ci_lo_min": float(lo.min()),
        "depths_ratio_above_1": int((ratio > 1).sum()),
        "depths_ratio_ci_hi_above_1": int((hi > 1).sum()),
        "depths_outside_1pct": int(((ratio > 1.01) | (ratio < 0.99)).sum()),
        "ratio_per_depth": ratio.tolist(),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--tracks", required=True)
    ap.add_argument("--plus", required=True, help="PPNN+ model directory")
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--n-boot", type=int, default=64)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    t0 = time.perf_counter()
    ts = read_trackset(args.tracks)
    m = ts.meta
    ppnn_dir = select_shipped_model(energy_MeV=m.energy_MeV, z_mm=ts.z_mm, phantom=m.phantom, physics=m.physics)
    study_dir = select_shipped_model(energy_MeV=m.energy_MeV, z_mm=ts.z_mm, phantom=m.phantom, physics=m.physics,
                                     arch="ppnn-study")
    ests = {"mlp": estimator_for_tracks("mlp", ts)[0],
            "ppnn": PPNNEstimator(ppnn_dir, ts.z_mm, num_threads=args.threads),
            "ppnn-study": PPNNEstimator(study_dir, ts.z_mm, num_threads=args.threads),
            "ppnn-plus": PPNNPlusEstimator(args.plus, ts.z_mm, energy_MeV=m.energy_MeV, num_threads=args.threads)}
    ev = evaluate_trackset(ts, ests, seed=args.seed, n_boot=args.n_boot)
    t_eval = time.perf_counter() - t0
    df = ev.rmse_vs_depth(ks=(None, 3.0))
    reps = ev.rmse_replicates(ks=(None, 3.0))
    goals: dict = {"tracks": args.tracks, "n_tracks": ev.n_tracks, "dataset": ev.dataset, "seed": args.seed,
                   "n_boot": args.n_boot, "models": {k: str(getattr(getattr(e, "model", None), "path", "")) for k, e in ests.items()},
                   "plus_model_id": ests["ppnn-plus"].model.model_id, "rmse": {}, "comparisons": {}}
    for cut in ("no cut", "3 sigma"):
        d = df[df["cut"] == cut]
        point = {k: d[d["method"] == k]["rmse_mm"].to_numpy()[1:-1] for k in ests}
        goals["rmse"][cut] = {k: {"mean_mm": float(v.mean()), "fraction_kept": float(d[d["method"] == k]["fraction_kept"].iloc[0])}
                              for k, v in point.items()}
        for a, b in (("ppnn-plus", "mlp"), ("ppnn-plus", "ppnn"), ("ppnn-plus", "ppnn-study"), ("ppnn", "mlp"),
                     ("ppnn-study", "mlp")):
            goals["comparisons"][f"{cut}: {a} / {b}"] = _ratio_stats(reps, ev.dataset, a, b, cut, point[a], point[b])
    t1 = time.perf_counter()
    eff = efficiency_curves(ts, ests, [("mlp", "core"), ("mlp", "rms"), ("ppnn", "core"), ("ppnn", "rms"),
                                       ("ppnn-plus", "sigma"), ("ppnn-plus", "core"), ("ppnn-plus", "oracle"),
                                       ("mlp", "oracle")],
                            n_boot=args.n_boot, seed=args.seed)
    flat = efficiency_curves(ts, {"ppnn-plus": ests["ppnn-plus"]}, [("ppnn-plus", "sigma")], n_boot=0,
                             seed=args.seed, weighting="flat")
    target = eff.at_k("mlp", "core", 3.0)
    j = list(eff.curve("mlp", "core").index).index(target.name)
    trep = eff.replicates[("mlp", "core")][j]
    goals["filter"] = {
        "mlp_3sigma_core": {"mean_rmse_mm": float(target["mean_rmse_mm"]), "fraction_kept": float(target["fraction_kept"])},
        "ppnn_plus_sigma_fraction_at_that_rmse": fraction_at_rmse(eff, "ppnn-plus", "sigma", target["mean_rmse_mm"], trep),
        "ppnn_core_fraction_at_that_rmse": fraction_at_rmse(eff, "ppnn", "core", target["mean_rmse_mm"], trep),
        "ppnn_plus_core_fraction_at_that_rmse": fraction_at_rmse(eff, "ppnn-plus", "core", target["mean_rmse_mm"], trep),
        "mlp_rms_fraction_at_that_rmse": fraction_at_rmse(eff, "mlp", "rms", target["mean_rmse_mm"], trep),
        "ppnn_plus_oracle_fraction_at_that_rmse": fraction_at_rmse(eff, "ppnn-plus", "oracle", target["mean_rmse_mm"],
                                                                   trep),
        "mlp_oracle_fraction_at_that_rmse": fraction_at_rmse(eff, "mlp", "oracle", target["mean_rmse_mm"], trep),
        "ppnn_plus_sigma_flat_fraction_at_that_rmse": fraction_at_rmse(flat, "ppnn-plus", "sigma",
                                                                       target["mean_rmse_mm"]),
        "seconds": time.perf_counter() - t1,
    }
    t2 = time.perf_counter()
    cal = calibration(ts, ests["ppnn-plus"], method="ppnn-plus", dataset=ev.dataset)
    goals["calibration"] = {"one_sigma_10_190mm": cal.one_sigma(), "reliability": cal.reliability().to_dict("records"),
                            "seconds": time.perf_counter() - t2, "nominal_one_sigma": ONE_SIGMA}
    goals["seconds"] = {"evaluation": t_eval, "total": time.perf_counter() - t0}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "goals.json", to_jsonable(goals))
    write_text_atomic(out / "rmse_vs_depth.csv", df.to_csv(index=False))
    write_text_atomic(out / "efficiency.csv", eff.table.to_csv(index=False))
    write_text_atomic(out / "calibration.csv", cal.table.to_csv(index=False))
    summary = {k: {kk: vv for kk, vv in v.items() if kk != "ratio_per_depth"} for k, v in goals["comparisons"].items()}
    print(json.dumps(to_jsonable({"rmse": goals["rmse"], "comparisons": summary, "filter": goals["filter"],
                                  "calibration": goals["calibration"]["one_sigma_10_190mm"]}), indent=1))


if __name__ == "__main__":
    main()
