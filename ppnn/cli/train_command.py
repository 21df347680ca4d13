"""``python -m ppnn train``: train a PPNN on a track-set file and save the model directory."""

from __future__ import annotations

import argparse
import json
import math
import sys

from ppnn.cli import pathcheck
from ppnn.core.errors import PPNNError

__all__ = ["HELP", "add_arguments", "run"]

HELP = "train a PPNN or a PPNN+ (--arch ppnn-plus; x and y samples of one network) on a track-set file"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``train`` (recipe values are the defaults of the unset options)."""
    parser.add_argument("--tracks", required=True, help="training track-set HDF5 file")
    parser.add_argument("--out", required=True, help="model directory to write, e.g. data/models/ppnn-water200-full")
    parser.add_argument("--recipe", choices=["fast", "paper"], default="fast",
                        help="fast: batch 2048, one-cycle Adam peak lr 3e-3, 40 epochs, 1 thread (CPU); "
                             "paper: the study's batch 32, Adam lr 1e-5, 1000 epochs (GPU)")
    parser.add_argument("--epochs", type=int, default=None, help="maximum epochs (recipe default)")
    parser.add_argument("--batch-size", type=int, default=None, help="samples per step (recipe default)")
    parser.add_argument("--lr", type=float, default=None, help="Adam (peak) learning rate (recipe default)")
    parser.add_argument("--schedule", choices=["constant", "onecycle", "cosine", "plateau"], default=None,
                        help="learning-rate schedule (recipe default)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the split, initial weights and shuffling")
    parser.add_argument("--max-tracks", type=int, default=None, help="use only the first N tracks")
    parser.add_argument("--patience", type=int, default=None,
                        help="early stopping: epochs without a better val loss (default off; 0 = off)")
    parser.add_argument("--time-limit-s", type=float, default=None, help="stop before an epoch would end past this")
    parser.add_argument("--features", default=None,
                        help="comma-separated inputs from dx,dtheta,theta_in,theta_out (default: the study's dx,dtheta)")
    parser.add_argument("--linear-baseline", action="store_true",
                        help="add a least-squares linear map of the inputs to the output (this project's "
                        "option; default off = the study's network form)")
    parser.add_argument("--arch", choices=["ppnn", "ppnn-plus"], default="ppnn",
                        help="ppnn: the study's network (default); ppnn-plus: PPNN+ (both projections and the "
                             "exit energy in, path and per-depth sigma out; docs/ppnn_plus.md)")
    parser.add_argument("--baseline", choices=["mlp", "linear"], default="mlp",
                        help="ppnn-plus: its fixed linear part, the MLP operator (default) or least squares")
    parser.add_argument("--hidden", default=None,
                        help="comma-separated hidden widths (default: 24,48,96 for ppnn, 64,128,128 for ppnn-plus)")
    parser.add_argument("--threads", type=int, default=None,
                        help="torch CPU threads (fast recipe: 1; paper: torch's default)")
    parser.add_argument("--device", default="cpu", help="torch device (cpu; cuda for the paper recipe)")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing model directory")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def _mlp_baseline(tracks: str):
    """PPNN+'s MLP baseline (3, P-2) for the planes and energy of the training file (the MLP
    calibration policy of ``reconstruct --method mlp``)."""
    from ppnn.io.trackset import open_trackset
    from ppnn.nn.plus import mlp_baseline_operator
    from ppnn.reco.mlp import mlp_operator
    from ppnn.reco.mlp_coefficients import coefficients_for

    with open_trackset(tracks) as r:
        coeffs, _ = coefficients_for(r.meta.energy_MeV, phantom=r.meta.phantom, z_mm=r.z_mm,
                                     mean_inv_beta2p2_MeV2=r.mean_inv_beta2p2_MeV2)
        return mlp_baseline_operator(mlp_operator(r.z_mm, coeffs), r.z_mm)


def run(args: argparse.Namespace) -> int:
    """Train, save, print a JSON summary on stdout; exit status 0."""
    # torch (4-5 s) is imported here: `ppnn --help` imports every command module (ppnn.cli.main)
    from ppnn.nn.training import TrainConfig, train_to_dir

    pathcheck.input_file(args.tracks, option="--tracks", kind="trackset")
    pathcheck.output_dir(args.out, option="--out")
    overrides = dict(
        epochs=args.epochs, batch_size=args.batch_size, lr=args.lr, schedule=args.schedule,
        max_tracks=args.max_tracks, time_limit_s=args.time_limit_s, num_threads=args.threads,
        features=tuple(f.strip() for f in args.features.split(",") if f.strip()) if args.features else None,
    )
    overrides = {k: v for k, v in overrides.items() if v is not None}  # unset options: recipe values
    if args.linear_baseline:
        overrides["linear_baseline"] = True
    if args.patience is not None:
        overrides["patience"] = None if args.patience == 0 else args.patience
    if args.hidden:
        try:
            overrides["hidden"] = tuple(int(h) for h in args.hidden.split(",") if h.strip())
        except ValueError:
            raise PPNNError(f"--hidden: expected comma-separated integers, got {args.hidden!r}") from None
    base = None
    if args.arch == "ppnn-plus":
        overrides |= {"arch": "ppnn-plus", "baseline": args.baseline}
        if args.baseline == "mlp":
            base = _mlp_baseline(args.tracks)
    config = TrainConfig.from_recipe(args.recipe, seed=args.seed, device=args.device, **overrides)
    out_dir, result = train_to_dir(args.tracks, args.out, config, progress=not args.quiet, overwrite=args.overwrite,
                                   baseline_operator=base)
    summary = {
        "model_dir": str(out_dir),
        "recipe": config.recipe,
        "epochs_run": result.epochs_run,
        "best_epoch": result.best_epoch,
        "stopped": result.stopped,
        "val_loss_normalised": result.best_val_loss,
        "val_rmse_mm": math.sqrt(result.best_val_mse_mm2),
        "train_time_s": round(result.train_time_s, 1),
        "epoch_time_s": round(result.epoch_time_s, 2),
        "n_train_samples": result.n_train_samples,
        "n_val_samples": result.n_val_samples,
    }
    json.dump(summary, sys.stdout, indent=1)
    sys.stdout.write("\n")
    return 0
