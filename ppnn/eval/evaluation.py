"""The one evaluation: RMSE per depth with sigma cuts and bootstrap CIs, for every caller.

:func:`evaluate_trackset` reconstructs every track of a track set (in memory, or
a file read chunk by chunk) with every estimator through the reconstruction
pipeline (:func:`ppnn.reco.pipeline.predict_xy`: CSP gets its per-track
energies) and keeps what any cut needs: the app re-renders from it on a cut
change, the report draws its figures from it, ``python -m ppnn evaluate`` writes
:meth:`Evaluation.rmse_result` and ``scripts/quality.py`` prints its curves.
Definitions of the errors: :mod:`ppnn.eval.metrics`.  Design (bounded memory,
any cut in well under a second):

* **sigma score** per track: ``s_i = max_v |v_i - mu_v| / sigma_v`` over the cut
  variables ``v`` = exit energy, ``dtheta = theta_out - theta_in``, ``dphi``
  (Gaussian core fits, :class:`ppnn.eval.cuts.SigmaCut`).  The
  ``k``-sigma cut keeps exactly ``s_i <= k``; a non-finite variable gives ``s = inf``.
* **per-track RMSE** per direction and method, over the interior planes (the
  entrance/exit columns are measured, hence exact): float32 (N,) arrays.
* **per-depth squared errors binned by score.**  Storing (N, P) squared errors per
  method would cost 400 k x 201 x 8 B = 640 MB each.  Instead the score axis is cut
  into right-closed bins ``(e_{j-1}, e_j]`` with ``e_j = j * score_step`` up to
  ``score_max`` plus one overflow bin (``> score_max``, inf), and per bin we keep
  the sum over tracks of ``(dx^2 + dy^2) / 2`` at each plane: (J+1, P) float64.  The
  RMSE for a cut ``k`` is the square root of the sum over the bins with ``e_j <= k``
  divided by their count: exact for any ``k`` on the grid (multiples of
  ``score_step``, default 0.05) and rounded down to the grid otherwise
  (``k_effective`` is reported).
* **bootstrap** (Poisson bootstrap over tracks, Hanley & MacGibbon 2006:
  ``n_boot`` replicates, seeded, percentile interval).  Track ``i`` enters
  replicate ``b`` ``w[b, i] ~ Poisson(1)`` times; the weights of tracks
  ``[4096 q, 4096 (q + 1))`` are drawn from ``numpy.random.default_rng([seed, q])``
  (:func:`bootstrap_weights`), so they depend on the seed and the track index
  only - not on the chunking, the methods evaluated together or the cut - and all
  methods share them (paired replicates, for differences and reductions).  Stored
  per score bin: the weighted sums (J+1, B, P) float32 and weight totals (J+1, B);
  sums are additive over bins, so the band for any cut costs one sum too.  Build
  cost O(B N P) multiply-adds (matrix products); memory with the defaults
  (J+1 = 201, B = 64, P = 201): 10.3 MB per method (20.7 MB float64 while building).

Total for 400 k tracks and 4 methods: about 12 MB of per-track RMSE, 8 MB of
deviations, 42 MB of bootstrap sums.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from ppnn.core.errors import PPNNError
from ppnn.core.jsonable import to_jsonable
from ppnn.eval.cuts import SigmaCut, cut_label
from ppnn.eval.metrics import per_track_rmse, squared_error_per_track
from ppnn.eval.rmse_tables import RMSE_COLUMNS, rmse_curve_frame, rmse_summary
from ppnn.eval.stats import percentile_ci, poisson_bootstrap_weights
from ppnn.io.trackset import open_trackset, require_interior_truth
from ppnn.reco.base import estimator_metadata
from ppnn.reco.pipeline import ANGLE_FIELDS, fields_for, iter_track_chunks, predict_xy, track_count

__all__ = ["Evaluation", "evaluate_trackset", "bootstrap_weights", "WEIGHT_BLOCK"]

#: how the bootstrap is made (recorded with every result)
BOOTSTRAP = ("Poisson(1) weight per track and replicate (tracks [4096 q, 4096 (q + 1)) drawn from "
             "numpy default_rng([seed, q])), paired across methods, percentile interval")

#: tracks per block of bootstrap weights (one generator per block: see bootstrap_weights)
WEIGHT_BLOCK = 4096


def bootstrap_weights(seed: int, start: int, stop: int, n_boot: int) -> np.ndarray:
    """Poisson(1) bootstrap weights (n_boot, stop - start) float32 of tracks ``start..stop-1``.

    Track ``i``'s column comes from block ``q = i // WEIGHT_BLOCK``, drawn with
    ``numpy.random.default_rng([seed, q])`` by
    :func:`ppnn.eval.stats.poisson_bootstrap_weights`: the same for any ``start``/``stop``.
    """
    out = np.empty((n_boot, stop - start), dtype=np.float32)
    for q in range(start // WEIGHT_BLOCK, (stop - 1) // WEIGHT_BLOCK + 1 if stop > start else 0):
        b0 = q * WEIGHT_BLOCK
        w = poisson_bootstrap_weights(WEIGHT_BLOCK, n_boot, np.random.default_rng([int(seed), q]))
        lo, hi = max(start, b0), min(stop, b0 + WEIGHT_BLOCK)
        out[:, lo - start:hi - start] = w[:, lo - b0:hi - b0]
    return out


@dataclass(frozen=True)
class Evaluation:
    """Cached evaluation of one track set by several estimators (see module docstring).

    Attributes
    ----------
    dataset : str
    z_mm : (P,) plane depths
    methods : method names, in order
    score : (N,) float32 sigma score
    fits : ``{variable: fit}`` of the cut variables
    deviations : ``{"dtheta_rad", "dphi_rad", "dx_mm", "dy_mm", "energy_out_MeV": (N,) float32}``
    rmse_x, rmse_y : ``{method: (N,) float32}`` per-track RMSE over interior planes, mm
    score_edges : (J,) right edges of the score bins (bin J is the overflow)
    bin_count : (J+1,) tracks per score bin
    bin_sq_sum : ``{method: (J+1, P) float64}`` sums of ``(dx^2+dy^2)/2`` (mm^2)
    boot_count : (J+1, B) float64 bootstrap weight totals per bin
    boot_sq_sum : ``{method: (J+1, B, P) float32}`` bootstrap-weighted sums
    seed, n_boot, ci : bootstrap settings
    meta : provenance (JSON-able)
    """

    dataset: str
    z_mm: np.ndarray
    methods: tuple[str, ...]
    score: np.ndarray
    fits: dict
    deviations: dict
    rmse_x: dict
    rmse_y: dict
    score_edges: np.ndarray
    bin_count: np.ndarray
    bin_sq_sum: dict
    boot_count: np.ndarray
    boot_sq_sum: dict
    seed: int
    n_boot: int
    ci: float = 0.95
    meta: dict = field(default_factory=dict)

    # ---- sizes -------------------------------------------------------------------
    @property
    def n_tracks(self) -> int:
        return int(self.score.size)

    def nbytes(self) -> int:
        """Memory held by the arrays, bytes."""
        arrays = [self.score, self.score_edges, self.bin_count, self.boot_count, self.z_mm]
        for d in (self.deviations, self.rmse_x, self.rmse_y, self.bin_sq_sum, self.boot_sq_sum):
            arrays.extend(d.values())
        return int(sum(a.nbytes for a in arrays))

    # ---- cuts ----------------------------------------------------------------------
    def _n_bins(self, k: float | None) -> int:
        if k is None:
            return self.bin_count.size
        if not k >= 0:
            raise PPNNError(f"sigma cut k must be >= 0 or None, got {k!r}")
        # bins j with right edge e_j <= k (tiny tolerance for float grid values)
        return int(np.searchsorted(self.score_edges, k * (1 + 1e-9) + 1e-12, side="right"))

    def k_effective(self, k: float | None) -> float | None:
        """The grid edge actually applied for ``k`` (None for no cut)."""
        if k is None:
            return None
        nb = self._n_bins(k)
        return float(self.score_edges[nb - 1]) if nb > 0 else 0.0

    def kept_mask(self, k: float | None) -> np.ndarray:
        """Boolean (N,) of the tracks kept by the ``k``-sigma cut (exact ``score <= k``)."""
        if k is None:
            return np.ones(self.n_tracks, dtype=bool)
        return self.score <= k

    def fraction_kept(self, k: float | None) -> float:
        """Fraction of tracks kept (of the binned cut, i.e. at ``k_effective``)."""
        return float(self.bin_count[: self._n_bins(k)].sum() / max(self.n_tracks, 1))

    # ---- RMSE vs depth ---------------------------------------------------------------
    def rmse_curve(self, method: str, k: float | None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """RMSE per plane for a cut: ``(rmse, ci_lo, ci_hi, replicates (B, P))``, mm."""
        if method not in self.bin_sq_sum:
            raise PPNNError(f"method {method!r} not evaluated (have {list(self.methods)})")
        nb = self._n_bins(k)
        n = self.bin_count[:nb].sum()
        p = self.z_mm.size
        if n == 0:
            nan = np.full(p, np.nan)
            return nan, nan.copy(), nan.copy(), np.full((self.n_boot, p), np.nan)
        rmse = np.sqrt(self.bin_sq_sum[method][:nb].sum(axis=0) / n)
        if self.n_boot == 0:
            nan = np.full(p, np.nan)
            return rmse, nan, nan.copy(), np.zeros((0, p))
        bs = self.boot_sq_sum[method][:nb].sum(axis=0, dtype=np.float64)
        bc = self.boot_count[:nb].sum(axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            reps = np.sqrt(np.clip(bs, 0, None) / bc[:, None])
        lo, hi = percentile_ci(reps, self.ci, axis=0)
        return rmse, lo, hi, reps

    def rmse_vs_depth(self, ks: Sequence[float | None] = (None, 1.0, 2.0, 3.0),
                      methods: Sequence[str] | None = None) -> pd.DataFrame:
        """Tidy RMSE-vs-depth table (columns :data:`ppnn.eval.rmse_tables.RMSE_COLUMNS`)."""
        frames = []
        for m in methods or self.methods:
            for k in ks:
                r, lo, hi, _ = self.rmse_curve(m, k)
                nb = self._n_bins(k)
                frames.append(rmse_curve_frame(self.z_mm, r, lo, hi, dataset=self.dataset, method=m,
                                               k=self.k_effective(k), fraction_kept=self.fraction_kept(k),
                                               n_kept=int(self.bin_count[:nb].sum())))
        return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=RMSE_COLUMNS)

    def rmse_replicates(self, ks: Sequence[float | None] = (None,), methods: Sequence[str] | None = None) -> dict:
        """``{(dataset, method, cut label): (B, P)}`` paired bootstrap replicates."""
        return {(self.dataset, m, cut_label(self.k_effective(k))): self.rmse_curve(m, k)[3]
                for m in (methods or self.methods) for k in ks}

    def summary(self, ks: Sequence[float | None] = (None, 1.0, 2.0, 3.0)) -> pd.DataFrame:
        """Mean RMSE over interior planes per method and cut, with fraction kept."""
        return rmse_summary(self.rmse_vs_depth(ks))

    def rmse_result(self, method: str, k: float | None) -> dict[str, Any]:
        """One method and cut as a JSON-able dict (``python -m ppnn evaluate``).

        Keys: ``rmse_mm``, ``ci_low_mm``, ``ci_high_mm`` (P,) mm; ``mean_rmse_mm``
        (interior planes) and ``mean_rmse_ci_mm`` [lo, hi]; ``n_tracks`` kept;
        ``k_effective``; bootstrap settings.  Non-finite values (no bootstrap, no
        track kept) become None.
        """
        r, lo, hi, reps = self.rmse_curve(method, k)
        inner = slice(1, -1) if r.size > 2 else slice(None)
        mean_ci = (percentile_ci(reps[:, inner].mean(axis=1), self.ci) if reps.shape[0]
                   else (np.nan, np.nan))
        return to_jsonable({
            "rmse_mm": r, "ci_low_mm": lo, "ci_high_mm": hi, "mean_rmse_mm": float(r[inner].mean()),
            "mean_rmse_ci_mm": [float(mean_ci[0]), float(mean_ci[1])],
            "n_tracks": int(self.bin_count[: self._n_bins(k)].sum()), "k_effective": self.k_effective(k),
            "n_boot": self.n_boot, "bootstrap_seed": self.seed,
            "ci_level": self.ci, "bootstrap": BOOTSTRAP,
        })

    # ---- per-track views ---------------------------------------------------------
    def projections(self, direction: str = "both") -> dict[str, Any]:
        """Per-projection arrays for the deviation figures.

        ``direction = "x"`` (x with theta), ``"y"`` (y with phi) or ``"both"`` (x and
        y projections concatenated as independent samples, as the study counts 2
        trajectories per proton).  Returns ``{"dtheta_rad": (M,), "dx_mm": (M,),
        "rmse": {method: (M,)}, "index": (M,) track index, "direction": (M,) 0/1}``;
        ``dtheta_rad`` holds dphi for y projections, ``dx_mm`` holds dy.
        """
        parts = {"x": ("dtheta_rad", "dx_mm", self.rmse_x, 0), "y": ("dphi_rad", "dy_mm", self.rmse_y, 1)}
        if direction not in ("x", "y", "both"):
            raise PPNNError(f"direction must be 'x', 'y' or 'both', got {direction!r}")
        use = ["x", "y"] if direction == "both" else [direction]
        n = self.n_tracks
        out = {
            "dtheta_rad": np.concatenate([self.deviations[parts[d][0]] for d in use]),
            "dx_mm": np.concatenate([self.deviations[parts[d][1]] for d in use]),
            "rmse": {m: np.concatenate([parts[d][2][m] for d in use]) for m in self.methods},
            "index": np.concatenate([np.arange(n) for _ in use]),
            "direction": np.concatenate([np.full(n, parts[d][3], dtype=np.int8) for d in use]),
        }
        return out


def _endpoints(tracks: Any, n: int, p: int, chunk: int) -> dict[str, np.ndarray]:
    """The measured (N,) quantities of every track: deviations (float32) of the cut and the figures.

    ``energy_out_MeV`` (MeV), ``dtheta_rad``, ``dphi_rad`` (rad), ``dx_mm``, ``dy_mm``
    (exit minus entry position, mm), read block by block.
    """
    dev = {k: np.empty(n, dtype=np.float32) for k in ("energy_out_MeV", "dtheta_rad", "dphi_rad", "dx_mm", "dy_mm")}
    for s, c in iter_track_chunks(tracks, chunk, ("x_mm", "y_mm", *ANGLE_FIELDS, "energy_out_MeV")):
        e = s + c["x_mm"].shape[0]
        for axis in ("x", "y"):
            a = c[f"{axis}_mm"]
            if a.ndim != 2 or a.shape[1] != p:
                raise PPNNError(f"evaluate_trackset: {axis}_mm rows have shape {a.shape[1:]}, expected ({p},)")
            dev[f"d{axis}_mm"][s:e] = np.asarray(a[:, -1], np.float64) - np.asarray(a[:, 0], np.float64)
        dev["dtheta_rad"][s:e] = np.asarray(c["theta_out_rad"], np.float64) - np.asarray(c["theta_in_rad"], np.float64)
        dev["dphi_rad"][s:e] = np.asarray(c["phi_out_rad"], np.float64) - np.asarray(c["phi_in_rad"], np.float64)
        dev["energy_out_MeV"][s:e] = c["energy_out_MeV"]
    return dev


def _label(tracks: Any) -> str:
    """``<phantom><energy>_<physics>`` from a track set's metadata (``"tracks"`` without any)."""
    tm = getattr(tracks, "meta", None)  # in-memory test sets may carry only the arrays
    if tm is None:
        return "tracks"
    return f"{tm.phantom.get('name', 'phantom')}{tm.energy_MeV:g}_{tm.physics}"


