"""``python -m ppnn reconstruct``: predicted x and y paths of every track, streamed by chunks."""

from __future__ import annotations

import argparse
import sys

from ppnn.cli import pathcheck
from ppnn.core.errors import PPNNError
from ppnn.reco.registry import ESTIMATORS  # the --method choices (add_arguments runs for every --help)

__all__ = ["HELP", "add_arguments", "run"]

HELP = ("predict the paths (x and y at every plane) of a track set with slp|csp|mlp|mlp-reference|ppnn "
        "(or a fast variant: mlp-numba, ppnn-pwl, ppnn-fused)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the command's options."""
    parser.add_argument("--tracks", required=True, metavar="F.h5", help="track-set file")
    parser.add_argument("--method", required=True, choices=list(ESTIMATORS),
                        help="path estimator (ppnn.reco.registry)")
    parser.add_argument("--model", metavar="DIR",
                        help="PPNN model directory (methods ppnn, ppnn-plus; default: the shipped model of the "
                             "method's family that fits the tracks)")
    parser.add_argument("--mlp-coeffs", metavar="COEFFS.json",
                        help="MLP coefficients from calibrate-mlp (default: built-in set for the energy)")
    parser.add_argument("--no-log-factor", action="store_true", help="MLP without (1+0.038 ln(L/X0))^2")
    parser.add_argument("--out", required=True, metavar="PATHS.h5", help="output HDF5 file")
    parser.add_argument("--chunk-size", type=int, default=100_000, help="tracks per chunk (bounded memory)")
    parser.add_argument("--dtype", choices=["float32", "float64"], default="float32",
                        help="stored precision of the predicted positions")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--depth-step-mm", type=float, default=None, metavar="D",
                        help="predict at depths 0, D, 2D, ..., exit instead of the file's planes "
                             "(required for a two-plane scan such as GATE's protonct)")


def run(args: argparse.Namespace) -> int:
    """Write PATHS.h5 (x_pred_mm, y_pred_mm (N, P), z_mm, metadata JSON attribute); returns 0."""
    # the pipeline is imported here: `ppnn --help` imports every command module, and the libraries
    # behind all commands (torch 4-5 s, pandas 1 s, numba 1 s, python -X importtime) add up
    from ppnn.reco.pipeline import reconstruct_file

    if args.chunk_size < 1:
        raise PPNNError(f"--chunk-size: expected >= 1, got {args.chunk_size}")
    tracks = pathcheck.input_file(args.tracks, option="--tracks", kind="trackset")
    if args.mlp_coeffs is not None:
        pathcheck.input_file(args.mlp_coeffs, option="--mlp-coeffs", kind="json")
    out = pathcheck.output_file(args.out, option="--out")
    model = args.model
    if ESTIMATORS[args.method].needs_model or model is not None:
        model = str(pathcheck.model_or_shipped(model, tracks, command="reconstruct",
                                           arch="ppnn-plus" if args.method == "ppnn-plus" else "ppnn"))
    st = reconstruct_file(tracks, out, args.method, model=model, mlp_coeffs=args.mlp_coeffs,
                          log_factor=not args.no_log_factor, chunk_size=args.chunk_size, dtype=args.dtype,
                          progress=not args.no_progress, depth_step_mm=args.depth_step_mm)
    print(f"{args.method}: {st.n_tracks} tracks written to {out} ({st.tracks_per_s:,.0f} tracks/s)",
          file=sys.stderr)
    return 0
