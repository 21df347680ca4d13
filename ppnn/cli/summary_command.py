"""``python -m ppnn summary FILE.h5``: counts, energies and nuclear fractions of a track set."""

from __future__ import annotations

import argparse
import json

from ppnn.cli import pathcheck

__all__ = ["HELP", "add_arguments", "run", "format_summary"]

HELP = "summarise a track-set file (chunked: works on files larger than memory)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the command's options."""
    parser.add_argument("file", metavar="FILE.h5", help="track-set file")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.add_argument("--chunk-size", type=int, default=100_000, help="tracks per chunk read")


def _stat(s: dict, scale: float = 1.0, fmt: str = ".3f") -> str:
    if s["mean"] is None:
        return "n/a"
    return (f"mean {s['mean'] * scale:{fmt}}  std {s['std'] * scale:{fmt}}  "
            f"min {s['min'] * scale:{fmt}}  max {s['max'] * scale:{fmt}}")


def format_summary(s: dict) -> str:
    """Human-readable text of :func:`ppnn.io.trackset.summarize_trackset`'s dict."""
    kept = "n/a" if s["fraction_kept"] is None else f"{100 * s['fraction_kept']:.2f} %"
    frac = {k: ("n/a" if v is None else f"{100 * v:.2f} %") for k, v in s["nuclear_fractions"].items()}
    lines = [
        f"file               {s['path']}",
        f"source / physics   {s['source']} / {s['physics']}   (seed {s['seed']}, ppnn {s['software_version']})",
        f"phantom            {json.dumps(s['phantom'])}",
        f"beam energy        {s['energy_MeV']:g} MeV",
        f"tracks             {s['n_tracks']} of {s['protons_simulated']} protons simulated ({kept} kept)",
        f"planes             {s['n_planes']} over {s['thickness_mm']:g} mm",
        f"energy in  (MeV)   {_stat(s['energy_in_MeV'])}",
        f"energy out (MeV)   {_stat(s['energy_out_MeV'])}",
        f"theta out (mrad)   {_stat(s['theta_out_rad'], 1e3, '.2f')}",
        f"phi out   (mrad)   {_stat(s['phi_out_rad'], 1e3, '.2f')}",
        f"x out     (mm)     {_stat(s['x_out_mm'])}",
        f"y out     (mm)     {_stat(s['y_out_mm'])}",
        "nuclear            " + ", ".join(f"{k} {s['nuclear_counts'][k]} ({frac[k]})" for k in s["nuclear_counts"]),
        f"1/(beta^2 p^2)     {'per-plane table present' if s['has_mean_inv_beta2p2'] else 'absent'}",
    ]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Print the summary; returns 0."""
    from ppnn.core.errors import PPNNError
    from ppnn.io.trackset import summarize_trackset

    if args.chunk_size < 1:
        raise PPNNError(f"--chunk-size: expected >= 1, got {args.chunk_size}")
    path = pathcheck.input_file(args.file, kind="trackset")
    s = summarize_trackset(path, chunk_size=args.chunk_size)
    print(json.dumps(s, indent=2) if args.json else format_summary(s))
    return 0
