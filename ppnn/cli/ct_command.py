"""``python -m ppnn ct``: a proton CT slice reconstructed along one estimator's paths, of a simulated
rotating voxel phantom (``--phantom``) or of an existing scan's runs (``--tracks``, e.g. an imported
GATE 10 protonct scan: one run per projection angle)."""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

from ppnn.cli import pathcheck
from ppnn.cli.imaging_options import (add_beam_arguments, add_dask_arguments, add_hull_argument, add_output_arguments,
                                     check_dask_arguments, check_hull_argument, check_output_arguments, dask_session)
from ppnn.core.errors import PPNNError
from ppnn.imaging.policies import DEFAULT_POLICY, POLICIES, policy_for_sigma, policy_info

if TYPE_CHECKING:
    from ppnn.imaging.ct import CTConfig

__all__ = ["HELP", "add_arguments", "resolve_policy", "run"]

HELP = ("simulate a 360-degree proton CT scan of a voxel phantom (or take the runs of a track set, e.g. an "
        "imported GATE scan, with --tracks) and reconstruct a slice along an estimator's paths (HDF5 rsp, rsp_true)")

DEFAULT_PHANTOM = "ctp404"
DEFAULT_ANGLES = 180

#: options that only the simulated phantom scan takes (refused with --tracks)
PHANTOM_ONLY = ("phantom", "protons", "seed", "energy_MeV", "physics", "scanner")
#: options that only a track set's scan takes (refused with --phantom)
TRACKS_ONLY = ("runs", "angle_step_deg", "angle_offset_deg", "depth_step_mm", "center_depth_mm", "slice_y_mm",
               "background_rsp", "mlp_coeffs")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the command's options."""
    src = parser.add_argument_group("what is scanned (one of)")
    src.add_argument("--phantom", default=None,
                     help=f"simulate this shipped voxel phantom (ctp404, ctp404-air, spiral-rods, forbild-head, ...; "
                          f"in 3-D: ctp404-3d, forbild-head-3d), TOML/JSON file, DICOM CT slice (a .dcm file or a "
                          f"series folder: its middle slice, Schneider 2000 materials, in air), or DICOM series in "
                          f"3-D (ct-series:FOLDER) (default {DEFAULT_PHANTOM})")
    src.add_argument("--tracks", default=None, metavar="F.h5",
                     help="reconstruct the runs of this track set instead (e.g. `ppnn import-gate` output of a "
                          "GATE 10 protonct scan): each run one projection; no rsp_true (a track set has no "
                          "phantom map)")
    parser.add_argument("--method", default="mlp", help="true | slp | csp | mlp | ppnn | ... (default mlp; "
                                                        "--tracks: a registered estimator, not true)")
    parser.add_argument("--protons", type=int, default=1_000_000, help="primaries over all angles (default 1000000)")
    parser.add_argument("--angles", default=None, metavar="A | TABLE.txt",
                        help=f"--phantom: projections over 360 degrees (default {DEFAULT_ANGLES}); --tracks: a table "
                             "of the angle of each run, lines 'RUN ANGLE_DEG' (# comments)")
    add_beam_arguments(parser)
    parser.add_argument("--pixel-mm", type=float, default=1.0, help="detector bin and pixel, mm (default 1)")
    parser.add_argument("--field-half-mm", type=float, default=80.0, help="half width of the field, mm (default 80)")
    parser.add_argument("--filter", default="shepp-logan", help="ramp | shepp-logan | cosine | hann (default shepp-logan)")
    parser.add_argument("--sart-iterations", type=int, default=8, help="SART passes (default 8)")
    add_hull_argument(parser)
    scan = parser.add_argument_group("with --tracks")
    scan.add_argument("--runs", default=None, metavar="A:B",
                      help="only runs A <= RunID < B (default every run; every selected run needs protons)")
    scan.add_argument("--angle-step-deg", type=float, default=None, metavar="D",
                      help="angle of run r = (r - first run) x D + offset, deg (default: the angles the track set "
                           "stores, from import-gate --angle-step-deg/--angles)")
    scan.add_argument("--angle-offset-deg", type=float, default=None, metavar="A0",
                      help="added to every run's angle, deg (default 0)")
    scan.add_argument("--depth-step-mm", type=float, default=None, metavar="D",
                      help="reconstruction grid step, mm (required for a two-plane scan; must divide its thickness)")
    scan.add_argument("--center-depth-mm", type=float, default=None, metavar="T",
                      help="depth of the rotation axis from the entrance plane, mm (default mid-way)")
    scan.add_argument("--slice-y-mm", type=float, nargs=2, default=None, metavar=("LO", "HI"),
                      help="only protons whose path crosses the axis depth at LO <= y < HI, mm (default all)")
    scan.add_argument("--background-rsp", type=float, default=None, metavar="B",
                      help="RSP of what fills the beam slab around the object: 0 air/vacuum (protonct, default), "
                           "1 a water tank")
    scan.add_argument("--mlp-coeffs", default=None, metavar="COEFFS.json",
                      help="MLP coefficients (calibrate-mlp), e.g. for protonct's 220 mm between the planes")
    vol = parser.add_argument_group("volumes (RTK)")
    vol.add_argument("--volume", action="store_true",
                     help="reconstruct a volume with RTK (FDK as rsp, SART as rsp_sart; HDF5 rsp, rsp_true of shape "
                          "(nz, ny, nx)): the field covers the phantom's y range (a phantom invariant in y: "
                          "8 rows of --pixel-mm), a parallel beam (or a cone: --source-distance-mm)")
    vol.add_argument("--rows", type=int, default=None, metavar="N",
                     help="--volume: N rows of --pixel-mm centred on the phantom's y range (default: the whole "
                          "y range; 8 rows for a phantom invariant in y)")
    vol.add_argument("--binning", default="axis", choices=("axis", "depth"),
                     help="--volume: each proton into the pixel its path crosses at the plane through the axis "
                          "(axis, default), or at every depth plane, averaged over the planes (depth: "
                          "distance-driven in x and y)")
    vol.add_argument("--source-distance-mm", type=float, default=None, metavar="D",
                     help="--volume: a cone beam from a point source D mm upstream of the rotation axis (D beyond the "
                          "phantom's half-thickness and the reconstructed square's half-diagonal + 10 mm)")
    add_output_arguments(parser, cut_help="cut width (default 3, or the cut of --policy)", out_metavar="CT.h5",
                         mha_image="rsp")
    parser.set_defaults(cut_sigma=None)  # None: not given (3, or the cut of --policy)
    parser.add_argument("--policy", default=None, metavar="|".join(POLICIES),
                        help="selection/weighting of the protons per detector bin: "
                             + "; ".join(f"{p.name}: {p.description}" for p in POLICIES.values()).replace("%", "%%")
                             + " (default: the one of --cut-sigma, sigma-3)")
    dask = add_dask_arguments(parser, "on a Dask cluster (a simulated phantom, slice or --volume; the bytes of the "
                                      "one-process scan)",
                              "; a task is a run of projection angles")
    dask.add_argument("--angles-per-task", type=int, default=1, metavar="A",
                      help="projection angles per task (default 1)")


