"""``python -m ppnn radiograph``: a proton radiograph of a voxel phantom along one estimator's paths."""

from __future__ import annotations

import argparse
import sys

from ppnn.cli import pathcheck
from ppnn.cli.imaging_options import (add_beam_arguments, add_dask_arguments, add_hull_argument, add_output_arguments,
                                     check_dask_arguments, check_hull_argument, check_output_arguments, dask_session)
from ppnn.core.errors import PPNNError

__all__ = ["HELP", "add_arguments", "run"]

HELP = ("simulate a proton radiograph of a voxel phantom (or bin a track set, e.g. an imported GATE scan, "
        "with --tracks) along an estimator's paths (HDF5 wepl_mm, wepl_true_mm)")

#: image extent of a simulated phantom radiograph when none is given, mm
PHANTOM_FIELD_X_MM = (-40.0, 70.0)
PHANTOM_FIELD_Y_MM = (-2.0, 2.0)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the command's options."""
    parser.add_argument("--phantom", default="resolution_d100",
                        help="shipped voxel phantom (resolution_d50|d100|d150, ctp404, ctp404-air, spiral-rods, "
                             "forbild-head), a TOML/JSON file, or a DICOM CT slice (.dcm file or series folder)")
    parser.add_argument("--depth-mm", type=float, default=100.0, help="depth of the binning plane, mm (default 100)")
    parser.add_argument("--method", default="mlp", help="true | slp | csp | mlp | ppnn | ... (default mlp)")
    parser.add_argument("--protons", type=int, default=1_000_000, help="primaries (default 1000000)")
    add_beam_arguments(parser)
    parser.add_argument("--pixel-mm", type=float, default=0.5, help="pixel size, mm (default 0.5)")
    parser.add_argument("--field-x-mm", type=float, nargs=2, default=None, metavar=("LO", "HI"),
                        help="image/field extent in x, mm (default -40 70 for a phantom, the exit positions' "
                             "range for --tracks)")
    parser.add_argument("--field-y-mm", type=float, nargs=2, default=None, metavar=("LO", "HI"),
                        help="image/field extent in y, mm (default -2 2 for a phantom, the exit positions' "
                             "range for --tracks)")
    parser.add_argument("--tracks", default=None, metavar="F.h5",
                        help="bin this track set (e.g. `ppnn import-gate` output) instead of simulating a phantom; "
                             "wepl_true_mm is then NaN")
    parser.add_argument("--depth-step-mm", type=float, default=None, metavar="D",
                        help="with --tracks: reconstruction grid step, mm (required for a two-plane scan)")
    parser.add_argument("--run", type=int, default=None, metavar="R",
                        help="with --tracks: only run R (one projection of an imported scan)")
    add_hull_argument(parser)
    add_output_arguments(parser, cut_help="per-pixel cut width", out_metavar="RAD.h5", mha_image="wepl_mm")
    dask = add_dask_arguments(parser, "on a Dask cluster (a simulated phantom; exact sums, no per-pixel cuts)",
                              "; needs --cut-sigma 0")
    dask.add_argument("--protons-per-task", type=int, default=250_000, help="primaries per task (default 250000)")


def run(args: argparse.Namespace) -> int:
    """Make the radiograph; print one line with the protons kept and the time; returns 0."""
    # numba and torch are imported here, not at module import: `ppnn --help` stays fast
    from ppnn.imaging.radiograph import RadiographConfig, make_radiograph
    from ppnn.imaging.radiograph_from_tracks import radiograph_from_tracks

    check_hull_argument(args, "tracks", "dask_dir")
    tracks = None if args.tracks is None else pathcheck.input_file(args.tracks, option="--tracks", kind="trackset")
    check_output_arguments(args)
    if tracks is not None:
        if args.scanner is not None:
            raise PPNNError("--scanner: not with --tracks (the track set holds what its own scanner measured)")
        rad = radiograph_from_tracks(tracks, method=args.method, depth_mm=args.depth_mm, pixel_mm=args.pixel_mm,
                                     field_x_mm=None if args.field_x_mm is None else tuple(args.field_x_mm),
                                     field_y_mm=None if args.field_y_mm is None else tuple(args.field_y_mm),
                                     n_sigma=args.cut_sigma, model=args.model, depth_step_mm=args.depth_step_mm, run=args.run,
                                     progress=not args.no_progress)
        _write(args, rad, str(tracks), rad.meta["protons_in_file"])
        return 0
    check_dask_arguments(args)
    if args.dask_dir is not None and args.cut_sigma != 0:
        raise PPNNError("--dask-dir: per-pixel robust cuts are not additive over Dask tasks; give --cut-sigma 0")
    if args.protons_per_task < 1:
        raise PPNNError(f"--protons-per-task must be >= 1, got {args.protons_per_task}")
    cfg = RadiographConfig(args.phantom, args.method, args.depth_mm, args.protons, args.seed, args.energy_MeV,
                           args.physics, args.pixel_mm, tuple(args.field_x_mm or PHANTOM_FIELD_X_MM),
                           tuple(args.field_y_mm or PHANTOM_FIELD_Y_MM), n_sigma=args.cut_sigma, model=args.model,
                           scanner=args.scanner, hull=args.hull)
    if args.dask_dir is not None:
        rad = _on_dask(args, cfg)
    else:
        rad = make_radiograph(cfg, progress=not args.no_progress)
    _write(args, rad, cfg.phantom.name, rad.meta["protons_simulated"])
    return 0


def _on_dask(args: argparse.Namespace, cfg):
    """The radiograph of ``cfg`` on a LocalCluster or ``--scheduler`` (:func:`ppnn.distributed.radiograph_job.run_radiograph`)."""
    # the dask stack is imported here: `ppnn --help` imports every command module (distributed 2 s)
    import time

    from ppnn.distributed.radiograph_job import run_radiograph

    t0 = time.perf_counter()
    with dask_session(args, "radiograph") as (client, _info, progress, folder):
        rad, _total, _stages = run_radiograph(client, cfg, folder, protons_per_task=args.protons_per_task,
                                             progress=progress)
    rad.meta["wall_time_s"] = time.perf_counter() - t0
    return rad


def _write(args: argparse.Namespace, rad, source: str, n_protons: int) -> None:
    """The HDF5 file, with ``--mha`` the MetaImage of ``wepl_mm``, and the one summary line."""
    from ppnn.imaging.fom import write_mha
    from ppnn.imaging.radiograph import write_radiograph

    write_radiograph(args.out, rad)
    if args.mha:
        write_mha(args.mha, rad.wepl_mm, (rad.pixel_mm, rad.pixel_mm),
                  (float(rad.y_edges_mm[0]) + rad.pixel_mm / 2, float(rad.x_edges_mm[0]) + rad.pixel_mm / 2))
    dose = "" if rad.dose_mGy is None else f", mean dose {rad.meta['dose_mean_mGy']:.3g} mGy"
    if "hull" in rad.meta:
        dose += f", hull {rad.meta['hull']['mode']} ({rad.meta['protons_missing_hull']} protons missed it)"
    print(f"{args.out}: {args.method} radiograph of {source} at {args.depth_mm:g} mm, "
          f"{rad.wepl_mm.shape[1]} x {rad.wepl_mm.shape[0]} pixels of {rad.pixel_mm:g} mm, "
          f"{rad.meta['protons_kept']} of {n_protons} protons kept{dose}, {rad.meta['wall_time_s']:.1f} s",
          file=sys.stdout)
