"""Streaming reconstruction: 10^8 tracks through an estimator, and file-to-file runs.

    .venv/bin/python bench/bench_streaming.py [--stream-tracks 100000000] \
        [--file-tracks 2000000] [--methods mlp-numba,ppnn-pwl] [--json OUT.json]

Two honest measurements, each in a fresh subprocess (so peak RSS is its own):

* ``stream``: N tracks (x and y projections) generated chunk by chunk from a
  seeded synthetic generator, predicted into two reused (chunk, P) float32
  buffers and discarded (a /dev/null sink).  No 80 GB file is written; the
  generator's time is reported apart from the estimator's.  The default chunk
  (10^6 tracks: two 804 MB buffers) is larger than the 300 MB L3 cache, so the
  stores really go to DRAM.
* ``file``: a synthetic measurement track set (``ppnn.io.trackset`` format, written
  chunk by chunk) reconstructed to a paths file by
  :func:`ppnn.reco.pipeline.reconstruct_file` (read, predict x and y, write).

Prints tracks/s and peak RSS (VmHWM) per run.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ppnn.bench.harness import write_json
from ppnn.bench.machine import cpu_model, set_threads
from ppnn.bench.streaming import stream_synthetic, write_synthetic_trackset
from ppnn.nn.shipped import SHIPPED_MODELS_DIR
from ppnn.reco.pipeline import reconstruct_file
from ppnn.reco.registry import ESTIMATORS, make_estimator

ROOT = Path(__file__).resolve().parents[1]


def _default_model() -> str | None:
    d = SHIPPED_MODELS_DIR / "ppnn-water200-full"
    return str(d) if (d / "meta.json").exists() else None


def _case(spec: dict) -> dict:
    set_threads(spec.get("threads"))
    z = np.linspace(0.0, 200.0, 201)
    t0 = time.perf_counter()
    est = make_estimator(spec["method"], z, energy_MeV=200.0, model=spec.get("model"))
    w = np.zeros(64, dtype=np.float32)
    est.predict(w, w, w, w, out=np.empty((64, z.size), dtype=np.float32))  # JIT / cache load, untimed
    build_s = time.perf_counter() - t0
    if spec["kind"] == "stream":
        st = stream_synthetic(spec["n"], est, chunk_size=spec["chunk"], seed=spec["seed"],
                              progress=True, method=spec["method"])
    else:
        st = reconstruct_file(spec["in"], spec["out"], spec["method"], estimator=est,
                              chunk_size=spec["chunk"], progress=True)
    d = st.to_dict()
    d.update({"kind": spec["kind"], "build_s": build_s})
    return d


def _run_case(spec: dict, timeout_s: float) -> dict:
    code = ("import json, runpy, sys; b = runpy.run_path(%r); "
            "print(json.dumps(b['_case'](json.loads(sys.argv[1]))))" % str(Path(__file__).resolve()))
    proc = subprocess.run([sys.executable, "-c", code, json.dumps(spec)], stdout=subprocess.PIPE,
                          text=True, timeout=timeout_s, cwd=ROOT)
    if proc.returncode != 0:
        return {"kind": spec["kind"], "method": spec["method"], "error": f"exit status {proc.returncode}"}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--stream-tracks", type=int, default=100_000_000)
    ap.add_argument("--stream-chunk", type=int, default=1_000_000)
    ap.add_argument("--file-tracks", type=int, default=2_000_000)
    ap.add_argument("--file-chunk", type=int, default=262_144)
    ap.add_argument("--methods", default="mlp-numba,ppnn-pwl")
    ap.add_argument("--model", default=None, help="PPNN model (default ppnn/models/ppnn-water200-full)")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--workdir", default=None, help="folder for the temporary files (default: a temp dir)")
    ap.add_argument("--keep", action="store_true", help="keep the synthetic and paths files")
    ap.add_argument("--json", default=None)
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args(argv)
    model = a.model or _default_model()
    methods = [m.strip() for m in a.methods.split(",") if m.strip()]
    skipped = [m for m in methods if ESTIMATORS[m].needs_model and model is None]
    methods = [m for m in methods if m not in skipped]
    results: dict = {"cpu_model": cpu_model(), "threads": a.threads, "model": model,
                     "skipped_no_model": skipped, "runs": []}
    work = Path(a.workdir) if a.workdir else Path(tempfile.mkdtemp(prefix="ppnn-stream-"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        for m in methods:
            if a.stream_tracks > 0:
                r = _run_case({"kind": "stream", "method": m, "n": a.stream_tracks, "chunk": a.stream_chunk,
                               "seed": a.seed, "model": model, "threads": a.threads}, 3600)
                results["runs"].append(r)
                print(json.dumps(r), flush=True)
        if a.file_tracks > 0:
            src = work / f"synthetic_{a.file_tracks}.h5"
            t0 = time.perf_counter()
            write_synthetic_trackset(src, a.file_tracks, seed=a.seed, progress=True)
            results["file_write_s"] = time.perf_counter() - t0
            results["file_bytes"] = src.stat().st_size
            for m in methods:
                r = _run_case({"kind": "file", "method": m, "in": str(src), "out": str(work / f"paths_{m}.h5"),
                               "chunk": a.file_chunk, "model": model, "threads": a.threads}, 3600)
                results["runs"].append(r)
                print(json.dumps(r), flush=True)
                if not a.keep:
                    (work / f"paths_{m}.h5").unlink(missing_ok=True)
            if not a.keep:
                src.unlink(missing_ok=True)
    finally:
        if not a.keep and not a.workdir:
            for f in work.glob("*"):
                f.unlink()
            work.rmdir()
    print(f"{'kind':<8}{'method':<12}{'tracks':>12}{'seconds':>10}{'tracks/s':>12}{'gen/read s':>11}"
          f"{'predict s':>10}{'write s':>9}{'peak RSS MB':>13}")
    for r in results["runs"]:
        if "error" in r:
            print(f"{r['kind']:<8}{r['method']:<12} error: {r['error']}")
            continue
        print(f"{r['kind']:<8}{r['method']:<12}{r['n_tracks']:>12}{r['seconds']:>10.1f}{r['tracks_per_s']:>12.3g}"
              f"{r['read_s']:>11.1f}{r['predict_s']:>10.1f}{r['write_s']:>9.1f}{r['peak_rss_MB']:>13.0f}")
    if skipped:
        print(f"skipped (no PPNN model found): {', '.join(skipped)}")
    if a.json:
        write_json(results, a.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
