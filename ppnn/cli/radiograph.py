"""``python -m ppnn radiograph``: a proton radiograph of a voxel phantom along one estimator's paths."""

from __future__ import annotations

import argparse
import sys

from ppnn.cli import paths

__all__ = ["HELP", "add_arguments", "run"]

HELP = "simulate a proton radiograph of a voxel phantom binned along an estimator's paths (HDF5 wepl_mm, wepl_true_mm)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the command's options."""
    parser.add_argument("--phantom", default="resolution_d100",
                        help="shipped voxel phantom (resolution_d50|d100|d150, ctp404) or a TOML/JSON file")
    parser.add_argument("--depth-mm", type=float, default=100.0, help="depth of the binning plane, mm (default 100)")
    parser.add_argument("--method", default="mlp", help="true | slp | csp | mlp | ppnn | ... (default mlp)")
    parser.add_argument("--protons", type=int, default=1_000_000, help="primaries (default 1000000)")
    parser.add_argument("--seed", type=int, default=1, help="random seed (default 1)")
    parser.add_argument("--energy-MeV", type=float, default=200.0, help="beam energy, MeV (default 200)")
    parser.add_argument("--physics", default="full", help="em | full (default full)")
    parser.add_argument("--pixel-mm", type=float, default=0.5, help="pixel size, mm (default 0.5)")
    parser.add_argument("--field-x-mm", type=float, nargs=2, default=(-40.0, 70.0), metavar=("LO", "HI"),
                        help="image/field extent in x, mm (default -40 70)")
    parser.add_argument("--field-y-mm", type=float, nargs=2, default=(-2.0, 2.0), metavar=("LO", "HI"),
                        help="image/field extent in y, mm (default -2 2)")
    parser.add_argument("--cut-sigma", type=float, default=3.0, help="per-pixel cut width, robust sigmas (0: none)")
    parser.add_argument("--model", default=None, help="PPNN model directory (default: the shipped model)")
    parser.add_argument("--mha", default=None, metavar="FILE.mha", help="also write wepl_mm as MetaImage")
    parser.add_argument("--out", required=True, metavar="RAD.h5", help="output HDF5 file")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    """Make the radiograph; print one line with the protons kept and the time; returns 0."""
    # numba and torch are imported here, not at module import: `ppnn --help` stays fast
    from ppnn.imaging.fom import write_mha
    from ppnn.imaging.radiograph import RadiographConfig, make_radiograph, write_radiograph

    paths.output_file(args.out, option="--out")
    if args.mha:
        paths.output_file(args.mha, option="--mha")
    if args.model is not None:
        paths.model_dir(args.model)
    cfg = RadiographConfig(args.phantom, args.method, args.depth_mm, args.protons, args.seed, args.energy_MeV,
                           args.physics, args.pixel_mm, tuple(args.field_x_mm), tuple(args.field_y_mm),
                           n_sigma=args.cut_sigma, model=args.model)
    rad = make_radiograph(cfg, progress=not args.no_progress)
    write_radiograph(args.out, rad)
    if args.mha:
        write_mha(args.mha, rad.wepl_mm, (rad.pixel_mm, rad.pixel_mm),
                  (float(rad.y_edges_mm[0]) + rad.pixel_mm / 2, float(rad.x_edges_mm[0]) + rad.pixel_mm / 2))
    m = rad.meta
    print(f"{args.out}: {args.method} radiograph of {cfg.phantom.name} at {cfg.depth_mm:g} mm, "
          f"{rad.wepl_mm.shape[1]} x {rad.wepl_mm.shape[0]} pixels of {rad.pixel_mm:g} mm, "
          f"{m['protons_kept']} of {m['protons_simulated']} protons kept, {m['wall_time_s']:.1f} s", file=sys.stdout)
    return 0
