"""The learned path on hull segments in ``bench --segments``: its rows, check, compute bound and time breakdown.

For an object in air the learned path (method ``ppnn-plus`` with the segment model,
:class:`ppnn.reco.ppnn_segment.SegmentEstimator`) runs on each track's own segment; here on the
benchmark's seeded random segments (:func:`ppnn.bench.segment_timing.random_segments`), with the
other projection and the exit energy of :func:`ppnn.bench.plus_timing.plus_context` (the
ppnn-plus rows' inputs).  Two timed rows fill the harness's float32 (N, P) output:
``segment-ppnn-plus`` (positions) and ``segment-ppnn-plus-sigma`` (positions and the per-plane
sigmas into a preallocated float32 (N, P) buffer).

After the rounds, :meth:`LearnedSegments.summary` adds the network's compute bound
(:func:`ppnn.bench.plus_timing.compute_bound` on the fused evaluation: FLOP per path from the layer
shapes x N over the measured float32 matrix-product rate), the ratios of the rows to it (goal:
positions within 2x) and the time of each step on the same tracks: features, the segment MLP
baseline, the network, the interpolation of its grid onto the planes.  Check (before the rounds,
on the first ``check_tracks`` tracks): positions and sigmas finite, the air lines outside the
segments, the fused evaluation against the torch reference.  Units: mm, MeV, rad; times in s.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ppnn.bench.config import BenchConfig
from ppnn.bench.plus_timing import compute_bound, plus_context
from ppnn.bench.timing import Timing
from ppnn.nn.shipped import is_segment_model, select_shipped_model
from ppnn.reco.registry import make_estimator
from ppnn.reco.segments import segment_paths
from ppnn.sim.synthetic import synthetic_measurements

__all__ = ["LEARNED_ROWS", "LearnedSegments"]

#: benchmark row name -> whether it also writes the sigmas
LEARNED_ROWS: dict[str, bool] = {"segment-ppnn-plus": False, "segment-ppnn-plus-sigma": True}
_EPS_MM = 1e-9


def _model_dir(cfg: BenchConfig) -> Path:
    """``cfg.plus_model_dir`` when it is a segment model, else the shipped one for an object in air."""
    if cfg.plus_model_dir is not None and is_segment_model(cfg.plus_model_dir):
        return Path(cfg.plus_model_dir)
    return Path(select_shipped_model(energy_MeV=cfg.energy_MeV, z_mm=cfg.z_mm, phantom={}, physics="full",
                                     arch="ppnn-plus", in_air=True))


class LearnedSegments:
    """The learned path's rows on the benchmark's segments.

    Parameters
    ----------
    cfg : the benchmark's configuration (model, planes, energy, threads, seed)
    own : (x_in, theta_in, x_out, theta_out), (N,) float64 each, the harness's measurements
    z_a, z_b : (N,) the segments, mm
    """

    def __init__(self, cfg: BenchConfig, own: tuple[np.ndarray, ...], z_a: np.ndarray, z_b: np.ndarray) -> None:
        self.cfg = cfg
        self.model_dir = _model_dir(cfg)
        self.estimator = make_estimator("ppnn-plus", cfg.z_mm, model=str(self.model_dir), energy_MeV=cfg.energy_MeV,
                                        num_threads=cfg.threads)
        n = own[0].shape[0]
        ctx = plus_context(n, seed=cfg.seed, thickness_mm=cfg.thickness_mm, synthetic=synthetic_measurements)
        self.own, self.z_a, self.z_b = own, z_a, z_b
        self.other = (ctx["y_in_mm"], ctx["phi_in_rad"], ctx["y_out_mm"], ctx["phi_out_rad"])
        self.energy_out_MeV = ctx["energy_out_MeV"]
        self.sigma_buffer = np.zeros((n, cfg.z_mm.size), dtype=np.float32)  # touched: no page faults in the rounds

    def _segment(self, out: np.ndarray | None, sigma: np.ndarray | None, rows: slice = slice(None), *,
                 estimator: Any = None, with_sigma: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
        est = self.estimator if estimator is None else estimator
        return est.segment(tuple(v[rows] for v in self.own), tuple(v[rows] for v in self.other),
                           self.energy_out_MeV[rows], self.z_a[rows], self.z_b[rows], out=out, sigma_out=sigma,
                           with_sigma=with_sigma)

    def callables(self) -> dict[str, Callable[[np.ndarray], Any]]:
        """The timed rows: name -> ``fn(out)`` filling the (N, P) ``out`` (and the sigma buffer)."""
        return {name: (lambda out, s=sig: self._segment(out, self.sigma_buffer if s else None))
                for name, sig in LEARNED_ROWS.items()}

    def info(self) -> dict[str, Any]:
        """The rows' description and :meth:`check` on the first ``check_tracks`` tracks."""
        est = self.estimator
        return {"model": self.model_dir.name, "engine": est.engine, "batch_size": est.fused.trunk.batch_size,
                "workers": est.workers, "inputs": "the other projection and the exit energy of plus_context "
                                                  "(as the ppnn-plus rows)",
                "check": self.check(min(self.z_a.size, self.cfg.check_tracks))}

    def check(self, m: int) -> dict[str, Any]:
        """On the first ``m`` tracks: finiteness, the air lines outside each segment (max |difference|
        mm to the entry line before ``z_a`` and the exit line after ``z_b``, sigma 0 there), the fused
        evaluation against the torch reference (float64 positions, mm; sigmas, relative) and the
        float32 output against the float64 one (mm)."""
        from ppnn.reco.ppnn_segment import SegmentEstimator  # imports torch: only where the row is timed

        z, rows = self.cfg.z_mm, slice(0, m)
        est = self.estimator
        pos, sig = self._segment(None, None, rows, with_sigma=True)
        ref = SegmentEstimator((est.correction.net, est.correction.meta), z, energy_MeV=est.energy_MeV,
                               num_threads=est.num_threads, engine="torch")
        rpos, rsig = self._segment(None, None, rows, estimator=ref, with_sigma=True)
        out32 = np.empty(pos.shape, np.float32)
        self._segment(out32, None, rows)
        x_in, th_in, x_out, th_out = (v[rows][:, None] for v in self.own)
        za, zb = self.z_a[rows][:, None], self.z_b[rows][:, None]
        before, after = z[None, :] < za - _EPS_MM, z[None, :] > zb + _EPS_MM
        line_in = x_in + np.tan(th_in) * (z[None, :] - z[0])
        line_out = x_out - np.tan(th_out) * (z[-1] - z[None, :])
        air = np.concatenate([np.abs(pos - line_in)[before], np.abs(pos - line_out)[after]])
        inside = ~(before | after)
        return {"check_tracks": m, "finite": bool(np.isfinite(pos).all() and np.isfinite(sig).all()),
                "air_lines_max_abs_dev_mm": float(air.max()) if air.size else 0.0,
                "sigma_zero_in_air": bool(np.all(sig[before | after] == 0.0)),
                "sigma_positive_inside_fraction": float(np.mean(sig[inside] > 0)) if inside.any() else 0.0,
                "vs_torch_reference_max_abs_dev_mm": float(np.max(np.abs(pos - rpos))),
                "sigma_vs_torch_reference_max_rel_dev": float(np.max(np.abs(sig - rsig) / np.maximum(rsig, 1e-3))),
                "float32_out_max_abs_dev_mm": float(np.max(np.abs(out32 - pos)))}

    def breakdown(self, repeats: int) -> dict[str, Any]:
        """Median seconds (over ``repeats`` rounds, each timing every step once) of each step on all N tracks:
        ``features``
        (:meth:`~ppnn.reco.ppnn_segment.SegmentEstimator.segment_inputs`), ``baseline_mlp`` (the
        segment MLP into a float32 (N, P) buffer), ``network`` / ``network_sigma`` (the fused network
        without / with the sigma head), ``interpolation`` / ``interpolation_sigma`` (its outputs onto
        the planes, from stored outputs), and their sums for the two rows."""
        est, f = self.estimator, self.estimator.fused
        n, p, k, w = self.z_a.size, self.cfg.z_mm.size, f.n_outputs, est.workers
        out = np.zeros((n, p), np.float32)
        args = (self.own, self.other, self.energy_out_MeV, self.z_a, self.z_b)
        z_a, z_b, feats, scale = est.segment_inputs(*args)
        length = z_b - z_a
        head_p, head_s = np.empty((n, k), np.float32), np.empty((n, 2 * k), np.float32)
        f.network(feats, sigma=False, workers=w, head_out=head_p)
        f.network(feats, sigma=True, workers=w, head_out=head_s)
        steps: dict[str, Callable[[], Any]] = {
            "features": lambda: est.segment_inputs(*args),
            "baseline_mlp": lambda: segment_paths("mlp", est.z_mm, *self.own, z_a, z_b, coefficients=est.coefficients,
                                                  out=out),
            "network": lambda: f.network(feats, sigma=False, workers=w),
            "network_sigma": lambda: f.network(feats, sigma=True, workers=w),
            "interpolation": lambda: f.interpolate(head_p, scale, z_a, length, out, workers=w),
            "interpolation_sigma": lambda: f.interpolate(head_s, scale, z_a, length, out, self.sigma_buffer,
                                                         workers=w),
        }
        for fn in steps.values():
            fn()  # warm-up
        times: dict[str, list[float]] = {name: [] for name in steps}
        for _ in range(repeats):  # round robin, as the rows: load from other processes is shared alike
            for name, fn in steps.items():
                t0 = time.perf_counter()
                fn()
                times[name].append(time.perf_counter() - t0)
        med = {name: Timing(tuple(ts)).median_s for name, ts in times.items()}
        common = med["features"] + med["baseline_mlp"]
        return {"repeats": int(repeats), "steps_s": med,
                "sum_s": common + med["network"] + med["interpolation"],
                "sum_sigma_s": common + med["network_sigma"] + med["interpolation_sigma"],
                "note": "each step timed alone on all N tracks; in the rows the interpolation runs per batch "
                        "right after the network (outputs in cache)"}

    def summary(self, rows: dict[str, dict[str, Any]], threads: int) -> dict[str, Any]:
        """The compute bound (``cfg.compute_bound``), the rows' ratios to it, the goal and the breakdown.

        The bound is measured twice, before and after the breakdown, and the lower (the faster matrix
        products) is kept: a short measurement that another process slows would loosen the bound
        (both are in ``compute_measurements_s``)."""
        if not self.cfg.compute_bound:
            return {"breakdown": self.breakdown(self.cfg.repeats)}
        first = compute_bound(self.estimator.fused, self.z_a.size, threads)
        res: dict[str, Any] = {"breakdown": self.breakdown(self.cfg.repeats)}
        second = compute_bound(self.estimator.fused, self.z_a.size, threads)
        cb = min(first, second, key=lambda c: c["compute_bound_s"])
        res["compute_measurements_s"] = [first["compute_bound_s"], second["compute_bound_s"]]
        paths, sig = rows["segment-ppnn-plus"]["median_s"], rows["segment-ppnn-plus-sigma"]["median_s"]
        ratio = paths / cb["compute_bound_paths_only_s"]
        res.update({
            "compute": cb, "ratio_to_compute_bound": ratio,
            "fastest_ratio_to_compute_bound": rows["segment-ppnn-plus"]["min_s"] / cb["compute_bound_paths_only_s"],
            "sigma_ratio_to_compute_bound": sig / cb["compute_bound_s"],
            "baseline_mlp_ratio_to_compute_bound":
                res["breakdown"]["steps_s"]["baseline_mlp"] / cb["compute_bound_paths_only_s"],
            "goal": "the learned path (positions) within 2x its compute bound (the network's FLOP per path "
                    "x N over the measured float32 matrix-product rate)",
            "goal_met": bool(ratio <= 2.0)})
        return res
