"""Train a PPNN on what a scanner measures and compare it with the MLP variants.

Usage::

    python scripts/train_scanner_ppnn.py [--scanner silicon-strip] [--train-protons 2400000]
        [--eval-protons 360000] [--recipe fast] [--epochs N] [--out ppnn/models/ppnn-water200-full-silicon-strip]
        [--study-model ppnn/models/ppnn-water200-full] [--json docs/scanner_quality.json]
        [--features dx,dtheta,theta_in] [--no-linear-baseline] [--time-limit-s S] [--evaluate-only]

1. simulates (or reuses, under ``data/tracks/``) the training set
   ``scanner_training_config("water200_full_<scanner>")`` and the evaluation set
   ``SCANNER_DATASETS["water200_full_<scanner>"]`` (200 MeV, 200 mm water, full physics);
2. builds the training samples from the *measured* inputs: entry/exit positions and
   angles extrapolated from the trackers, the measured exit energy; the targets are
   the true interior positions minus the measured entry position (the network's
   output convention), so the network learns the detector;
3. trains with the chosen recipe into ``--out`` (safetensors + meta.json + history.json);
4. evaluates on the measured inputs of the evaluation set, against the true path,
   without cuts and with 3 sigma cuts on the measured quantities: slp-meas, mlp-meas,
   mlp-tracker, mlp-energy, csp-opt, the new PPNN and the study's PPNN trained on ideal
   data (``--study-model``), RMSE per depth with 95 % bootstrap CIs, and writes the table
   and the goal checks (tracker-aware MLP and measured-data PPNN against the plain MLP) to ``--json``.

Inputs: by default the network sees ``dx``, ``dtheta`` *and* the measured entry angle
``theta_in``: with a tracker the entry direction is measured with ~3 mrad of noise and
plane scattering, and the MLP weighs the entry and exit angles separately, so the
study's two features cannot represent it (docs/scanner.md).  The linear baseline
(``--linear-baseline``, the shipped models' form) is on by default.

Long: the default training set and recipe take hours on the 2-core machine; ``--smoke``
runs the whole chain on 6000 / 3000 protons and one epoch in about a minute.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np


def _measured_training_data(ts, e_in: float):
    """TrainingData whose inputs are the scanner's measurement and whose targets are the truth."""
    from ppnn.nn.training import training_data_from_arrays
    from ppnn.reco.measured import measured_inputs

    f = measured_inputs(ts, energy_in_MeV=e_in)
    x = np.array(ts.x_mm, dtype=np.float32, copy=True)
    y = np.array(ts.y_mm, dtype=np.float32, copy=True)
    x[:, 0], x[:, -1] = f["x_in_mm"], f["x_out_mm"]  # endpoints = measured, interior = true path
    y[:, 0], y[:, -1] = f["y_in_mm"], f["y_out_mm"]
    return training_data_from_arrays(
        ts.z_mm, x, f["theta_in_rad"], f["theta_out_rad"], y, f["phi_in_rad"], f["phi_out_rad"],
        energy_MeV=ts.meta.energy_MeV, phantom=ts.meta.phantom, physics=ts.meta.physics,
        provenance={"n_tracks": int(ts.n_tracks), "seed": ts.meta.seed, "inputs": "measured",
                    "scanner": ts.meta.extra.get("scanner", {}).get("name")},
        energy_out_MeV=f["energy_out_MeV"],
    )


