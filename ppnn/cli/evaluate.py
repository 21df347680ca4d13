"""``python -m ppnn evaluate``: RMSE per depth per method with bootstrap CIs, after a sigma cut."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from ppnn.cli import paths

__all__ = ["HELP", "add_arguments", "run", "evaluate_file"]

HELP = "RMSE per depth (x, y pooled) of path estimators on a track set, with sigma cuts and 95 % CIs"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the command's options."""
    parser.add_argument("--tracks", required=True, metavar="F.h5", help="track-set file with true paths")
    parser.add_argument("--methods", required=True, help="comma-separated: slp,csp,mlp,mlp-reference,ppnn")
    parser.add_argument("--model", metavar="DIR",
                        help="PPNN model directory (default: the shipped model that fits the tracks)")
    parser.add_argument("--mlp-coeffs", metavar="COEFFS.json", help="MLP coefficients (calibrate-mlp)")
    parser.add_argument("--no-log-factor", action="store_true", help="MLP without (1+0.038 ln(L/X0))^2")
    parser.add_argument("--cut", default="none", choices=["none", "1", "2", "3"],
                        help="keep tracks with exit energy, dtheta and dphi within k sigma (core fit)")
    parser.add_argument("--n-boot", type=int, default=200, help="bootstrap replicates")
    parser.add_argument("--seed", type=int, default=0, help="bootstrap seed")
    parser.add_argument("--chunk-size", type=int, default=100_000, help="tracks per chunk")
    parser.add_argument("--json", required=True, metavar="OUT.json", help="output JSON")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def evaluate_file(tracks: str, methods: list[str], *, model: str | None = None,
                  mlp_coeffs: str | None = None, log_factor: bool = True, cut: float | None = None,
                  n_boot: int = 200, seed: int = 0, chunk_size: int = 100_000,
                  progress: bool = False) -> dict:
    """Evaluate ``methods`` on a track-set file; returns the JSON-able result dict."""
    import numpy as np
    from tqdm import tqdm

    from ppnn import __version__
    from ppnn.cli.reconstruct import build_estimator
    from ppnn.eval.cuts import SigmaCut
    from ppnn.core.errors import PPNNError
    from ppnn.reco.registry import ESTIMATORS, predict_xy
    from ppnn.eval.metrics import RMSEAccumulator
    from ppnn.io.trackset import open_trackset

    bad = [m for m in methods if m not in ESTIMATORS]
    if bad or not methods:
        raise PPNNError(f"--methods: unknown {bad or '(none)'}; expected some of {', '.join(ESTIMATORS)}")
    with open_trackset(tracks) as r:
        n, p = r.n_tracks, r.n_planes
        cut_fields = ["energy_out_MeV", "theta_in_rad", "theta_out_rad", "phi_in_rad", "phi_out_rad"]
        cols = {k: [] for k in cut_fields}
        for ch in r.iter_chunks(max(chunk_size, 1_000_000), cut_fields):
            for k in cut_fields:
                cols[k].append(ch[k])
        cols = {k: np.concatenate(v) if v else np.zeros(0, np.float32) for k, v in cols.items()}
        sc = SigmaCut.fit_tracks(cols) if cut is not None else None
        keep = sc.mask_tracks(cut, cols) if sc is not None else np.ones(n, dtype=bool)
        del cols
        ests, notes = {}, {}
        for m in methods:
            ests[m], notes[m] = build_estimator(m, r.z_mm, r.meta, model=model, mlp_coeffs=mlp_coeffs,
                                                log_factor=log_factor,
                                                mean_inv_beta2p2_MeV2=r.mean_inv_beta2p2_MeV2)
        accs = {m: RMSEAccumulator(p, n_boot, seed) for m in methods}
        bar = tqdm(total=n, unit="track", file=sys.stderr, disable=not progress, desc="evaluate")
        start = 0
        for ch in r.iter_chunks(chunk_size, ["x_mm", "y_mm", "theta_in_rad", "theta_out_rad",
                                             "phi_in_rad", "phi_out_rad", "energy_in_MeV",
                                             "energy_out_MeV"]):
            c = ch["x_mm"].shape[0]
            k = keep[start:start + c]
            start += c
            bar.update(c)
            if not k.any():
                continue
            sub = {f: v[k] for f, v in ch.items()}
            for m, est in ests.items():
                px, py = predict_xy(est, sub)
                accs[m].add(px, py, sub["x_mm"], sub["y_mm"])
        bar.close()
        result = {
            "tracks_file": str(tracks), "n_tracks_total": n, "z_mm": r.z_mm.tolist(),
            "energy_MeV": r.meta.energy_MeV, "phantom": r.meta.phantom, "physics": r.meta.physics,
            "trackset_seed": r.meta.seed,
            "cut": {"k_sigma": cut, "variables": ["energy_out_MeV", "dtheta_rad", "dphi_rad"],
                    "fits": sc.to_json_dict() if sc is not None else None,
                    "n_kept": int(keep.sum()), "fraction_kept": float(keep.mean()) if n else 0.0,
                    "fit": "iterated truncated-Gaussian core fit, window +-2.5 sigma"},
            "methods": {},
            "software_version": __version__,
        }
        for m in methods:
            res = accs[m].result().to_json_dict()
            res["estimator"] = ests[m].metadata()
            res["mlp_calibration"] = notes[m]
            result["methods"][m] = res
    return result


def run(args: argparse.Namespace) -> int:
    """Evaluate and write the JSON atomically; prints a short table; returns 0."""
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    cut = None if args.cut == "none" else float(args.cut)
    tracks = paths.input_file(args.tracks, option="--tracks", kind="trackset")
    if args.mlp_coeffs is not None:
        paths.input_file(args.mlp_coeffs, option="--mlp-coeffs", kind="json")
    out = paths.output_file(args.json, option="--json")
    model = args.model
    if "ppnn" in methods or model is not None:
        model = str(paths.model_or_shipped(model, tracks, command="evaluate"))
    res = evaluate_file(str(tracks), methods, model=model, mlp_coeffs=args.mlp_coeffs,
                        log_factor=not args.no_log_factor, cut=cut, n_boot=args.n_boot,
                        seed=args.seed, chunk_size=args.chunk_size, progress=not args.no_progress)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp{os.getpid()}")
    tmp.write_text(json.dumps(res, indent=1), encoding="utf-8")
    os.replace(tmp, out)
    print(f"cut {args.cut}: kept {res['cut']['n_kept']} of {res['n_tracks_total']} tracks "
          f"({100 * res['cut']['fraction_kept']:.2f} %)")
    for m, r in res["methods"].items():
        rm = r["rmse_mm"]
        j = max(range(len(rm)), key=rm.__getitem__)
        print(f"{m:14s} mean RMSE {r['mean_rmse_mm']:.4f} mm "
              f"[{r['mean_rmse_ci_mm'][0]:.4f}, {r['mean_rmse_ci_mm'][1]:.4f}]  "
              f"peak {rm[j]:.4f} mm at z = {res['z_mm'][j]:g} mm")
    print(f"written {out}")
    return 0
