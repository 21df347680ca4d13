"""PPNN+ vs the study's PPNN and the MLP with a divergent (cone) beam: JSON + CSV.

A cone beam from a point source 2 m upstream of the phantom lights a 100 x 100 mm field
at the entrance (projected entry angles up to +-25 mrad, entry positions up to +-50 mm):
``ppnn.sim.scanner.BeamShape(kind="cone", source_distance_mm=2000, field_x_mm=100,
field_y_mm=100)`` with otherwise ideal detectors (true entry and exit), 200 MeV, 200 mm
water, held-out seed 1012 (full) / 1013 (EM).  The models are the shipped ones, trained on
the study's pencil beam: the point is what each estimator does with entry angles it never
saw.  The tracks are simulated in memory (``ppnn.sim.transport.simulate``).

Usage::

    .venv/bin/python scripts/evaluate_divergent_beam.py --physics full \
        --plus ppnn/models/ppnn-plus-water200-full --out ppnn/models/ppnn-plus-water200-full/evaluation/cone2m
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from ppnn.core.jsonable import to_jsonable
from ppnn.eval.entry_angle import rmse_vs_entry_angle
from ppnn.eval.evaluation import evaluate_trackset
from ppnn.io.atomic import write_json_atomic, write_text_atomic
from ppnn.nn.shipped import select_shipped_model
from ppnn.reco.ppnn_estimator import PPNNEstimator
from ppnn.reco.ppnn_plus import PPNNPlusEstimator
from ppnn.reco.registry import estimator_for_tracks
from ppnn.sim.phantom import water_phantom
from ppnn.sim.scanner import BeamShape, Scanner
from ppnn.sim.transport import SimulationConfig, simulate

#: the cone beam evaluated: point source 2 m upstream, 100 x 100 mm field at the entrance
CONE = Scanner(name="cone2m", description="cone beam, point source 2 m upstream, 100 x 100 mm field at z = 0",
               beam=BeamShape(kind="cone", source_distance_mm=2000.0, field_x_mm=100.0, field_y_mm=100.0))
SEEDS = {"full": 1012, "em": 1013}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--physics", choices=["full", "em"], default="full")
    ap.add_argument("--protons", type=int, default=200_000)
    ap.add_argument("--plus", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--n-boot", type=int, default=64)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    t0 = time.perf_counter()
    cfg = SimulationConfig(water_phantom(200.0), 200.0, args.physics, args.protons, SEEDS[args.physics], scanner=CONE)
    ts = simulate(cfg)
    sim_s = time.perf_counter() - t0
    m = ts.meta
    ppnn_dir = select_shipped_model(energy_MeV=m.energy_MeV, z_mm=ts.z_mm, phantom=m.phantom, physics=m.physics)
    study_dir = select_shipped_model(energy_MeV=m.energy_MeV, z_mm=ts.z_mm, phantom=m.phantom, physics=m.physics,
                                     arch="ppnn-study")
    ests = {"mlp": estimator_for_tracks("mlp", ts)[0],
            "ppnn": PPNNEstimator(ppnn_dir, ts.z_mm, num_threads=args.threads),
            "ppnn-study": PPNNEstimator(study_dir, ts.z_mm, num_threads=args.threads),
            "ppnn-plus": PPNNPlusEstimator(args.plus, ts.z_mm, num_threads=args.threads)}
    ev = evaluate_trackset(ts, ests, seed=0, n_boot=args.n_boot, dataset=f"cone2m_water200_{args.physics}")
    df = ev.rmse_vs_depth(ks=(None,))
    reps = ev.rmse_replicates(ks=(None,))
    out: dict = {"simulation": {"physics": args.physics, "n_protons": args.protons, "seed": cfg.seed,
                                "tracks": ev.n_tracks, "beam": "cone, source 2000 mm upstream, field 100 x 100 mm",
                                "theta_in_rms_rad": float(np.std(ts.theta_in_rad)), "seconds": round(sim_s, 1)},
                 "models": {"ppnn": str(ppnn_dir), "ppnn-study": str(study_dir), "ppnn-plus": args.plus},
                 "methods": {}}
    mlp = df[df["method"] == "mlp"]["rmse_mm"].to_numpy()[1:-1]
    mlp_reps = reps[(ev.dataset, "mlp", "no cut")][:, 1:-1]
    for k in ests:
        r = df[df["method"] == k]["rmse_mm"].to_numpy()[1:-1]
        rr = reps[(ev.dataset, k, "no cut")][:, 1:-1]
        ratio = r / mlp
        hi = np.quantile(rr / mlp_reps, 0.975, axis=0)
        red = 1 - rr.mean(axis=1) / mlp_reps.mean(axis=1)
        out["methods"][k] = {"mean_rmse_mm": float(r.mean()), "mean_reduction_vs_mlp": float(1 - r.mean() / mlp.mean()),
                             "mean_reduction_ci": [float(np.quantile(red, 0.025)), float(np.quantile(red, 0.975))],
                             "ratio_to_mlp_max": float(ratio.max()), "ratio_to_mlp_max_z_mm": float(ev.z_mm[1:-1][ratio.argmax()]),
                             "depths_above_mlp": int((ratio > 1).sum()), "depths_ci_hi_above_mlp": int((hi > 1).sum())}
    ang = rmse_vs_entry_angle(ev, ts.theta_in_rad, ts.phi_in_rad, edges_rad=np.linspace(-0.025, 0.025, 11),
                              n_boot=args.n_boot)
    d = Path(args.out)
    d.mkdir(parents=True, exist_ok=True)
    write_json_atomic(d / "divergent_beam.json", to_jsonable(out))
    write_text_atomic(d / "rmse_vs_depth.csv", df.to_csv(index=False))
    write_text_atomic(d / "rmse_vs_entry_angle.csv", ang.to_csv(index=False))
    print(json.dumps(to_jsonable(out), indent=1))
    print(ang[["method", "angle_mid_rad", "rmse_mm"]].pivot(index="angle_mid_rad", columns="method", values="rmse_mm"))


if __name__ == "__main__":
    main()
