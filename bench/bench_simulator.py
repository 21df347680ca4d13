"""Benchmark of the simulator: protons/s for EM and full physics at 201 planes (200 mm water, 200 MeV).

Usage::

    python bench/bench_simulator.py [--protons 1000000] [--json OUT.json] [--cold]

Prints the time of the first call (numba JIT compile, or a load from the
numba cache) separately from the warm rates.  ``--cold`` uses an empty
temporary numba cache so the first call is a true compile.  Warm rates are
end-to-end ``simulate()`` in memory (kernel, kept-row compaction, TrackSet
construction) and the bare kernel.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--protons", type=int, default=1_000_000, help="primaries per warm run (default 1e6)")
    ap.add_argument("--json", default=None, help="write the figures as JSON")
    ap.add_argument("--cold", action="store_true", help="empty numba cache: measure a true JIT compile")
    args = ap.parse_args(argv)
    if args.cold:
        os.environ["NUMBA_CACHE_DIR"] = tempfile.mkdtemp(prefix="ppnn-numba-")

    # imported after NUMBA_CACHE_DIR is set: numba reads it when the kernel module is imported
    from ppnn.io.atomic import write_json_atomic
    from ppnn.sim.phantom import water_phantom
    from ppnn.sim.transport import SimulationConfig, n_threads, build_kernel_tables, run_chunk, simulate

    try:
        load = os.getloadavg()[0]
    except OSError:
        load = float("nan")
    print(f"load average before the run: {load:.2f} on {os.cpu_count()} CPUs (other processes slow the wall-clock rates)")
    res: dict = {"load_average_1min": load, "threads": n_threads(), "cpu_count": os.cpu_count(), "planes": 201,
                 "protons": args.protons, "cold_cache": args.cold}  # fmt: skip
    t0 = time.perf_counter()
    simulate(SimulationConfig(water_phantom(), 200.0, "full", 200, 1))
    res["first_call_s"] = time.perf_counter() - t0
    print(f"first call (JIT compile{' (cold cache)' if args.cold else ' or numba-cache load'}): {res['first_call_s']:.1f} s")
    for phys in ("em", "full"):
        cfg = SimulationConfig(water_phantom(), 200.0, phys, args.protons, 7, chunk_size=200_000)
        t0 = time.perf_counter()
        c0 = time.process_time()
        ts = simulate(cfg)
        dt = time.perf_counter() - t0
        cpu = time.process_time() - c0
        tables = build_kernel_tables(cfg)
        n_k = min(args.protons, 200_000)
        t1 = time.perf_counter()
        run_chunk(cfg, tables, 0, n_k)
        dk = time.perf_counter() - t1
        res[phys] = {"simulate_protons_per_s": args.protons / dt, "kernel_protons_per_s": n_k / dk,
                     "seconds": dt, "cpu_seconds": cpu, "protons_per_cpu_s": args.protons / cpu,
                     "kept": ts.n_tracks}  # fmt: skip
        print(f"{phys:4s}: simulate() {args.protons / dt:10,.0f} protons/s ({dt:.1f} s for {args.protons}, "
              f"{ts.n_tracks} kept); kernel alone {n_k / dk:10,.0f} protons/s; "
              f"{args.protons / cpu:,.0f} protons per CPU-second")
    if args.json:
        write_json_atomic(args.json, res, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