def resolve_policy(args: argparse.Namespace) -> tuple[float, str | None]:
    """(cut width in sigmas, policy name or None) from ``--cut-sigma`` and ``--policy``.

    Neither: 3 sigma, no policy (the cut's own).  ``--policy`` alone: its cut width.  Both: the cut
    width must be the policy's, else :class:`PPNNError` (one line); so is a name not in the registry.
    """
    cut, name = args.cut_sigma, args.policy
    if name is None:
        return (3.0 if cut is None else float(cut)), None
    if name not in POLICIES:
        raise PPNNError(f"--policy: unknown policy {name!r}; known: {', '.join(POLICIES)}")
    info = policy_info(name)
    if cut is not None and float(cut) != info.n_sigma:
        raise PPNNError(f"--cut-sigma {float(cut):g} contradicts --policy {name} (which cuts at {info.n_sigma:g} "
                        "sigma); give one of them")
    return info.n_sigma, name


def _given(args: argparse.Namespace, names: tuple[str, ...], defaults: dict) -> list[str]:
    """Options of ``names`` set away from their defaults (as --option-names)."""
    return ["--" + n.replace("_", "-") for n in names
            if getattr(args, n) is not None and getattr(args, n) != defaults.get(n)]


def run(args: argparse.Namespace) -> int:
    """Scan (or take the track set's runs) and reconstruct; print one summary line; returns 0."""
    if args.tracks is not None and (args.volume or args.source_distance_mm is not None):
        raise PPNNError("--volume, --source-distance-mm: only with --phantom (a simulated scan)")
    for opt, given in (("--source-distance-mm", args.source_distance_mm is not None), ("--rows", args.rows is not None),
                       ("--binning", args.binning != "axis")):
        if given and not args.volume:
            raise PPNNError(f"{opt}: only with --volume")
    args.cut_sigma, policy = resolve_policy(args)
    check_hull_argument(args, "tracks")
    if args.tracks is not None and policy is not None and policy != policy_for_sigma(args.cut_sigma):
        raise PPNNError(f"--policy {policy}: only for a simulated --phantom scan (--tracks takes the cut policies: "
                        "none, sigma-1, sigma-2, sigma-3)")
    check_dask_arguments(args)
    if args.tracks is not None:
        if args.dask_dir is not None:
            raise PPNNError("--dask-dir: only with --phantom (a simulated scan; --tracks runs in one process)")
        return _run_tracks(args)
    extra = _given(args, TRACKS_ONLY, {})
    if extra:
        raise PPNNError(f"{', '.join(extra)}: only with --tracks (a simulated phantom scan has its own runs)")
    # numba, scikit-image and torch load here, not at import: `ppnn --help` stays fast
    from ppnn.imaging.ct import CTConfig, make_ct, write_ct
    from ppnn.imaging.fom import insert_rsp_table, mean_abs_rsp_error_percent, write_mha

    try:
        n_angles = DEFAULT_ANGLES if args.angles is None else int(args.angles)
    except ValueError:
        raise PPNNError(f"--angles: with --phantom a number of projections, got {args.angles!r} "
                        "(an angle table goes with --tracks)") from None
    check_output_arguments(args)
    cfg = CTConfig(args.phantom or DEFAULT_PHANTOM, args.method, args.protons, n_angles, args.seed, args.energy_MeV,
                   args.physics, args.pixel_mm, args.field_half_mm, n_sigma=args.cut_sigma, filter_name=args.filter,
                   sart_iterations=args.sart_iterations, model=args.model, scanner=args.scanner, policy=policy,
                   hull=args.hull)
    if args.volume:
        return _run_volume(args, cfg)
    ct = make_ct(cfg, progress=not args.no_progress) if args.dask_dir is None else _on_dask(args, cfg)
    write_ct(args.out, ct)
    if args.mha:
        write_mha(args.mha, ct.rsp, (ct.pixel_mm, ct.pixel_mm),
                  (float(ct.z_centres_mm[0]), float(ct.x_centres_mm[0])))
    table = insert_rsp_table(ct.rsp, ct.rsp_true, ct.x_centres_mm, ct.z_centres_mm, cfg.phantom)
    pol = "" if cfg.policy == DEFAULT_POLICY else f" (policy {cfg.policy})"
    if cfg.hull != "none":
        pol += f", hull {cfg.hull} ({ct.meta['protons_missing_hull']} protons missed it)"
    err = f", mean |RSP error| over {len(table)} inserts {mean_abs_rsp_error_percent(table):.2f} %" if table else ""
    print(f"{args.out}: {args.method} CT of {cfg.phantom.name}, {cfg.n_angles} angles, {ct.rsp.shape[1]} x "
          f"{ct.rsp.shape[0]} pixels of {ct.pixel_mm:g} mm, {ct.meta['protons_kept']} of {cfg.n_protons} protons "
          f"kept{pol}{err}, mean dose {ct.meta['dose_mean_mGy']:.3g} mGy, {ct.meta['wall_time_s']:.1f} s")
    return 0