def evaluate_trackset(
    tracks: Any,
    estimators: Mapping[str, Any],
    *,
    dataset: str | None = None,
    seed: int = 0,
    n_boot: int = 64,
    ci: float = 0.95,
    score_step: float = 0.05,
    score_max: float = 10.0,
    fits: Mapping[str, Any] | None = None,
    chunk: int = 20_000,
    progress: Callable[[int, int], None] | None = None,
) -> Evaluation:
    """Reconstruct every track with every estimator and build an :class:`Evaluation`.

    Parameters
    ----------
    tracks : path, TrackSetReader or TrackSet
        A track-set file (read twice, block by block: memory O(N) plus
        O(chunk x P), whatever the file size), an open reader, or an in-memory
        :class:`ppnn.io.trackset.TrackSet` (or any object with its fields:
        ``z_mm, x_mm, y_mm``, the four angles, ``energy_in_MeV, energy_out_MeV``
        and optionally ``meta``).
    estimators : ``{name: PathEstimator}``
        Applied by :func:`ppnn.reco.pipeline.predict_xy` (x with theta, y with
        phi; per-track energies for estimators that take them).
    dataset : label (default: from the track set's phantom/energy/physics)
    seed : bootstrap seed (recorded in ``meta``)
    n_boot : bootstrap replicates (0: no bands)
    ci : band level
    score_step, score_max : the score grid (cuts exact at multiples of ``score_step``)
    fits : cut-variable fits to use (e.g. from another data set); default: fitted here
    chunk : tracks per block (memory ~ chunk x P x 8 B x a few arrays)
    progress : ``callback(done, total)``

    Returns
    -------
    Evaluation
    """
    if isinstance(tracks, (str, os.PathLike)):
        with open_trackset(tracks) as reader:
            ev = evaluate_trackset(reader, estimators, dataset=dataset, seed=seed, n_boot=n_boot, ci=ci,
                                   score_step=score_step, score_max=score_max, fits=fits,
                                   chunk=chunk, progress=progress)
        ev.meta["tracks_file"] = str(tracks)
        return ev
    if not estimators:
        raise PPNNError("evaluate_trackset: no estimator given")
    require_interior_truth(tracks, "the evaluation (RMSE against the true path)")  # a two-plane scan: one line
    if not (score_step > 0 and score_max > score_step):
        raise PPNNError(f"score_step/score_max invalid: {score_step!r}, {score_max!r}")
    if n_boot < 0:
        raise PPNNError(f"n_boot must be >= 0, got {n_boot!r}")
    t0 = time.perf_counter()
    z = np.asarray(tracks.z_mm, dtype=np.float64)
    p = z.size
    n = track_count(tracks)
    for name, est in estimators.items():
        ez = np.asarray(est.z_mm)
        if ez.shape != z.shape or not np.allclose(ez, z):
            raise PPNNError(f"estimator {name!r} was built for other planes than the track set's z_mm")
    dev = _endpoints(tracks, n, p, max(int(chunk), 100_000))
    cut = SigmaCut(dict(fits)) if fits is not None else SigmaCut.fit(dev)
    score = cut.score(dev)
    edges = score_step * np.arange(1, int(round(score_max / score_step)) + 1)
    nbins = edges.size + 1
    bins_all = np.searchsorted(edges, score, side="left")  # (e_{j-1}, e_j] -> j; > max or inf -> J
    methods = tuple(estimators)
    rmse_x = {m: np.empty(n, dtype=np.float32) for m in methods}
    rmse_y = {m: np.empty(n, dtype=np.float32) for m in methods}
    bin_count = np.bincount(bins_all, minlength=nbins).astype(np.int64)
    b_n = int(n_boot)
    bin_sq = {m: np.zeros((nbins, p), dtype=np.float64) for m in methods}
    boot_acc = {m: np.zeros((nbins, b_n, p), dtype=np.float64) for m in methods}
    boot_count = np.zeros((nbins, b_n), dtype=np.float64)
    fields = sorted({f for est in estimators.values() for f in fields_for(est)})
    for s, block in iter_track_chunks(tracks, chunk, fields):
        e = s + block["x_mm"].shape[0]
        xt, yt = block["x_mm"], block["y_mm"]
        # the block's tracks sorted by score bin: bin j holds rows a_j..b_j of the sorted block
        order = np.argsort(bins_all[s:e], kind="stable")
        sorted_bins = bins_all[s:e][order]
        starts = np.flatnonzero(np.r_[True, sorted_bins[1:] != sorted_bins[:-1]])
        segments = list(zip(sorted_bins[starts], starts, np.r_[starts[1:], e - s]))
        w = bootstrap_weights(seed, s, e, b_n)[:, order]  # (B, c) float32, small integers
        for j, a, b in segments:
            boot_count[j] += w[:, a:b].sum(axis=1)
        for m, est in estimators.items():
            px, py = predict_xy(est, block)
            rmse_x[m][s:e] = per_track_rmse(px, xt)
            rmse_y[m][s:e] = per_track_rmse(py, yt)
            sq = squared_error_per_track(px, py, xt, yt)[order]  # (c, P) mm^2, float64
            sq32 = sq.astype(np.float32)  # replicate sums in float32 products (1e-6 relative), summed in float64
            for j, a, b in segments:
                bin_sq[m][j] += sq[a:b].sum(axis=0)
                boot_acc[m][j] += w[:, a:b] @ sq32[a:b]
        if progress is not None:
            progress(e, n)
    boot_sq = {m: boot_acc.pop(m).astype(np.float32) for m in methods}  # (J+1, B, P)
    meta = {
        "seed": int(seed), "n_boot": int(n_boot), "ci": float(ci), "score_step": float(score_step),
        "score_max": float(score_max), "chunk": int(chunk), "n_tracks": n, "methods": list(methods),
        "cut_variables": list(cut.fits), "build_seconds": time.perf_counter() - t0,
        "estimators": {m: estimator_metadata(est) for m, est in estimators.items()},
        "bootstrap": BOOTSTRAP,
    }
    return Evaluation(dataset=dataset or _label(tracks), z_mm=z, methods=methods, score=score, fits=dict(cut.fits),
                      deviations=dev, rmse_x=rmse_x, rmse_y=rmse_y, score_edges=edges, bin_count=bin_count,
                      bin_sq_sum=bin_sq, boot_count=boot_count, boot_sq_sum=boot_sq, seed=int(seed),
                      n_boot=int(n_boot), ci=float(ci), meta=meta)
