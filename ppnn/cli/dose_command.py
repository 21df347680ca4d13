"""``python -m ppnn dose``: the equal-dose study of one phantom (:mod:`ppnn.analysis.dose_study`): per seed one
simulated CT scan, images from nested subsets of its protons for every estimator x policy, and the dose
each needs for a given RSP noise at matched resolution, written as ``DIR/dose.json``."""

from __future__ import annotations

import argparse
import os

from ppnn.cli import pathcheck
from ppnn.core.errors import PPNNError

__all__ = ["HELP", "add_arguments", "parse_list", "run"]

HELP = ("equal-dose study: RSP noise, resolution and dose of CT slices from nested proton subsets per estimator x "
        "policy, and the dose each needs for 1 %% noise at MTF10 5 lp/cm (DIR/dose.json)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the command's options."""
    parser.add_argument("--phantom", default="ctp404", help="voxel phantom with a uniform centre and a cortical-bone "
                                                            "insert (default ctp404)")
    parser.add_argument("--methods", default="mlp,ppnn,true", help="comma-separated estimators (default mlp,ppnn,true)")
    parser.add_argument("--policies", default="sigma-3,none",
                        help="comma-separated policies (default sigma-3,none; see `ppnn ct --help`)")
    parser.add_argument("--protons", type=int, default=1_000_000, help="primaries of each seed's scan (default 1e6)")
    parser.add_argument("--angles", type=int, default=180, help="projections over 360 degrees (default 180)")
    parser.add_argument("--pixel-mm", type=float, default=0.5, help="pixel, mm (default 0.5)")
    parser.add_argument("--levels", type=int, default=5, help="subset counts, log-spaced from 1e5 (default 5)")
    parser.add_argument("--seeds", default="1", help="comma-separated seeds, one scan each (default 1)")
    parser.add_argument("--energy-MeV", type=float, default=200.0, help="beam energy, MeV (default 200)")
    parser.add_argument("--physics", default="full", help="em | full (default full)")
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder (dose.json)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def parse_list(text: str, option: str, kind: type = str) -> list:
    """The items of a comma-separated option (``kind`` each); one-line :class:`PPNNError` if empty or not ``kind``."""
    items = [t.strip() for t in str(text).split(",") if t.strip()]
    if not items:
        raise PPNNError(f"{option}: give at least one value")
    try:
        values = [kind(t) for t in items]
    except ValueError:
        raise PPNNError(f"{option}: expected comma-separated {kind.__name__} values, got {text!r}") from None
    if len(set(values)) != len(values):
        raise PPNNError(f"{option}: values repeat in {text!r}")
    return values


def run(args: argparse.Namespace) -> int:
    """Run the study; print the answer sentence; returns 0."""
    methods = parse_list(args.methods, "--methods")
    policies = parse_list(args.policies, "--policies")
    seeds = parse_list(args.seeds, "--seeds", int)
    if args.levels < 2:
        raise PPNNError(f"--levels must be at least 2, got {args.levels}")
    out = pathcheck.output_dir(args.out, option="--out")
    # numba, scikit-image and torch load here, not at import: `ppnn --help` stays fast
    from tqdm import tqdm

    from ppnn.analysis.dose_study import dose_results, run_dose_series, write_dose_results

    series = []
    bar = None if args.no_progress else tqdm(total=len(seeds) * args.angles, unit="proj", desc="dose")
    for seed in seeds:
        series.append(run_dose_series(args.phantom, seed=seed, n_protons=args.protons, n_angles=args.angles,
                                      pixel_mm=args.pixel_mm, methods=methods, policies=policies,
                                      levels=args.levels, energy_MeV=args.energy_MeV, physics=args.physics,
                                      progress=None if bar is None else lambda k, n: bar.update(1)))
    if bar is not None:
        bar.close()
    res = dose_results(series)
    path = os.path.join(out, "dose.json")
    write_dose_results(path, res)
    print(f"{path}: {len(seeds)} seed(s) x {len(methods)} method(s) x {len(policies)} policies; {res['answer']}")
    return 0
