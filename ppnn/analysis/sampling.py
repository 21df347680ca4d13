"""Seeded uniform subsampling of what is drawn (display only, never analysis: the tables keep every row)."""

from __future__ import annotations

import numpy as np

__all__ = ["subsample_indices"]


def subsample_indices(n: int, max_points: int, seed: int = 0) -> np.ndarray:
    """Sorted indices of at most ``max_points`` of ``n`` items, uniformly without replacement.

    Returns ``arange(n)`` when ``n <= max_points``. Seeded, so a re-render shows
    the same points.
    """
    if n < 0 or max_points < 1:
        raise ValueError(f"subsample_indices: expected n >= 0 and max_points >= 1, found {n}, {max_points}")
    if n <= max_points:
        return np.arange(n)
    rng = np.random.default_rng(seed)
    return np.sort(rng.choice(n, size=max_points, replace=False))
