#!/usr/bin/env python
"""Train the PPNN with the fast and the paper recipe on the same data and time budget.

Writes one JSON file with both loss histories (per epoch: train/val loss in
normalised units and in mm^2, lr, cumulative wall time), the wall times, the best
validation losses, how far the paper recipe got (epochs of its 1000), and whether /
when the fast recipe came within 2 % of the paper recipe's best validation loss.
As an extra reference it records the validation loss of the least-squares affine
map (dx, dtheta) -> path (the optimum for purely Gaussian scattering).

Usage (from the repository root)::

    .venv/bin/python scripts/compare_recipes.py --tracks data/tracks/water200_full.h5 \\
        --max-tracks 400000 --budget-s 600 --out results/recipes_water200_full.json
    .venv/bin/python scripts/compare_recipes.py --synthetic 400000 --budget-s 600 --out /tmp/recipes.json

``--paper-device cuda`` runs the paper recipe on a GPU (the study's setting).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time

import numpy as np

from ppnn.io.atomic import write_json_atomic
from ppnn.nn.training import TrainConfig, load_training_data, split_tracks, train, training_data_from_trackset
from ppnn.sim.synthetic import make_synthetic_trackset


def affine_baseline(data, seed: int, val_fraction: float) -> dict:
    """Validation loss of the least-squares affine map (dx, dtheta) -> interior offsets."""
    tr, va, _, _ = split_tracks(data.n_tracks, data.n_samples // data.n_tracks, val_fraction, seed)

    def design(idx):
        return np.stack([np.ones(len(idx)), data.pos_out_mm[idx] - data.pos_in_mm[idx],
                         data.ang_out_rad[idx] - data.ang_in_rad[idx]], 1)

    y_tr = data.offsets_mm[tr].astype(np.float64)
    coef, *_ = np.linalg.lstsq(design(tr), y_tr, rcond=None)
    std = y_tr.std(0)
    std[std == 0] = 1.0
    res = data.offsets_mm[va] - design(va) @ coef
    return {"val_loss": float(np.mean((res / std) ** 2)), "val_mse_mm2": float(np.mean(res**2))}


def run_recipe(data, recipe: str, budget_s: float, seed: int, threads: int | None, device: str) -> dict:
    extra = {} if threads is None else {"num_threads": threads}  # default: the recipe's threads
    cfg = TrainConfig.from_recipe(recipe, seed=seed, time_limit_s=budget_s, device=device, **extra)
    t0 = time.perf_counter()
    result = train(data, cfg, progress=True)
    return {
        "recipe": recipe,
        "config": cfg.to_json_dict(),
        "wall_time_s": time.perf_counter() - t0,
        "train_time_s": result.train_time_s,
        "epoch_time_s": result.epoch_time_s,
        "epochs_run": result.epochs_run,
        "epochs_planned": cfg.epochs,
        "stopped": result.stopped,
        "best_epoch": result.best_epoch,
        "best_val_loss": result.best_val_loss,
        "best_val_mse_mm2": result.best_val_mse_mm2,
        "history": result.history,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--tracks", help="track-set HDF5 file")
    src.add_argument("--synthetic", type=int, help="use N synthetic Gaussian tracks (ppnn.sim.synthetic)")
    ap.add_argument("--max-tracks", type=int, default=None)
    ap.add_argument("--budget-s", type=float, default=600.0, help="training time budget per recipe, s")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--paper-device", default="cpu")
    ap.add_argument("--recipes", default="fast,paper")
    ap.add_argument("--out", required=True, help="JSON output")
    args = ap.parse_args(argv)

    t0 = time.perf_counter()
    if args.tracks:
        data = load_training_data(args.tracks, max_tracks=args.max_tracks)
    else:
        data = training_data_from_trackset(make_synthetic_trackset(args.synthetic, seed=args.seed, nuclear_fraction=0.15),
                                           file="synthetic")
    load_s = time.perf_counter() - t0
    report: dict = {
        "data": data.provenance | {"n_samples": data.n_samples, "energy_MeV": data.energy_MeV,
                                   "physics": data.physics, "load_time_s": load_s},
        "machine": {"platform": platform.platform(), "cpu_count": os.cpu_count()},
        "budget_s": args.budget_s,
        "affine_lstsq_baseline": affine_baseline(data, args.seed, 0.2),
        "runs": {},
    }
    for recipe in [r.strip() for r in args.recipes.split(",") if r.strip()]:
        device = args.paper_device if recipe == "paper" else "cpu"
        report["runs"][recipe] = run_recipe(data, recipe, args.budget_s, args.seed, args.threads, device)
        print(f"{recipe}: best val loss {report['runs'][recipe]['best_val_loss']:.5g} after "
              f"{report['runs'][recipe]['epochs_run']} epochs, {report['runs'][recipe]['train_time_s']:.0f} s",
              file=sys.stderr)
    runs = report["runs"]
    if "fast" in runs and "paper" in runs:
        target = 1.02 * runs["paper"]["best_val_loss"]
        reached = [h for h in runs["fast"]["history"] if h["val_loss"] <= target]
        report["comparison"] = {
            "paper_best_val_loss": runs["paper"]["best_val_loss"],
            "paper_epochs_run": runs["paper"]["epochs_run"],
            "paper_plateau_reached": runs["paper"]["epochs_run"] >= 400,  # the study: flat after ~400 epochs
            "fast_best_val_loss": runs["fast"]["best_val_loss"],
            "fast_over_paper": runs["fast"]["best_val_loss"] / runs["paper"]["best_val_loss"],
            "fast_within_2pct": bool(reached),
            "fast_time_to_within_2pct_s": reached[0]["time_s"] if reached else math.nan,
        }
    write_json_atomic(args.out, report, indent=1, default=float)
    print(json.dumps(report.get("comparison", {}), indent=1, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
