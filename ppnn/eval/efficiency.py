"""Efficiency curves: mean RMSE versus the fraction of protons kept, for any filter.

A *filter* ranks the protons by a score and keeps those with ``score <= t``; sweeping
``t`` gives the curve "mean RMSE (mm) of the kept protons vs the fraction kept"
(:func:`efficiency_curves`), and :func:`fraction_at_rmse` finds where a curve crosses a
target RMSE, with its bootstrap CI.  Filters (:data:`FILTERS`):

* ``"core"`` / ``"rms"``: the k-sigma cut of Schulte et al. 2008 on exit energy,
  dtheta and dphi (:func:`cut_score`), threshold ``k``;
* ``"sigma"``: the learned filter, the estimator's own predicted uncertainty
  (estimators with ``predicts_sigma``: PPNN+; :func:`sigma_score`);
* ``"oracle"``: the same score from the true errors (:func:`oracle_score`), a reference
  no filter can reach.

The mean RMSE is the mean over the interior planes of the per-plane RMSE, x and y
pooled (:func:`ppnn.eval.rmse_tables.rmse_summary`).  Memory is bounded: tracks are
binned by score threshold and per bin the squared-error sums (J, P) and paired Poisson
bootstrap sums (J, B, P) are kept; sigma estimators run twice (a first pass for the
score).  The scores' definitions are in ``docs/ppnn_plus.md``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from ppnn.core.errors import PPNNError
from ppnn.core.gaussian import fit_gaussian
from ppnn.eval.cuts import CUT_VARIABLES, cut_deviations
from ppnn.eval.stats import percentile_ci, poisson_bootstrap_weights
from ppnn.reco.measured import MEASURED_READ_FIELDS
from ppnn.reco.pipeline import entry_energy_for, predict_xy

__all__ = [
    "FILTERS",
    "WEIGHTINGS",
    "DEFAULT_FRACTIONS",
    "DEFAULT_KS",
    "EFFICIENCY_COLUMNS",
    "EfficiencyCurves",
    "cut_score",
    "track_fields",
    "sigma_score",
    "oracle_score",
    "efficiency_curves",
    "fraction_at_rmse",
]

#: filter names: k-sigma cut with core or rms sigma, or the estimator's predicted uncertainty
FILTERS: tuple[str, ...] = ("core", "rms", "sigma", "oracle")
#: fractions kept at which every curve is evaluated (finer near 100 %)
DEFAULT_FRACTIONS: tuple[float, ...] = tuple(
    np.unique(np.round(np.r_[np.linspace(0.5, 0.9, 9), np.linspace(0.9, 1.0, 41)], 6)).tolist())
#: how the learned and oracle filters combine the depths into one score per proton
WEIGHTINGS: tuple[str, ...] = ("depth", "flat")
#: exact k of the cut filters added to the thresholds
DEFAULT_KS: tuple[float, ...] = (1.0, 2.0, 2.5, 3.0, 4.0, 5.0)
#: columns of :attr:`EfficiencyCurves.table`
EFFICIENCY_COLUMNS = ["dataset", "method", "filter", "threshold", "k", "fraction_kept", "n_kept",
                      "mean_rmse_mm", "ci_lo_mm", "ci_hi_mm"]


def cut_score(src: Any, sigma: str = "core", variables: Sequence[str] = CUT_VARIABLES) -> tuple[np.ndarray, dict]:
    """The k-sigma cut score ``max_v |v - mu_v| / sigma_v`` (N,) float64 and the fits.

    Parameters
    ----------
    src : TrackSet or dict with ``energy_out_MeV`` and the four projected angles
    sigma : "core" or "rms" (:func:`ppnn.core.gaussian.fit_gaussian`)
    variables : subset of :data:`ppnn.eval.cuts.CUT_VARIABLES`

    Returns
    -------
    (score, fits) : a non-finite variable gives ``inf``; ``fits`` maps variable -> GaussianFit.
    """
    dev = cut_deviations(src)
    score = None
    fits = {}
    for v in variables:
        f = fit_gaussian(dev[v], sigma)
        fits[v] = f
        s = np.abs(dev[v] - f.mu) / f.sigma
        s = np.where(np.isfinite(s), s, np.inf)
        score = s if score is None else np.maximum(score, s)
    if score is None:
        raise PPNNError("cut_score: no cut variable given")
    return score, fits


def track_fields(ts: Any, s: int, e: int) -> dict[str, np.ndarray]:
    """The fields of tracks ``s:e`` every estimator may read: positions (n, P) mm, angles (rad),
    energies (MeV) and, on a scanner's track set, its measured fields
    (:data:`ppnn.reco.measured.MEASURED_READ_FIELDS`, fed to estimators of measured inputs by
    :func:`ppnn.reco.pipeline.predict_xy`)."""
    out = {"x_mm": np.asarray(ts.x_mm[s:e], dtype=np.float32), "y_mm": np.asarray(ts.y_mm[s:e], dtype=np.float32)}
    for f in ("theta_in_rad", "theta_out_rad", "phi_in_rad", "phi_out_rad", "energy_in_MeV", "energy_out_MeV",
              *MEASURED_READ_FIELDS):
        a = getattr(ts, f, None)
        if a is not None:
            out[f] = np.asarray(a[s:e])
    return out


def _weighted_score(blocks: Callable[[], Any], n: int, weighting: str) -> np.ndarray:
    """Per-track score from blocks ``(s, e, q)`` of per-plane squares ``q`` (n_block, K), mm^2.

    ``"flat"``: ``sqrt(mean_k q_k)`` (a per-track RMSE).  ``"depth"``: ``mean_k q_k / r_k``
    with ``r_k = sqrt(mean over tracks of q_k)``, the first-order contribution of the track
    to the *mean over depth of the per-depth RMSE* (d sqrt(M_k) = dM_k / (2 sqrt(M_k))):
    removing the largest scores first lowers that mean fastest.  Two passes for "depth".
    """
    if weighting not in WEIGHTINGS:
        raise PPNNError(f"weighting: expected one of {list(WEIGHTINGS)}, got {weighting!r}")
    out = np.empty(n)
    if weighting == "flat":
        for s, e, q in blocks():
            out[s:e] = np.sqrt(q.mean(axis=1))
        return out
    total = None
    for _, _, q in blocks():
        total = q.sum(axis=0) if total is None else total + q.sum(axis=0)
    r = np.sqrt(total / max(n, 1))
    w = np.where(r > 0, 1.0 / np.where(r > 0, r, 1.0), 0.0)
    for s, e, q in blocks():
        out[s:e] = (q * w).mean(axis=1)
    return out


def sigma_score(est: Any, ts: Any, *, chunk: int = 20_000, weighting: str = "depth") -> np.ndarray:
    """Predicted per-proton score from the sigmas (N,) float64, mm (see :data:`WEIGHTINGS`):
    ``q_k = (sx_k^2 + sy_k^2) / 2`` at the interior planes.

    ``est`` must have ``predict_xy_sigma`` (``predicts_sigma``)."""
    if not getattr(est, "predicts_sigma", False):
        raise PPNNError(f"filter 'sigma': estimator {getattr(est, 'name', est)!r} predicts no uncertainty")
    n = int(np.shape(ts.theta_in_rad)[0])

    def blocks():
        for s in range(0, n, chunk):
            e = min(n, s + chunk)
            _, _, sx, sy = est.predict_xy_sigma(track_fields(ts, s, e))
            yield s, e, 0.5 * (np.square(sx, dtype=np.float64) + np.square(sy, dtype=np.float64))

    return _weighted_score(blocks, n, weighting)


def oracle_score(est: Any, ts: Any, *, chunk: int = 20_000, weighting: str = "depth") -> np.ndarray:
    """The same score from the true errors, ``q_k = (dx_k^2 + dy_k^2) / 2`` (N,), mm."""
    n = int(np.shape(ts.theta_in_rad)[0])
    p = np.asarray(ts.z_mm).size
    inner = slice(1, p - 1) if p > 2 else slice(None)
    e_in = entry_energy_for(ts)

    def blocks():
        for s in range(0, n, chunk):
            e = min(n, s + chunk)
            f = track_fields(ts, s, e)
            px, py = predict_xy(est, f, energy_in_MeV=e_in)
            ex = (np.asarray(px, dtype=np.float32) - f["x_mm"])[:, inner].astype(np.float64)
            ey = (np.asarray(py, dtype=np.float32) - f["y_mm"])[:, inner].astype(np.float64)
            yield s, e, 0.5 * (np.square(ex) + np.square(ey))

    return _weighted_score(blocks, n, weighting)


@dataclass(frozen=True)
class EfficiencyCurves:
    """Mean RMSE vs fraction kept per (method, filter), with paired bootstrap replicates.

    Attributes
    ----------
    table : DataFrame (:data:`EFFICIENCY_COLUMNS`), one row per threshold, sorted by
        fraction kept; ``k`` is the cut's k for the cut filters (NaN for "sigma"
        and "oracle"), ``threshold`` the score threshold (k, or mm for "sigma" and "oracle";
        inf = no filter)
    replicates : ``{(method, filter): (J, B) mean-RMSE replicates}`` in the table's row order
    meta : provenance (seed, n_boot, fits, timings)
    """

    table: pd.DataFrame
    replicates: dict
    meta: dict = field(default_factory=dict)

    def curve(self, method: str, filter: str) -> pd.DataFrame:
        """Rows of one curve."""
        d = self.table[(self.table["method"] == method) & (self.table["filter"] == filter)]
        if d.empty:
            raise PPNNError(f"no efficiency curve for method {method!r} with filter {filter!r}")
        return d

    def at_k(self, method: str, filter: str, k: float) -> pd.Series:
        """The row of a cut filter at exactly ``k`` sigma (one of the ``ks`` computed)."""
        d = self.curve(method, filter)
        row = d[np.isclose(d["k"].to_numpy(dtype=float), k)]
        if row.empty:
            raise PPNNError(f"k = {k:g} was not among the computed thresholds of {method}/{filter}")
        return row.iloc[0]


def _thresholds(score: np.ndarray, fractions: Sequence[float], ks: Sequence[float]) -> np.ndarray:
    finite = score[np.isfinite(score)]
    t = np.quantile(finite, np.clip(np.asarray(fractions, dtype=np.float64), 0, 1)) if finite.size else np.array([])
    return np.unique(np.r_[t, np.asarray(ks, dtype=np.float64), np.inf])


def _filter_scores(ts: Any, estimators: Mapping[str, Any], filters: Sequence[tuple[str, str]], *, chunk: int,
                   weighting: str) -> tuple[dict[tuple[str, str], np.ndarray], dict[str, dict]]:
    """Per-track score (N,) of every ``(method, filter)`` pair, and the cut filters' fits (JSON).

    The "core" and "rms" scores do not depend on the method (computed once each).
    """
    scores: dict[tuple[str, str], np.ndarray] = {}
    fits: dict[str, dict] = {}
    cut_cache: dict[str, np.ndarray] = {}
    for m, f in filters:
        if f in ("core", "rms"):
            if f not in cut_cache:
                cut_cache[f], fv = cut_score(ts, f)
                fits[f] = {v: g.to_json_dict() for v, g in fv.items()}
            scores[(m, f)] = cut_cache[f]
        elif f == "sigma":
            scores[(m, f)] = sigma_score(estimators[m], ts, chunk=chunk, weighting=weighting)
        else:
            scores[(m, f)] = oracle_score(estimators[m], ts, chunk=chunk, weighting=weighting)
    return scores, fits


def _curve_rows(dataset: str, thresholds: dict, sums: dict, counts: dict, boot: dict, boot_n: dict, *, n: int,
                p: int, n_boot: int, ci: float, ks: Sequence[float]) -> tuple[list[dict], dict]:
    """Table rows (:data:`EFFICIENCY_COLUMNS`) and ``{(method, filter): (J_kept, B)}`` replicates
    from the per-threshold sums of squared errors (J, P) mm^2, counts (J,) and bootstrap sums."""
    interior = slice(1, p - 1) if p > 2 else slice(None)
    rows, reps = [], {}
    for key in sums:
        m, f = key
        c_sum = np.cumsum(sums[key], axis=0)           # (J, P)
        c_n = np.cumsum(counts[key])                   # (J,)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean_rmse = np.sqrt(c_sum[:, interior] / c_n[:, None]).mean(axis=1)
            if n_boot:
                cb = np.cumsum(boot[key], axis=0)      # (J, B, P)
                cbn = np.cumsum(boot_n[key], axis=0)   # (J, B)
                r = np.sqrt(np.clip(cb[:, :, interior], 0, None) / cbn[:, :, None]).mean(axis=2)  # (J, B)
                lo, hi = percentile_ci(r, ci, axis=1)
            else:
                r = np.zeros((c_n.size, 0))
                lo = hi = np.full(c_n.size, np.nan)
        keep = c_n > 0
        reps[key] = r[keep]
        for j in np.flatnonzero(keep):
            t = float(thresholds[key][j])
            is_k = f in ("core", "rms") and np.any(np.isclose(t, np.asarray(ks, dtype=float)))
            rows.append({"dataset": dataset, "method": m, "filter": f, "threshold": t,
                         "k": t if is_k else np.nan, "fraction_kept": float(c_n[j] / n), "n_kept": int(c_n[j]),
                         "mean_rmse_mm": float(mean_rmse[j]), "ci_lo_mm": float(lo[j]), "ci_hi_mm": float(hi[j])})
    return rows, reps


def efficiency_curves(
    ts: Any,
    estimators: Mapping[str, Any],
    filters: Sequence[tuple[str, str]],
    *,
    dataset: str | None = None,
    fractions: Sequence[float] = DEFAULT_FRACTIONS,
    ks: Sequence[float] = DEFAULT_KS,
    n_boot: int = 64,
    ci: float = 0.95,
    seed: int = 0,
    chunk: int = 20_000,
    weighting: str = "depth",
    progress: Callable[[int, int], None] | None = None,
) -> EfficiencyCurves:
    """Efficiency curves of ``(method, filter)`` pairs on one track set.

    Parameters
    ----------
    ts : TrackSet (or an object with its fields: ``z_mm``, ``x_mm``, ``y_mm`` (N, P),
        the four angles and ``energy_out_MeV``)
    estimators : ``{method: estimator}``; a method's estimator is run once for all its filters
    filters : e.g. ``[("mlp", "core"), ("mlp", "rms"), ("ppnn", "core"), ("ppnn-plus", "sigma")]``
    dataset : label (default from ``ts.meta``)
    fractions : fractions kept at which each curve is evaluated (score quantiles)
    ks : exact k values added to the cut filters' thresholds
    n_boot, ci, seed : Poisson bootstrap replicates (0: no bands), band level, seed
    chunk : tracks per block
    weighting : the per-proton score of the "sigma" and "oracle" filters (:data:`WEIGHTINGS`)
    progress : ``callback(done, total)``

    Returns
    -------
    EfficiencyCurves
    """
    t0 = time.perf_counter()
    if not filters:
        raise PPNNError("efficiency_curves: no filter given")
    for m, f in filters:
        if m not in estimators:
            raise PPNNError(f"efficiency_curves: no estimator for method {m!r} (have {list(estimators)})")
        if f not in FILTERS:
            raise PPNNError(f"efficiency_curves: unknown filter {f!r}; expected one of {list(FILTERS)}")
    z = np.asarray(ts.z_mm, dtype=np.float64)
    p = z.size
    n = int(np.shape(ts.theta_in_rad)[0])
    if n < 10:
        raise PPNNError(f"efficiency_curves: {n} tracks; at least 10 are needed")
    scores, fits = _filter_scores(ts, estimators, filters, chunk=chunk, weighting=weighting)
    thresholds = {key: _thresholds(s, fractions, ks if key[1] in ("core", "rms") else ())
                  for key, s in scores.items()}
    bins = {key: np.searchsorted(thresholds[key], s, side="left") for key, s in scores.items()}
    n_b = max(int(n_boot), 0)
    w = poisson_bootstrap_weights(n, n_b, np.random.default_rng(seed))  # (B, N) float32, shared: paired
    sums = {key: np.zeros((thresholds[key].size, p)) for key in scores}
    boot = {key: np.zeros((thresholds[key].size, n_b, p)) for key in scores}
    counts = {key: np.bincount(b, minlength=thresholds[key].size).astype(np.float64) for key, b in bins.items()}
    boot_n = {}
    for key, b in bins.items():
        bn = np.zeros((thresholds[key].size, n_b))
        for j in np.unique(b):
            bn[j] = w[:, b == j].sum(axis=1)
        boot_n[key] = bn
    methods = list(dict.fromkeys(m for m, _ in filters))
    e_in = entry_energy_for(ts)
    for s in range(0, n, chunk):
        e = min(n, s + chunk)
        fields = track_fields(ts, s, e)
        wc = w[:, s:e]
        for m in methods:
            px, py = predict_xy(estimators[m], fields, energy_in_MeV=e_in)
            ex = np.asarray(px, dtype=np.float32) - fields["x_mm"]
            ey = np.asarray(py, dtype=np.float32) - fields["y_mm"]
            sq = 0.5 * (ex * ex + ey * ey)  # (n, P) mm^2
            for key in scores:
                if key[0] != m:
                    continue
                bc = bins[key][s:e]
                order = np.argsort(bc, kind="stable")
                bs = bc[order]
                starts = np.flatnonzero(np.r_[True, bs[1:] != bs[:-1]])
                ends = np.r_[starts[1:], bs.size]
                for a, b_ in zip(starts, ends):
                    j = bs[a]
                    idx = order[a:b_]
                    block = sq[idx].astype(np.float64)
                    sums[key][j] += block.sum(axis=0)
                    if n_b:
                        boot[key][j] += wc[:, idx].astype(np.float64) @ block
        if progress is not None:
            progress(e, n)
    if dataset is None:
        tm = getattr(ts, "meta", None)
        dataset = (f"{tm.phantom.get('name', 'phantom')}{tm.energy_MeV:g}_{tm.physics}" if tm is not None else "tracks")
    rows, reps = _curve_rows(dataset, thresholds, sums, counts, boot, boot_n, n=n, p=p, n_boot=n_b, ci=ci, ks=ks)
    table = pd.DataFrame(rows, columns=EFFICIENCY_COLUMNS)
    meta = {"seed": int(seed), "n_boot": n_b, "ci": float(ci), "n_tracks": n, "chunk": int(chunk),
            "filters": [list(k) for k in filters], "fits": fits, "build_seconds": time.perf_counter() - t0,
            "weighting": weighting,
            "bootstrap": "Poisson(1) weights per track, shared by every method and filter (paired)",
            "definition": "mean over interior planes of sqrt(sum (dx^2 + dy^2) / (2 n)) over the kept tracks"}
    return EfficiencyCurves(table=table, replicates=reps, meta=meta)


def fraction_at_rmse(curves: EfficiencyCurves, method: str, filter: str, target_mm: float,
                     target_replicates: np.ndarray | None = None, *, ci: float = 0.95) -> dict:
    """The largest fraction kept at which a curve's mean RMSE is at most ``target_mm``.

    Linear interpolation between computed thresholds where the curve crosses the
    target (the highest crossing); 1.0 if the whole set is below it, 0.0 if no
    computed point is.  With ``target_replicates`` (B,) - paired replicates of the
    target, e.g. the MLP's 3-sigma point from the same :class:`EfficiencyCurves` -
    the crossing is found per replicate and its percentile interval returned.

    Returns
    -------
    dict with ``fraction``, ``ci_lo``, ``ci_hi`` (NaN without replicates).
    """
    d = curves.curve(method, filter)
    frac = d["fraction_kept"].to_numpy()
    reps = curves.replicates[(method, filter)]

    def crossing(rmse: np.ndarray, target: float) -> float:
        ok = rmse <= target
        if ok.all():
            return 1.0
        if not ok.any():
            return 0.0
        j = int(np.flatnonzero(ok)[-1])  # the last computed point at or below the target
        if j == frac.size - 1:
            return float(frac[j])
        f0, f1, r0, r1 = frac[j], frac[j + 1], rmse[j], rmse[j + 1]
        return float(f0 + (f1 - f0) * (target - r0) / (r1 - r0)) if r1 > r0 else float(f0)

    out = {"fraction": crossing(d["mean_rmse_mm"].to_numpy(), float(target_mm)),
           "ci_lo": math.nan, "ci_hi": math.nan, "target_mm": float(target_mm)}
    if target_replicates is not None and reps.shape[1]:
        tr = np.asarray(target_replicates, dtype=np.float64)
        if tr.shape != (reps.shape[1],):
            raise PPNNError(f"fraction_at_rmse: {tr.size} target replicates for {reps.shape[1]} curve replicates")
        xs = np.array([crossing(reps[:, b], tr[b]) for b in range(reps.shape[1])])
        lo, hi = percentile_ci(xs, ci)
        out["ci_lo"], out["ci_hi"] = float(lo), float(hi)
    return out
