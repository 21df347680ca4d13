"""PPNN+ in the benchmark: the timed wrapper and the compute bound of its network on this CPU.

PPNN+ reads both projections and the exit energy, so the harness's one-projection
``predict(x_in, theta_in, x_out, theta_out, out=)`` cannot time it directly.
:class:`PlusBenchPredict` holds the other projection (y with phi, the same seeded
spreads as x) and the exit energy of the same N tracks and times the x projection's
path *and* its per-depth sigma (a preallocated (N, P-2) float32 buffer), the product
PPNN+ exists for; a track set is twice that (x and y).

:func:`compute_bound` answers "how fast could this network be on this CPU": the
floating-point operations per path (the matrix products,
:func:`ppnn.reco.ppnn_plus_fused.flops_per_sample`, from the layer shapes) times N, divided by the float32
matrix-product rate torch reaches on the same threads, measured two ways - the
network's own products at its batch size (the rate the fused evaluation can reach),
and a large square product (the best torch does on these cores).  Next to the memory
bound of ``ppnn bench`` (filling the (N, P) float32 output), it says whether the
PPNN+ goal (10x the memory bound) is reachable at all.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

__all__ = ["PLUS_METHODS", "PlusBenchPredict", "plus_context", "compute_bound"]

#: the PPNN+ rows of the benchmark: the fused default and the torch reference
PLUS_METHODS: dict[str, str] = {
    "ppnn-plus": "PPNN+ (both projections and the exit energy in), path and per-depth sigma of one projection, "
                 "fused evaluation (registry default)",
    "ppnn-plus-torch": "PPNN+ path and per-depth sigma, torch float32 reference (PPNNPlus.predict, 32768 batch)",
}

#: mean exit energy (MeV) of 200 MeV protons after 200 mm of water and its spread (the
#: default full-physics set's measured mean 85.4 MeV: in_mean[4] of the shipped model)
_E_OUT_MEV, _E_OUT_SIGMA_MEV = 85.4, 4.0


def plus_context(n_tracks: int, *, seed: int, thickness_mm: float, synthetic) -> dict[str, np.ndarray]:
    """The other projection (y, phi) and the exit energy of N synthetic tracks (float32).

    ``synthetic`` is :func:`ppnn.sim.synthetic.synthetic_measurements` (same spreads),
    called with ``seed + 1``; the exit energy is normal (85.4 MeV, 4 MeV).
    """
    y = synthetic(n_tracks, seed=seed + 1, thickness_mm=thickness_mm)
    rng = np.random.default_rng([seed, 2])
    return {"y_in_mm": y["x_in_mm"], "phi_in_rad": y["theta_in_rad"], "y_out_mm": y["x_out_mm"],
            "phi_out_rad": y["theta_out_rad"],
            "energy_out_MeV": rng.normal(_E_OUT_MEV, _E_OUT_SIGMA_MEV, n_tracks).astype(np.float32)}


class PlusBenchPredict:
    """``predict(x_in, theta_in, x_out, theta_out, out=)`` of a PPNN+ estimator for the harness.

    The other projection and the exit energy come from ``context`` (its first ``n``
    rows for a call on ``n`` tracks); the sigmas go into a preallocated buffer, touched
    once here so page faults stay outside the timings (``sigma_buffer``).
    """

    def __init__(self, estimator: Any, context: dict[str, np.ndarray]) -> None:
        self.estimator = estimator
        self.context = context
        n = context["energy_out_MeV"].shape[0]
        self.sigma_buffer = np.zeros((n, len(estimator.z_mm) - 2), dtype=np.float32)

    def __call__(self, x_in_mm, theta_in_rad, x_out_mm, theta_out_rad, *, out=None) -> np.ndarray:
        n = np.shape(x_in_mm)[0]
        c = {k: v[:n] for k, v in self.context.items()}
        return self.estimator.predict(x_in_mm, theta_in_rad, x_out_mm, theta_out_rad,
                                      other_in_mm=c["y_in_mm"], other_ang_in_rad=c["phi_in_rad"],
                                      other_out_mm=c["y_out_mm"], other_ang_out_rad=c["phi_out_rad"],
                                      energy_out_MeV=c["energy_out_MeV"], out=out,
                                      sigma_out=self.sigma_buffer[:n])


def _median_time(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def compute_bound(fused: Any, n_tracks: int, threads: int, *, sample_rows: int = 131_072,
                  repeats: int = 3) -> dict[str, Any]:
    """The compute bound of a network's fused evaluation for ``n_tracks`` paths (one projection) on ``threads`` threads.

    Parameters
    ----------
    fused : a fused evaluation with ``trunk`` (:class:`ppnn.reco.ppnn_plus_fused.FoldedTrunk`: the
        matrices and the batch size), ``flops_per_sample`` and ``flops_per_sample_paths`` (paths with
        and without the sigma head, :func:`ppnn.reco.ppnn_plus_fused.flops_per_sample`):
        :class:`ppnn.reco.ppnn_plus_fused.FusedPlus` or the segment network's
        :class:`ppnn.reco.ppnn_segment.FusedSegment`
    n_tracks : paths N the bound is for
    threads : threads (workers of one torch thread each, as the fused evaluation runs)
    sample_rows : rows on which the rates are measured (scaled to N)
    repeats : timed repeats (median)

    Returns
    -------
    dict with ``flops_per_path`` (paths + sigma) and ``flops_per_path_paths_only``,
    ``gemm_rate_network_GFLOP_s`` (the network's products, in batches of the trunk's
    batch size per worker), ``gemm_rate_square_GFLOP_s`` (a 2048 x 1024 x 1024
    product, torch intra-op threads), and ``compute_bound_s`` = flops x N / the better of
    the two rates (``compute_bound_paths_only_s`` likewise).
    """
    import torch  # see ppnn.bench.machine: torch only where a network is timed

    from ppnn.reco.ppnn_plus_fused import run_parts

    trunk = fused.trunk
    mats = [*trunk.weights, trunk.head_w]
    shapes = trunk.gemm_shapes
    batch_size = trunk.batch_size
    rows = int(sample_rows)
    rng = np.random.default_rng(0)
    x = torch.from_numpy(rng.standard_normal((rows, shapes[0][0])).astype(np.float32))
    w = max(1, int(threads))

    def part(sl: slice) -> None:
        with torch.inference_mode():
            xs = x[sl]
            bufs = [torch.empty(batch_size, s[1]) for s in shapes]
            for s in range(0, xs.shape[0], batch_size):
                a = xs[s:s + batch_size]
                m = a.shape[0]
                for (k, n_out), buf, wt in zip(shapes, bufs, mats):
                    torch.mm(a if a.shape[1] == k else a[:, :k], wt, out=buf[:m])
                    a = buf[:m]

    old = torch.get_num_threads()
    try:
        t_net = _median_time(lambda: run_parts(rows, w, part), repeats)
        torch.set_num_threads(w)
        a = torch.randn(2048, 1024)
        b = torch.randn(1024, 1024)
        c = torch.empty(2048, 1024)
        with torch.inference_mode():
            t_sq = _median_time(lambda: torch.mm(a, b, out=c), max(repeats, 5))
    finally:
        torch.set_num_threads(old)
    net_flops = 2 * rows * sum(k * n for k, n in shapes)
    rate_net = net_flops / t_net
    rate_sq = 2 * 2048 * 1024 * 1024 / t_sq
    fp = int(fused.flops_per_sample)
    fp_paths = int(fused.flops_per_sample_paths)
    best = max(rate_net, rate_sq)
    return {
        "threads": w, "n_tracks": int(n_tracks), "flops_per_path": fp, "flops_per_path_paths_only": fp_paths,
        "total_GFLOP": fp * n_tracks / 1e9,
        "gemm_rate_network_GFLOP_s": rate_net / 1e9, "gemm_rate_square_GFLOP_s": rate_sq / 1e9,
        "network_gemm_batch": batch_size, "sample_rows": rows, "gemm_shapes": [list(s) for s in shapes],
        "compute_bound_s": fp * n_tracks / best, "compute_bound_paths_only_s": fp_paths * n_tracks / best,
        "definition": "FLOPs of the network's matrix products per path (x with its sigma) x N / the better of "
                      "the two measured float32 matrix-product rates of torch on these threads",
    }
