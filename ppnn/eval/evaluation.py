"""Per-data-set evaluation cache: everything the app needs to re-render on a cut change.

Built once per (track set, estimators) by :func:`evaluate_trackset`, chunked over
tracks.  Design (bounded memory, any cut in well under a second):

* **sigma score** per track: ``s_i = max_v |v_i - mu_v| / sigma_v`` over the cut
  variables ``v`` = exit energy, ``dtheta = theta_out - theta_in``, ``dphi``
  (Gaussian core fits, :func:`ppnn.core.gaussian.fit_core_gaussian`).  The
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
* **bootstrap** (Poisson bootstrap, ``n_boot`` replicates, seeded, percentile
  interval).  Inside each score bin the tracks are dealt, in track order, into
  ``G = n_groups`` bootstrap groups (rank within the bin mod G); the group sums of
  squared errors are i.i.d., so Poisson(1) weights on the groups resample the
  tracks (exactly the per-track Poisson bootstrap when a bin holds <= G tracks;
  the same idea as ``ppnn.eval.metrics.RMSEAccumulator``).  The weights are shared by
  all methods, so replicates are paired (for differences and reductions).  Stored
  per bin: replicate sums (J+1, B, P) float32 and weight totals (J+1, B); sums are
  additive over bins, so the band for any cut costs one sum too.  Build cost
  O(N P) plus O((J+1) B G P) once; memory with the defaults (J+1 = 201, B = 64,
  P = 201): 10.3 MB per method (plus a transient (J+1) G P float64 = 20.7 MB per
  method during the build).

Total for 400 k tracks and 4 methods: about 12 MB of per-track RMSE, 8 MB of
deviations, 42 MB of bootstrap sums.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from ppnn.eval.rmse_tables import RMSE_COLUMNS, rmse_curve_frame, rmse_summary
from ppnn.core.gaussian import fit_core_gaussian
from ppnn.eval.stats import percentile_ci, poisson_bootstrap_weights
from ppnn.core.errors import PPNNError

__all__ = ["CUT_VARIABLES", "Evaluation", "fit_cut_variables", "sigma_score", "evaluate_trackset"]

#: the variables of the sigma cut (Schulte et al. 2008; the study: energy and angle)
CUT_VARIABLES = ("energy_out_MeV", "dtheta_rad", "dphi_rad")


def fit_cut_variables(deviations: Mapping[str, np.ndarray], variables: Sequence[str] = CUT_VARIABLES) -> dict:
    """Fit the core Gaussian of each cut variable; returns ``{variable: fit}``
    (objects with ``mu, sigma, mu_err, sigma_err``)."""
    missing = [v for v in variables if v not in deviations]
    if missing:
        raise PPNNError(f"fit_cut_variables: missing variables {missing}")
    return {v: fit_core_gaussian(deviations[v]) for v in variables}


def sigma_score(deviations: Mapping[str, np.ndarray], fits: Mapping[str, Any]) -> np.ndarray:
    """``max_v |v - mu_v| / sigma_v`` per track, float32 (N,); non-finite -> inf."""
    score = None
    for v, f in fits.items():
        s = np.abs(np.asarray(deviations[v], dtype=np.float64) - float(f.mu)) / float(f.sigma)
        s = np.where(np.isfinite(s), s, np.inf)
        score = s if score is None else np.maximum(score, s)
    if score is None:
        raise PPNNError("sigma_score: no fits given")
    return score.astype(np.float32)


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
        from ppnn.eval.cuts import cut_label

        return {(self.dataset, m, cut_label(self.k_effective(k))): self.rmse_curve(m, k)[3]
                for m in (methods or self.methods) for k in ks}

    def summary(self, ks: Sequence[float | None] = (None, 1.0, 2.0, 3.0)) -> pd.DataFrame:
        """Mean RMSE over interior planes per method and cut, with fraction kept."""
        return rmse_summary(self.rmse_vs_depth(ks))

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

    def fits_table(self) -> pd.DataFrame:
        """The cut-variable fits as a table."""
        return pd.DataFrame([{"variable": v, "mu": float(f.mu), "sigma": float(f.sigma),
                              "mu_err": float(getattr(f, "mu_err", np.nan)),
                              "sigma_err": float(getattr(f, "sigma_err", np.nan))} for v, f in self.fits.items()])


def _deviations_of(x: np.ndarray, y: np.ndarray, th_in, th_out, ph_in, ph_out, e_out) -> dict[str, np.ndarray]:
    return {
        "energy_out_MeV": np.asarray(e_out, dtype=np.float32),
        "dtheta_rad": (np.asarray(th_out, dtype=np.float64) - np.asarray(th_in, dtype=np.float64)).astype(np.float32),
        "dphi_rad": (np.asarray(ph_out, dtype=np.float64) - np.asarray(ph_in, dtype=np.float64)).astype(np.float32),
        "dx_mm": (np.asarray(x[:, -1], dtype=np.float64) - np.asarray(x[:, 0], dtype=np.float64)).astype(np.float32),
        "dy_mm": (np.asarray(y[:, -1], dtype=np.float64) - np.asarray(y[:, 0], dtype=np.float64)).astype(np.float32),
    }


def evaluate_trackset(
    ts: Any,
    estimators: Mapping[str, Any],
    *,
    dataset: str | None = None,
    seed: int = 0,
    n_boot: int = 64,
    ci: float = 0.95,
    score_step: float = 0.05,
    score_max: float = 10.0,
    fits: Mapping[str, Any] | None = None,
    n_groups: int = 64,
    chunk: int = 20_000,
    progress: Callable[[int, int], None] | None = None,
) -> Evaluation:
    """Reconstruct every track with every estimator and build an :class:`Evaluation`.

    Parameters
    ----------
    ts : a :class:`ppnn.io.trackset.TrackSet` (or any object with its fields:
        ``z_mm, x_mm, y_mm, theta_in_rad, theta_out_rad, phi_in_rad, phi_out_rad,
        energy_out_MeV`` and optionally ``meta``)
    estimators : ``{name: PathEstimator}`` (``predict(x_in, theta_in, x_out,
        theta_out) -> (n, P)``, called once per direction)
    dataset : label (default: ``ts.meta`` phantom/energy/physics)
    seed : bootstrap seed (recorded in ``meta``)
    n_boot : bootstrap replicates (0: no bands)
    ci : band level
    score_step, score_max : the score grid (cuts exact at multiples of ``score_step``)
    fits : cut-variable fits to use (e.g. from another data set); default: fitted here
    n_groups : bootstrap groups per score bin (see module docstring)
    chunk : tracks per block (memory ~ chunk x P x 4 B x a few arrays)
    progress : ``callback(done, total)``

    Returns
    -------
    Evaluation
    """
    if not estimators:
        raise PPNNError("evaluate_trackset: no estimator given")
    if not (score_step > 0 and score_max > score_step):
        raise PPNNError(f"score_step/score_max invalid: {score_step!r}, {score_max!r}")
    t0 = time.perf_counter()
    z = np.asarray(ts.z_mm, dtype=np.float64)
    p = z.size
    n = int(np.asarray(ts.theta_in_rad).shape[0])
    x_all, y_all = ts.x_mm, ts.y_mm
    if x_all.shape != (n, p) or y_all.shape != (n, p):
        raise PPNNError(f"evaluate_trackset: x/y have shapes {x_all.shape}/{y_all.shape}, expected {(n, p)}")
    for name, est in estimators.items():
        ez = getattr(est, "z_mm", None)
        if ez is not None and (np.shape(ez) != z.shape or not np.allclose(ez, z)):
            raise PPNNError(f"estimator {name!r} was built for other planes than the track set's z_mm")
    # endpoints of x/y (measured): small (N,) arrays
    dev = _deviations_of(np.stack([x_all[:, 0], x_all[:, -1]], axis=1), np.stack([y_all[:, 0], y_all[:, -1]], axis=1),
                         ts.theta_in_rad, ts.theta_out_rad, ts.phi_in_rad, ts.phi_out_rad, ts.energy_out_MeV)
    fits = dict(fits) if fits is not None else fit_cut_variables(dev)
    score = sigma_score(dev, fits)
    edges = score_step * np.arange(1, int(round(score_max / score_step)) + 1)
    nbins = edges.size + 1
    bins_all = np.searchsorted(edges, score, side="left")  # (e_{j-1}, e_j] -> j; > max or inf -> J
    methods = tuple(estimators)
    rmse_x = {m: np.empty(n, dtype=np.float32) for m in methods}
    rmse_y = {m: np.empty(n, dtype=np.float32) for m in methods}
    if n_groups < 1:
        raise PPNNError(f"n_groups must be >= 1, got {n_groups!r}")
    g_n = int(n_groups)
    bin_count = np.bincount(bins_all, minlength=nbins).astype(np.int64)
    # bootstrap group of each track: its rank within its score bin (track order) mod G
    order_all = np.argsort(bins_all, kind="stable")
    first = np.concatenate([[0], np.cumsum(bin_count)[:-1]])
    rank = np.empty(n, dtype=np.int64)
    rank[order_all] = np.arange(n) - first[bins_all[order_all]]
    key_all = bins_all.astype(np.int64) * g_n + rank % g_n
    del order_all, rank
    group_n = np.bincount(key_all, minlength=nbins * g_n).reshape(nbins, g_n).astype(np.float64)
    group_sq = {m: np.zeros((nbins * g_n, p), dtype=np.float64) for m in methods}
    interior = slice(1, p - 1) if p > 2 else slice(None)
    th_in, th_out = np.asarray(ts.theta_in_rad), np.asarray(ts.theta_out_rad)
    ph_in, ph_out = np.asarray(ts.phi_in_rad), np.asarray(ts.phi_out_rad)
    e_in = getattr(ts, "energy_in_MeV", None)
    e_in = None if e_in is None else np.asarray(e_in)
    e_out = np.asarray(ts.energy_out_MeV)
    for s in range(0, n, chunk):
        e = min(n, s + chunk)
        xt = np.asarray(x_all[s:e], dtype=np.float32)
        yt = np.asarray(y_all[s:e], dtype=np.float32)
        kc = key_all[s:e]
        order = np.argsort(kc, kind="stable")
        ks_ = kc[order]
        starts = np.flatnonzero(np.r_[True, ks_[1:] != ks_[:-1]])
        ukeys = ks_[starts]
        for m, est in estimators.items():
            kw = {}
            if getattr(est, "accepts_energy", False) and e_in is not None:  # CSP uses the energies
                kw = {"energy_in_MeV": e_in[s:e], "energy_out_MeV": e_out[s:e]}
            px = np.asarray(est.predict(xt[:, 0], th_in[s:e], xt[:, -1], th_out[s:e], **kw), dtype=np.float32)
            py = np.asarray(est.predict(yt[:, 0], ph_in[s:e], yt[:, -1], ph_out[s:e], **kw), dtype=np.float32)
            ex = px - xt
            ey = py - yt
            ex *= ex
            ey *= ey
            rmse_x[m][s:e] = np.sqrt(ex[:, interior].mean(axis=1))
            rmse_y[m][s:e] = np.sqrt(ey[:, interior].mean(axis=1))
            sq = 0.5 * (ex + ey)
            group_sq[m][ukeys] += np.add.reduceat(sq[order], starts, axis=0, dtype=np.float64)
        if progress is not None:
            progress(e, n)
    # Poisson(1) weight per (bin, group) and replicate, shared by all methods (paired)
    rng = np.random.default_rng(seed)
    w = poisson_bootstrap_weights(nbins * g_n, max(n_boot, 0), rng).astype(np.float64)
    w = w.reshape(max(n_boot, 0), nbins, g_n).transpose(1, 0, 2)  # (J+1, B, G)
    boot_count = np.einsum("jbg,jg->jb", w, group_n)
    bin_sq, boot_sq = {}, {}
    for m in methods:
        gs = group_sq.pop(m).reshape(nbins, g_n, p)
        bin_sq[m] = gs.sum(axis=1)
        boot_sq[m] = np.matmul(w, gs).astype(np.float32)  # (J+1, B, P)
        del gs
    meta = {
        "seed": int(seed), "n_boot": int(n_boot), "ci": float(ci), "score_step": float(score_step),
        "score_max": float(score_max), "chunk": int(chunk), "n_tracks": n, "methods": list(methods),
        "cut_variables": list(fits), "build_seconds": time.perf_counter() - t0,
        "estimators": {m: _safe_meta(est) for m, est in estimators.items()},
        "n_groups": g_n,
        "bootstrap": "Poisson(1) weights on bootstrap groups (rank within score bin mod n_groups), "
                     "paired across methods",
    }
    if dataset is None:
        tm = getattr(ts, "meta", None)
        dataset = (f"{tm.phantom.get('name', 'phantom')}{tm.energy_MeV:g}_{tm.physics}" if tm is not None else "tracks")
    return Evaluation(dataset=dataset, z_mm=z, methods=methods, score=score, fits=fits, deviations=dev,
                      rmse_x=rmse_x, rmse_y=rmse_y, score_edges=edges, bin_count=bin_count, bin_sq_sum=bin_sq,
                      boot_count=boot_count, boot_sq_sum=boot_sq, seed=int(seed), n_boot=int(n_boot), ci=float(ci),
                      meta=meta)


def _safe_meta(est: Any) -> Any:
    try:
        return est.metadata()
    except Exception:  # noqa: BLE001 - provenance only, an estimator without metadata is fine
        return {"method": getattr(est, "name", type(est).__name__)}
