"""``python -m ppnn import-gate``: GATE phase-space ROOT files -> track-set file."""

from __future__ import annotations

import argparse

from ppnn.cli import paths

__all__ = ["HELP", "add_arguments", "run"]

HELP = "import GATE 10 PhaseSpaceActor ROOT files (planes through the phantom) as a track set"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the command's options."""
    parser.add_argument("--root", nargs="+", required=True, metavar="FILE.root", help="ROOT files of one run")
    parser.add_argument("--tree", default=None, help="tree name (default: every TTree in each file)")
    parser.add_argument("--energy-MeV", type=float, default=None, help="beam energy, MeV (default: inferred)")
    parser.add_argument("--out", required=True, metavar="TRACKS.h5", help="track-set file to write")
    parser.add_argument("--physics", default="gate", help="physics label stored in the file, e.g. gate:QGSP_BIC")
    parser.add_argument("--phantom", default=None, help="phantom preset name (water, slab) stored in the metadata")
    parser.add_argument("--plane-spacing-mm", type=float, default=None,
                        help="resample onto planes every this many mm from the entrance (default: recorded planes)")
    parser.add_argument("--protons-simulated", type=int, default=None, help="primaries of the run (default: counted)")
    parser.add_argument("--seed", type=int, default=None, help="seed of the GATE run, recorded in the metadata")


def _phantom(name: str | None) -> dict | None:
    if name is None:
        return None
    try:
        from ppnn.sim.phantom import get_phantom
    except ImportError:
        return {"name": name}
    return get_phantom(name).to_json_dict()


def run(args: argparse.Namespace) -> int:
    """Import and print a one-line summary; returns 0."""
    from ppnn.core.errors import TrackSetError
    from ppnn.io.gate import import_gate_phasespace

    for f in args.root:
        paths.input_file(f, option="--root", kind="root")
    paths.output_file(args.out, option="--out")
    if args.energy_MeV is not None and not args.energy_MeV > 0:
        raise TrackSetError(f"--energy-MeV must be > 0, got {args.energy_MeV}")
    ts = import_gate_phasespace(
        args.root, args.out, plane_spacing_mm=args.plane_spacing_mm, energy_MeV=args.energy_MeV,
        tree=args.tree, physics=args.physics, phantom=_phantom(args.phantom),
        protons_simulated=args.protons_simulated, seed=args.seed,
    )
    nonel = int((ts.nuclear == 2).sum())
    print(
        f"wrote {args.out}: {ts.n_tracks} tracks x {ts.n_planes} planes over {ts.thickness_mm:.2f} mm, "
        f"beam {ts.meta.energy_MeV:g} MeV, {ts.meta.protons_simulated} events, "
        f"{nonel} exiting secondaries ({100.0 * nonel / max(ts.n_tracks, 1):.1f} %)"
    )
    return 0
