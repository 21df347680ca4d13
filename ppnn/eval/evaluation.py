"""The one evaluation: RMSE per depth with sigma cuts and bootstrap CIs, for every caller.

:func:`evaluate_trackset` reconstructs every track of a track set (in memory, or a
file read chunk by chunk) with every estimator through
:func:`ppnn.reco.pipeline.predict_xy` and returns an :class:`Evaluation` that holds
what any cut of one :class:`~ppnn.eval.cuts.CutDefinition` needs: the per-track sigma
score and RMSE (float32 (N,)), and per score bin the summed squared errors
(G, J+1, P) and Poisson-bootstrap sums (G, J+1, B, P).  A cut ``k`` then costs one
sum over bins: exact for ``k`` on the score grid (multiples of ``score_step``),
rounded down otherwise (``k_effective``).  :func:`evaluate_cut_definitions` builds
the evaluations of several definitions from one reconstruction.

Used by the app (re-renders on a change of k), the report (its figures),
``python -m ppnn evaluate`` (:meth:`Evaluation.rmse_result`) and ``scripts/quality.py``.
Definitions of the errors: :mod:`ppnn.eval.metrics`; groups, score bins, bootstrap
weights, the one pass per block and the memory used: ``docs/analysis.md``
(``Evaluation``).  Units: mm.
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from ppnn.core.errors import PPNNError
from ppnn.core.jsonable import to_jsonable
from ppnn.eval.cuts import DEFAULT_CUT, PROJECTION_VARIABLES, CutDefinition, SigmaCut, cut_label
from ppnn.eval.binned_sums import BOOTSTRAP, BinnedSums, bootstrap_weights, endpoint_deviations
from ppnn.eval.merge_roles import FIRST, KEY, MERGE, META, METHODS, PER_METHOD, SHARED, SOME_METHODS, merge_roles
from ppnn.eval.rmse_tables import RMSE_COLUMNS, rmse_curve_frame, rmse_summary
from ppnn.eval.sigma_bins import SigmaSums, SigmaTap, sigma_methods
from ppnn.eval.stats import percentile_ci
from ppnn.io.trackset import open_trackset, require_interior_truth
from ppnn.reco.base import estimator_metadata
from ppnn.reco.measured import has_measurement
from ppnn.reco.pipeline import entry_energy_for, fields_for, iter_track_chunks, predict_xy, track_count

__all__ = ["Evaluation", "evaluate_trackset", "evaluate_cut_definitions"]

def _sum_bins(a: np.ndarray, nb: int, **kw: Any) -> np.ndarray:
    """Sum of ``a`` (G, J+1, ...) over the groups and the first ``nb`` bins.

    One group: the sum over bins alone (the arithmetic of the one-group evaluation,
    bit for bit); two: the sum over bins per group, then the groups added.
    """
    if a.shape[0] == 1:
        return a[0, :nb].sum(axis=0, **kw)
    return a[:, :nb].sum(axis=1, **kw).sum(axis=0)


@dataclass(frozen=True)
class Evaluation:
    """Cached evaluation of one track set by several estimators under one cut definition.

    See the module docstring.  ``G`` is the number of groups of the cut definition
    (1: the track, under ``variables="all"``; 2: the x and y projections, under
    ``"study"``); counts are tracks (G = 1) or projections (G = 2).

    Attributes
    ----------
    dataset : str
    z_mm : (P,) plane depths
    methods : method names, in order
    score : (N,) float32 sigma score over every cut variable (a track with
        ``score <= k`` is kept in both projections)
    fits : ``{variable: GaussianFit}`` of the cut variables
    deviations : ``{"dtheta_rad", "dphi_rad", "dx_mm", "dy_mm", "energy_out_MeV": (N,) float32}``
    rmse_x, rmse_y : ``{method: (N,) float32}`` per-track RMSE over interior planes, mm
    score_edges : (J,) right edges of the score bins (bin J is the overflow)
    bin_count : (G, J+1) samples per group and score bin
    bin_sq_sum : ``{method: (G, J+1, P) float64}`` sums of the samples' squared errors (mm^2)
    boot_count : (G, J+1, B) float64 bootstrap weight totals per group and bin
    boot_sq_sum : ``{method: (G, J+1, B, P) float32}`` bootstrap-weighted sums
    seed, n_boot, ci : bootstrap settings
    meta : provenance (JSON-able)
    cut : the cut definition
    group_score : (G, N) float32 score of each group (``score[None]`` for G = 1)
    sigma_sq_sum, sigma_sum : ``{method: (G, J+1, P) float64}`` for estimators that predict
        their uncertainty (PPNN+): sums of the predicted sigma^2 and sigma (mm^2, mm) per group
        and score bin (:mod:`ppnn.eval.sigma_bins`; :meth:`sigma_curve`)
    """

    dataset: str = field(metadata={MERGE: KEY})
    z_mm: np.ndarray = field(metadata={MERGE: SHARED})
    methods: tuple[str, ...] = field(metadata={MERGE: METHODS})
    score: np.ndarray = field(metadata={MERGE: SHARED})
    fits: dict = field(metadata={MERGE: FIRST})
    deviations: dict = field(metadata={MERGE: FIRST})
    rmse_x: dict = field(metadata={MERGE: PER_METHOD})
    rmse_y: dict = field(metadata={MERGE: PER_METHOD})
    score_edges: np.ndarray = field(metadata={MERGE: SHARED})
    bin_count: np.ndarray = field(metadata={MERGE: SHARED})
    bin_sq_sum: dict = field(metadata={MERGE: PER_METHOD})
    boot_count: np.ndarray = field(metadata={MERGE: SHARED})
    boot_sq_sum: dict = field(metadata={MERGE: PER_METHOD})
    seed: int = field(metadata={MERGE: KEY})
    n_boot: int = field(metadata={MERGE: KEY})
    ci: float = field(default=0.95, metadata={MERGE: KEY})
    meta: dict = field(default_factory=dict, metadata={MERGE: META})
    cut: CutDefinition = field(default=DEFAULT_CUT, metadata={MERGE: FIRST})
    group_score: np.ndarray | None = field(default=None, metadata={MERGE: FIRST})
    sigma_sq_sum: dict = field(default_factory=dict, metadata={MERGE: SOME_METHODS})
    sigma_sum: dict = field(default_factory=dict, metadata={MERGE: SOME_METHODS})

    # ---- merging and splitting by method ------------------------------------------------
    @classmethod
    def merge(cls, evs: Sequence[Evaluation]) -> Evaluation:
        """One evaluation holding the methods of all of ``evs`` (in order; the first wins a repeat).

        Evaluations of one track set with the same seed, bootstrap size, score grid and
        cut fits share score, bins and bootstrap weights; each method's sums depend on
        that method's paths alone, so the merge is a union of the per-method fields.
        How each field merges is its ``MERGE`` role (:data:`MERGE_ROLES`).

        Raises
        ------
        PPNNError
            If ``evs`` is empty, or the evaluations differ in a ``KEY`` or ``SHARED`` field.
        """
        if not evs:
            raise PPNNError("Evaluation.merge: nothing to merge")
        first = evs[0]
        if len(evs) == 1:
            return first
        roles = merge_roles(cls)
        keys = [f for f, r in roles.items() if r == KEY]
        for ev in evs[1:]:
            if any(getattr(ev, f) != getattr(first, f) for f in keys):
                raise PPNNError(f"Evaluation.merge: {ev.dataset}/{ev.seed}/{ev.n_boot} differs from "
                                f"{first.dataset}/{first.seed}/{first.n_boot}")
            for f in (f for f, r in roles.items() if r == SHARED):
                if not np.array_equal(getattr(ev, f), getattr(first, f)):
                    raise PPNNError(f"Evaluation.merge: field {f!r} differs between the evaluations")
        methods = tuple(dict.fromkeys(m for ev in evs for m in ev.methods))
        owner = {m: next(ev for ev in evs if m in ev.methods) for m in methods}
        changes: dict[str, Any] = {"methods": methods}
        for f, r in roles.items():
            if r == PER_METHOD:
                changes[f] = {m: getattr(owner[m], f)[m] for m in methods}
            elif r == SOME_METHODS:  # only the methods that have them (PPNN+'s sigmas)
                merged: dict = {}
                for ev in evs:
                    for m, v in getattr(ev, f, {}).items():
                        merged.setdefault(m, v)
                changes[f] = merged
        meta = dict(first.meta)
        meta["methods"] = list(methods)
        meta["estimators"] = {m: e for ev in evs for m, e in (ev.meta.get("estimators") or {}).items()}
        return dataclasses.replace(first, meta=meta, **changes)

    def select(self, methods: Sequence[str]) -> Evaluation:
        """This evaluation restricted to ``methods`` (in that order; arrays shared, not copied).

        The same numbers as evaluating ``methods`` alone on the same track set with the
        same settings (the per-method sums do not depend on the other methods); ``self``
        itself when ``methods`` are its methods in its order.

        Raises
        ------
        PPNNError
            If ``methods`` is empty or names a method not evaluated here.
        """
        methods = tuple(dict.fromkeys(methods))
        absent = [m for m in methods if m not in self.methods]
        if absent or not methods:
            raise PPNNError(f"Evaluation.select: {absent or 'no method'} not in the evaluation's {list(self.methods)}")
        if methods == tuple(self.methods):
            return self
        changes: dict[str, Any] = {"methods": methods}
        for f, r in merge_roles(type(self)).items():
            if r == PER_METHOD:
                changes[f] = {m: getattr(self, f)[m] for m in methods}
            elif r == SOME_METHODS:
                changes[f] = {m: v for m, v in getattr(self, f, {}).items() if m in methods}
        meta = dict(self.meta)
        meta["methods"] = list(methods)
        meta["estimators"] = {m: e for m, e in (self.meta.get("estimators") or {}).items() if m in methods}
        return dataclasses.replace(self, meta=meta, **changes)

    # ---- sizes -------------------------------------------------------------------
    @property
    def n_tracks(self) -> int:
        return int(self.score.size)

    @property
    def n_groups(self) -> int:
        """G: 1 (tracks cut whole) or 2 (x and y projections cut separately)."""
        return int(self.bin_count.shape[0])

    def nbytes(self) -> int:
        """Memory held by the arrays, bytes."""
        arrays = [self.score, self.score_edges, self.bin_count, self.boot_count, self.z_mm]
        if self.group_score is not None and self.group_score.base is not self.score:
            arrays.append(self.group_score)
        for d in (self.deviations, self.rmse_x, self.rmse_y, self.bin_sq_sum, self.boot_sq_sum):
            arrays.extend(d.values())
        return int(sum(a.nbytes for a in arrays))

    # ---- cuts ----------------------------------------------------------------------
    def _n_bins(self, k: float | None) -> int:
        if k is None:
            return self.bin_count.shape[-1]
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

    def kept_mask(self, k: float | None, projection: str | None = None) -> np.ndarray:
        """Boolean (N,) of the tracks kept by the ``k``-sigma cut (exact ``score <= k``).

        ``projection=None``: kept in both projections; ``"x"`` / ``"y"``: kept in that
        projection (the same mask under ``variables="all"``).
        """
        if k is None:
            return np.ones(self.n_tracks, dtype=bool)
        if projection is None:
            return self.score <= k
        if projection not in ("x", "y"):
            raise PPNNError(f"projection must be 'x', 'y' or None, got {projection!r}")
        gs = self.group_score if self.group_score is not None else self.score[None]
        return gs[0 if gs.shape[0] == 1 or projection == "x" else 1] <= k

    def n_kept(self, k: float | None) -> int:
        """Samples kept by the (binned) cut: tracks (G = 1) or projections (G = 2)."""
        return int(self.bin_count[:, : self._n_bins(k)].sum())

    def fraction_kept(self, k: float | None) -> float:
        """Fraction of samples (x and y projections pooled) kept by the binned cut, at ``k_effective``."""
        return float(self.n_kept(k) / max(self.n_groups * self.n_tracks, 1))

    def fraction_kept_replicates(self, k: float | None) -> np.ndarray:
        """(B,) bootstrap replicates of :meth:`fraction_kept` (the evaluation's paired weights)."""
        if self.n_boot == 0:
            return np.zeros(0)
        kept = _sum_bins(self.boot_count, self._n_bins(k))
        total = _sum_bins(self.boot_count, self.bin_count.shape[-1])
        with np.errstate(invalid="ignore", divide="ignore"):
            return kept / total

    # ---- RMSE vs depth ---------------------------------------------------------------
    def rmse_curve(self, method: str, k: float | None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """RMSE per plane for a cut: ``(rmse, ci_lo, ci_hi, replicates (B, P))``, mm."""
        if method not in self.bin_sq_sum:
            raise PPNNError(f"method {method!r} not evaluated (have {list(self.methods)})")
        nb = self._n_bins(k)
        n = self.bin_count[:, :nb].sum()
        p = self.z_mm.size
        if n == 0:
            nan = np.full(p, np.nan)
            return nan, nan.copy(), nan.copy(), np.full((self.n_boot, p), np.nan)
        rmse = np.sqrt(_sum_bins(self.bin_sq_sum[method], nb) / n)
        if self.n_boot == 0:
            nan = np.full(p, np.nan)
            return rmse, nan, nan.copy(), np.zeros((0, p))
        bs = _sum_bins(self.boot_sq_sum[method], nb, dtype=np.float64)
        bc = _sum_bins(self.boot_count, nb)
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
                frames.append(rmse_curve_frame(self.z_mm, r, lo, hi, dataset=self.dataset, method=m,
                                               k=self.k_effective(k), fraction_kept=self.fraction_kept(k),
                                               n_kept=self.n_kept(k)))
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
        (interior planes) and ``mean_rmse_ci_mm`` [lo, hi]; ``n_tracks`` kept
        (samples: projections under ``variables="study"``); ``k_effective``; the cut
        definition; bootstrap settings.  Non-finite values (no bootstrap, no track
        kept) become None.
        """
        r, lo, hi, reps = self.rmse_curve(method, k)
        inner = slice(1, -1) if r.size > 2 else slice(None)
        mean_ci = (percentile_ci(reps[:, inner].mean(axis=1), self.ci) if reps.shape[0]
                   else (np.nan, np.nan))
        return to_jsonable({
            "rmse_mm": r, "ci_low_mm": lo, "ci_high_mm": hi, "mean_rmse_mm": float(r[inner].mean()),
            "mean_rmse_ci_mm": [float(mean_ci[0]), float(mean_ci[1])],
            "n_tracks": self.n_kept(k), "k_effective": self.k_effective(k),
            "cut_definition": self.cut.to_json_dict(),
            "n_boot": self.n_boot, "bootstrap_seed": self.seed,
            "ci_level": self.ci, "bootstrap": BOOTSTRAP,
        })

    def sigma_curve(self, method: str, k: float | None) -> tuple[np.ndarray, np.ndarray]:
        """Predicted sigma per plane of the samples kept by a cut: ``(rms_sigma, mean_sigma)`` (P,), mm.

        ``rms_sigma = sqrt(mean sigma^2)`` is what the RMSE of a calibrated estimator equals;
        NaN at the two endpoint planes (measured) and when nothing is kept.
        """
        if method not in self.sigma_sq_sum:
            raise PPNNError(f"method {method!r} has no predicted uncertainty in this evaluation")
        nb = self._n_bins(k)
        n = self.bin_count[:, :nb].sum()
        with np.errstate(invalid="ignore", divide="ignore"):
            rms = np.sqrt(_sum_bins(self.sigma_sq_sum[method], nb) / n)
            mean = _sum_bins(self.sigma_sum[method], nb) / n
        rms[[0, -1]] = np.nan
        mean[[0, -1]] = np.nan
        return rms, mean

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


def _label(tracks: Any) -> str:
    """``<phantom><energy>_<physics>`` from a track set's metadata (``"tracks"`` without any)."""
    tm = getattr(tracks, "meta", None)  # in-memory test sets may carry only the arrays
    if tm is None:
        return "tracks"
    return f"{tm.phantom.get('name', 'phantom')}{tm.energy_MeV:g}_{tm.physics}"


def evaluate_cut_definitions(
    tracks: Any,
    estimators: Mapping[str, Any],
    definitions: Sequence[CutDefinition] = (DEFAULT_CUT,),
    *,
    dataset: str | None = None,
    seed: int = 0,
    n_boot: int = 64,
    ci: float = 0.95,
    score_step: float = 0.05,
    score_max: float = 10.0,
    fits: Mapping[CutDefinition, Mapping[str, Any]] | None = None,
    chunk: int = 20_000,
    progress: Callable[[int, int], None] | None = None,
) -> dict[CutDefinition, Evaluation]:
    """One :class:`Evaluation` per cut definition, from one reconstruction of every track.

    Parameters as :func:`evaluate_trackset`, except ``definitions`` (the cut
    definitions, distinct) and ``fits`` (``{definition: {variable: fit}}`` to use
    instead of fitting, for some definitions).  The evaluations share the
    per-track RMSE and deviation arrays (read-only) and the bootstrap weights.
    """
    if isinstance(tracks, (str, os.PathLike)):
        with open_trackset(tracks) as reader:
            evs = evaluate_cut_definitions(reader, estimators, definitions, dataset=dataset, seed=seed,
                                           n_boot=n_boot, ci=ci, score_step=score_step, score_max=score_max,
                                           fits=fits, chunk=chunk, progress=progress)
        for ev in evs.values():
            ev.meta["tracks_file"] = str(tracks)
        return evs
    if not estimators:
        raise PPNNError("evaluate_trackset: no estimator given")
    definitions = tuple(definitions)
    if not definitions or not all(isinstance(d, CutDefinition) for d in definitions):
        raise PPNNError(f"cut definitions: expected one or more CutDefinition, got {definitions!r}")
    if len(set(definitions)) != len(definitions):
        raise PPNNError(f"cut definitions: repeated in {[d.key for d in definitions]}")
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
    measured = has_measurement(tracks)
    dev = endpoint_deviations(tracks, n, p, max(int(chunk), 100_000), measured)
    edges = score_step * np.arange(1, int(round(score_max / score_step)) + 1)
    methods = tuple(estimators)
    b_n = int(n_boot)
    binned = {}
    for d in definitions:
        given = (fits or {}).get(d)
        cut = SigmaCut(dict(given), d) if given is not None else SigmaCut.fit(dev, d)
        binned[d] = BinnedSums(cut, dev, edges, methods, b_n, p)
    rmse_x = {m: np.empty(n, dtype=np.float32) for m in methods}
    rmse_y = {m: np.empty(n, dtype=np.float32) for m in methods}
    fields = sorted({f for est in estimators.values() for f in fields_for(est, tracks)})
    e_in = entry_energy_for(tracks)
    outs: dict[str, tuple[np.ndarray, np.ndarray]] = {}  # per method: prediction buffers reused block to block
    # estimators that predict their uncertainty (PPNN+): sigmas binned as the squared errors (sigma_bins)
    sig_methods = sigma_methods(estimators)
    estimators = {m: SigmaTap(est) if m in sig_methods else est for m, est in estimators.items()}
    sig_sums = {d: {m: SigmaSums(*b.bin_count.shape, p) for m in sig_methods} for d, b in binned.items()}
    for s, block in iter_track_chunks(tracks, chunk, fields, reuse=True):  # nothing of a block is kept
        e = s + block["x_mm"].shape[0]
        xt, yt = block["x_mm"], block["y_mm"]
        w = bootstrap_weights(seed, s, e, b_n)  # (B, c) float32, small integers
        for b in binned.values():
            b.start_block(s, e, w)
        for m, est in estimators.items():
            buf = outs.get(m)
            if buf is not None and buf[0].shape[0] >= e - s:
                px, py = predict_xy(est, block, energy_in_MeV=e_in, out_x=buf[0][:e - s], out_y=buf[1][:e - s])
            else:  # the first block: the estimator's own output dtype, then its buffers
                px, py = predict_xy(est, block, energy_in_MeV=e_in)
                outs[m] = (px, py)
            if px.shape != xt.shape or py.shape != yt.shape:
                raise PPNNError(f"estimator {m!r} returned paths of shape {px.shape}, expected {xt.shape}")
            if m in sig_methods:
                for d, b in binned.items():
                    sig_sums[d][m].add(b.bins[:, s:e], *est.last_sigma)
            for d, b in binned.items():
                b.add(m, px, py, xt, yt, rmse_x[m][s:e], rmse_y[m][s:e])
        if progress is not None:
            progress(e, n)
    out = {}
    build_s = time.perf_counter() - t0
    for d, b in binned.items():
        boot_sq = {m: b.boot_acc.pop(m).astype(np.float32) for m in methods}  # (G, J+1, B, P)
        cut_vars: Any = list(b.cut.fits)
        if d.per_projection:
            cut_vars = {pr: [v for v in PROJECTION_VARIABLES["study"][pr] if v in b.cut.fits] for pr in ("x", "y")}
        meta = {
            "seed": int(seed), "n_boot": int(n_boot), "ci": float(ci), "score_step": float(score_step),
            "score_max": float(score_max), "chunk": int(chunk), "n_tracks": n, "methods": list(methods),
            "cut_variables": cut_vars, "cut_definition": d.to_json_dict(),
            "cut_on": "measured" if measured else "true", "build_seconds": build_s,
            "estimators": {m: estimator_metadata(est) for m, est in estimators.items()},
            "bootstrap": BOOTSTRAP,
        }
        if len(definitions) > 1:
            meta["built_with"] = [x.key for x in definitions]
        out[d] = Evaluation(dataset=dataset or _label(tracks), z_mm=z, methods=methods, score=b.score,
                            fits=dict(b.cut.fits), deviations=dev, rmse_x=rmse_x, rmse_y=rmse_y, score_edges=edges,
                            bin_count=b.bin_count, bin_sq_sum=b.bin_sq, boot_count=b.boot_count, boot_sq_sum=boot_sq,
                            seed=int(seed), n_boot=int(n_boot), ci=float(ci), meta=meta, cut=d,
                            group_score=b.group_score, sigma_sq_sum={m: v.sq for m, v in sig_sums[d].items()},
                            sigma_sum={m: v.lin for m, v in sig_sums[d].items()})
    return out


def evaluate_trackset(
    tracks: Any,
    estimators: Mapping[str, Any],
    *,
    cut: CutDefinition = DEFAULT_CUT,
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
        and optionally ``meta``).  A scanner's track set (measured fields) feeds
        its measurement to the estimators of measured inputs and is cut on it.
    estimators : ``{name: PathEstimator}``
        Applied by :func:`ppnn.reco.pipeline.predict_xy` (x with theta, y with
        phi; per-track energies for estimators that take them).
    cut : CutDefinition
        Sigma (``"core"`` / ``"rms"``) and variables (``"all"`` / ``"study"``) of
        the sigma cuts (:mod:`ppnn.eval.cuts`; default core fits, all variables).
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
    if not isinstance(cut, CutDefinition):
        raise PPNNError(f"cut: expected a CutDefinition, got {type(cut).__name__}")
    evs = evaluate_cut_definitions(tracks, estimators, (cut,), dataset=dataset, seed=seed, n_boot=n_boot, ci=ci,
                                   score_step=score_step, score_max=score_max,
                                   fits=None if fits is None else {cut: fits}, chunk=chunk, progress=progress)
    return evs[cut]
