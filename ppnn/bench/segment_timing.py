"""The segment rows of the benchmark: path estimators on a per-track in-object segment (``bench --segments``).

For an object in air each track runs its estimator only on its own hull segment ``[z_a, z_b]``
(:func:`ppnn.reco.segments.segment_paths`); this part of the benchmark gives every synthetic
track a seeded random segment inside the plane grid (lengths uniform in ``[min, span]`` mm, the
start uniform where it fits) and times ``segment_paths`` for the kinds slp, csp and mlp, each
filling the harness's float32 (N, P) output, in the same rounds as the fixed-grid methods and the
memory bound.  Accuracy check: on full-box segments the segment MLP (CSP, SLP) must give the
plain ``mlp`` (``csp``, ``slp``) estimator's float64 paths (max |difference| in mm).  The learned
path's rows (``segment-ppnn-plus``, ``segment-ppnn-plus-sigma``), their check, compute bound and
time breakdown: :mod:`ppnn.bench.segment_learned`.
Units: mm, MeV, rad; times in s.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from ppnn.bench.config import BenchConfig
from ppnn.bench.segment_learned import LEARNED_ROWS, LearnedSegments
from ppnn.bench.timing import Timing
from ppnn.reco.csp import csda_range_water_mm, lambda_factors
from ppnn.reco.mlp_coefficients import builtin_coefficients
from ppnn.reco.registry import make_estimator
from ppnn.reco.segments import SEGMENT_KINDS, segment_paths
from ppnn.sim.synthetic import measurement_args

__all__ = ["SEGMENT_ROWS", "random_segments", "segment_callables", "segment_summary"]

#: benchmark row name -> segment kind (the analytic estimators, then the learned path)
SEGMENT_ROWS: dict[str, str] = {**{f"segment-{k}": k for k in SEGMENT_KINDS}, **{k: "ppnn-plus" for k in LEARNED_ROWS}}


def random_segments(n: int, z_mm: np.ndarray, *, min_mm: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-track segments (z_a, z_b), (N,) each in mm, inside ``[z_mm[0], z_mm[-1]]``: length uniform in
    ``[min_mm, span]``, start uniform in ``[z_mm[0], z_mm[-1] - length]``
    (``numpy.random.default_rng([seed, 1])``)."""
    z0, z1 = float(z_mm[0]), float(z_mm[-1])
    rng = np.random.default_rng([int(seed), 1])
    length = rng.uniform(min_mm, z1 - z0, n)
    z_a = z0 + rng.uniform(0.0, 1.0, n) * (z1 - z0 - length)
    return z_a, np.minimum(z_a + length, z1)


def _options(kind: str, cfg: BenchConfig, z_a: np.ndarray, z_b: np.ndarray) -> dict[str, Any]:
    """``segment_paths`` options of a kind: the MLP's built-in coefficients for the beam energy; the
    CSP's Lambda factors with WEPL = the segment length (a water object), R0 of the beam energy."""
    if kind == "mlp":
        return {"coefficients": builtin_coefficients(cfg.energy_MeV)}
    if kind == "csp":
        r0 = float(csda_range_water_mm(np.array([cfg.energy_MeV]))[0][0])
        return {"lambdas": lambda_factors(np.minimum(z_b - z_a, r0), r0)}
    return {}


