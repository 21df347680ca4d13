"""``python -m ppnn train-segment``: make a segment model (a learned path for any object) from a random object family."""

from __future__ import annotations

import argparse
import sys

from ppnn.cli import pathcheck
from ppnn.core.errors import PPNNError

__all__ = ["HELP", "add_arguments", "run"]

HELP = ("train the learned path for any object (PPNN+ on segments): Monte Carlo tracks through a seeded family of "
        "random slab objects (lung to bone, air gaps, 20 mm up to 0.93 of the range), the MLP of each segment plus "
        "a learned correction and sigma on a normalised depth grid")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options (the shipped recipe's values are the defaults)."""
    parser.add_argument("--out", required=True, help="model directory to write (ppnn/models/ppnn-plus-segment-full)")
    parser.add_argument("--objects", type=int, default=400, help="random objects (default 400)")
    parser.add_argument("--protons-per-object", type=int, default=5000, help="primaries per object (default 5000)")
    parser.add_argument("--family-seed", type=int, default=0, help="seed of the object family (default 0)")
    parser.add_argument("--physics", choices=["em", "full"], default="full", help="physics (default full)")
    parser.add_argument("--epochs", type=int, default=None, help="maximum epochs (shipped recipe: 30)")
    parser.add_argument("--time-limit-s", type=float, default=None, help="training time limit, s (shipped: 1500)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the split, initial weights and shuffling")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing model directory")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    """Simulate, train, write; print the validation figures; returns 0."""
    out = pathcheck.output_dir(args.out, option="--out")
    if out.exists() and any(out.iterdir()) and not args.overwrite:
        raise PPNNError(f"--out {out}: exists (pass --overwrite to replace it)")
    from ppnn.reco.segment_model import segment_train_config, train_segment_model
    from ppnn.sim.random_objects import ObjectFamily

    family = ObjectFamily(n_objects=args.objects, protons_per_object=args.protons_per_object, seed=args.family_seed,
                          physics=args.physics)
    overrides = {k: v for k, v in (("epochs", args.epochs), ("time_limit_s", args.time_limit_s)) if v is not None}
    config = segment_train_config(seed=args.seed, **overrides)
    path, result = train_segment_model(family, config, out, overwrite=args.overwrite, progress=not args.quiet)
    v = result.validation
    print(f"wrote {path}: {result.n_train_samples} training samples, best epoch {result.best_epoch} of "
          f"{len(result.history)}, {result.train_time_s:.0f} s; validation MSE {v['val_mse_normalised']:.4g} "
          f"(normalised), coverage before calibration {v['coverage_1sigma_uncalibrated']:.3f}", file=sys.stderr)
    return 0
