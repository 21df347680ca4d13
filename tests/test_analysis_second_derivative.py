"""Second-derivative tables: the vectorised pass against an independent per-group computation."""

from __future__ import annotations

import numpy as np
import pytest

from ppnn.analysis.second_derivative import second_derivative, second_derivative_tables


def test_second_difference_is_exact_for_a_parabola_on_a_non_uniform_grid():
    z = np.array([0.0, 0.5, 1.7, 3.0, 3.2, 6.0])
    x = np.stack([0.3 * z**2 - z + 2.0, -1.25 * z**2])
    assert np.allclose(second_derivative(z, x), [[0.6] * 4, [-2.5] * 4], atol=1e-12)


@pytest.mark.parametrize("chunk", [7, 4096])
def test_tables_equal_numpy_histograms_per_group(chunk):
    rng = np.random.default_rng(5)
    n, z = 3000, np.linspace(0.0, 200.0, 201)
    x = np.cumsum(np.cumsum(rng.normal(0, 0.002, (n, z.size)), axis=1), axis=1).astype(np.float32)
    groups = rng.integers(-1, 4, n)
    d2, zmax = second_derivative_tables(z, x, groups, n_bins=50, value_range=(-0.004, 0.004),
                                        depth_bin_mm=5.0, chunk=chunk)
    # independent: the uniform-grid formula in float64 and numpy.histogram per group
    xx = x.astype(np.float64)
    ref = xx[:, 2:] - 2.0 * xx[:, 1:-1] + xx[:, :-2]
    edges = np.linspace(-0.004, 0.004, 51)
    outside = 0
    for k in range(4):
        vals = ref[groups == k]
        counts, _ = np.histogram(vals, bins=edges)
        got = d2[d2["group"] == f"Q{k + 1}"]["count"].to_numpy()
        # a value within rounding of an edge may fall on either side: at most a few moves
        assert np.abs(got - counts).sum() <= 4 and got.sum() == counts.sum()
        assert np.allclose(d2[d2["group"] == f"Q{k + 1}"]["fraction"].sum(), counts.sum() / vals.size)
        outside += vals.size - counts.sum()
        zm = z[1:-1][np.argmax(np.abs(ref[groups == k]), axis=1)]
        zc, _ = np.histogram(zm, bins=np.arange(0.0, 205.0, 5.0))
        assert np.array_equal(zmax[zmax["group"] == f"Q{k + 1}"]["count"].to_numpy(), zc)
    assert d2.attrs["n_outside"] == outside
