"""``python -m ppnn simulate``: run the Monte Carlo and write a track-set file."""

from __future__ import annotations

import argparse

from ppnn.cli import pathcheck

__all__ = ["HELP", "add_arguments", "run"]

HELP = "simulate protons through a water or slab phantom and write an HDF5 track set"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the command's options."""
    parser.add_argument("--phantom", default="water", help="water | slab (default water)")
    parser.add_argument("--thickness-mm", type=float, default=None, help="water phantom thickness, mm (default 200)")
    parser.add_argument("--energy-MeV", type=float, default=200.0, help="beam kinetic energy, MeV (default 200)")
    parser.add_argument("--physics", default="full", help="em | full (default full)")
    parser.add_argument("--protons", type=int, default=100_000, help="primaries to start (default 100000)")
    parser.add_argument("--seed", type=int, default=1, help="random seed (default 1)")
    parser.add_argument("--spot-sigma-mm", type=float, default=0.0, help="beam spot sigma, mm (default 0)")
    parser.add_argument("--divergence-rad", type=float, default=0.0, help="beam divergence sigma, rad (default 0)")
    parser.add_argument("--plane-spacing-mm", type=float, default=1.0, help="scoring-plane spacing, mm (default 1)")
    parser.add_argument("--chunk-size", type=int, default=200_000, help="protons per chunk (default 200000)")
    parser.add_argument("--scanner", default=None, metavar="FILE_OR_NAME",
                        help="scanner: ideal | silicon-strip | thick-tracker or a .toml/.json file (default: none, "
                             "the study's set-up; see docs/scanner.md)")
    parser.add_argument("--out", required=True, metavar="FILE.h5", help="output track-set file")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    """Simulate into ``--out``; print a one-line summary; returns 0."""
    import time

    from ppnn.sim.phantom import get_phantom
    from ppnn.sim.transport import SimulationConfig, simulate_to_file
    from ppnn.io.trackset import open_trackset

    pathcheck.output_file(args.out, option="--out")
    if args.thickness_mm is not None and args.phantom == "water" and not args.thickness_mm > 0:
        from ppnn.core.errors import PhysicsConfigError

        raise PhysicsConfigError(f"--thickness-mm must be > 0 mm, got {args.thickness_mm:g}")
    phantom = get_phantom(args.phantom, thickness_mm=args.thickness_mm)
    from ppnn.sim.scanner import load_scanner

    scanner = None if getattr(args, "scanner", None) is None else load_scanner(args.scanner)
    config = SimulationConfig(
        phantom=phantom,
        energy_MeV=args.energy_MeV,
        physics=args.physics,
        n_protons=args.protons,
        seed=args.seed,
        plane_spacing_mm=args.plane_spacing_mm,
        spot_sigma_mm=args.spot_sigma_mm,
        divergence_sigma_rad=args.divergence_rad,
        chunk_size=args.chunk_size,
        scanner=scanner,
    )
    t0 = time.perf_counter()
    path = simulate_to_file(config, args.out, progress=not args.no_progress)
    dt = time.perf_counter() - t0
    with open_trackset(path) as r:
        n = r.n_tracks
        p = r.n_planes
    print(
        f"{path}: {n} of {config.n_protons} protons reached the exit ({100 * n / config.n_protons:.2f} %), "
        f"{p} planes, physics={config.physics}, {config.energy_MeV:g} MeV, seed {config.seed}, "
        f"{dt:.1f} s ({config.n_protons / dt:,.0f} protons/s incl. JIT and I/O)"
    )
    return 0
