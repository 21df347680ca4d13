"""The fluence series of one CT scan and the equal-dose study built on it.

Checked against independent computations: the full-count image of a series is the image
``make_ct_multi`` makes of the same scan (same protons, same policy); the oracle policy drops
exactly the Monte Carlo's nuclear protons; the resolution rule (Gaussian blurs add in quadrature)
on an image blurred by a known amount; the needed dose of a pure counting-noise law; the paired
dose change of two synthetic estimators of known noise and blur.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy import ndimage

from ppnn.analysis.dose_study import answer_sentence, dose_study_summary, needed_dose, read_dose_results
from ppnn.cli.main import main
from ppnn.core.errors import PhysicsConfigError, PPNNError
from ppnn.imaging.ct import CTConfig, make_ct_multi
from ppnn.imaging.dose_series import DoseSeriesConfig, default_counts, make_dose_series
from ppnn.imaging.fom import (gaussian_mtf10_lp_cm, insert_edge_sigma_mm, roi_noise_percent,
                              sigma_for_mtf10_mm)
from ppnn.imaging.policies import ProtonBlock, proton_weights
from ppnn.imaging.wepl import true_rsp_map
from ppnn.sim.voxel_phantom import load_phantom, rasterise


@pytest.fixture(scope="module")
def small_series():
    ct = CTConfig(phantom="ctp404", n_protons=24_000, n_angles=12, seed=7, pixel_mm=1.0)
    cfg = DoseSeriesConfig(ct, methods=("mlp", "true"), policies=("sigma-3", "oracle"), counts=(6000, 12_000, 24_000))
    return ct, cfg, make_dose_series(cfg, keep_images=True)


def test_full_count_image_is_the_ct_of_the_same_scan(small_series) -> None:
    ct, cfg, res = small_series
    ref = make_ct_multi(ct, ["mlp", "true"])
    for m in ("mlp", "true"):
        np.testing.assert_array_equal(res["images"][m, "sigma-3"], ref[m].rsp)
        full = next(p for p in res["points"] if (p["method"], p["policy"], p["protons"]) == (m, "sigma-3", 24_000))
        assert full["protons_kept"] == ref[m].meta["protons_kept"]
    np.testing.assert_array_equal(res["rsp_true"], ref["mlp"].rsp_true)
    assert res["dose_mean_mGy"] == pytest.approx(ref["mlp"].meta["dose_mean_mGy"], rel=1e-12)


def test_nested_subsets_keep_more_with_more_protons_and_dose_scales(small_series) -> None:
    _ct, cfg, res = small_series
    for m in cfg.methods:
        for p in cfg.policies:
            pts = sorted((q for q in res["points"] if q["method"] == m and q["policy"] == p), key=lambda q: q["protons"])
            kept = [q["protons_kept"] for q in pts]
            assert kept == sorted(kept) and kept[0] < kept[-1]
            # a random subset of n / N keeps about that share of the full count's protons (binomial, 5 sigma)
            n0, n_full = pts[0]["protons"], pts[-1]["protons"]
            f = n0 / n_full
            assert abs(kept[0] - f * kept[-1]) < 5 * math.sqrt(kept[-1] * f * (1 - f)) + 0.05 * kept[0]
            assert [q["dose_mean_mGy"] / res["dose_mean_mGy"] for q in pts] == pytest.approx(
                [q["protons"] / n_full for q in pts], rel=1e-12)
            # smoothing lowers the noise and widens the edge
            assert pts[-1]["noise_percent"][-1] < 0.6 * pts[-1]["noise_percent"][0]
            assert pts[-1]["edge_sigma_mm"][-1] > pts[-1]["edge_sigma_mm"][0]


def test_series_is_reproducible_and_json(small_series) -> None:
    _ct, cfg, res = small_series
    again = make_dose_series(cfg)
    assert json.dumps(again["points"]) == json.dumps(res["points"])


def test_oracle_policy_drops_exactly_the_nuclear_protons() -> None:
    nuc = np.array([True, False, False, True, False])
    w = np.arange(5.0)
    block = ProtonBlock(w, [w], np.zeros(5, np.int64), 1, None, nuc)
    np.testing.assert_array_equal(proton_weights("oracle", block), [0, 1, 1, 0, 1])
    with pytest.raises(PPNNError, match="nuclear"):
        proton_weights("oracle", ProtonBlock(w, [w], np.zeros(5, np.int64), 1))


def test_noise_roi_and_mtf_sigma_inverse() -> None:
    for f in (2.0, 5.0, 9.75):
        assert gaussian_mtf10_lp_cm(sigma_for_mtf10_mm(f)) == pytest.approx(f, rel=1e-12)
    rng = np.random.default_rng(3)
    x = z = np.arange(-20, 20.5, 0.5)
    truth = np.ones((x.size, x.size))
    img = 1.0 + 0.02 * rng.standard_normal(truth.shape)
    zz, xx = np.meshgrid(z, x, indexing="ij")
    roi = xx**2 + zz**2 < 10.0**2
    assert roi_noise_percent(img, truth, x, z, (0.0, 0.0), 10.0) == pytest.approx(
        100 * img[roi].std(ddof=1) / img[roi].mean(), rel=1e-12)
    truth[40, 40] = 1.5
    with pytest.raises(PPNNError, match="not uniform"):
        roi_noise_percent(img, truth, x, z, (0.0, 0.0), 10.0)


def test_gaussian_blurs_add_in_quadrature_on_the_bone_insert() -> None:
    """The matched-resolution rule: an edge of blur a smoothed by s fits sqrt(a^2 + s^2)."""
    ph = load_phantom("ctp404")
    px = 0.25
    edges = np.arange(-80, 80 + px / 2, px)
    truth = true_rsp_map(rasterise(ph), edges, 100 + edges, energy_MeV=150.0)
    c = 0.5 * (edges[1:] + edges[:-1])
    a = 0.5
    blurred = ndimage.gaussian_filter(truth, a / px)
    assert insert_edge_sigma_mm(blurred, c, 100 + c, ph, "G4_BONE_CORTICAL_ICRP") == pytest.approx(a, abs=0.03)
    for s in (0.3, 0.6):
        both = ndimage.gaussian_filter(blurred, s / px)
        assert insert_edge_sigma_mm(both, c, 100 + c, ph, "G4_BONE_CORTICAL_ICRP") == pytest.approx(
            math.hypot(a, s), abs=0.03)


def test_needed_dose_of_counting_noise() -> None:
    d = np.array([0.1, 0.2, 0.4, 0.8])
    r = needed_dose(d, 3.0 / np.sqrt(d), 1.0)
    assert r["exponent"] == pytest.approx(-0.5, abs=1e-12)
    assert r["dose_mGy"] == pytest.approx(9.0, rel=1e-10)
    assert r["extrapolated"] is True
    assert needed_dose(d, 3.0 / np.sqrt(d), 6.0)["extrapolated"] is False


def _synthetic_series(seed: int, sigma_by_method: dict, k_by_method: dict) -> dict:
    """A series whose noise is k / sqrt(dose) / (1 + s) and whose edge blur is hypot(sigma, s)."""
    smooth = [0.0, 0.2, 0.4, 0.6, 0.8]
    counts = [100_000, 200_000, 400_000]
    pts = []
    for m, sig in sigma_by_method.items():
        for n in counts:
            dose = 0.5 * n / counts[-1]
            pts.append({"method": m, "policy": "sigma-3", "protons": n, "protons_kept": n // 2, "dose_mean_mGy": dose,
                        "noise_percent": [k_by_method[m] * (1 + 0.01 * seed) / math.sqrt(dose) / (1 + s) for s in smooth],
                        "edge_sigma_mm": [math.hypot(sig, s) for s in smooth], "mean_abs_rsp_error_percent": 0.2})
    return {"seed": seed, "methods": list(sigma_by_method), "policies": ["sigma-3"], "smoothing_mm": smooth,
            "points": pts}


def test_summary_matches_the_analytic_dose_ratio() -> None:
    sig = {"mlp": 0.55, "ppnn": 0.45, "true": 0.8}
    k = {"mlp": 2.0, "ppnn": 2.0, "true": 2.0}
    series = [_synthetic_series(s, sig, k) for s in (1, 2, 3)]
    summ = dose_study_summary(series)
    sf = sigma_for_mtf10_mm(5.0)
    rows = {r["method"]: r for r in summ["rows"]}

    def need(s):  # noise k / sqrt(D) / (1 + s) at s = sqrt(sf^2 - s^2), piecewise linear in s between grid points
        sm = math.sqrt(sf**2 - s**2)
        grid = np.array([0.0, 0.2, 0.4, 0.6, 0.8])
        fac = np.interp(sm, grid, 1 / (1 + grid))
        return (2.0 * fac) ** 2  # noise 1 % at D = (k fac)^2 (seed factors cancel in the ratio)

    expect = 100 * (need(0.45) / need(0.55) - 1)
    assert rows["ppnn"]["dose_change_percent"]["mean"] == pytest.approx(expect, rel=1e-3)
    assert rows["ppnn"]["mtf10_smoothed_lp_cm"]["mean"] == pytest.approx(5.0, rel=0.02)
    assert rows["true"]["reachable"] is False  # its 0.8 mm blur is below 5 lp/cm at any dose
    assert rows["mlp"]["dose_change_percent"]["mean"] == pytest.approx(0.0, abs=1e-9)
    text = answer_sentence(summ)
    assert f"with the same cuts ppnn {expect:+.1f} %" in text
    assert f"ppnn x sigma-3, {-expect:.1f} % less dose" in text


def test_config_refuses_bad_counts_and_policies() -> None:
    ct = CTConfig(phantom="ctp404", n_protons=1000, n_angles=4, seed=1)
    with pytest.raises(PhysicsConfigError, match="counts"):
        DoseSeriesConfig(ct, counts=(500, 200))
    with pytest.raises(PhysicsConfigError, match="unknown policy"):
        DoseSeriesConfig(ct, policies=("bogus",))
    with pytest.raises(PhysicsConfigError, match="needs sigma-3"):
        DoseSeriesConfig(ct, policies=("none", "prior-likelihood"))
    with pytest.raises(PhysicsConfigError, match="unknown method"):
        DoseSeriesConfig(ct, methods=("nope",))
    assert default_counts(2_000_000) == (100_000, 211_474, 447_214, 945_742, 2_000_000)


def test_cli_dose_writes_results_and_refuses_bad_input(tmp_path, capsys) -> None:
    rc = main(["dose", "--protons", "8000", "--angles", "8", "--pixel-mm", "1", "--levels", "2", "--methods", "mlp",
               "--policies", "sigma-3,none", "--seeds", "1,2", "--out", str(tmp_path / "d"), "--no-progress"])
    assert rc == 0
    res = read_dose_results(tmp_path / "d" / "dose.json")
    assert [s["seed"] for s in res["series"]] == [1, 2]
    assert {(r["method"], r["policy"]) for r in res["summary"]["rows"]} == {("mlp", "sigma-3"), ("mlp", "none")}
    ref = next(r for r in res["summary"]["rows"] if (r["method"], r["policy"]) == ("mlp", "sigma-3"))
    assert res["answer"].startswith("For the same RSP noise 1 %" if ref["reachable"] else "The MLP with sigma-3 cuts does not")
    capsys.readouterr()
    for argv, words in ((["--policies", "bogus"], "unknown policy"), (["--seeds", "a,b"], "--seeds"),
                        (["--methods", ","], "--methods"), (["--levels", "1"], "--levels")):
        rc = main(["dose", "--protons", "8000", "--angles", "8", "--out", str(tmp_path / "e"), "--no-progress", *argv])
        err = capsys.readouterr().err.strip()
        assert rc == 2 and words in err and "\n" not in err
    (tmp_path / "bad.json").write_text("{}")
    with pytest.raises(PPNNError, match="not a dose results file"):
        read_dose_results(tmp_path / "bad.json")


def test_ct_refuses_a_sigma_policy_for_a_path_without_sigma(tmp_path, capsys) -> None:
    rc = main(["ct", "--protons", "2000", "--angles", "2", "--pixel-mm", "4", "--method", "mlp", "--policy",
               "path-variance", "--out", str(tmp_path / "c.h5"), "--no-progress"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "predicts its own sigma" in err and "\n" not in err
    assert not (tmp_path / "c.h5").exists()
