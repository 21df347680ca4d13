"""Statistics helpers (histograms, binned statistics, bootstrap) against analytic expectations."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from ppnn.eval.stats import (
    binned_stats,
    histogram_with_errors,
    percentile_ci,
    poisson_bootstrap_weights,
    uniform_edges,
)
from ppnn.core.errors import PPNNError


def test_histogram_keeps_every_bin_and_counts_what_falls_out():
    v = np.array([-5.0, 0.1, 0.2, 2.5, np.nan, np.inf, 9.0])
    h = histogram_with_errors(v, np.array([0.0, 1.0, 2.0, 3.0]))
    assert h["count"].tolist() == [2, 0, 1]
    assert np.allclose(h["count_err"], np.sqrt([2, 0, 1]))
    assert h.attrs["n_underflow"] == 1 and h.attrs["n_overflow"] == 1 and h.attrs["n_nonfinite"] == 2
    assert h["count"].sum() + 1 + 1 + 2 == v.size


def test_binned_stats_against_pandas_and_empty_bins_are_nan_rows():
    rng = np.random.default_rng(3)
    x = rng.uniform(0, 10, 5000)
    x = x[(x < 4) | (x > 5)]  # bin [4, 5) empty
    y = rng.normal(x, 1.0)
    edges = np.arange(0.0, 11.0, 1.0)
    b = binned_stats(x, y, edges)
    assert len(b) == 10
    empty = b[b["bin_lo"] == 4.0].iloc[0]
    assert empty["n"] == 0 and np.isnan(empty["mean"]) and np.isnan(empty["sem"])
    g = pd.DataFrame({"b": np.floor(x), "y": y}).groupby("b")["y"]
    for lo, mean, std, n in zip(g.mean().index, g.mean(), g.std(), g.count()):
        row = b[b["bin_lo"] == lo].iloc[0]
        assert row["n"] == n
        assert row["mean"] == pytest.approx(mean, rel=1e-12)
        assert row["sem"] == pytest.approx(std / np.sqrt(n), rel=1e-10)


def test_uniform_edges_aligned_and_validated():
    e = uniform_edges(-2.3, 3.1, 1.0)
    assert e[0] == -3.0 and e[-1] == 4.0 and np.allclose(np.diff(e), 1.0)
    with pytest.raises(PPNNError, match="bin width"):
        uniform_edges(0, 1, 0.0)


def test_poisson_weights_have_poisson_moments():
    w = poisson_bootstrap_weights(400_000, 2, np.random.default_rng(4))
    assert w.shape == (2, 400_000) and w.dtype == np.float32
    assert abs(w.mean() - 1.0) < 0.01 and abs(w.var() - 1.0) < 0.02
    assert abs(np.mean(w == 0) - np.exp(-1.0)) < 0.005


def test_percentile_ci_of_normal_replicates():
    r = np.random.default_rng(5).normal(10.0, 1.0, (20_000, 3))
    lo, hi = percentile_ci(r, 0.95)
    assert np.allclose(lo, 10 - 1.96, atol=0.05) and np.allclose(hi, 10 + 1.96, atol=0.05)
