"""``python -m ppnn import-gate``: GATE phase-space ROOT files -> track-set file.

Notes (beam axis detected, two-plane data, ...) and warnings (entries dropped)
are printed on stderr, one line each; refusals are one line with exit status 2.
"""

from __future__ import annotations

import argparse
import sys
import warnings

from ppnn.cli import pathcheck
from ppnn.core.errors import TrackSetError

__all__ = ["HELP", "add_arguments", "run"]

HELP = "import GATE 10 / GATE 9 PhaseSpaceActor ROOT files (two scanner planes, or planes through the phantom)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the command's options."""
    parser.add_argument("--root", nargs="+", required=True, metavar="FILE.root",
                        help="ROOT files of one scan (e.g. PhaseSpaceIn.root PhaseSpaceOut.root)")
    parser.add_argument("--tree", default=None, help="tree name (default: every TTree in each file)")
    parser.add_argument("--energy-MeV", type=float, default=None, help="beam energy, MeV (default: inferred)")
    parser.add_argument("--out", required=True, metavar="TRACKS.h5", help="track-set file to write")
    parser.add_argument("--physics", default="gate", help="physics label stored in the file, e.g. gate:QGSP_BIC_EMZ")
    parser.add_argument("--phantom", default=None, help="phantom preset name (water, slab) stored in the metadata")
    parser.add_argument("--plane-spacing-mm", type=float, default=None,
                        help="resample onto planes every this many mm from the entrance (planes through the "
                             "phantom only; default: the recorded planes)")
    parser.add_argument("--protons-simulated", type=int, default=None, help="primaries of the run (default: counted)")
    parser.add_argument("--seed", type=int, default=None, help="seed of the GATE run, recorded in the metadata")
    parser.add_argument("--beam-axis", choices=("+z", "-z", "+x", "-x", "+y", "-y"), default=None,
                        help="beam direction in GATE's world frame, written --beam-axis=-x for a minus sign "
                             "(default: detected from the directions)")
    parser.add_argument("--plane-z-mm", type=float, nargs="+", default=None, metavar="W",
                        help="position of each plane tree on the beam axis (GATE world coordinate, mm), in "
                             "reading order: for volume-frame positions or trees without the beam-axis position")
    sel = parser.add_mutually_exclusive_group()
    sel.add_argument("--run", type=int, default=None, metavar="R", help="import run R only")
    sel.add_argument("--runs", default=None, metavar="A:B", help="import runs A <= RunID < B")
    ang = parser.add_mutually_exclusive_group()
    ang.add_argument("--angle-step-deg", type=float, default=None,
                     help="projection angle of run r = start + r * step, deg (protonct: 0.5)")
    ang.add_argument("--angles", default=None, metavar="TABLE.txt",
                     help="projection angles per run: lines 'RUN ANGLE_DEG'")
    parser.add_argument("--angle-start-deg", type=float, default=0.0, help="angle of run 0, deg (with --angle-step-deg)")


def _phantom(name: str | None) -> dict | None:
    if name is None:
        return None
    try:
        from ppnn.sim.phantom import get_phantom  # lazily: the simulator layer is not needed otherwise
    except ImportError:
        return {"name": name}
    return get_phantom(name).to_json_dict()


def _options(args: argparse.Namespace):
    """The validated :class:`ppnn.io.gate.GateImportOptions` of the command line."""
    from ppnn.io.gate import GateImportOptions, parse_runs, read_angle_table

    if args.energy_MeV is not None and not args.energy_MeV > 0:
        raise TrackSetError(f"--energy-MeV must be > 0, got {args.energy_MeV}")
    if args.run is not None and args.run < 0:
        raise TrackSetError(f"--run must be >= 0, got {args.run}")
    runs = (args.run, args.run + 1) if args.run is not None else (parse_runs(args.runs) if args.runs else None)
    return GateImportOptions(
        plane_spacing_mm=args.plane_spacing_mm, energy_MeV=args.energy_MeV, tree=args.tree,
        physics=args.physics, phantom=_phantom(args.phantom), protons_simulated=args.protons_simulated,
        seed=args.seed, beam_axis=args.beam_axis, plane_z_mm=args.plane_z_mm, runs=runs,
        angle_step_deg=args.angle_step_deg, angle_start_deg=args.angle_start_deg,
        angles_deg=read_angle_table(args.angles) if args.angles else None,
    )


def run(args: argparse.Namespace) -> int:
    """Import, print notes and warnings on stderr and a one-line summary; returns 0."""
    # imported here: `ppnn --help` imports every command module, and ppnn.io.gate costs 0.67 s
    # (numpy, h5py; python -X importtime)
    from ppnn.io.gate import GateImportWarning, import_gate_phasespace

    for f in args.root:
        pathcheck.input_file(f, option="--root", kind="root")
    if args.angles is not None:
        pathcheck.input_file(args.angles, option="--angles")
    pathcheck.output_file(args.out, option="--out")
    opts = _options(args)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", GateImportWarning)
        ts = import_gate_phasespace(args.root, args.out, opts)
    for note in ts.meta.extra.get("notes", []):
        print(f"note: {note}", file=sys.stderr)
    for w in caught:
        if issubclass(w.category, GateImportWarning):
            print(f"warning: {w.message}", file=sys.stderr)
        else:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    nonel = int((ts.nuclear == 2).sum())
    runs = ts.meta.extra.get("runs")
    run_text = f", {len(runs)} run(s)" if runs else ""
    print(
        f"wrote {args.out}: {ts.n_tracks} tracks x {ts.n_planes} planes over {ts.thickness_mm:.2f} mm{run_text}, "
        f"beam {ts.meta.energy_MeV:g} MeV, {ts.meta.protons_simulated} events, "
        f"{nonel} exiting secondaries ({100.0 * nonel / max(ts.n_tracks, 1):.1f} %)"
    )
    return 0
