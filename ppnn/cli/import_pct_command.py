"""``python -m ppnn import-pct``: RTKConsortium/PCT pair files (one MetaImage per run) -> a track set."""

from __future__ import annotations

import argparse

from ppnn.cli import pathcheck

__all__ = ["HELP", "add_arguments", "run"]

HELP = "import PCT pair files (pairs0000.mhd, ...: one run each) as a two-plane track set"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the command's options."""
    parser.add_argument("pairs", nargs="+", metavar="PAIRS.mhd", help="pair files, one per run (pairs0000.mhd ...)")
    parser.add_argument("--out", required=True, metavar="F.h5", help="track-set file to write")
    parser.add_argument("--energy-MeV", type=float, default=None,
                        help="beam energy, MeV (required when the pairs carry WEPL; default the median E_in)")
    parser.add_argument("--physics", default="full", help="physics label stored in the track set (default full)")
    parser.add_argument("--angle-step-deg", type=float, default=None,
                        help="projection angle of run r = start + r x step, deg (default: no angles)")
    parser.add_argument("--angle-start-deg", type=float, default=0.0, help="angle of run 0, deg")


def run(args: argparse.Namespace) -> int:
    """Import and write the track set; a one-line summary on stdout; returns 0."""
    from ppnn.imaging.pct_exchange import PCTImportOptions, import_pct

    files = [pathcheck.input_file(p, option="pairs") for p in args.pairs]
    out = pathcheck.output_file(args.out, option="--out")
    opts = PCTImportOptions(energy_MeV=args.energy_MeV, physics=args.physics, angle_step_deg=args.angle_step_deg,
                            angle_start_deg=args.angle_start_deg)
    ts = import_pct(files, out, opts)
    runs = ts.meta.extra["runs"]
    print(f"wrote {out}: {ts.n_tracks} tracks from {len(runs)} run(s) ({runs[0]}..{runs[-1]}), planes "
          f"{ts.z_mm[-1]:.2f} mm apart, beam {ts.meta.energy_MeV:g} MeV ({ts.meta.extra['measurement']})")
    return 0
