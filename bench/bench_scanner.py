"""Benchmark of the simulator with and without a scanner (200 MeV, 200 mm water, 201 planes).

Usage::

    python bench/bench_scanner.py [--protons 200000] [--repeats 3] [--json bench/results/scanner.json]

For each physics ("em", "full") and scanner (none, ``silicon-strip``,
``thick-tracker``) the in-memory ``simulate()`` is timed ``--repeats`` times,
interleaved (none, silicon-strip, thick-tracker, none, ...) so that a change of
machine load hits every variant alike; the minimum over repeats is reported and
the ratio to no scanner, in wall-clock and in CPU time (``time.process_time``, all
threads: the work done, less sensitive to other processes on a shared machine).  The
goal is a ratio within 1.15.  A warm-up call per variant first (numba JIT
compile or cache load) is not timed.
"""

from __future__ import annotations

import argparse
import os
import time


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--protons", type=int, default=200_000, help="primaries per timed run (default 200000)")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs per variant (default 3)")
    ap.add_argument("--json", default="bench/results/scanner.json", help="result file (default bench/results/scanner.json)")
    args = ap.parse_args(argv)

    from ppnn.io.atomic import write_json_atomic
    from ppnn.sim.phantom import water_phantom
    from ppnn.sim.scanner import load_scanner
    from ppnn.sim.transport import SimulationConfig, n_threads, simulate

    try:
        load = os.getloadavg()[0]
    except OSError:
        load = float("nan")
    print(f"load average before the run: {load:.2f} on {os.cpu_count()} CPUs")
    variants = {"none": None, "silicon-strip": load_scanner("silicon-strip"), "thick-tracker": load_scanner("thick-tracker")}
    res: dict = {"load_average_1min": load, "threads": n_threads(), "cpu_count": os.cpu_count(), "planes": 201,
                 "protons": args.protons, "repeats": args.repeats, "energy_MeV": 200.0, "phantom": "water 200 mm",
                 "goal": "ratio to no scanner <= 1.15", "physics": {}}  # fmt: skip
    for phys in ("em", "full"):
        cfgs = {k: SimulationConfig(water_phantom(), 200.0, phys, args.protons, 7, scanner=sc) for k, sc in variants.items()}
        for k, cfg in cfgs.items():  # warm-up: JIT compile or numba-cache load
            simulate(SimulationConfig(water_phantom(), 200.0, phys, 500, 1, scanner=cfg.scanner))
        times: dict[str, list[float]] = {k: [] for k in cfgs}
        cpu: dict[str, list[float]] = {k: [] for k in cfgs}
        for _ in range(args.repeats):
            for k, cfg in cfgs.items():
                t0, c0 = time.perf_counter(), time.process_time()
                simulate(cfg)
                times[k].append(time.perf_counter() - t0)
                cpu[k].append(time.process_time() - c0)
        base, base_cpu = min(times["none"]), min(cpu["none"])
        out = {}
        for k, ts in times.items():
            out[k] = {"min_s": min(ts), "times_s": ts, "protons_per_s": args.protons / min(ts),
                      "ratio_to_none": min(ts) / base, "min_cpu_s": min(cpu[k]), "cpu_s": cpu[k],
                      "cpu_ratio_to_none": min(cpu[k]) / base_cpu}
            print(f"{phys:4s} {k:14s} min {min(ts):7.3f} s  {args.protons / min(ts):10,.0f} protons/s  "
                  f"ratio {min(ts) / base:5.3f}   cpu {min(cpu[k]):7.3f} s  ratio {min(cpu[k]) / base_cpu:5.3f}")
        res["physics"][phys] = out
    res["max_ratio"] = max(v["ratio_to_none"] for p in res["physics"].values() for v in p.values())
    res["max_cpu_ratio"] = max(v["cpu_ratio_to_none"] for p in res["physics"].values() for v in p.values())
    res["goal_met_cpu"] = res["max_cpu_ratio"] <= 1.15
    print(f"largest ratio to no scanner: wall {res['max_ratio']:.3f}, cpu {res['max_cpu_ratio']:.3f} "
          f"(goal <= 1.15 in cpu time: {'met' if res['goal_met_cpu'] else 'NOT met'})")
    if args.json:
        write_json_atomic(args.json, res)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
