"""``python -m ppnn evaluate``: RMSE per depth per method with bootstrap CIs, after a sigma cut."""

from __future__ import annotations

import argparse

from ppnn.cli import pathcheck
from ppnn.core.errors import PPNNError
from ppnn.eval.cuts import CUT_SIGMAS, CUT_VARIABLE_SETS, DEFAULT_CUT, CutDefinition  # numpy only
from ppnn.io.atomic import write_json_atomic
from ppnn.reco.registry import ESTIMATORS  # numba (1 s), already paid by reconstruct's --method choices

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
                        help="keep tracks within k sigma of the cut variables (see --cut-sigma, --cut-vars)")
    parser.add_argument("--cut-sigma", default="core", choices=list(CUT_SIGMAS),
                        help="sigma of the cut: core (Gaussian fitted to the core, default) or rms "
                             "(standard deviation of the whole distribution)")
    parser.add_argument("--cut-vars", default="all", choices=list(CUT_VARIABLE_SETS),
                        help="cut variables: all (exit energy, dtheta and dphi for both projections, default) "
                             "or study (exit energy and the angle of the projection evaluated)")
    parser.add_argument("--n-boot", type=int, default=200, help="bootstrap replicates")
    parser.add_argument("--seed", type=int, default=0, help="bootstrap seed")
    parser.add_argument("--chunk-size", type=int, default=100_000, help="tracks per chunk")
    parser.add_argument("--json", required=True, metavar="OUT.json", help="output JSON")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def evaluate_file(tracks: str, methods: list[str], *, model: str | None = None,
                  mlp_coeffs: str | None = None, log_factor: bool = True, cut: float | None = None,
                  cut_definition: CutDefinition = DEFAULT_CUT, n_boot: int = 200, seed: int = 0,
                  chunk_size: int = 100_000, progress: bool = False) -> dict:
    """Evaluate ``methods`` on a track-set file with :func:`ppnn.eval.evaluation.evaluate_trackset`
    (chunked) under ``cut_definition`` (:class:`ppnn.eval.cuts.CutDefinition`); returns the
    JSON-able result dict (a scanner's set: estimators of measured inputs get the measurement)."""
    # library imports here: `ppnn --help` imports every command module, and the libraries behind
    # all commands (torch 4-5 s, pandas 1 s, numba 1 s; python -X importtime) add up
    from ppnn import __version__
    from ppnn.eval.evaluation import evaluate_trackset
    from ppnn.io.trackset import open_trackset, require_interior_truth
    from ppnn.reco.pipeline import progress_callback
    from ppnn.reco.registry import estimator_for_tracks

    bad = [m for m in methods if m not in ESTIMATORS]
    if bad or not methods:
        raise PPNNError(f"--methods: unknown {bad or '(none)'}; expected some of {', '.join(ESTIMATORS)}")
    with open_trackset(tracks) as r:
        require_interior_truth(r, "evaluate (RMSE against the true path)")  # before building estimators
        built = {m: estimator_for_tracks(m, r, model=model, mlp_coeffs=mlp_coeffs, log_factor=log_factor)
                 for m in methods}
        step, close = progress_callback("evaluate", progress)
        try:
            ev = evaluate_trackset(r, {m: est for m, (est, _) in built.items()}, cut=cut_definition, seed=seed,
                                   n_boot=n_boot, chunk=chunk_size, progress=step)
        finally:
            close()
        n = r.n_tracks
        n_kept = ev.n_kept(cut)
        fit = ("iterated truncated-Gaussian core fit, window +-2.5 sigma (ppnn.core.gaussian)"
               if cut_definition.sigma == "core" else
               "mean and standard deviation of the whole distribution (ppnn.core.gaussian)")
        result = {
            "tracks_file": str(tracks), "n_tracks_total": n, "z_mm": r.z_mm.tolist(),
            "energy_MeV": r.meta.energy_MeV, "phantom": r.meta.phantom, "physics": r.meta.physics,
            "trackset_seed": r.meta.seed,
            "cut": {"k_sigma": cut, "sigma": cut_definition.sigma, "variable_set": cut_definition.variables,
                    "variables": ev.meta["cut_variables"], "cut_on": ev.meta["cut_on"],
                    "fits": {v: f.to_json_dict() for v, f in ev.fits.items()} if cut is not None else None,
                    "n_kept": n_kept, "kept_unit": "projection" if cut_definition.per_projection else "track",
                    "fraction_kept": ev.fraction_kept(cut) if n else 0.0, "fit": fit},
            "methods": {},
            "software_version": __version__,
        }
        for m, (est, note) in built.items():
            res = ev.rmse_result(m, cut)
            res["estimator"] = ev.meta["estimators"][m]
            res["mlp_calibration"] = note
            result["methods"][m] = res
    return result


def run(args: argparse.Namespace) -> int:
    """Evaluate and write the JSON atomically; prints a short table; returns 0."""
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    cut = None if args.cut == "none" else float(args.cut)
    tracks = pathcheck.input_file(args.tracks, option="--tracks", kind="trackset")
    if args.mlp_coeffs is not None:
        pathcheck.input_file(args.mlp_coeffs, option="--mlp-coeffs", kind="json")
    out = pathcheck.output_file(args.json, option="--json")
    model = args.model
    if any(ESTIMATORS[m].needs_model for m in methods if m in ESTIMATORS) or model is not None:
        needing = [m for m in methods if m in ESTIMATORS and ESTIMATORS[m].needs_model]
        arch = "ppnn-plus" if needing and all(ESTIMATORS[m].both_projections for m in needing) else "ppnn"
        model = str(pathcheck.model_or_shipped(model, tracks, command="evaluate", arch=arch))
    res = evaluate_file(str(tracks), methods, model=model, mlp_coeffs=args.mlp_coeffs,
                        log_factor=not args.no_log_factor, cut=cut,
                        cut_definition=CutDefinition(args.cut_sigma, args.cut_vars), n_boot=args.n_boot,
                        seed=args.seed, chunk_size=args.chunk_size, progress=not args.no_progress)
    write_json_atomic(out, res, indent=1)
    unit = res["cut"]["kept_unit"]
    total = res["n_tracks_total"] * (2 if unit == "projection" else 1)
    print(f"cut {args.cut} ({args.cut_sigma} sigma, {args.cut_vars} variables): kept {res['cut']['n_kept']} "
          f"of {total} {unit}s ({100 * res['cut']['fraction_kept']:.2f} %)")
    for m, r in res["methods"].items():
        rm = r["rmse_mm"]
        j = max(range(len(rm)), key=rm.__getitem__)
        lo, hi = r["mean_rmse_ci_mm"]
        band = f"[{lo:.4f}, {hi:.4f}]" if lo is not None and hi is not None else "(no bootstrap)"
        print(f"{m:14s} mean RMSE {r['mean_rmse_mm']:.4f} mm {band}  "
              f"peak {rm[j]:.4f} mm at z = {res['z_mm'][j]:g} mm")
    print(f"written {out}")
    return 0
