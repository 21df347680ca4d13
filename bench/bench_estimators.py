"""Time every path estimator against the memory bound for several N.

    .venv/bin/python bench/bench_estimators.py --sizes 100000,1600000 --repeats 5 \
        --json-dir bench/results

Each size runs :func:`ppnn.bench.harness.run_benchmark` (same seeded synthetic inputs for
all methods) and prints the table; ``--json-dir`` writes ``estimators_N.json``.
The simulator is timed once (with the largest size) unless ``--sim-protons 0``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ppnn.bench.config import DEFAULT_METHODS, BenchConfig
from ppnn.bench.harness import format_table, run_benchmark, write_json


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="100000,1600000", help="comma-separated track counts")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--methods", default=",".join(DEFAULT_METHODS))
    ap.add_argument("--model", default=None, help="PPNN model directory")
    ap.add_argument("--sim-protons", type=int, default=20_000)
    ap.add_argument("--peak-rss", action="store_true", help="also peak RSS per method (largest size only)")
    ap.add_argument("--segments", action="store_true", help="also the segment estimators on seeded random segments")
    ap.add_argument("--segment-min-mm", type=float, default=20.0, help="shortest segment (mm) with --segments")
    ap.add_argument("--json-dir", default=None)
    a = ap.parse_args(argv)
    sizes = [int(s) for s in a.sizes.split(",") if s.strip()]
    methods = tuple(m.strip() for m in a.methods.split(",") if m.strip())
    for i, n in enumerate(sizes):
        last = i == len(sizes) - 1
        cfg = BenchConfig(n_tracks=n, repeats=a.repeats, methods=methods, threads=a.threads,
                          model_dir=a.model, simulator_protons=a.sim_protons if last else 0,
                          segments=a.segments, segment_min_mm=a.segment_min_mm)
        res = run_benchmark(cfg, progress=lambda m: print(f"[N={n}] {m}", file=sys.stderr, flush=True),
                            peak_rss=a.peak_rss and last)
        print(format_table(res), flush=True)
        print()
        if a.json_dir:
            write_json(res, Path(a.json_dir) / f"estimators_{n}.json")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
