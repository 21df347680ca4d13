"""Train a shipped PPNN+ model and record the recipe, seeds, wall times and validation loss.

Usage (the shipped models, see ppnn/models/TRAINING_LOG.md; run from the checkout's root)::

    nohup .venv/bin/python scripts/train_ppnn_plus.py --dataset water200_full \
        --out ppnn/models/ppnn-plus-water200-full > train_full.log 2>&1 &

Steps:

1. the training tracks: ``ppnn.sim.datasets.training_config(dataset, --protons, seed=--data-seed)``
   (seed ``2**40 + data_seed``, disjoint from the evaluation seeds 1001-1004), simulated into
   ``--tracks-dir`` (default ``data/training`` of the working directory, not committed) unless a
   current file is there;
2. the MLP baseline operator for the training planes and energy (the MLP calibration policy of
   ``ppnn.reco.mlp_coefficients.coefficients_for``, as ``reconstruct --method mlp`` uses it);
3. ``ppnn.nn.training.train_to_dir`` with ``TrainConfig.from_recipe("fast", arch="ppnn-plus", ...)``;
4. ``train_record.json`` in the model directory: command line, simulation config and time,
   training config, wall times, validation figures, machine.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

from ppnn.io.atomic import write_json_atomic
from ppnn.io.trackset import open_trackset
from ppnn.nn.modelio import read_meta
from ppnn.nn.plus import mlp_baseline_operator
from ppnn.nn.training import TrainConfig, load_training_data, train_to_dir
from ppnn.reco.mlp import mlp_operator
from ppnn.reco.mlp_coefficients import coefficients_for
from ppnn.sim.datasets import dataset_is_current, physics_fingerprint, training_config
from ppnn.sim.transport import simulate_to_file


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--dataset", required=True, help="a ppnn.sim.datasets name, e.g. water200_full")
    ap.add_argument("--protons", type=int, default=400_000, help="primaries simulated for training")
    ap.add_argument("--data-seed", type=int, default=2, help="training seed offset (seed = 2**40 + this)")
    ap.add_argument("--tracks-dir", default="data/training",
                    help="where the training file is cached (default data/training, not committed)")
    ap.add_argument("--out", required=True, help="model directory")
    ap.add_argument("--baseline", choices=["mlp", "linear"], default="mlp")
    ap.add_argument("--epochs", type=int, default=40)
    ap.add_argument("--time-limit-s", type=float, default=1500.0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0, help="split, initial weights and shuffling")
    ap.add_argument("--hidden", default=None, help="trunk widths, e.g. 64,128,128 (default: PLUS_HIDDEN)")
    ap.add_argument("--overwrite", action="store_true")
    args = ap.parse_args()
    t0 = time.perf_counter()
    sim_cfg = training_config(args.dataset, args.protons, seed=args.data_seed)
    tracks = Path(args.tracks_dir) / f"train_{args.dataset}_n{args.protons}_s{args.data_seed}.h5"
    sim_s = 0.0
    if not dataset_is_current(tracks, sim_cfg):
        t = time.perf_counter()
        simulate_to_file(sim_cfg, tracks, progress=False, extra={"physics_fingerprint": physics_fingerprint()})
        sim_s = time.perf_counter() - t
    with open_trackset(tracks) as r:
        coeffs, note = coefficients_for(r.meta.energy_MeV, phantom=r.meta.phantom, z_mm=r.z_mm,
                                        mean_inv_beta2p2_MeV2=r.mean_inv_beta2p2_MeV2)
        z = r.z_mm
    base = mlp_baseline_operator(mlp_operator(z, coeffs), z)
    overrides = {}
    if args.hidden:
        overrides["hidden"] = tuple(int(h) for h in args.hidden.split(","))
    cfg = TrainConfig.from_recipe("fast", arch="ppnn-plus", baseline=args.baseline, epochs=args.epochs,
                                  time_limit_s=args.time_limit_s, num_threads=args.threads, seed=args.seed,
                                  **overrides)
    t = time.perf_counter()
    data = load_training_data(tracks)
    load_s = time.perf_counter() - t
    t_train = time.perf_counter()

    def report(epoch: int, train_loss: float, val_loss: float) -> None:
        print(f"epoch {epoch}: train {train_loss:.5f} val {val_loss:.5f} (normalised MSE), "
              f"{time.perf_counter() - t_train:.0f} s", flush=True)

    out, res = train_to_dir(data, args.out, cfg, progress=False, overwrite=args.overwrite, baseline_operator=base,
                            on_epoch=report)
    meta = read_meta(out)
    record = {
        "command": [sys.executable, *sys.argv],
        "simulation": {"dataset": args.dataset, "n_protons": args.protons, "seed": sim_cfg.seed,
                       "physics": sim_cfg.physics, "energy_MeV": sim_cfg.energy_MeV, "file": str(tracks),
                       "seconds": round(sim_s, 1), "tracks": data.n_tracks},
        "mlp_coefficients": {"note": note, "source": coeffs.source},
        "training": meta["training"], "validation": meta["validation"],
        "model_id": meta["model_id"], "n_parameters": meta["n_parameters"],
        "load_seconds": round(load_s, 1), "total_seconds": round(time.perf_counter() - t0, 1),
        "machine": {"cpu_count": os.cpu_count(), "platform": platform.platform(),
                    "load_average_at_end": os.getloadavg()},
    }
    write_json_atomic(Path(out) / "train_record.json", record)
    print(f"{out}: val RMSE {meta['validation']['rmse_mm']:.4f} mm, {res.epochs_run} epochs "
          f"({res.stopped}), {res.train_time_s:.0f} s", flush=True)


if __name__ == "__main__":
    main()
