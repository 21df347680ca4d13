"""The four cut definitions (core/rms sigma x all/study variables) against independent numpy
computations on synthetic tracks with nuclear kinks, and core/all against the numbers of the
evaluation before the definitions existed."""

from __future__ import annotations

import numpy as np
import pytest

from ppnn.core.errors import PPNNError
from ppnn.eval.cuts import ALL_CUT_DEFINITIONS, DEFAULT_CUT, CutDefinition, SigmaCut, cut_deviations
from ppnn.eval.binned_sums import bootstrap_weights
from ppnn.eval.evaluation import evaluate_cut_definitions, evaluate_trackset
from ppnn.reco.pipeline import predict_xy
from ppnn.reco.registry import make_estimator
from ppnn.sim.synthetic import make_synthetic_trackset

N_BOOT = 16


@pytest.fixture(scope="module")
def ts():
    return make_synthetic_trackset(6000, n_planes=41, seed=5, nuclear_fraction=0.2)


@pytest.fixture(scope="module")
def ests(ts):
    return {"slp": make_estimator("slp", ts.z_mm), "csp": make_estimator("csp", ts.z_mm, energy_MeV=200.0)}


@pytest.fixture(scope="module")
def evs(ts, ests):
    return evaluate_cut_definitions(ts, ests, ALL_CUT_DEFINITIONS, seed=3, n_boot=N_BOOT, chunk=2500)


def _numpy_fit(v: np.ndarray, sigma: str, core_fit) -> tuple[float, float]:
    """rms: numpy mean and standard deviation; core: the evaluation's fit (tested in test_core_gaussian)."""
    v = np.asarray(v, np.float64)
    return (float(v.mean()), float(v.std(ddof=1))) if sigma == "rms" else (core_fit.mu, core_fit.sigma)


def _numpy_kept(ts, ev, d: CutDefinition, k: float) -> tuple[np.ndarray, np.ndarray]:
    """Kept x and y projections, from the definitions written out with numpy."""
    e = np.asarray(ts.energy_out_MeV, np.float32).astype(np.float64)  # the evaluation keeps float32 deviations
    dth = (np.asarray(ts.theta_out_rad, np.float64) - ts.theta_in_rad).astype(np.float32).astype(np.float64)
    dph = (np.asarray(ts.phi_out_rad, np.float64) - ts.phi_in_rad).astype(np.float32).astype(np.float64)
    within = {}
    for name, v in (("energy_out_MeV", e), ("dtheta_rad", dth), ("dphi_rad", dph)):
        mu, s = _numpy_fit(v, d.sigma, ev.fits[name])
        assert (mu, s) == pytest.approx((ev.fits[name].mu, ev.fits[name].sigma), rel=1e-9, abs=1e-12)
        within[name] = np.abs(v - mu) <= k * s * (1 + 1e-7)
    if d.variables == "study":
        return within["energy_out_MeV"] & within["dtheta_rad"], within["energy_out_MeV"] & within["dphi_rad"]
    both = within["energy_out_MeV"] & within["dtheta_rad"] & within["dphi_rad"]
    return both, both


