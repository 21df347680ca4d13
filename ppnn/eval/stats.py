"""Small statistics helpers of the analysis layer.

* :func:`histogram_with_errors` - counts with Poisson errors, every bin kept;
* :func:`binned_stats` - mean, std and standard error of ``y`` in bins of ``x``,
  empty bins kept as NaN rows, under/overflow counted;
* :func:`poisson_bootstrap_weights` - the weights of a Poisson bootstrap over
  tracks (each track drawn ``Poisson(1)`` times per replicate), which makes
  bootstrap sums additive over disjoint sets of tracks (used by
  :mod:`ppnn.eval.evaluation`);
* :func:`percentile_ci` - percentile confidence interval of bootstrap replicates.

The Gaussian fit is :mod:`ppnn.core.gaussian` (one fit for cuts, figures and tables).
"""

from __future__ import annotations

import warnings

import numpy as np
import pandas as pd
from numba import njit

from ppnn.core.errors import PPNNError

__all__ = [
    "histogram_with_errors",
    "binned_stats",
    "poisson_bootstrap_weights",
    "POISSON1_CDF",
    "percentile_ci",
    "uniform_edges",
]



def uniform_edges(lo: float, hi: float, width: float) -> np.ndarray:
    """Bin edges of width ``width`` covering ``[lo, hi]``, aligned on multiples of ``width``.

    Raises
    ------
    PPNNError
        If ``width`` is not positive or the range gives more than 100 000 bins.
    """
    if not (np.isfinite(width) and width > 0):
        raise PPNNError(f"bin width must be positive and finite, got {width!r}")
    if not (np.isfinite(lo) and np.isfinite(hi)):
        raise PPNNError(f"bin range must be finite, got ({lo!r}, {hi!r})")
    start = np.floor(lo / width) * width
    stop = np.ceil(hi / width) * width
    if stop <= start:
        stop = start + width
    n = int(round((stop - start) / width))
    if n > 100_000:
        raise PPNNError(f"bin width {width!r} over range ({lo!r}, {hi!r}) gives {n} bins (> 100000)")
    return start + width * np.arange(n + 1)


def _coverage(n_total: int, finite: np.ndarray, edges: np.ndarray) -> dict[str, int]:
    """How many values there were, how many were not finite, below and above the bins."""
    return {"n_total": int(n_total), "n_nonfinite": int(n_total - finite.size),
            "n_underflow": int(np.count_nonzero(finite < edges[0])),
            "n_overflow": int(np.count_nonzero(finite > edges[-1]))}


def histogram_with_errors(values: np.ndarray, edges: np.ndarray) -> pd.DataFrame:
    """Histogram with Poisson errors; every bin is a row (empty bins have count 0).

    Parameters
    ----------
    values : (N,) array
        Values to histogram; NaN/inf are counted in ``attrs["n_nonfinite"]``.
    edges : (B+1,) array
        Increasing bin edges.

    Returns
    -------
    DataFrame
        Columns ``bin_lo, bin_hi, bin_center, count, count_err`` (``count_err =
        sqrt(count)``).  ``attrs`` holds ``n_underflow``, ``n_overflow``,
        ``n_nonfinite`` and ``n_total``, so nothing is dropped silently.
    """
    v = np.asarray(values, dtype=np.float64).ravel()
    edges = np.asarray(edges, dtype=np.float64)
    finite = np.isfinite(v)
    vf = v[finite]
    counts, _ = np.histogram(vf, bins=edges)
    df = pd.DataFrame(
        {
            "bin_lo": edges[:-1],
            "bin_hi": edges[1:],
            "bin_center": 0.5 * (edges[:-1] + edges[1:]),
            "count": counts.astype(np.int64),
            "count_err": np.sqrt(counts.astype(np.float64)),
        }
    )
    df.attrs.update(_coverage(v.size, vf, edges))
    return df


