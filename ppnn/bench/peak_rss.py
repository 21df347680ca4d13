"""Peak resident memory (MB) of one ``predict`` per method, each in a fresh subprocess.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import asdict
from typing import Any

import numpy as np

from ppnn.bench.config import BenchConfig
from ppnn.bench.machine import set_threads
from ppnn.bench.methods import bench_method
from ppnn.core.jsonable import to_jsonable
from ppnn.core.resources import peak_rss_MB
from ppnn.sim.synthetic import measurement_args, synthetic_measurements

__all__ = [
    "measure_peak_rss",
]


def _rss_child(spec_json: str) -> None:
    """Subprocess body: build inputs + output, record the floor, predict once, print peaks."""
    spec = json.loads(spec_json)
    cfg = BenchConfig(**{**spec["config"], "methods": tuple(spec["config"]["methods"])})
    name = spec["method"]
    set_threads(cfg.threads)
    bm = bench_method(name, cfg) if name != "floor" else None
    data = synthetic_measurements(cfg.n_tracks, seed=cfg.seed, thickness_mm=cfg.thickness_mm)
    out = np.empty((cfg.n_tracks, cfg.z_mm.size), dtype=np.float32)
    out[...] = 0
    floor = peak_rss_MB()
    if bm is not None:
        bm.predict(*measurement_args(data), out=out)
    peak = peak_rss_MB()
    print(json.dumps({"floor": floor, "peak": peak}))


def measure_peak_rss(cfg: BenchConfig, methods: Sequence[str] | None = None,
                     timeout_s: float = 900.0) -> dict[str, Any]:
    """Peak RSS (MB) of one ``predict`` on ``cfg.n_tracks`` tracks, each method in a fresh process.

    ``floor`` is a process holding only the inputs and the (touched) output buffer;
    each method's ``floor_MB`` is its own process's high-water mark just before
    ``predict`` (libraries, model and buffers loaded), ``overhead_MB`` = peak - floor.
    """
    names = ["floor", *(methods if methods is not None else cfg.methods)]
    spec_cfg = to_jsonable(asdict(cfg))
    env = dict(os.environ)
    res: dict[str, Any] = {}
    for name in names:
        spec = json.dumps({"config": spec_cfg, "method": name})
        code = "import sys, ppnn.bench.peak_rss as b; b._rss_child(sys.argv[1])"
        try:
            proc = subprocess.run([sys.executable, "-c", code, spec], capture_output=True, text=True,
                                  timeout=timeout_s, env=env)
        except subprocess.TimeoutExpired:
            res[name] = {"error": f"timed out after {timeout_s} s"}
            continue
        if proc.returncode != 0:
            res[name] = {"error": (proc.stderr.strip().splitlines() or ["failed"])[-1][:300]}
            continue
        d = json.loads(proc.stdout.strip().splitlines()[-1])
        peak = d["peak"].get("VmHWM_MB", d["peak"]["ru_maxrss_MB"])
        floor = d["floor"].get("VmHWM_MB", d["floor"]["ru_maxrss_MB"])
        # VmHWM: ru_maxrss of a fork+exec child can carry the parent's high-water mark
        res[name] = {"peak_rss_MB": peak, "floor_MB": floor, "overhead_MB": peak - floor}
    res["note"] = (f"{cfg.n_tracks} tracks, one projection, float32 output "
                   f"{cfg.n_tracks * cfg.z_mm.size * 4 / 1e6:.0f} MB; fresh process per method")
    return res
