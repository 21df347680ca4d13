"""Sigma cuts, RMSE per depth and bootstrap CIs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ppnn.eval.cuts import SigmaCut, sigma_cut_mask
from ppnn.core.errors import PPNNError
from ppnn.eval.metrics import RMSEAccumulator, bootstrap_rmse_ci, per_track_rmse, rmse_per_depth


def gaussian_tracks(n: int, seed: int):
    rng = np.random.default_rng(seed)
    return {
        "energy_out_MeV": rng.normal(87.0, 2.0, n),
        "theta_in_rad": np.zeros(n), "theta_out_rad": rng.normal(0.0, 0.038, n),
        "phi_in_rad": np.zeros(n), "phi_out_rad": rng.normal(0.0, 0.038, n),
    }


@pytest.mark.parametrize("k", [1.0, 2.0, 3.0])
def test_sigma_cut_fraction_for_independent_gaussians(k):
    t = gaussian_tracks(200_000, 2)
    keep = sigma_cut_mask(t, k)
    expect = math.erf(k / math.sqrt(2)) ** 3
    assert keep.mean() == pytest.approx(expect, abs=0.005)


def test_sigma_cut_none_keeps_all_and_mask_logic():
    t = gaussian_tracks(1000, 3)
    assert sigma_cut_mask(t, None).all()
    cut = SigmaCut.fit_tracks(t)
    keep = cut.mask_tracks(1.0, t)
    f = cut.fits
    manual = ((np.abs(t["energy_out_MeV"] - f["energy_out_MeV"].mu) <= f["energy_out_MeV"].sigma)
              & (np.abs(t["theta_out_rad"] - f["dtheta_rad"].mu) <= f["dtheta_rad"].sigma)
              & (np.abs(t["phi_out_rad"] - f["dphi_rad"].mu) <= f["dphi_rad"].sigma))
    assert np.array_equal(keep, manual)
    with pytest.raises(PPNNError, match="positive number of sigmas"):
        cut.mask_tracks(-1.0, t)


def test_rmse_of_constant_offsets_is_exact():
    rng = np.random.default_rng(4)
    tx, ty = rng.normal(0, 3, (500, 11)), rng.normal(0, 3, (500, 11))
    r = rmse_per_depth(tx + 0.3, ty - 0.4, tx, ty)
    assert r == pytest.approx(np.full(11, math.sqrt((0.09 + 0.16) / 2)), rel=1e-12)
    assert per_track_rmse(tx - 0.7, tx) == pytest.approx(np.full(500, 0.7), rel=1e-12)
    res = bootstrap_rmse_ci(tx + 0.3, ty - 0.4, tx, ty, n_boot=20)
    assert res.rmse_mm == pytest.approx(r, rel=1e-12)
    assert res.mean_rmse_mm == pytest.approx(math.sqrt(0.125), rel=1e-12)
    assert np.allclose(res.ci_low_mm, r) and np.allclose(res.ci_high_mm, r)   # no spread


def test_bootstrap_ci_covers_the_true_rmse():
    # errors N(0, 1) in x and y: true RMSE 1 at every plane; 95 % intervals should cover ~95 %
    rng = np.random.default_rng(5)
    hits = []
    for i in range(120):
        e = rng.normal(0, 1, (600, 2, 4))
        z = np.zeros((600, 4))
        res = bootstrap_rmse_ci(e[:, 0], e[:, 1], z, z, n_boot=200, seed=i, n_groups=256)
        hits.append((res.ci_low_mm[1] <= 1.0 <= res.ci_high_mm[1]))
    assert 0.88 <= np.mean(hits) <= 0.995


def test_bootstrap_independent_of_chunking_and_shared_seed():
    rng = np.random.default_rng(6)
    px, py = rng.normal(0, 1, (5000, 5)), rng.normal(0, 1, (5000, 5))
    z = np.zeros((5000, 5))
    a = bootstrap_rmse_ci(px, py, z, z, seed=3, chunk_size=777)
    b = bootstrap_rmse_ci(px, py, z, z, seed=3, chunk_size=5000)
    assert np.allclose(a.ci_low_mm, b.ci_low_mm, rtol=1e-12) and np.allclose(a.ci_high_mm, b.ci_high_mm)
    acc = RMSEAccumulator(5, 10, 0)
    with pytest.raises(PPNNError, match="no tracks"):
        acc.result()