def _on_dask(args: argparse.Namespace, cfg):
    """The slice of a CTConfig ``cfg`` (or the volume of a VolumeConfig) on a LocalCluster or ``--scheduler``
    (:func:`ppnn.distributed.ct_job.run_ct`, :func:`~ppnn.distributed.ct_job.run_volume`); the cluster is
    recorded in ``meta["dask"]`` (with ``peak_rss``: the peak memory of this process, the workers and the
    scheduler, :func:`ppnn.distributed.scan_job.cluster_peak_rss`) and the wall time is the whole run's."""
    import time

    from ppnn.distributed.ct_job import CTJob, run_ct, run_volume
    from ppnn.distributed.scan_job import cluster_peak_rss
    from ppnn.imaging.volume import VolumeConfig

    CTJob.make(cfg, [cfg.ct.method if isinstance(cfg, VolumeConfig) else cfg.method],
               args.angles_per_task)  # a bad --angles-per-task before the cluster starts
    t0 = time.perf_counter()
    with dask_session(args, "ct") as (client, info, progress, folder):
        if isinstance(cfg, VolumeConfig):
            image, _stages = run_volume(client, cfg, folder, angles_per_task=args.angles_per_task, progress=progress)
        else:
            cts, _stages = run_ct(client, cfg, [cfg.method], folder, angles_per_task=args.angles_per_task,
                                  progress=progress)
            image = cts[cfg.method]
        rss = cluster_peak_rss(client, info)
    image.meta["dask"].update(workers=info.workers, scheduler=info.scheduler if not info.embedded else "LocalCluster",
                              peak_rss=rss)
    image.meta["wall_time_s"] = round(time.perf_counter() - t0, 3)
    return image


