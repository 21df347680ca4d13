"""Options shared by the imaging commands (``ppnn radiograph``, ``ppnn ct``): beam, cut, model, output files and the
Dask cluster."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from ppnn.cli import pathcheck
from ppnn.cli.progress_bars import stage_bars
from ppnn.core.errors import PPNNError

__all__ = ["add_beam_arguments", "add_hull_argument", "check_hull_argument", "add_output_arguments",
           "check_output_arguments", "add_dask_arguments", "check_dask_arguments", "dask_session"]


def add_beam_arguments(parser: argparse.ArgumentParser) -> None:
    """Register ``--seed``, ``--energy-MeV`` (MeV), ``--physics`` and ``--scanner``."""
    parser.add_argument("--seed", type=int, default=1, help="random seed (default 1)")
    parser.add_argument("--energy-MeV", type=float, default=200.0, help="beam energy, MeV (default 200)")
    parser.add_argument("--physics", default="full", help="em | full (default full)")
    parser.add_argument("--scanner", default=None, metavar="NAME_OR_FILE",
                        help="scanner around the phantom: ideal | silicon-strip | thick-tracker or a TOML/JSON file "
                             "(default ideal); the paths, WEPL and cuts then use what it measures")


def add_hull_argument(parser: argparse.ArgumentParser) -> None:
    """Register ``--hull`` (the object's hull for an object in air: :mod:`ppnn.imaging.hull`)."""
    parser.add_argument("--hull", default="none", metavar="none|known|carve",
                        help="none: every path spans the whole box (default); known: the phantom's hull (an object "
                             "in air: its body cylinder or the convex hull of its non-air voxels; a 3-D phantom's "
                             "extruded along y over the rows); carve (ct slices only): "
                             "the hull carved from the scan's projections (lines of about 0 WEPL are air); straight "
                             "lines in air, the estimator (slp, csp, mlp) between the hull points; protons whose "
                             "lines miss it take the straight line (protons_missing_hull in the output)")


def check_hull_argument(args: argparse.Namespace, *refused: str) -> None:
    """Check ``--hull`` (one line: :func:`ppnn.imaging.hull.check_hull_mode`) and refuse it with any of the
    options ``refused`` (attribute names, set: not None/False) that have no hull yet."""
    from ppnn.core.errors import PPNNError
    from ppnn.imaging.hull import check_hull_mode  # numba loads here, not at `ppnn --help`

    if check_hull_mode(args.hull) == "none":
        return
    given = ["--" + n.replace("_", "-") for n in refused if getattr(args, n, None) not in (None, False)]
    if given:
        raise PPNNError(f"--hull {args.hull}: not with {', '.join(given)} (not yet)")


def add_output_arguments(parser: argparse.ArgumentParser, *, cut_help: str, out_metavar: str, mha_image: str) -> None:
    """Register ``--cut-sigma``, ``--model``, ``--mha``, ``--out`` and ``--no-progress``.

    ``cut_help``: what ``--cut-sigma`` cuts; ``out_metavar``: the HDF5 file's metavar;
    ``mha_image``: the data set that ``--mha`` writes.
    """
    parser.add_argument("--cut-sigma", type=float, default=3.0, help=f"{cut_help}, robust sigmas (0: none)")
    parser.add_argument("--model", default=None, help="PPNN model directory (default: the shipped model)")
    parser.add_argument("--mha", default=None, metavar="FILE.mha", help=f"also write {mha_image} as MetaImage")
    parser.add_argument("--out", required=True, metavar=out_metavar, help="output HDF5 file")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def check_output_arguments(args: argparse.Namespace) -> None:
    """Check ``--out``, ``--mha`` and ``--model`` before any work (:mod:`ppnn.cli.pathcheck`: one-line errors)."""
    pathcheck.output_file(args.out, option="--out")
    if args.mha:
        pathcheck.output_file(args.mha, option="--mha")
    if args.model is not None:
        pathcheck.model_dir(args.model)


def add_dask_arguments(parser: argparse.ArgumentParser, title: str, dir_help: str) -> Any:
    """Register ``--dask-dir``, ``--workers`` and ``--scheduler`` in a group ``title``; returns the group
    (for the command's own per-task option)."""
    dask = parser.add_argument_group(title)
    dask.add_argument("--dask-dir", default=None, metavar="DIR",
                      help="run on Dask: chunk partials in DIR (seen by every worker; an interrupted run resumes)"
                           + dir_help)
    dask.add_argument("--workers", type=int, default=None, help="LocalCluster workers (default: one per core)")
    dask.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="run on this Dask scheduler instead")
    return dask


def check_dask_arguments(args: argparse.Namespace) -> None:
    """``--workers``/``--scheduler`` without ``--dask-dir`` -> :class:`PPNNError` (one line)."""
    if args.dask_dir is None and (args.workers is not None or args.scheduler is not None):
        raise PPNNError("--workers/--scheduler: only with --dask-dir (the folder of the Dask run's chunk partials)")


@contextmanager
def dask_session(args: argparse.Namespace, command: str) -> Iterator[tuple[Any, Any, Any, Any]]:
    """``(client, info, progress, folder)`` of ``--dask-dir``, ``--workers``/``--scheduler``: the folder checked,
    the cluster connected (:func:`ppnn.distributed.cluster.connect`, its size on stderr), stage bars
    unless ``--no-progress``; all closed afterwards."""
    # the dask stack is imported here: `ppnn --help` imports every command module (distributed 2 s)
    from ppnn.distributed.cluster import ClusterConfig, connect

    cluster = ClusterConfig(workers=args.workers, scheduler=args.scheduler)
    folder = pathcheck.output_dir(args.dask_dir, option="--dask-dir")
    progress, close = stage_bars(not args.no_progress)
    try:
        with connect(cluster) as (client, info):
            print(f"{command}: {info.workers} Dask workers ({info.scheduler})", file=sys.stderr)
            yield client, info, progress, folder
    finally:
        close()