@pytest.mark.parametrize("d", ALL_CUT_DEFINITIONS, ids=lambda d: d.key)
@pytest.mark.parametrize("k", [1.0, 2.0, 3.0])
def test_definitions_match_numpy_kept_sets_and_pooled_rmse(ts, ests, evs, d, k):
    ev = evs[d]
    kx, ky = _numpy_kept(ts, ev, d, k)
    assert np.array_equal(ev.kept_mask(k, "x"), kx) and np.array_equal(ev.kept_mask(k, "y"), ky)
    assert np.array_equal(ev.kept_mask(k), kx & ky)
    assert ev.fraction_kept(k) == pytest.approx((kx.sum() + ky.sum()) / (2 * ts.n_tracks), abs=1e-12)
    w = bootstrap_weights(3, 0, ts.n_tracks, N_BOOT).astype(np.float64)  # (B, N)
    frac_reps = (w @ kx + w @ ky) / (2 * w.sum(axis=1))
    assert np.allclose(ev.fraction_kept_replicates(k), frac_reps, rtol=1e-9)
    for m, est in ests.items():
        px, py = predict_xy(est, {f: getattr(ts, f) for f in ("x_mm", "y_mm", "theta_in_rad", "theta_out_rad",
                                                               "phi_in_rad", "phi_out_rad", "energy_in_MeV",
                                                               "energy_out_MeV")})
        sx, sy = (np.asarray(px, np.float64) - ts.x_mm) ** 2, (np.asarray(py, np.float64) - ts.y_mm) ** 2
        # the study's pooling: the kept x samples and the kept y samples together
        expect = np.sqrt((sx[kx].sum(axis=0) + sy[ky].sum(axis=0)) / (kx.sum() + ky.sum()))
        r, lo, hi, reps = ev.rmse_curve(m, k)
        assert np.allclose(r, expect, rtol=1e-10, atol=1e-12)
        rep_expect = np.sqrt((w @ (sx * kx[:, None]) + w @ (sy * ky[:, None]))
                             / (w @ kx + w @ ky)[:, None])
        assert np.allclose(reps, rep_expect, rtol=2e-5, atol=1e-6)
        assert np.all(lo <= r + 1e-9) and np.all(r <= hi + 1e-9)


def test_definitions_differ_as_they_should(ts, evs):
    core_all, rms_all = evs[CutDefinition("core", "all")], evs[CutDefinition("rms", "all")]
    core_study = evs[CutDefinition("core", "study")]
    # nuclear events inflate the rms sigma (exit energies 0.4-0.9 of the nominal, angle kinks):
    # an rms cut keeps more than a core cut
    assert rms_all.fits["energy_out_MeV"].sigma > 4 * core_all.fits["energy_out_MeV"].sigma
    assert rms_all.fits["dtheta_rad"].sigma > 1.05 * core_all.fits["dtheta_rad"].sigma
    assert rms_all.fraction_kept(1.0) > core_all.fraction_kept(1.0) + 0.1
    # two variables per projection keep more than three, and x and y are cut differently
    assert core_study.fraction_kept(1.0) > core_all.fraction_kept(1.0) + 0.05
    assert not np.array_equal(core_study.kept_mask(1.0, "x"), core_study.kept_mask(1.0, "y"))
    assert core_study.n_groups == 2 and core_all.n_groups == 1
    assert core_study.meta["cut_variables"] == {"x": ["energy_out_MeV", "dtheta_rad"],
                                                "y": ["energy_out_MeV", "dphi_rad"]}
    # one reconstruction: the per-track errors are shared, the scores are the definitions'
    assert core_study.rmse_x["slp"] is core_all.rmse_x["slp"]
    assert np.array_equal(core_study.score, core_all.score)


def test_sigma_cut_scores_per_projection():
    t = make_synthetic_trackset(3000, n_planes=11, seed=9, nuclear_fraction=0.3)
    dev = cut_deviations(t)
    cut = SigmaCut.fit(dev, CutDefinition("rms", "study"))
    f = cut.fits
    assert f["dtheta_rad"].method == "rms" and f["dtheta_rad"].sigma == pytest.approx(np.std(dev["dtheta_rad"], ddof=1))
    sx = np.maximum(np.abs(dev["energy_out_MeV"] - f["energy_out_MeV"].mu) / f["energy_out_MeV"].sigma,
                    np.abs(dev["dtheta_rad"] - f["dtheta_rad"].mu) / f["dtheta_rad"].sigma)
    assert np.allclose(cut.score(dev, "x"), sx, rtol=1e-6)
    assert np.array_equal(cut.projection_scores(dev)[0], cut.score(dev, "x"))
    assert np.array_equal(cut.mask(2.0, dev, "y"), cut.score(dev, "y") <= 2.0)
    assert np.allclose(cut.score(dev), np.maximum(cut.score(dev, "x"), cut.score(dev, "y")))
    assert SigmaCut.fit(dev).projection_scores(dev).shape == (1, 3000)
    with pytest.raises(PPNNError, match="cut sigma"):
        CutDefinition("mad", "all")
    with pytest.raises(PPNNError, match="cut variables"):
        CutDefinition("core", "energy")
    assert CutDefinition.from_key("rms/study") == CutDefinition("rms", "study")
    with pytest.raises(PPNNError, match="sigma/variables"):
        CutDefinition.from_key("rms")
    with pytest.raises(PPNNError, match="no fit of any y variable"):
        SigmaCut({"dtheta_rad": f["dtheta_rad"]}, CutDefinition("core", "study"))