def _run_tracks(args: argparse.Namespace) -> int:
    """``--tracks``: a CT slice of the track set's runs (:func:`ppnn.imaging.ct_from_tracks.ct_from_tracks`)."""
    from ppnn.imaging.ct import write_ct
    from ppnn.imaging.fom import write_mha
    from ppnn.imaging.ct_from_tracks import ScanCTConfig, ct_from_tracks
    from ppnn.io.gate import parse_runs, read_angle_table

    defaults = {"protons": 1_000_000, "seed": 1, "energy_MeV": 200.0, "physics": "full"}
    extra = _given(args, PHANTOM_ONLY, defaults)
    if extra:
        raise PPNNError(f"{', '.join(extra)}: not allowed with --tracks (the track set is the scan)")
    tracks = pathcheck.input_file(args.tracks, option="--tracks", kind="trackset")
    table = None
    if args.angles is not None:
        if args.angle_step_deg is not None:
            raise PPNNError("give --angle-step-deg or --angles, not both")
        table = read_angle_table(pathcheck.input_file(args.angles, option="--angles"))
    if args.mlp_coeffs is not None:
        pathcheck.input_file(args.mlp_coeffs, option="--mlp-coeffs", kind="json")
    check_output_arguments(args)
    cfg = ScanCTConfig(
        method=args.method, runs=None if args.runs is None else parse_runs(args.runs),
        angle_step_deg=args.angle_step_deg, angle_offset_deg=args.angle_offset_deg or 0.0, angles_deg=table,
        depth_step_mm=args.depth_step_mm, pixel_mm=args.pixel_mm, field_half_mm=args.field_half_mm,
        center_depth_mm=args.center_depth_mm, slice_y_mm=None if args.slice_y_mm is None else tuple(args.slice_y_mm),
        background_rsp=args.background_rsp or 0.0, n_sigma=args.cut_sigma, filter_name=args.filter,
        sart_iterations=args.sart_iterations, model=args.model, mlp_coeffs=args.mlp_coeffs)  # fmt: skip
    ct = ct_from_tracks(tracks, cfg, progress=not args.no_progress)
    write_ct(args.out, ct)
    if args.mha:
        write_mha(args.mha, ct.rsp, (ct.pixel_mm, ct.pixel_mm),
                  (float(ct.z_centres_mm[0]), float(ct.x_centres_mm[0])))
    m = ct.meta
    print(f"note: {tracks} carries no phantom map: rsp_true is not written (the file's 'truth' attribute says so)",
          file=sys.stderr)
    print(f"{args.out}: {args.method} CT of {tracks}, runs {m['runs'][0]}:{m['runs'][1]}, {m['n_angles']} angles "
          f"({m['angle_source']}), {ct.rsp.shape[1]} x {ct.rsp.shape[0]} pixels of {ct.pixel_mm:g} mm, "
          f"{m['protons_kept']} of {m['protons_used']} protons kept, {m['wall_time_s']:.1f} s")
    return 0


def _run_volume(args: argparse.Namespace, cfg: CTConfig) -> int:
    """``--volume``: an RTK volume of the simulated scan (:func:`ppnn.imaging.volume.make_volume`)."""
    from ppnn.imaging.volume import VolumeConfig, centred_rows_mm, make_volume, write_volume, write_volume_mha

    if args.mha and not str(args.mha).lower().endswith(".mha"):
        raise PPNNError(f"--mha: a volume's MetaImage file must end in .mha, got {args.mha!r}")
    rows = None if args.rows is None else centred_rows_mm(cfg.phantom, cfg.pixel_mm, args.rows)
    vcfg = VolumeConfig(cfg, rows, source_distance_mm=args.source_distance_mm, binning=args.binning)
    vol = make_volume(vcfg, progress=not args.no_progress) if args.dask_dir is None else _on_dask(args, vcfg)
    write_volume(args.out, vol)
    if args.mha:
        write_volume_mha(args.mha, vol)
    nz, ny, nx = vol.rsp.shape
    beam = "parallel beam" if vcfg.source_distance_mm is None else f"cone beam, source at {vcfg.source_distance_mm:g} mm"
    if vcfg.binning != "axis":
        beam += f", {vcfg.binning} binning"
    if cfg.hull != "none":
        beam += f", hull {cfg.hull} ({vol.meta['protons_missing_hull']} protons missed it)"
    print(f"{args.out}: {args.method} CT volume (RTK FDK, {beam}) of {cfg.phantom.name}, {cfg.n_angles} angles, "
          f"{nx} x {ny} x {nz} voxels of {vol.pixel_mm:g} mm, {vol.meta['protons_kept']} of {cfg.n_protons} protons "
          f"kept, {vol.meta['wall_time_s']:.1f} s")
    return 0