def binned_stats(x: np.ndarray, y: np.ndarray, edges: np.ndarray) -> pd.DataFrame:
    """Mean of ``y`` in bins of ``x`` with its standard error; empty bins kept as NaN.

    Parameters
    ----------
    x, y : (N,) arrays
        Binning variable and value; pairs with a non-finite member are counted in
        ``attrs["n_nonfinite"]``.
    edges : (B+1,) array
        Increasing bin edges (``np.histogram`` convention: last bin closed).

    Returns
    -------
    DataFrame
        Columns ``bin_lo, bin_hi, bin_center, n, n_err, mean, std, sem`` with
        ``std`` the sample standard deviation (ddof=1; NaN for n < 2) and
        ``sem = std / sqrt(n)``; ``n_err = sqrt(n)`` (Poisson).  ``attrs``:
        ``n_underflow``, ``n_overflow``, ``n_nonfinite``, ``n_total``.
    """
    x = np.asarray(x, dtype=np.float64).ravel()
    y = np.asarray(y, dtype=np.float64).ravel()
    if x.shape != y.shape:
        raise PPNNError(f"binned_stats: x has shape {x.shape} but y has shape {y.shape}")
    edges = np.asarray(edges, dtype=np.float64)
    ok = np.isfinite(x) & np.isfinite(y)
    xf, yf = x[ok], y[ok]
    nb = edges.size - 1
    idx = np.searchsorted(edges, xf, side="right") - 1
    idx[xf == edges[-1]] = nb - 1
    inside = (idx >= 0) & (idx < nb)
    idx_in = idx[inside]
    yin = yf[inside]
    n = np.bincount(idx_in, minlength=nb).astype(np.float64)
    s1 = np.bincount(idx_in, weights=yin, minlength=nb)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = s1 / n
        # second pass about the bin mean for a numerically stable variance
        dev2 = np.bincount(idx_in, weights=(yin - mean[idx_in]) ** 2, minlength=nb)
        var = np.where(n > 1, dev2 / (n - 1), np.nan)
        std = np.sqrt(var)
        sem = std / np.sqrt(n)
    mean = np.where(n > 0, mean, np.nan)
    df = pd.DataFrame(
        {
            "bin_lo": edges[:-1],
            "bin_hi": edges[1:],
            "bin_center": 0.5 * (edges[:-1] + edges[1:]),
            "n": n.astype(np.int64),
            "n_err": np.sqrt(n),
            "mean": mean,
            "std": std,
            "sem": sem,
        }
    )
    df.attrs.update(_coverage(x.size, xf, edges))
    return df


def poisson_bootstrap_weights(n_tracks: int, n_boot: int, rng: np.random.Generator) -> np.ndarray:
    """Poisson(1) bootstrap weights, shape ``(n_boot, n_tracks)`` float32 (C order).

    Row ``b`` is one bootstrap replicate: track ``i`` enters it ``w[b, i]`` times.
    For large samples this is equivalent to the multinomial bootstrap, and it
    makes replicate sums additive over disjoint sets of tracks.  Drawn by
    inverse CDF from float32 uniforms (cheaper than ``rng.poisson``);
    counts above 12 (probability 1.4e-10) are capped at 12.
    """
    u = rng.random((n_boot, n_tracks), dtype=np.float32)
    return _inverse_cdf(u, POISSON1_CDF)


#: P(X <= k) of Poisson(1), k = 0..11, float32 (the inverse-CDF table of the bootstrap weights)
POISSON1_CDF = np.cumsum(np.exp(-1.0) / np.cumprod(np.r_[1.0, np.arange(1, 13)]))[:-1].astype(np.float32)


@njit(cache=True)
def _inverse_cdf(u, cdf):  # pragma: no cover - compiled
    """``searchsorted(cdf, u, side="right")`` as float32: the number of table entries <= u
    (the table is increasing), counted without branches."""
    out = np.zeros(u.shape, dtype=np.float32)
    flat_u = u.ravel()
    flat = out.ravel()
    for j in range(cdf.size):  # one pass per table entry: vectorised over the values
        c = cdf[j]
        for i in range(flat_u.size):
            flat[i] += np.float32(c <= flat_u[i])
    return out


def percentile_ci(replicates: np.ndarray, ci: float = 0.95, axis: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Percentile interval of bootstrap ``replicates`` along ``axis`` (NaN ignored)."""
    if not 0 < ci < 1:
        raise PPNNError(f"ci must be in (0, 1), got {ci!r}")
    alpha = 0.5 * (1.0 - ci)
    r = np.asarray(replicates, dtype=np.float64)
    if not np.isnan(r).any():  # fast path
        return np.quantile(r, alpha, axis=axis), np.quantile(r, 1.0 - alpha, axis=axis)
    with np.errstate(invalid="ignore"):
        if np.all(np.isnan(r)):
            shape = np.delete(np.array(r.shape), axis)
            nan = np.full(tuple(shape), np.nan)
            return nan, nan.copy()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN slices give NaN, intended
            lo = np.nanquantile(r, alpha, axis=axis)
            hi = np.nanquantile(r, 1.0 - alpha, axis=axis)
    return lo, hi