def _tracks(config, path: Path):
    from ppnn.io.trackset import read_trackset
    from ppnn.sim.transport import simulate_to_file

    if not path.exists():
        print(f"simulating {config.n_protons} protons into {path} ...", flush=True)
        simulate_to_file(config, path, progress=True)
    return read_trackset(path)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scanner", default="silicon-strip", help="silicon-strip | thick-tracker (default silicon-strip)")
    ap.add_argument("--train-protons", type=int, default=2_400_000, help="training primaries (default 2.4e6)")
    ap.add_argument("--eval-protons", type=int, default=None, help="evaluation primaries (default: the set's 360000)")
    ap.add_argument("--recipe", default="fast", help="fast | paper (default fast)")
    ap.add_argument("--epochs", type=int, default=None, help="override the recipe's epochs")
    ap.add_argument("--data-dir", default="data/tracks", help="where the track sets are cached")
    ap.add_argument("--out", default=None, help="model directory (default ppnn/models/ppnn-water200-full-<scanner>)")
    ap.add_argument("--study-model", default="ppnn/models/ppnn-water200-full", help="PPNN trained on ideal data")
    ap.add_argument("--json", default=None, help="write the comparison table and goal checks as JSON")
    ap.add_argument("--smoke", action="store_true", help="tiny run of the whole chain (6000/3000 protons, 1 epoch)")
    ap.add_argument("--overwrite", action="store_true", help="replace an existing model directory")
    ap.add_argument("--features", default="dx,dtheta,theta_in",
                    help="comma-separated network inputs (default dx,dtheta,theta_in)")
    ap.add_argument("--no-linear-baseline", action="store_true", help="the study's form (no linear baseline)")
    ap.add_argument("--time-limit-s", type=float, default=None, help="stop training after this many seconds")
    ap.add_argument("--seed", type=int, default=0, help="training seed (split, weights, shuffling)")
    ap.add_argument("--n-boot", type=int, default=200, help="bootstrap replicates of the 95 %% CIs (default 200)")
    ap.add_argument("--evaluate-only", action="store_true", help="evaluate the model in --out, train nothing")
    ap.add_argument("--figures", default=None,
                    help="also write the degradation figure (PNG + CSV, both cuts) into this folder, e.g. docs/figures")
    ap.add_argument("--figures-only", action="store_true",
                    help="only (re)write --figures from the existing --json result; no simulation, no training")
    ap.add_argument("--arch", choices=["ppnn", "ppnn-plus"], default="ppnn",
                    help="ppnn (default) or ppnn-plus (both projections, the measured exit energy, a sigma; "
                         "MLP baseline)")
    args = ap.parse_args(argv)

    import dataclasses

    from ppnn.analysis.scanner_figures import SCANNER_METHODS, comparison_table
    from ppnn.nn.plus import mlp_baseline_operator
    from ppnn.reco.mlp import mlp_operator
    from ppnn.reco.mlp_coefficients import coefficients_for
    from ppnn.io.atomic import write_json_atomic
    from ppnn.nn.training import TrainConfig, train_to_dir
    from ppnn.reco.measured import entry_energy_of
    from ppnn.sim.scanner_datasets import SCANNER_DATASETS, scanner_training_config

    if args.figures_only:
        if not (args.json and args.figures):
            raise SystemExit("--figures-only needs --json (the result to read) and --figures (the folder)")
        _write_figures(json.loads(Path(args.json).read_text()), Path(args.figures))
        return 0
    name = f"water200_full_{args.scanner}"
    n_train = 6000 if args.smoke else args.train_protons
    eval_cfg = SCANNER_DATASETS[name] if name in SCANNER_DATASETS else None
    if eval_cfg is None:
        raise SystemExit(f"unknown scanner data set {name!r}; known: {', '.join(SCANNER_DATASETS)}")
    n_eval = 3000 if args.smoke else (args.eval_protons or eval_cfg.n_protons)
    eval_cfg = dataclasses.replace(eval_cfg, n_protons=n_eval)
    data_dir = Path(args.data_dir)
    tag = "-smoke" if args.smoke else ""
    train_ts = (None if args.evaluate_only else
                _tracks(scanner_training_config(name, n_train), data_dir / f"{name}-train-{n_train}{tag}.h5"))
    eval_ts = _tracks(eval_cfg, data_dir / f"{name}-eval-{n_eval}{tag}.h5")
    plus = args.arch == "ppnn-plus"
    prefix = "ppnn-plus" if plus else "ppnn"
    out = Path(args.out or f"ppnn/models/{prefix}-water200-full-{args.scanner}{tag}")
    features = tuple(f.strip() for f in args.features.split(",") if f.strip())
    overrides: dict = ({"arch": "ppnn-plus", "baseline": "mlp"} if plus else
                       {"features": features, "linear_baseline": not args.no_linear_baseline})
    overrides["seed"] = args.seed
    if args.smoke:
        overrides["epochs"] = 1
    elif args.epochs is not None:
        overrides["epochs"] = args.epochs
    if args.time_limit_s is not None:
        overrides["time_limit_s"] = args.time_limit_s
    config = TrainConfig.from_recipe(args.recipe, **overrides)
    train_info: dict = {}
    if args.evaluate_only:
        model_dir = out
    else:
        e_in = entry_energy_of(train_ts.meta)
        data = _measured_training_data(train_ts, e_in)
        base = None
        if plus:  # the PPNN+'s fixed linear part: the MLP operator of the training planes (as train_ppnn_plus.py)
            coeffs, _ = coefficients_for(train_ts.meta.energy_MeV, phantom=train_ts.meta.phantom, z_mm=train_ts.z_mm,
                                         mean_inv_beta2p2_MeV2=train_ts.mean_inv_beta2p2_MeV2)
            base = mlp_baseline_operator(mlp_operator(train_ts.z_mm, coeffs), train_ts.z_mm)
        t0 = time.perf_counter()
        model_dir, result = train_to_dir(data, out, config, overwrite=args.overwrite or args.smoke,
                                         baseline_operator=base)
        train_wall_s = time.perf_counter() - t0
        print(f"trained {model_dir} in {train_wall_s:.0f} s, best val loss {result.best_val_loss:.4g}", flush=True)
        train_info = {"train_tracks": int(train_ts.n_tracks), "train_wall_s": round(train_wall_s, 1),
                      "best_val_loss": float(result.best_val_loss)}
        del data, train_ts  # free the training arrays before the evaluation

    models = {f"{prefix}-measured": (model_dir, args.arch)}
    if Path(args.study_model).exists():
        models["ppnn-study"] = (Path(args.study_model), "ppnn")
    table = comparison_table(eval_ts, SCANNER_METHODS, models=models, ks=(None, 3.0), dataset=name,
                             n_boot=args.n_boot)
    checks = _goals(table)
    for k, v in checks.items():
        print(f"{k}: {v}")
    if args.json:
        write_json_atomic(args.json, {"dataset": name, "model": str(model_dir), "arch": args.arch,
                                      "recipe": config.recipe,
                                      "features": None if plus else list(features), "n_boot": args.n_boot,
                                      "train_primaries": n_train, "eval_primaries": n_eval,
                                      "eval_seed": eval_cfg.seed, "study_model": str(args.study_model),
                                      "eval_tracks": int(eval_ts.n_tracks), **train_info,
                                      "goals": checks,
                                      # 1e-6 mm: far below the CIs, and half the file
                                      "table": table.round(_ROUND).to_dict(orient="list")},
                          allow_nan=True)
        print(f"wrote {args.json}")
        if args.figures:
            _write_figures(json.loads(Path(args.json).read_text()), Path(args.figures))
    return 0


