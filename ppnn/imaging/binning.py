"""Per-bin robust statistics of proton data: median/MAD sigma cuts, then the mean of the kept protons.

As the pair cuts of RTKConsortium/PCT (``pctpaircuts``: per-pixel cuts on energy and
angle at a number of sigmas), but with robust per-bin centres and widths (median and
1.4826 x median absolute deviation), so that the nuclear tails do not widen the cut
that is meant to remove them.
"""

from __future__ import annotations

import numpy as np

__all__ = ["MAD_TO_SIGMA", "grouped_median", "robust_keep", "robust_bin_mean"]

#: sigma of a Gaussian / its median absolute deviation (1 / Phi^-1(3/4))
MAD_TO_SIGMA = 1.482602218505602


def grouped_median(index: np.ndarray, values: np.ndarray, n_bins: int) -> np.ndarray:
    """(n_bins,) median of ``values`` in each bin of ``index`` (int, 0 <= index < n_bins); NaN where empty."""
    order = np.lexsort((values, index))
    v = values[order]
    counts = np.bincount(index, minlength=n_bins)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    med = np.full(n_bins, np.nan)
    ok = counts > 0
    lo = starts[ok] + (counts[ok] - 1) // 2
    hi = starts[ok] + counts[ok] // 2
    med[ok] = 0.5 * (v[lo] + v[hi])
    return med


def robust_keep(index: np.ndarray, variables: list[np.ndarray], n_bins: int, n_sigma: float = 3.0) -> np.ndarray:
    """(N,) bool: protons within ``n_sigma`` robust sigmas of their bin's median for every variable.

    ``index`` (N,) int64 bin of each proton (all in ``[0, n_bins)``); ``variables`` list of (N,) arrays.
    A bin whose MAD is 0 (a single proton) keeps its protons.
    """
    keep = np.ones(index.shape[0], dtype=bool)
    if n_sigma <= 0 or index.size == 0:
        return keep
    for v in variables:
        v = np.asarray(v, dtype=np.float64)
        med = grouped_median(index, v, n_bins)
        dev = np.abs(v - med[index])
        sig = MAD_TO_SIGMA * grouped_median(index, dev, n_bins)
        s = sig[index]
        keep &= (dev <= n_sigma * s) | (s == 0)
    return keep


def robust_bin_mean(index: np.ndarray, values: np.ndarray, n_bins: int, *, cut_variables: list[np.ndarray] | None = None,
                    n_sigma: float = 3.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-bin mean of ``values`` after robust ``n_sigma`` cuts on ``values`` and ``cut_variables``.

    Parameters
    ----------
    index : (N,) int
        Bin of each proton; entries outside ``[0, n_bins)`` are ignored.
    values : (N,) float
        The quantity averaged (WEPL, mm).
    n_bins : int
    cut_variables : list of (N,) arrays, optional
        Further variables cut per bin (exit-angle changes, rad).
    n_sigma : float
        Cut width in robust sigmas (0: no cut).

    Returns
    -------
    (mean, count, std) : (n_bins,) each; NaN mean/std where a bin kept no proton.
    """
    index = np.asarray(index, dtype=np.int64)
    values = np.asarray(values, dtype=np.float64)
    inside = (index >= 0) & (index < n_bins)
    idx = index[inside]
    val = values[inside]
    keep = robust_keep(idx, [val, *[np.asarray(c)[inside] for c in (cut_variables or [])]], n_bins, n_sigma)
    idx, val = idx[keep], val[keep]
    cnt = np.bincount(idx, minlength=n_bins).astype(np.float64)
    s1 = np.bincount(idx, weights=val, minlength=n_bins)
    s2 = np.bincount(idx, weights=val * val, minlength=n_bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(cnt > 0, s1 / cnt, np.nan)
        var = np.where(cnt > 1, (s2 - cnt * mean * mean) / np.maximum(cnt - 1, 1), np.nan)
    return mean, cnt, np.sqrt(np.maximum(var, 0.0))
