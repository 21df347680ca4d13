"""Peak resident memory of reconstructing N tracks (one projection) per method.

    .venv/bin/python bench/bench_memory.py --tracks 1600000 [--json bench/results/memory.json]

Each method runs in a fresh subprocess (:func:`ppnn.bench.peak_rss.measure_peak_rss`):
it builds the estimator, generates the inputs, allocates and touches the (N, P)
float32 output (the "floor": VmHWM just before predicting), calls ``predict``
once and reads VmHWM from /proc/self/status (and ru_maxrss).  ``floor`` alone is
a process with only the inputs and the output buffer.
"""

from __future__ import annotations

import argparse

from ppnn.bench.config import DEFAULT_METHODS, BenchConfig
from ppnn.bench.harness import write_json
from ppnn.bench.peak_rss import measure_peak_rss


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tracks", type=int, default=1_600_000)
    ap.add_argument("--methods", default=",".join(m for m in DEFAULT_METHODS if m != "ppnn-bf16"))
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--model", default=None)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    methods = tuple(m.strip() for m in a.methods.split(",") if m.strip())
    cfg = BenchConfig(n_tracks=a.tracks, methods=methods, threads=a.threads, model_dir=a.model)
    res = measure_peak_rss(cfg)
    print(f"{'method':<16}{'peak RSS MB':>13}{'floor MB':>10}{'overhead MB':>13}")
    for name, r in res.items():
        if name == "note":
            continue
        if "error" in r:
            print(f"{name:<16}  error: {r['error']}")
        else:
            print(f"{name:<16}{r['peak_rss_MB']:>13.0f}{r['floor_MB']:>10.0f}{r['overhead_MB']:>13.0f}")
    print(res["note"])
    if a.json:
        write_json({"n_tracks": a.tracks, "peak_rss": res}, a.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