def _write_figures(result: dict, out: Path) -> None:
    """``scanner-degradation[-3sigma].png`` and ``.csv``: :func:`ppnn.analysis.scanner_figures.degradation_figure`."""
    import pandas as pd

    from ppnn.analysis.export import FigureExport, export_all
    from ppnn.analysis.scanner_figures import degradation_figure

    table = pd.DataFrame(result["table"])
    items = []
    for cut, suffix in (("no cut", ""), ("3 sigma", "-3sigma")):
        fig = degradation_figure(table, cut=cut, methods=[m for m in ("ppnn-study", "ppnn-measured",
                                                                      "ppnn-plus-measured", "mlp-tracker")
                                                          if (table["method"] == m).any()],
                                 title=f"{result.get('dataset', '')}: measured inputs, {cut}")
        keep = table[(table["cut"] == cut) & table["method"].isin(["ppnn-study", "ppnn-measured",
                                                                    "ppnn-plus-measured", "mlp-tracker"])]
        items.append(FigureExport(f"scanner-degradation{suffix}", fig, {"": keep}))
    out.mkdir(parents=True, exist_ok=True)
    for p in export_all(items, out, formats=("png",)):
        print(f"wrote {p}")


#: decimals of the JSON table's columns (mm, fraction)
_ROUND = {"rmse_mm": 6, "ci_lo_mm": 6, "ci_hi_mm": 6, "fraction_kept": 6}


def _goals(table) -> dict:
    """Goal checks: the tracker-aware MLP vs the plain MLP, the measured-data PPNN vs both."""
    def curve(method: str, cut: str):
        g = table[(table["method"] == method) & (table["cut"] == cut)]
        return g["z_mm"].to_numpy(), g["rmse_mm"].to_numpy(), g["ci_lo_mm"].to_numpy(), g["ci_hi_mm"].to_numpy()

    out = {}
    for cut in ("no cut", "3 sigma"):
        z, tr, _, _ = curve("mlp-tracker", cut)
        _, ml, _, _ = curve("mlp-meas", cut)
        out[f"mlp-tracker <= mlp-meas at every depth ({cut})"] = bool(np.all(tr <= ml))
        for net in ("ppnn-measured", "ppnn-plus-measured"):
            _, pp, lo, hi = curve(net, cut)
            if pp.size:
                _net_goals(out, net, cut, z, pp, lo, hi, tr)
        _, ps, _, _ = curve("ppnn-study", cut)
        _, pm, _, _ = curve("ppnn-measured", cut)
        if ps.size and pm.size:
            out[f"mean RMSE ppnn-study / ppnn-measured ({cut})"] = float(np.mean(ps) / np.mean(pm))
        if ps.size:
            inner = (z >= 10) & (z <= 190)
            out[f"mean RMSE ppnn-study / mlp-tracker at 10-190 mm ({cut})"] = float(
                np.mean(ps[inner]) / np.mean(tr[inner]))
    return out


def _net_goals(out: dict, net: str, cut: str, z, pp, lo, hi, tr) -> None:
    """The item-6 checks of one network's curve ``pp`` (CI ``lo``-``hi``) against the tracker-aware MLP ``tr``."""
    inner = (z >= 10) & (z <= 190)
    out[f"{net} <= mlp-tracker at 10-190 mm ({cut})"] = bool(np.all(pp[inner] <= tr[inner]))
    out[f"{net} within 1 % of mlp-tracker at 10-190 mm ({cut})"] = bool(np.all(pp[inner] <= 1.01 * tr[inner]))
    ratio = pp[inner] / tr[inner]
    i = int(np.argmax(ratio))
    out[f"worst {net} / mlp-tracker at 10-190 mm ({cut})"] = {
        "ratio": float(ratio[i]), "z_mm": float(z[inner][i]), "rmse_mm": float(pp[inner][i]),
        "ci_mm": [float(lo[inner][i]), float(hi[inner][i])], "mlp_tracker_mm": float(tr[inner][i]),
        "depths_above": int(np.sum(ratio > 1.0))}
    out[f"mean RMSE {net} / mlp-tracker at 10-190 mm ({cut})"] = float(np.mean(pp[inner]) / np.mean(tr[inner]))


if __name__ == "__main__":
    raise SystemExit(main())
