"""The one Gaussian fit (core and rms) against known distributions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ppnn.core.errors import PPNNError
from ppnn.core.gaussian import fit_core_gaussian, fit_gaussian, fit_rms_gaussian


def test_core_fit_pure_gaussian_and_errors():
    rng = np.random.default_rng(0)
    fits = [fit_core_gaussian(rng.normal(3.0, 2.0, 4000)) for _ in range(200)]
    mu = np.array([f.mu for f in fits])
    sig = np.array([f.sigma for f in fits])
    assert abs(mu.mean() - 3.0) < 4 * mu.std() / math.sqrt(200)
    assert abs(sig.mean() - 2.0) < 0.01
    # the quoted uncertainties match the scatter of repeated fits (within 15 %)
    assert np.mean([f.mu_err for f in fits]) == pytest.approx(mu.std(), rel=0.15)
    assert np.mean([f.sigma_err for f in fits]) == pytest.approx(sig.std(), rel=0.15)


def test_core_fit_ignores_an_exponential_tail():
    rng = np.random.default_rng(1)
    core = rng.normal(0.0, 1.0, 200_000)
    tail = rng.laplace(0.0, 4.0, 10_000)          # 5 % exponential tail, 4x wider
    v = np.concatenate([core, tail])
    f = fit_core_gaussian(v)
    assert f.sigma == pytest.approx(1.0, rel=0.03)
    assert abs(f.mu) < 0.01
    assert np.std(v) > 1.3                           # a plain std would be far off


def test_core_fit_errors():
    with pytest.raises(PPNNError, match="at least 10 finite values"):
        fit_core_gaussian(np.array([1.0, 2.0, np.nan]))


def test_rms_fit_includes_the_tails_and_core_fit_does_not():
    rng = np.random.default_rng(2)
    v = np.concatenate([rng.normal(0.0, 1.0, 100_000), rng.laplace(0.0, 6.0, 5_000)])
    rms, core = fit_gaussian(v, "rms"), fit_gaussian(v, "core")
    assert rms.method == "rms" and core.method == "core"
    assert rms.sigma == pytest.approx(np.std(v, ddof=1), rel=1e-12)   # independent: numpy
    assert rms.sigma > 1.5 and core.sigma == pytest.approx(1.0, rel=0.03)
    assert rms.sigma_err == pytest.approx(rms.sigma / math.sqrt(2 * (v.size - 1)))
    with pytest.raises(PPNNError, match="sigma definition"):
        fit_gaussian(v, "fwhm")


def test_counts_per_bin_integrates_to_the_gaussian_population():
    rng = np.random.default_rng(3)
    v = rng.normal(2.0, 0.5, 50_000)
    for f in (fit_core_gaussian(v), fit_rms_gaussian(v)):
        edges = np.linspace(-2.0, 6.0, 401)
        centers = 0.5 * (edges[1:] + edges[:-1])
        drawn = f.counts_per_bin(centers, edges[1] - edges[0]).sum()
        assert drawn == pytest.approx(v.size, rel=0.02)
        # and it matches the histogram at the peak within Poisson noise
        counts, _ = np.histogram(v, edges)
        peak = np.argmax(counts)
        assert abs(f.counts_per_bin(centers[peak], edges[1] - edges[0]) - counts[peak]) < 5 * np.sqrt(counts[peak])


def test_fraction_outside_matches_the_normal_tail():
    rng = np.random.default_rng(4)
    v = rng.normal(0.0, 1.0, 400_000)
    f = fit_core_gaussian(v)
    for k in (1.0, 2.0, 3.0):
        assert f.fraction_outside(v, k) == pytest.approx(math.erfc(k / math.sqrt(2)), rel=0.05)
