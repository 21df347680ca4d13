"""``python -m ppnn export-pct``: a track set -> RTKConsortium/PCT pair files (one MetaImage per run)."""

from __future__ import annotations

import argparse
import math
import sys

from ppnn.cli import pathcheck
from ppnn.core.errors import PPNNError

__all__ = ["HELP", "add_arguments", "run"]

HELP = "write a track set as PCT pair files (pairs0000.mhd, ...: one per run) for pctbinning / pctfdk"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the command's options."""
    parser.add_argument("--tracks", required=True, metavar="F.h5", help="track-set file")
    parser.add_argument("--out", required=True, metavar="PAIRS.mhd",
                        help="pair file name: run r goes to PAIRS<rrrr>.mhd (with its .raw), as pctpairprotons")
    parser.add_argument("--wepl", action="store_true",
                        help="write (0, WEPL mm) instead of (E_in, E_out MeV) in the measurement column")
    parser.add_argument("--w-entrance-mm", type=float, default=None, metavar="W",
                        help="world position of the entrance plane on the beam axis, mm (default -L/2: the "
                             "object centred on w = 0)")


def run(args: argparse.Namespace) -> int:
    """Write the pair files; prints one line per file count on stderr; returns 0."""
    from ppnn.imaging.pct_exchange import export_pct

    tracks = pathcheck.input_file(args.tracks, option="--tracks", kind="trackset")
    out = pathcheck.output_file(args.out, option="--out")
    if args.w_entrance_mm is not None and not math.isfinite(args.w_entrance_mm):
        raise PPNNError(f"--w-entrance-mm must be finite, got {args.w_entrance_mm}")
    files = export_pct(tracks, out, wepl=args.wepl, w_entrance_mm=args.w_entrance_mm)
    print(f"wrote {len(files)} pair file(s): {files[0]}" + (f" ... {files[-1]}" if len(files) > 1 else ""),
          file=sys.stderr)
    return 0
