"""Efficiency curves (RMSE vs fraction kept), the learned filter and the calibration of sigmas."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from ppnn.analysis.calibration_figures import coverage_figure, reliability_figure
from ppnn.analysis.filter_figures import efficiency_figure
from ppnn.core.errors import PPNNError
from ppnn.eval.calibration import ONE_SIGMA, calibration, interval_factor
from ppnn.eval.cuts import SigmaCut
from ppnn.eval.efficiency import cut_score, efficiency_curves, fraction_at_rmse, sigma_score
from ppnn.reco.slp import SLPEstimator

Z = np.linspace(0.0, 200.0, 11)


def _tracks(n=600, seed=0):
    """Gaussian random-walk-like tracks with a 10 % tail of large deflections (known by construction)."""
    rng = np.random.default_rng(seed)
    t = Z / Z[-1]
    tail = rng.random(n) < 0.1
    amp = np.where(tail, 3.0, 0.5)
    out = {}
    for ax, a_in, a_out in (("x", "theta_in_rad", "theta_out_rad"), ("y", "phi_in_rad", "phi_out_rad")):
        start = rng.normal(0, 2, n)
        kick = amp * rng.normal(size=n)
        bump = amp[:, None] * rng.normal(size=(n, 1)) * np.sin(np.pi * t)[None, :]
        out[f"{ax}_mm"] = (start[:, None] + kick[:, None] * t[None, :] + bump).astype(np.float32)
        out[a_in] = np.zeros(n)
        out[a_out] = 0.01 * kick + rng.normal(0, 1e-3, n)
    out["energy_out_MeV"] = 87.0 + rng.normal(0, 2, n) - 20 * tail
    out["energy_in_MeV"] = np.full(n, 200.0)
    return SimpleNamespace(z_mm=Z, **out, meta=None), tail, amp


def _tail_sigma(f):
    """The known noise amplitude of :func:`_tracks`, read back from the exit energy (mm)."""
    return np.where(f["energy_out_MeV"] < 77.0, 3.0, 0.5)


class _SigmaSLP:
    """Straight line with a known per-track sigma ``sigma_fn(fields)`` (a stand-in for PPNN+)."""

    name = "fake-plus"
    predicts_sigma = True

    def __init__(self, sigma_fn=_tail_sigma, factor=1.0):
        self.slp = SLPEstimator(Z)
        self.sigma_fn = sigma_fn
        self.z_mm = Z
        self.factor = factor

    def predict_xy_sigma(self, f):
        px = self.slp.predict(f["x_mm"][:, 0], f["theta_in_rad"], f["x_mm"][:, -1], f["theta_out_rad"])
        py = self.slp.predict(f["y_mm"][:, 0], f["phi_in_rad"], f["y_mm"][:, -1], f["phi_out_rad"])
        s = self.factor * np.outer(self.sigma_fn(f), np.ones(Z.size - 2)).astype(np.float32)
        return px, py, s, s.copy()

    def predict_xy(self, f, out_x=None, out_y=None):
        px, py, _, _ = self.predict_xy_sigma(f)
        return px, py


def _brute_mean_rmse(ts, pred_x, pred_y, kept):
    ex = (pred_x - ts.x_mm)[kept][:, 1:-1].astype(np.float64)
    ey = (pred_y - ts.y_mm)[kept][:, 1:-1].astype(np.float64)
    return float(np.sqrt(0.5 * (ex**2 + ey**2).mean(axis=0)).mean())


def test_cut_score_core_is_the_project_cut_and_rms_is_wider():
    ts, tail, _ = _tracks()
    core, fits = cut_score(ts, "core")
    np.testing.assert_allclose(core, SigmaCut.fit_tracks(ts).score(
        {"energy_out_MeV": ts.energy_out_MeV, "dtheta_rad": ts.theta_out_rad - ts.theta_in_rad,
         "dphi_rad": ts.phi_out_rad - ts.phi_in_rad}), rtol=1e-6)
    rms, rfits = cut_score(ts, "rms")
    # the rms sigma includes the tail, so it is wider and the score smaller, for every variable
    assert all(rfits[v].sigma > fits[v].sigma for v in fits)
    assert np.median(rms) < np.median(core)
    # the tail dominates the high scores
    assert (core[tail] > 3).all() and tail[core > 3].mean() > 0.8
    with pytest.raises(PPNNError, match="sigma definition"):
        cut_score(ts, "mad")


def test_curves_equal_a_brute_force_recomputation():
    ts, tail, amp = _tracks(n=500, seed=1)
    slp = SLPEstimator(Z)
    fake = _SigmaSLP()
    res = efficiency_curves(ts, {"slp": slp, "fake-plus": fake},
                            [("slp", "core"), ("slp", "rms"), ("fake-plus", "sigma"), ("slp", "oracle")],
                            n_boot=16, seed=3, chunk=128)
    px = slp.predict(ts.x_mm[:, 0], ts.theta_in_rad, ts.x_mm[:, -1], ts.theta_out_rad)
    py = slp.predict(ts.y_mm[:, 0], ts.phi_in_rad, ts.y_mm[:, -1], ts.phi_out_rad)
    scores = {("slp", "core"): cut_score(ts, "core")[0], ("slp", "rms"): cut_score(ts, "rms")[0],
              ("fake-plus", "sigma"): sigma_score(fake, ts, chunk=128)}
    # the oracle, independently: each track's first-order share of the mean over depth of the RMSE
    q = 0.5 * (np.square(px - ts.x_mm) + np.square(py - ts.y_mm))[:, 1:-1].astype(np.float64)
    scores[("slp", "oracle")] = (q / np.sqrt(q.mean(axis=0))).mean(axis=1)
    # the fake's sigma is the same at every depth: the depth score is amp^2 / rms(amp), the flat one amp
    np.testing.assert_allclose(sigma_score(fake, ts, chunk=128, weighting="flat"), amp)  # chunked reads: own rows
    np.testing.assert_allclose(scores[("fake-plus", "sigma")], amp**2 / np.sqrt(np.mean(amp**2)), rtol=1e-6)
    with pytest.raises(PPNNError, match="weighting"):
        sigma_score(fake, ts, weighting="max")
    t = res.table
    assert len(res.curve("slp", "core")) >= 45 and set(t["filter"]) == {"core", "rms", "sigma", "oracle"}
    for (m, f), s in scores.items():
        d = res.curve(m, f)
        assert np.all(np.diff(d["fraction_kept"].to_numpy()) >= 0) and d["threshold"].is_monotonic_increasing
        assert d["fraction_kept"].iloc[-1] == 1.0
        for _, row in d.iterrows():
            kept = s <= row["threshold"]
            assert row["n_kept"] == kept.sum()
            assert row["mean_rmse_mm"] == pytest.approx(_brute_mean_rmse(ts, px, py, kept), rel=1e-6)  # float32 errors
            assert row["ci_lo_mm"] <= row["mean_rmse_mm"] * (1 + 1e-9) <= row["ci_hi_mm"] * (1 + 1e-9) or row["n_kept"] < 5
    # the exact k points of the cut filters
    r3 = res.at_k("slp", "core", 3.0)
    assert r3["n_kept"] == (scores[("slp", "core")] <= 3.0).sum()
    # the sigma filter knows which tracks are hard: at 90 % kept it has dropped the tail
    d = res.curve("fake-plus", "sigma")
    row = d.iloc[(d["fraction_kept"] - 0.9).abs().argmin()]
    kept = scores[("fake-plus", "sigma")] <= row["threshold"]
    assert tail[~kept].mean() > 0.95
    # no filter of the same paths beats the oracle at the same fraction
    orc = res.curve("slp", "oracle")
    for _, row in res.curve("slp", "core").iterrows():
        better = orc[orc["fraction_kept"] >= row["fraction_kept"] - 1e-12]
        assert better["mean_rmse_mm"].iloc[0] <= row["mean_rmse_mm"] * (1 + 0.02)
    with pytest.raises(PPNNError, match="k = 7"):
        res.at_k("slp", "core", 7.0)


def test_fraction_at_rmse_interpolates_and_brackets():
    ts, tail, amp = _tracks(n=800, seed=2)
    slp = SLPEstimator(Z)
    fake = _SigmaSLP()
    res = efficiency_curves(ts, {"slp": slp, "fake-plus": fake}, [("slp", "core"), ("fake-plus", "sigma")],
                            n_boot=32, seed=1)
    target = res.at_k("slp", "core", 3.0)
    j = list(res.curve("slp", "core").index).index(target.name)
    trep = res.replicates[("slp", "core")][j]
    got = fraction_at_rmse(res, "fake-plus", "sigma", target["mean_rmse_mm"], trep)
    d = res.curve("fake-plus", "sigma")
    below = d[d["mean_rmse_mm"] <= target["mean_rmse_mm"]]
    assert below["fraction_kept"].max() <= got["fraction"] + 1e-12
    above = d[(d["fraction_kept"] > got["fraction"])]
    assert (above["mean_rmse_mm"] > target["mean_rmse_mm"]).all()
    assert got["ci_lo"] <= got["fraction"] <= got["ci_hi"]
    # the same filter and target: the crossing is the point itself
    self_cross = fraction_at_rmse(res, "slp", "core", target["mean_rmse_mm"])
    assert self_cross["fraction"] >= target["fraction_kept"] - 1e-12
    assert math.isnan(self_cross["ci_lo"])
    assert fraction_at_rmse(res, "slp", "core", 1e9)["fraction"] == 1.0
    assert fraction_at_rmse(res, "slp", "core", 0.0)["fraction"] == 0.0


def test_bad_requests_are_named():
    ts, _, amp = _tracks(n=50)
    with pytest.raises(PPNNError, match="no estimator for method 'mlp'"):
        efficiency_curves(ts, {"slp": SLPEstimator(Z)}, [("mlp", "core")])
    with pytest.raises(PPNNError, match="unknown filter"):
        efficiency_curves(ts, {"slp": SLPEstimator(Z)}, [("slp", "best")])
    with pytest.raises(PPNNError, match="predicts no uncertainty"):
        efficiency_curves(ts, {"slp": SLPEstimator(Z)}, [("slp", "sigma")])


def test_calibration_of_known_gaussian_errors():
    """True positions = prediction + sigma * N(0, 1): coverage equals the nominal level."""
    rng = np.random.default_rng(4)
    n = 4000
    amp = rng.uniform(0.2, 2.0, n)
    base = {"x_mm": np.zeros((n, Z.size), np.float32), "y_mm": np.zeros((n, Z.size), np.float32)}
    for ax in ("x", "y"):
        base[f"{ax}_mm"][:, 1:-1] = (amp[:, None] * rng.normal(size=(n, Z.size - 2))).astype(np.float32)
    ts = SimpleNamespace(z_mm=Z, theta_in_rad=np.zeros(n), theta_out_rad=np.zeros(n), phi_in_rad=np.zeros(n),
                         phi_out_rad=np.zeros(n), energy_out_MeV=np.full(n, 80.0), meta=None, **base)
    ts.energy_out_MeV = 80.0 + amp  # the fake reads its sigma from here

    def known(f):
        return f["energy_out_MeV"] - 80.0

    cal = calibration(ts, _SigmaSLP(known), chunk=1000)
    t = cal.table
    assert set(t["nominal"].round(4)) >= {0.5, round(ONE_SIGMA, 4), 0.95}
    z_score = (t["observed"] - t["nominal"]) / t["se"]
    assert np.abs(z_score).max() < 4.5
    one = cal.one_sigma()
    assert one["within"] and abs(one["mean"] - ONE_SIGMA) < 0.01
    rel = cal.reliability()
    assert len(rel) == len(cal.meta["levels"]) and (rel["n_depths"] == 9).all()
    # sigma twice too large: +-1 predicted sigma covers +-2 true sigma
    wide = calibration(ts, _SigmaSLP(known, factor=2.0), chunk=1000).one_sigma()
    assert wide["mean"] == pytest.approx(math.erf(2 / math.sqrt(2)), abs=0.01) and not wide["within"]
    assert interval_factor(ONE_SIGMA) == pytest.approx(1.0, abs=1e-12)
    with pytest.raises(PPNNError, match="predicts no sigma"):
        calibration(ts, SLPEstimator(Z))
    # figures
    fig = coverage_figure(t)
    assert any("target" in (tr.name or "") for tr in fig.data)
    with pytest.raises(PPNNError, match="nominal coverage"):
        coverage_figure(t, level=0.123)
    rf = reliability_figure(rel)
    assert rf.data[0].name == "perfect calibration" and len(rf.data) == 2


def test_efficiency_figure_has_one_line_per_curve_and_the_target():
    ts, _, amp = _tracks(n=300, seed=5)
    res = efficiency_curves(ts, {"mlp": SLPEstimator(Z), "fake-plus": _SigmaSLP()},
                            [("mlp", "core"), ("mlp", "rms"), ("fake-plus", "sigma")], n_boot=8)
    fig = efficiency_figure(res.table)
    names = [tr.name for tr in fig.data if tr.mode == "lines"]
    assert names == ["MLP: k-sigma cut (core sigma)", "MLP: k-sigma cut (rms sigma)",
                     "fake-plus: own predicted uncertainty"]
    assert any("3 sigma core cut" in (a.text or "") for a in fig.layout.annotations)
    with pytest.raises(PPNNError, match="missing columns"):
        efficiency_figure(res.table.drop(columns=["k"]))


def test_rmse_vs_entry_angle_from_an_evaluation():
    from ppnn.analysis.entry_angle_figures import entry_angle_figure
    from ppnn.eval.entry_angle import rmse_vs_entry_angle
    from ppnn.eval.evaluation import evaluate_trackset
    from ppnn.sim.synthetic import make_synthetic_trackset

    ts = make_synthetic_trackset(800, n_planes=21, seed=3, divergence_sigma_rad=0.02)
    slp = SLPEstimator(ts.z_mm)
    ev = evaluate_trackset(ts, {"slp": slp}, n_boot=16, seed=1)
    edges = np.linspace(-0.04, 0.04, 9)
    df = rmse_vs_entry_angle(ev, ts.theta_in_rad, ts.phi_in_rad, edges_rad=edges, n_boot=16)
    assert len(df) == 8 and (df["method"] == "slp").all()
    # brute force: pool x and y projections, bin by their own entry angle
    px = slp.predict(ts.x_mm[:, 0], ts.theta_in_rad, ts.x_mm[:, -1], ts.theta_out_rad)
    py = slp.predict(ts.y_mm[:, 0], ts.phi_in_rad, ts.y_mm[:, -1], ts.phi_out_rad)
    mse = np.r_[np.square(px - ts.x_mm)[:, 1:-1].mean(1), np.square(py - ts.y_mm)[:, 1:-1].mean(1)]
    ang = np.r_[ts.theta_in_rad, ts.phi_in_rad]
    for j, row in df.iterrows():
        sel = (ang >= edges[j]) & (ang < edges[j + 1])
        assert row["n_projections"] == sel.sum()
        if sel.sum():
            assert row["rmse_mm"] == pytest.approx(np.sqrt(mse[sel].mean()), rel=1e-5)
            assert row["ci_lo_mm"] <= row["rmse_mm"] <= row["ci_hi_mm"] or sel.sum() < 5
    fig = entry_angle_figure(df)
    assert [t.name for t in fig.data if t.mode == "lines+markers"] == ["SLP"]
    with pytest.raises(PPNNError, match="increasing"):
        rmse_vs_entry_angle(ev, ts.theta_in_rad, ts.phi_in_rad, edges_rad=[0.1, 0.0])
