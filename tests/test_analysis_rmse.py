"""RMSE vs depth and the Evaluation cache against analytic and independent computations."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from ppnn.eval.evaluation import evaluate_trackset
from ppnn.analysis.rmse import rmse_vs_depth_figure
from ppnn.eval.rmse_tables import (
    rmse_depth_with_ci,
    rmse_summary,
    rmse_vs_depth_table,
    squared_error_per_depth,
)
from ppnn.core.errors import PPNNError


class _Line:
    """Straight line between the measured endpoints, plus ``offset`` mm at interior planes."""

    def __init__(self, z, offset=0.0, bend=0.0):
        self.z_mm, self.offset, self.bend = np.asarray(z, float), offset, bend
        self.name = "line"

    def predict(self, x_in, th_in, x_out, th_out, *, out=None):
        t = (self.z_mm - self.z_mm[0]) / (self.z_mm[-1] - self.z_mm[0])
        x = x_in[:, None] * (1 - t) + x_out[:, None] * t
        x = x + self.bend * np.sin(np.pi * t)[None, :] * (np.asarray(th_out) - np.asarray(th_in))[:, None]
        x[:, 1:-1] += self.offset
        return x

    def metadata(self):
        return {"method": "line", "offset": self.offset}


def _tracks(n=3000, p=41, seed=0, straight=False):
    rng = np.random.default_rng(seed)
    z = np.linspace(0.0, 200.0, p)
    dz = z[1] - z[0]

    def walk():
        th = np.cumsum(rng.normal(0, 0.003, (n, p)), axis=1)
        kink = rng.random(n) < 0.05
        th[kink, p // 2:] += rng.normal(0, 0.05, kink.sum())[:, None]
        x = np.concatenate([np.zeros((n, 1)), np.cumsum(th[:, :-1], axis=1) * dz], axis=1)
        x += rng.normal(0, 1.0, (n, 1))
        return x, th

    x, th = walk()
    y, ph = walk()
    if straight:
        t = (z - z[0]) / (z[-1] - z[0])
        x = x[:, :1] * (1 - t) + x[:, -1:] * t
        y = y[:, :1] * (1 - t) + y[:, -1:] * t
    return SimpleNamespace(
        z_mm=z, x_mm=x.astype(np.float32), y_mm=y.astype(np.float32),
        theta_in_rad=th[:, 0].astype(np.float32), theta_out_rad=th[:, -1].astype(np.float32),
        phi_in_rad=ph[:, 0].astype(np.float32), phi_out_rad=ph[:, -1].astype(np.float32),
        energy_in_MeV=np.full(n, 200.0, np.float32),
        energy_out_MeV=rng.normal(80.0, 2.0, n).astype(np.float32), meta=None)


def test_constant_offsets_give_their_rmse_exactly():
    n, p = 500, 11
    true_x = np.random.default_rng(0).normal(size=(n, p))
    true_y = np.random.default_rng(1).normal(size=(n, p))
    sq = squared_error_per_depth(true_x + 3.0, true_x, true_y - 4.0, true_y)
    r, lo, hi = rmse_depth_with_ci(sq, n_boot=20, seed=1)
    expected = np.sqrt((3.0**2 + 4.0**2) / 2)
    assert np.allclose(r, expected, rtol=1e-12)
    # every replicate resamples identical errors: the band collapses to the value
    assert np.allclose(lo, expected, rtol=1e-6) and np.allclose(hi, expected, rtol=1e-6)


def test_evaluation_constant_offset_exact_per_depth_and_per_track():
    ts = _tracks(n=2000, straight=True)
    ev = evaluate_trackset(ts, {"exact": _Line(ts.z_mm), "off": _Line(ts.z_mm, offset=0.7)}, seed=2, n_boot=8,
                           chunk=700)
    df = ev.rmse_vs_depth(ks=(None, 2.0))
    off = df[df["method"] == "off"]
    interior = (off["z_mm"] > 0) & (off["z_mm"] < 200)
    assert np.allclose(off.loc[interior, "rmse_mm"], 0.7, rtol=1e-6)
    assert np.allclose(off.loc[~interior, "rmse_mm"], 0.0, atol=1e-6)
    assert np.allclose(df[df["method"] == "exact"]["rmse_mm"], 0.0, atol=2e-5)
    assert np.allclose(ev.rmse_x["off"], 0.7, rtol=1e-5) and np.allclose(ev.rmse_y["off"], 0.7, rtol=1e-5)


def test_evaluation_cut_matches_direct_computation():
    ts = _tracks(n=4000, seed=3)
    ests = {"a": _Line(ts.z_mm), "b": _Line(ts.z_mm, bend=40.0)}
    ev = evaluate_trackset(ts, ests, seed=4, n_boot=16, chunk=1500)
    for k in (None, 1.0, 2.0, 3.0, 2.35):
        keep = ev.kept_mask(k)
        keff = ev.k_effective(k)
        keep_eff = ev.kept_mask(keff) if keff is not None else keep
        assert ev.fraction_kept(k) == pytest.approx(keep_eff.mean())
        for m, est in ests.items():
            px = est.predict(ts.x_mm[:, 0], ts.theta_in_rad, ts.x_mm[:, -1], ts.theta_out_rad)
            py = est.predict(ts.y_mm[:, 0], ts.phi_in_rad, ts.y_mm[:, -1], ts.phi_out_rad)
            ex = px[keep_eff] - ts.x_mm[keep_eff]
            ey = py[keep_eff] - ts.y_mm[keep_eff]
            direct = np.sqrt(np.mean((ex**2 + ey**2) / 2, axis=0))
            r, lo, hi, reps = ev.rmse_curve(m, k)
            assert np.allclose(r, direct, rtol=2e-5, atol=1e-6)
            assert reps.shape == (16, ts.z_mm.size)
    # the sigma score is the max over the three variables of |v - mu| / sigma
    f = ev.fits
    dev = {"energy_out_MeV": ts.energy_out_MeV, "dtheta_rad": ts.theta_out_rad - ts.theta_in_rad,
           "dphi_rad": ts.phi_out_rad - ts.phi_in_rad}
    s = np.max([np.abs(dev[v] - f[v].mu) / f[v].sigma for v in f], axis=0)
    assert np.allclose(ev.score, s, rtol=1e-5)
    assert ev.nbytes() < 20 * 1024**2


def test_bootstrap_band_has_the_size_of_the_standard_error():
    ts = _tracks(n=6000, seed=5)
    ev = evaluate_trackset(ts, {"b": _Line(ts.z_mm, bend=40.0)}, seed=6, n_boot=200, chunk=2500)
    r, lo, hi, reps = ev.rmse_curve("b", None)
    px = _Line(ts.z_mm, bend=40.0).predict(ts.x_mm[:, 0], ts.theta_in_rad, ts.x_mm[:, -1], ts.theta_out_rad)
    py = _Line(ts.z_mm, bend=40.0).predict(ts.y_mm[:, 0], ts.phi_in_rad, ts.y_mm[:, -1], ts.phi_out_rad)
    e = 0.5 * ((px - ts.x_mm) ** 2 + (py - ts.y_mm) ** 2)
    j = ts.z_mm.size // 3
    # delta method: se(RMSE) = se(mean e) / (2 RMSE)
    se = e[:, j].std(ddof=1) / np.sqrt(e.shape[0]) / (2 * r[j])
    assert reps[:, j].std() == pytest.approx(se, rel=0.25)
    assert lo[j] < r[j] < hi[j]


def test_rmse_table_and_figure_carry_the_same_numbers():
    ts = _tracks(n=1500, seed=7)
    ev = evaluate_trackset(ts, {"mlp": _Line(ts.z_mm), "ppnn": _Line(ts.z_mm, bend=20.0)}, dataset="full",
                           seed=1, n_boot=8)
    df = ev.rmse_vs_depth()
    assert set(df["cut"]) == {"no cut", "1 sigma", "2 sigma", "3 sigma"}
    fig = rmse_vs_depth_figure(df)
    lines = [t for t in fig.data if t.fill is None]
    assert len(lines) == 8
    for t in lines:
        method = "mlp" if ": MLP," in t.name else "ppnn"
        cut = t.name.split(", ")[1].split(" (")[0]
        g = df[(df["method"] == method) & (df["cut"] == cut)]
        assert np.allclose(np.asarray(t.y), g["rmse_mm"].to_numpy())
        assert f"{100 * g['fraction_kept'].iloc[0]:.1f}% kept" in t.name
    s = rmse_summary(df)
    assert len(s) == 8 and (s["mean_rmse_mm"] > 0).all()


def test_array_table_needs_score_for_cuts_and_checks_shapes():
    sq = np.ones((10, 5))
    with pytest.raises(PPNNError, match="needs `score`"):
        rmse_vs_depth_table(np.arange(5.0), {"m": sq}, ks=(1.0,))
    with pytest.raises(PPNNError, match="tracks, expected"):
        rmse_vs_depth_table(np.arange(5.0), {"a": sq, "b": np.ones((9, 5))}, ks=(None,))
    df = rmse_vs_depth_table(np.arange(5.0), {"m": 4 * sq}, np.linspace(0, 3, 10), ks=(None, 1.5), n_boot=0)
    assert np.allclose(df["rmse_mm"], 2.0)
    assert df[df["cut"] == "1.5 sigma"]["n_kept"].iloc[0] == 5


def test_separate_evaluations_share_bootstrap_weights():
    """Evaluating methods one at a time (as the app does) gives the same replicates as together."""
    ts = _tracks(n=2500, seed=9)
    a, b = _Line(ts.z_mm), _Line(ts.z_mm, bend=30.0)
    both = evaluate_trackset(ts, {"a": a, "b": b}, seed=5, n_boot=12, chunk=900)
    only_b = evaluate_trackset(ts, {"b": b}, seed=5, n_boot=12, chunk=2500)
    assert np.array_equal(both.boot_count, only_b.boot_count)
    assert np.allclose(both.boot_sq_sum["b"], only_b.boot_sq_sum["b"], rtol=1e-6)
    assert np.allclose(both.rmse_curve("b", 2.0)[3], only_b.rmse_curve("b", 2.0)[3], rtol=1e-6)