# Numbers of the evaluation before the cut definitions existed (git 9dbc2c0, same inputs: slp and
# csp on make_synthetic_trackset(6000, n_planes=41, seed=5, nuclear_fraction=0.2), bootstrap seed 3,
# 16 replicates, chunks of 2500): fraction kept and RMSE at planes 5, 20, 35 as float.hex, exact;
# the 95 % band at plane 20 (float32 matrix products) to 1e-6.
PREVIOUS = {
    "slp|None": ("0x1.0000000000000p+0", ("0x1.f94118a37f610p-2", "0x1.36b01741771afp+0", "0x1.33b29bb325ffep-1"),
                 1.2036623593223639, 1.2308841905182393),
    "slp|1.0": ("0x1.20f04c756b2dcp-2", ("0x1.34a503a2ba20ep-2", "0x1.80c5270df6973p-1", "0x1.7619a2b06b8d3p-2"),
                0.7370063538687094, 0.7607373969924025),
    "slp|1.7": ("0x1.481b4e81b4e82p-1", ("0x1.72a74fd00bbb9p-2", "0x1.d2e22038d53c7p-1", "0x1.dd4b7c76828eap-2"),
                0.8977202924403788, 0.9240825886886184),
    "slp|3.0": ("0x1.9bd194237fa8ap-1", ("0x1.9c36061cc85b8p-2", "0x1.0655173027a7dp+0", "0x1.0dedf5ff3f51ap-1"),
                1.015197072689629, 1.0367862055673567),
    "csp|None": ("0x1.0000000000000p+0", ("0x1.2ebc76c8befd3p-3", "0x1.4142f8a4e7bd6p-1", "0x1.de6ca76260050p-3"),
                 0.616596907915438, 0.637710074455521),
    "csp|1.0": ("0x1.20f04c756b2dcp-2", ("0x1.e84e5d895cf51p-4", "0x1.0cf5af3b82e13p-1", "0x1.aacbb36c2c73ep-3"),
                0.510622843080192, 0.5340111031343493),
    "csp|1.7": ("0x1.481b4e81b4e82p-1", ("0x1.e73e1596e6cafp-4", "0x1.0a53558401580p-1", "0x1.ad13245b09794p-3"),
                0.5164600765575408, 0.5252627342556433),
    "csp|3.0": ("0x1.9bd194237fa8ap-1", ("0x1.e811dc7d0c4f8p-4", "0x1.0ab7e6ac5ea66p-1", "0x1.ad6ebae749d3cp-3"),
                0.513384687538488, 0.5265000215413038),
}


def test_core_all_reproduces_the_previous_evaluation_exactly(ts, ests, evs):
    default = evaluate_trackset(ts, ests, seed=3, n_boot=N_BOOT, chunk=2500)  # no cut argument: core/all
    assert default.cut == DEFAULT_CUT == CutDefinition("core", "all")
    for ev in (default, evs[DEFAULT_CUT]):  # alone, and built beside the three other definitions
        for key, (frac, rmse, lo20, hi20) in PREVIOUS.items():
            m, k = key.split("|")
            k = None if k == "None" else float(k)
            r, lo, hi, _ = ev.rmse_curve(m, k)
            assert float(ev.fraction_kept(k)).hex() == frac
            assert tuple(float(r[j]).hex() for j in (5, 20, 35)) == rmse
            assert (lo[20], hi[20]) == pytest.approx((lo20, hi20), rel=1e-6)
    assert default.fits["dtheta_rad"].sigma == pytest.approx(0.04099675184242332, rel=1e-12)
