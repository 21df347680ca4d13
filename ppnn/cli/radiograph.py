"""``python -m ppnn radiograph``: a proton radiograph of a voxel phantom along one estimator's paths."""

from __future__ import annotations

import argparse
import sys

from ppnn.cli.imaging_options import add_beam_arguments, add_output_arguments, check_output_arguments

__all__ = ["HELP", "add_arguments", "run"]

HELP = "simulate a proton radiograph of a voxel phantom binned along an estimator's paths (HDF5 wepl_mm, wepl_true_mm)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the command's options."""
    parser.add_argument("--phantom", default="resolution_d100",
                        help="shipped voxel phantom (resolution_d50|d100|d150, ctp404) or a TOML/JSON file")
    parser.add_argument("--depth-mm", type=float, default=100.0, help="depth of the binning plane, mm (default 100)")
    parser.add_argument("--method", default="mlp", help="true | slp | csp | mlp | ppnn | ... (default mlp)")
    parser.add_argument("--protons", type=int, default=1_000_000, help="primaries (default 1000000)")
    add_beam_arguments(parser)
    parser.add_argument("--pixel-mm", type=float, default=0.5, help="pixel size, mm (default 0.5)")
    parser.add_argument("--field-x-mm", type=float, nargs=2, default=(-40.0, 70.0), metavar=("LO", "HI"),
                        help="image/field extent in x, mm (default -40 70)")
    parser.add_argument("--field-y-mm", type=float, nargs=2, default=(-2.0, 2.0), metavar=("LO", "HI"),
                        help="image/field extent in y, mm (default -2 2)")
    add_output_arguments(parser, cut_help="per-pixel cut width", out_metavar="RAD.h5", mha_image="wepl_mm")


def run(args: argparse.Namespace) -> int:
    """Make the radiograph; print one line with the protons kept and the time; returns 0."""
    # numba and torch are imported here, not at module import: `ppnn --help` stays fast
    from ppnn.imaging.fom import write_mha
    from ppnn.imaging.radiograph import RadiographConfig, make_radiograph, write_radiograph

    check_output_arguments(args)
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
