"""``python -m ppnn calibrate-mlp``: fit the MLP polynomial to a track set's mean 1/(beta^2 p^2)."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ppnn import __version__
from ppnn.cli import pathcheck
from ppnn.core.errors import TrackSetError
from ppnn.io.atomic import write_json_atomic

__all__ = ["HELP", "add_arguments", "run"]

HELP = "fit the MLP 1/(beta^2 p^2) polynomial (5 mm steps, as the study) from a water track set"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the command's options."""
    parser.add_argument("--tracks", required=True, metavar="F.h5", help="water track set with mean_inv_beta2p2_MeV2")
    parser.add_argument("--out", required=True, metavar="COEFFS.json", help="output JSON")
    parser.add_argument("--step-mm", type=float, default=5.0, help="sampling step of the fit (mm, default 5)")
    parser.add_argument("--no-log-factor", action="store_true",
                        help="record log_factor=false (the MLP then omits (1+0.038 ln(L/X0))^2)")


def run(args: argparse.Namespace) -> int:
    """Fit, write the JSON atomically, print the coefficients; returns 0."""
    # h5py and numba are imported here: `ppnn --help` imports every command module (ppnn.cli.main)
    from ppnn.io.trackset import open_trackset
    from ppnn.reco.mlp_coefficients import fit_mlp_coefficients

    pathcheck.input_file(args.tracks, option="--tracks", kind="trackset")
    out = pathcheck.output_file(args.out, option="--out")
    with open_trackset(args.tracks) as r:
        z, f, meta = r.z_mm, r.mean_inv_beta2p2_MeV2, r.meta
    if f is None:
        raise TrackSetError(f"{args.tracks}: no dataset mean_inv_beta2p2_MeV2 (needed to calibrate the MLP)")
    slabs = meta.phantom.get("slabs", [])
    c = fit_mlp_coefficients(z, f, args.step_mm, energy_MeV=meta.energy_MeV,
                             source=f"fit to mean 1/(beta^2 p^2) of {Path(args.tracks).name}",
                             log_factor=not args.no_log_factor)
    resid = c.evaluate(z - z[0]) / np.asarray(f) - 1.0
    doc = {
        "coefficients": c.to_json_dict(),
        "a_MeV-2_cm-k": list(c.per_cm()),
        "max_relative_residual": float(np.max(np.abs(resid))),
        "tracks": str(args.tracks),
        "phantom": meta.phantom,
        "physics": meta.physics,
        "seed": meta.seed,
        "software_version": __version__,
    }
    if not all(s.get("material") == "G4_WATER" for s in slabs):
        doc["warning"] = "phantom is not pure water: the MLP formalism assumes water"
    write_json_atomic(out, doc, indent=2)
    print(f"MLP coefficients ({meta.energy_MeV:g} MeV, {c.source})")
    for k, (amm, acm) in enumerate(zip(c.a, c.per_cm())):
        print(f"  a{k} = {amm: .6e} MeV^-2 mm^-{k}   ({acm: .6e} MeV^-2 cm^-{k})")
    print(f"max relative residual over all planes {doc['max_relative_residual']:.2e}; written {out}")
    if "warning" in doc:
        print(f"warning: {doc['warning']}")
    return 0
