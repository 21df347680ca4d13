"""Sigma cuts: fraction kept for Gaussians, the score, and the definitions of the RMSE."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ppnn.core.errors import PPNNError
from ppnn.eval.cuts import CUT_VARIABLES, SigmaCut, cut_deviations, cut_label
from ppnn.eval.metrics import per_track_rmse, rmse_per_depth, squared_error_per_track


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
    keep = SigmaCut.fit_tracks(t).mask(k, cut_deviations(t))
    expect = math.erf(k / math.sqrt(2)) ** 3
    assert keep.mean() == pytest.approx(expect, abs=0.005)


def test_mask_is_every_variable_within_k_sigma_and_score_is_their_max():
    t = gaussian_tracks(1000, 3)
    dev = cut_deviations(t)
    cut = SigmaCut.fit_tracks(t)
    assert cut.mask(None, dev).all() and list(cut.fits) == list(CUT_VARIABLES)
    f = cut.fits
    manual = ((np.abs(t["energy_out_MeV"] - f["energy_out_MeV"].mu) <= f["energy_out_MeV"].sigma)
              & (np.abs(t["theta_out_rad"] - f["dtheta_rad"].mu) <= f["dtheta_rad"].sigma)
              & (np.abs(t["phi_out_rad"] - f["dphi_rad"].mu) <= f["dphi_rad"].sigma))
    assert np.array_equal(cut.mask(1.0, dev), manual)
    s = np.max([np.abs(dev[v] - f[v].mu) / f[v].sigma for v in CUT_VARIABLES], axis=0)
    assert np.allclose(cut.score(dev), s, rtol=1e-6)
    dev["dphi_rad"][0] = np.nan
    assert cut.score(dev)[0] == np.inf and not cut.mask(3.0, dev)[0]
    with pytest.raises(PPNNError, match="positive number of sigmas"):
        cut.mask(-1.0, dev)
    with pytest.raises(PPNNError, match="missing field"):
        cut_deviations({"energy_out_MeV": np.zeros(3)})
    with pytest.raises(PPNNError, match="unknown variables"):
        SigmaCut({"dx_mm": f["dtheta_rad"]})
    assert cut_label(None) == "no cut" and cut_label(2.0) == "2 sigma"


def test_rmse_definitions_on_constant_offsets():
    rng = np.random.default_rng(4)
    tx, ty = rng.normal(0, 3, (500, 11)), rng.normal(0, 3, (500, 11))
    r = rmse_per_depth(tx + 0.3, ty - 0.4, tx, ty)
    assert r == pytest.approx(np.full(11, math.sqrt((0.09 + 0.16) / 2)), rel=1e-12)
    assert squared_error_per_track(tx + 0.3, ty - 0.4, tx, ty) == pytest.approx(np.full((500, 11), 0.125))
    assert per_track_rmse(tx - 0.7, tx) == pytest.approx(np.full(500, 0.7), rel=1e-12)
    with pytest.raises(PPNNError, match="equal"):
        per_track_rmse(tx[:, :5], tx)
    with pytest.raises(PPNNError, match="no tracks"):
        rmse_per_depth(tx[:0], ty[:0], tx[:0], ty[:0])