def segment_callables(cfg: BenchConfig, data: dict[str, np.ndarray]
                      ) -> tuple[dict[str, Callable[[np.ndarray], Any]], dict[str, Any],
                                 Callable[[dict[str, Any], int], dict[str, Any]] | None]:
    """The timed segment rows (name -> ``fn(out)`` filling the (N, P) ``out``), the JSON block
    describing the segments (seed, length range and statistics, accuracy on full-box segments, the
    learned path's check) and ``after(rows, threads)``: the learned path's block once the rows are
    timed (None when it could not be built: ``learned.error`` says why)."""
    z = cfg.z_mm
    n = int(cfg.n_tracks)
    z_a, z_b = random_segments(n, z, min_mm=cfg.segment_min_mm, seed=cfg.seed)
    args = tuple(np.asarray(a, dtype=np.float64) for a in measurement_args(data))
    fns: dict[str, Callable[[np.ndarray], Any]] = {}
    for kind in SEGMENT_KINDS:
        opts = _options(kind, cfg, z_a, z_b)
        fns[f"segment-{kind}"] = lambda out, kind=kind, opts=opts: segment_paths(kind, z, *args, z_a, z_b, out=out,
                                                                                 **opts)
    length = z_b - z_a
    info: dict[str, Any] = {
        "seed": cfg.seed, "rng": "numpy.random.default_rng([seed, 1])",
        "length_mm": {"min_requested": cfg.segment_min_mm, "max_requested": float(z[-1] - z[0]),
                      "mean": float(length.mean()), "min": float(length.min()), "max": float(length.max())},
        "interior_planes_per_track_mean": float(np.mean(np.searchsorted(z, z_b) - np.searchsorted(z, z_a))),
        "csp_wepl": "the segment length (water), Lambda factors of Collins-Fekete 2015",
        "mlp_coefficients": builtin_coefficients(cfg.energy_MeV).source,
        "full_box_max_abs_dev_mm": _full_box_check(cfg, args, min(n, cfg.check_tracks)),
    }
    after = None
    try:
        learned = LearnedSegments(cfg, args, z_a, z_b)
        info["learned"] = learned.info()
        fns.update(learned.callables())
        after = learned.summary
    except Exception as exc:  # noqa: BLE001 - a missing model or torch must not stop the analytic rows
        info["learned"] = {"error": f"{type(exc).__name__}: {exc}"}
    return fns, info, after


def _full_box_check(cfg: BenchConfig, args: tuple[np.ndarray, ...], m: int) -> dict[str, float]:
    """Max |segment estimator - plain estimator| (mm, float64 paths) on full-box segments of ``m`` tracks."""
    z = cfg.z_mm
    rows = tuple(a[:m] for a in args)
    za, zb = np.full(m, z[0]), np.full(m, z[-1])
    res = {}
    for kind in SEGMENT_KINDS:
        opts = _options(kind, cfg, za, zb)
        got = segment_paths(kind, z, *rows, za, zb, **opts)
        if kind == "csp":
            ref = make_estimator("csp", z, energy_MeV=cfg.energy_MeV).predict(*rows)  # WEPL = thickness
        else:
            ref = make_estimator(kind, z, energy_MeV=cfg.energy_MeV).predict(*rows)
        res[kind] = float(np.max(np.abs(got - ref)))
    return res


def segment_summary(times: dict[str, list[float]], info: dict[str, Any], mb: dict[str, Any],
                    methods: dict[str, Any], after: Callable[[dict[str, Any], int], dict[str, Any]] | None = None,
                    threads: int = 1) -> dict[str, Any]:
    """The JSON block of the segment rows: per row its times and ratios to the memory bound, to the
    ordinary-store fill and to the fixed-grid ``mlp`` row (when timed); with ``after`` (from
    :func:`segment_callables`) the learned path's compute bound, goal and breakdown in ``learned``."""
    mlp = methods.get("mlp", {}).get("median_s")
    rows: dict[str, Any] = {}
    for name, ts in times.items():
        t = Timing(tuple(ts))
        e: dict[str, Any] = {"kind": SEGMENT_ROWS[name], **t.to_dict(), "repeats": len(ts),
                             "ratio_to_memory_bound": t.median_s / mb["median_s"],
                             "ratio_to_regular_store_bound": t.median_s / mb["regular_store"]["median_s"]}
        if mlp:
            e["ratio_to_mlp"] = t.median_s / mlp
        rows[name] = e
    res = {**info, "goal": "every analytic segment estimator within 3x the ordinary-store fill", "methods": rows}
    if after is not None and all(k in rows for k in LEARNED_ROWS):
        res["learned"] = {**info.get("learned", {}), **after(rows, threads)}
    return res
