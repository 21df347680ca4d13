"""Benchmark of the GATE import: events/s for a two-plane protonct scan and for 201 planes.

Usage::

    python bench/bench_gate_import.py [--events 20000] [--json bench/results/gate_import.json]

Writes the ROOT files first (uproot, not timed), in the layouts GATE writes:
a GATE 10 protonct scan (``PhaseSpaceIn.root`` / ``PhaseSpaceOut.root``, float64,
RunID ... Direction, 20 runs) and a 201-plane single tree (one actor on planes
every 1 mm, ParentID and PDGCode).  Then times ``import_gate_phasespace``
(reading, pairing, checks, writing the track set) as the best of three, in a
warm process (uproot already imported), and the peak memory.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import uproot

from ppnn.core.resources import peak_rss_MB
from ppnn.io.atomic import write_json_atomic
from ppnn.io.gate import import_gate_phasespace


def _write(path: Path, name: str, b: dict) -> Path:
    with uproot.recreate(path) as f:
        f.mktree(name, {k: v.dtype for k, v in b.items()})
        f[name].extend(b)
    return path


def protonct_files(d: Path, n: int, runs: int = 20, seed: int = 0) -> list[Path]:
    """Two planes at z = -110 / +110 mm, a fan beam, 90 % of the protons exiting."""
    rng = np.random.default_rng(seed)
    run = np.repeat(np.arange(runs), n // runs).astype(np.int32)
    ev = np.tile(np.arange(n // runs), runs).astype(np.int32)
    m = run.size
    x0 = rng.uniform(-118, 118, m)
    tx = x0 / 890.0
    out = rng.random(m) > 0.1

    def plane(sel, z, x, e, t):
        k = int(sel.sum())
        u = np.stack([tx[sel], rng.normal(0, 1e-3, k), np.ones(k)], 1)
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        return {"RunID": run[sel], "EventID": ev[sel], "TrackID": np.ones(k, np.int32),
                "KineticEnergy": e, "LocalTime": t, "Position_X": x, "Position_Y": rng.normal(0, 0.1, k),
                "Position_Z": np.full(k, z), "Direction_X": u[:, 0], "Direction_Y": u[:, 1], "Direction_Z": u[:, 2]}

    every = np.ones(m, bool)
    b_in = plane(every, -110.0, x0, np.full(m, 200.0), np.full(m, 5.6))
    b_out = plane(out, 110.0, x0[out] + 220 * tx[out] + rng.normal(0, 3, int(out.sum())),
                  rng.uniform(80, 180, int(out.sum())), np.full(int(out.sum()), 7.1))
    return [_write(d / "PhaseSpaceIn.root", "PhaseSpaceIn", b_in), _write(d / "PhaseSpaceOut.root", "PhaseSpaceOut", b_out)]


def many_plane_file(d: Path, n: int, planes: int = 201, seed: int = 0) -> Path:
    """One tree, planes every 1 mm over 200 mm (a random walk), all protons exiting."""
    rng = np.random.default_rng(seed)
    ang = np.cumsum(rng.normal(0, 0.0027, (n, planes)), axis=1)
    x = np.cumsum(np.tan(ang), axis=1)
    e = np.linspace(200, 90, planes)[None, :].repeat(n, 0)
    u = np.stack([np.tan(ang), np.zeros_like(ang), np.ones_like(ang)], -1)
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    b = {"EventID": np.repeat(np.arange(n, dtype=np.int32), planes), "TrackID": np.ones(n * planes, np.int32),
         "ParentID": np.zeros(n * planes, np.int32), "PDGCode": np.full(n * planes, 2212, np.int32),
         "KineticEnergy": e.ravel(), "PrePosition_X": x.ravel(), "PrePosition_Y": np.zeros(n * planes),
         "PrePosition_Z": np.tile(-100.0 + np.arange(planes, dtype=np.float64), n),
         "PreDirection_X": u[..., 0].ravel(), "PreDirection_Y": u[..., 1].ravel(), "PreDirection_Z": u[..., 2].ravel()}
    return _write(d / "phsp201.root", "PhaseSpace", b)


def _time(files: list[Path], out: Path) -> float:
    best = float("inf")
    for _ in range(3):
        t0 = time.perf_counter()
        import_gate_phasespace(files, out)
        best = min(best, time.perf_counter() - t0)
    return best


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--events", type=int, default=20_000, help="events per layout (default 2e4)")
    ap.add_argument("--json", default=None, help="write the figures as JSON")
    args = ap.parse_args(argv)
    load = os.getloadavg()[0]
    print(f"load average before the run: {load:.2f} on {os.cpu_count()} CPUs")
    res: dict = {"events": args.events, "load_average": load, "cpus": os.cpu_count()}
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        two = protonct_files(d, args.events)
        s = _time(two, d / "two.h5")
        size = sum(p.stat().st_size for p in two)
        print(f"protonct two planes: {args.events} events ({size / 1e6:.1f} MB ROOT) in {s:.3f} s "
              f"= {args.events / s:,.0f} events/s")
        res["protonct_two_planes"] = {"seconds": s, "events_per_s": args.events / s, "root_MB": size / 1e6}
        many = many_plane_file(d, args.events)
        s = _time([many], d / "many.h5")
        size = many.stat().st_size
        print(f"201 planes, one tree: {args.events} events ({201 * args.events} entries, {size / 1e6:.1f} MB ROOT) "
              f"in {s:.3f} s = {args.events / s:,.0f} events/s")
        res["planes_201_one_tree"] = {"seconds": s, "events_per_s": args.events / s, "root_MB": size / 1e6,
                                      "entries": 201 * args.events}
    res["peak_rss_MB"] = peak_rss_MB()
    print(f"peak memory {res['peak_rss_MB']}")
    if args.json:
        write_json_atomic(args.json, res)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
