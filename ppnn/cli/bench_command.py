"""``python -m ppnn bench``: time every path estimator against the memory bound."""

from __future__ import annotations

import argparse
import sys

from ppnn.bench.config import ALL_METHODS, DEFAULT_METHODS, BenchConfig
from ppnn.bench.harness import format_table, run_benchmark, write_json
from ppnn.cli import pathcheck

__all__ = ["HELP", "add_arguments", "run"]

HELP = ("benchmark path estimators (N tracks x 199 interior points) against the memory bound (and, for "
        "ppnn-plus, the network's compute bound); JSON + table")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``bench``."""
    parser.add_argument("--tracks", type=int, default=1_600_000, help="tracks N (default 1600000, the study's)")
    parser.add_argument("--repeats", type=int, default=5, help="timed repeats per method (default 5)")
    parser.add_argument("--methods", default=",".join(DEFAULT_METHODS),
                        help=f"comma-separated, from: {', '.join(ALL_METHODS)} (default: %(default)s)")
    parser.add_argument("--threads", type=int, default=None, help="numba/torch/BLAS threads (default: library defaults)")
    parser.add_argument("--json", dest="json_out", default=None, help="write the results to this JSON file")
    parser.add_argument("--model", default=None, help="PPNN model directory (default ppnn/models/ppnn-water200-full)")
    parser.add_argument("--plus-model", default=None,
                        help="PPNN+ model directory of the ppnn-plus rows (default: the shipped PPNN+ for the energy)")
    parser.add_argument("--no-compute-bound", action="store_true",
                        help="with a ppnn-plus row: skip measuring the network's compute bound")
    parser.add_argument("--energy", type=float, default=200.0, help="beam energy in MeV (default 200)")
    parser.add_argument("--thickness", type=float, default=200.0, help="phantom thickness in mm (default 200)")
    parser.add_argument("--seed", type=int, default=20240601, help="seed of the synthetic measurements")
    parser.add_argument("--sim-protons", type=int, default=20_000,
                        help="primaries for the simulator timing (0 skips it; default 20000)")
    parser.add_argument("--sim-physics", choices=("em", "full"), default="full", help="simulator physics")
    parser.add_argument("--peak-rss", action="store_true",
                        help="also measure peak resident memory per method (one subprocess each)")
    parser.add_argument("--no-first-touch", action="store_true", help="skip the fresh-allocation timings")
    parser.add_argument("--segments", action="store_true",
                        help="also time the segment estimators (slp, csp, mlp and the learned path ppnn-plus, with "
                             "its compute bound and time breakdown), each track on its own seeded random in-object "
                             "segment inside the planes")
    parser.add_argument("--segment-min-mm", type=float, default=20.0,
                        help="shortest segment in mm with --segments (the longest: the thickness; default 20)")


def run(args: argparse.Namespace) -> int:
    """Run the benchmark, print the table, write JSON if asked."""
    if args.json_out is not None:
        pathcheck.output_file(args.json_out, option="--json")
    if args.model is not None:
        pathcheck.model_dir(args.model, option="--model")
    if args.plus_model is not None:
        pathcheck.model_dir(args.plus_model, option="--plus-model")
    methods = tuple(m.strip() for m in args.methods.split(",") if m.strip())
    cfg = BenchConfig(n_tracks=args.tracks, repeats=args.repeats, methods=methods, threads=args.threads,
                      seed=args.seed, energy_MeV=args.energy, thickness_mm=args.thickness,
                      model_dir=args.model, simulator_protons=args.sim_protons,
                      simulator_physics=args.sim_physics, first_touch=not args.no_first_touch,
                      plus_model_dir=args.plus_model, compute_bound=not args.no_compute_bound,
                      segments=args.segments, segment_min_mm=args.segment_min_mm)
    res = run_benchmark(cfg, progress=lambda m: print(f"[bench] {m}", file=sys.stderr, flush=True),
                        peak_rss=args.peak_rss)
    print(format_table(res))
    if args.json_out:
        path = write_json(res, args.json_out)
        print(f"wrote {path}", file=sys.stderr)
    return 0
