"""``python -m ppnn reconstruct``: predicted x and y paths of every track, streamed by chunks."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from ppnn.cli import paths

__all__ = ["HELP", "add_arguments", "run", "build_estimator"]

HELP = "predict the paths (x and y at every plane) of a track set with slp|csp|mlp|mlp-reference|ppnn"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the command's options."""
    from ppnn.reco.registry import ESTIMATORS

    parser.add_argument("--tracks", required=True, metavar="F.h5", help="track-set file")
    parser.add_argument("--method", required=True, choices=list(ESTIMATORS), help="path estimator")
    parser.add_argument("--model", metavar="DIR",
                        help="PPNN model directory (method ppnn; default: the shipped model that fits the tracks)")
    parser.add_argument("--mlp-coeffs", metavar="COEFFS.json",
                        help="MLP coefficients from calibrate-mlp (default: built-in set for the energy)")
    parser.add_argument("--no-log-factor", action="store_true", help="MLP without (1+0.038 ln(L/X0))^2")
    parser.add_argument("--out", required=True, metavar="PATHS.h5", help="output HDF5 file")
    parser.add_argument("--chunk-size", type=int, default=100_000, help="tracks per chunk (bounded memory)")
    parser.add_argument("--dtype", choices=["float32", "float64"], default="float32",
                        help="stored precision of the predicted positions")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def build_estimator(method: str, z_mm, meta, *, model: str | None = None,
                    mlp_coeffs: str | None = None, log_factor: bool = True,
                    mean_inv_beta2p2_MeV2=None, dtype=None):
    """Estimator for a track set's geometry following the MLP calibration policy."""
    import numpy as np

    from ppnn.reco.registry import make_estimator
    from ppnn.reco.mlp_coefficients import coefficients_for

    coeffs, note = None, None
    if method in ("mlp", "mlp-reference"):
        coeffs, note = coefficients_for(meta.energy_MeV, phantom=meta.phantom, z_mm=z_mm,
                                        mean_inv_beta2p2_MeV2=mean_inv_beta2p2_MeV2,
                                        path=mlp_coeffs, log_factor=log_factor)
    est = make_estimator(method, z_mm, energy_MeV=meta.energy_MeV, model_dir=model,
                         mlp_coefficients=coeffs, dtype=dtype or np.float64)
    return est, note


def run(args: argparse.Namespace) -> int:
    """Write PATHS.h5 (x_pred_mm, y_pred_mm (N, P), z_mm, metadata JSON attribute); returns 0."""
    import h5py
    from ppnn.io.paths import create_paths_datasets
    import numpy as np
    from tqdm import tqdm

    from ppnn import __version__
    from ppnn.core.errors import PPNNError
    from ppnn.reco.registry import predict_xy
    from ppnn.io.trackset import open_trackset

    if args.chunk_size < 1:
        raise PPNNError(f"--chunk-size: expected >= 1, got {args.chunk_size}")
    tracks = paths.input_file(args.tracks, option="--tracks", kind="trackset")
    if args.mlp_coeffs is not None:
        paths.input_file(args.mlp_coeffs, option="--mlp-coeffs", kind="json")
    out = paths.output_file(args.out, option="--out")
    model = args.model
    if args.method == "ppnn" or model is not None:
        model = str(paths.model_or_shipped(model, tracks, command="reconstruct"))
    dtype = np.dtype(args.dtype)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp{os.getpid()}")
    with open_trackset(args.tracks) as r:
        est, note = build_estimator(args.method, r.z_mm, r.meta, model=model,
                                    mlp_coeffs=args.mlp_coeffs, log_factor=not args.no_log_factor,
                                    mean_inv_beta2p2_MeV2=r.mean_inv_beta2p2_MeV2, dtype=dtype)
        n, p = r.n_tracks, r.n_planes
        meta = {"method": args.method, "estimator": est.metadata(), "mlp_calibration": note,
                "tracks_file": str(args.tracks), "n_tracks": n, "energy_MeV": r.meta.energy_MeV,
                "phantom": r.meta.phantom, "software_version": __version__,
                "model_dir": model}
        bar = tqdm(total=n, unit="track", file=sys.stderr, disable=args.no_progress,
                   desc=f"reconstruct {args.method}")
        try:
            with h5py.File(tmp, "w") as h5:
                dx, dy = create_paths_datasets(h5, r.z_mm, n, dtype, meta)
                start = 0
                fields = ["x_mm", "y_mm", "theta_in_rad", "theta_out_rad", "phi_in_rad",
                          "phi_out_rad", "energy_in_MeV", "energy_out_MeV"]
                for chunk in r.iter_chunks(args.chunk_size, fields):
                    c = chunk["x_mm"].shape[0]
                    bx = np.empty((c, p), dtype=dtype) if args.method == "mlp" else None
                    by = np.empty((c, p), dtype=dtype) if args.method == "mlp" else None
                    px, py = predict_xy(est, chunk, out_x=bx, out_y=by)
                    dx[start:start + c] = px
                    dy[start:start + c] = py
                    start += c
                    bar.update(c)
            os.replace(tmp, out)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        finally:
            bar.close()
    print(f"{args.method}: {n} tracks x {p} planes written to {out}", file=sys.stderr)
    return 0
