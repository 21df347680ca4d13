"""``python -m ppnn scan``: a whole scan on a Dask cluster (simulate, reconstruct, bin, reduce, result).

The embedded default is a LocalCluster sized to this machine (``--workers N``);
``--scheduler tcp://HOST:PORT`` runs the same job on any Dask cluster whose workers see
the same files.  A progress bar per stage goes to stderr; the summary line to stdout.
The result is bit-identical for any number of workers and any chunk sizes; an
interrupted scan resumes from the chunk files already written (``--fresh`` starts over).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from ppnn.cli import pathcheck
from ppnn.cli.progress_bars import stage_bars
from ppnn.core.errors import PPNNError

__all__ = ["HELP", "add_arguments", "run"]

HELP = ("run a whole scan on a Dask cluster (LocalCluster by default, or --scheduler): simulate or read tracks, "
        "reconstruct, bin the RMSE per depth with bootstrap, reduce; bit-identical on any number of workers")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the command's options."""
    src = parser.add_argument_group("input (--tracks, or a simulation)")
    src.add_argument("--tracks", metavar="F.h5|STORE", help="track-set file or track store folder to reconstruct")
    src.add_argument("--phantom", default="water", help="simulation: water | slab (default water)")
    src.add_argument("--thickness-mm", type=float, default=None, help="simulation: water thickness, mm (default 200)")
    src.add_argument("--energy-MeV", type=float, default=200.0, help="simulation: beam energy, MeV (default 200)")
    src.add_argument("--physics", default="full", help="simulation: em | full (default full)")
    src.add_argument("--protons", type=int, default=1_000_000, help="simulation: primaries (default 1000000)")
    src.add_argument("--seed", type=int, default=1, help="simulation: random seed (default 1)")
    src.add_argument("--plane-spacing-mm", type=float, default=1.0, help="simulation: plane spacing, mm (default 1)")
    src.add_argument("--no-keep-tracks", action="store_true",
                     help="simulation: simulate, reconstruct and bin in one task per chunk; write no tracks")
    rec = parser.add_argument_group("reconstruction and binning")
    rec.add_argument("--method", default="mlp-numba", help="path estimator (default mlp-numba)")
    rec.add_argument("--model", metavar="DIR", help="PPNN model directory (ppnn methods)")
    rec.add_argument("--mlp-coeffs", metavar="COEFFS.json", help="MLP coefficients (default: calibration policy)")
    rec.add_argument("--device", default="auto", help="auto | cpu | cuda (auto: CUDA when every worker sees one)")
    rec.add_argument("--n-boot", type=int, default=64, help="bootstrap replicates (default 64)")
    rec.add_argument("--n-groups", type=int, default=256, help="bootstrap groups (default 256)")
    rec.add_argument("--boot-seed", type=int, default=1, help="bootstrap seed (default 1)")
    clu = parser.add_argument_group("cluster")
    clu.add_argument("--workers", type=int, default=None, help="LocalCluster workers (default: one per core)")
    clu.add_argument("--threads-per-worker", type=int, default=None, help="threads per worker (default 1)")
    clu.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="run on this Dask scheduler instead")
    clu.add_argument("--rows-per-task", type=int, default=250_000, help="tracks per reconstruct task (default 250000)")
    clu.add_argument("--protons-per-task", type=int, default=250_000, help="primaries per simulate task (default 250000)")
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder (seen by every worker)")
    parser.add_argument("--fresh", action="store_true", help="ignore the chunk files of an earlier run")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")


def run(args: argparse.Namespace) -> int:
    """Run the scan into ``--out``; print a one-line summary; returns 0."""
    # the dask/numba stack is imported here: `ppnn --help` imports every command module
    # (distributed 2 s, numba 1 s, pandas 1 s on this machine, python -X importtime)
    from ppnn.distributed.cluster import ClusterConfig
    from ppnn.distributed.jobs import BinSpec, RecoSpec
    from ppnn.distributed.scan_job import run_scan

    tracks = None
    if args.tracks is not None:
        if Path(args.tracks).is_dir():  # a track store (ppnn.distributed.sources.ChunkedTrackStore)
            tracks = pathcheck.input_dir(args.tracks, option="--tracks")
            if not (tracks / "store.json").is_file():
                raise PPNNError(f"--tracks {tracks}: is a directory, not a complete track store (no store.json)")
        else:
            tracks = pathcheck.input_file(args.tracks, option="--tracks", kind="trackset")
    if args.mlp_coeffs is not None:
        pathcheck.input_file(args.mlp_coeffs, option="--mlp-coeffs", kind="json")
    if args.model is not None:
        pathcheck.model_dir(args.model)
    out = pathcheck.output_dir(args.out, option="--out")
    reco = RecoSpec(method=args.method, model=args.model, mlp_coeffs=args.mlp_coeffs, device=args.device)
    bins = BinSpec(n_groups=args.n_groups, n_boot=args.n_boot, seed=args.boot_seed)
    cluster = ClusterConfig(workers=args.workers, threads_per_worker=args.threads_per_worker, scheduler=args.scheduler)
    simulation = None
    if tracks is None:
        from ppnn.sim.phantom import get_phantom
        from ppnn.sim.transport import SimulationConfig

        if args.thickness_mm is not None and not args.thickness_mm > 0:
            raise PPNNError(f"--thickness-mm must be > 0 mm, got {args.thickness_mm:g}")
        simulation = SimulationConfig(phantom=get_phantom(args.phantom, thickness_mm=args.thickness_mm),
                                      energy_MeV=args.energy_MeV, physics=args.physics, n_protons=args.protons,
                                      seed=args.seed, plane_spacing_mm=args.plane_spacing_mm)
    progress, close = stage_bars(not args.no_progress)

    def on_connect(_client: Any, info: Any) -> None:
        where = info.scheduler + (f", dashboard {info.dashboard_link}" if info.dashboard_link else "")
        print(f"scan: {info.workers} workers, {info.threads} threads ({where})", file=sys.stderr)

    try:
        rep = run_scan(out, cluster=cluster, tracks=tracks, simulation=simulation, keep_tracks=not args.no_keep_tracks,
                       reco=reco, bins=bins, rows_per_task=args.rows_per_task, protons_per_task=args.protons_per_task,
                       resume=not args.fresh, progress=progress, on_connect=on_connect)
    finally:
        close()
    r = rep.result
    k = r.rmse_mm.size // 2
    reused = sum(s.reused for s in rep.stages)
    print(f"{rep.out}: {r.n_tracks} tracks, {args.method} on {r.meta['backend']}, mean interior RMSE "
          f"{r.mean_interior_rmse_mm:.4f} mm, RMSE at z = {r.z_mm[k]:g} mm {r.rmse_mm[k]:.4f} mm "
          f"[{r.ci_lo_mm[k]:.4f}, {r.ci_hi_mm[k]:.4f}], {rep.cluster.workers} workers, "
          f"{rep.run['seconds']:.1f} s" + (f", {reused} chunks reused" if reused else ""))
    return 0
