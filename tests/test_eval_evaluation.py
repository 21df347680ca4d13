"""The one evaluation (RMSE per depth, sigma cuts, bootstrap CIs) against direct computations."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from ppnn.analysis.rmse import rmse_vs_depth_figure
from ppnn.core.errors import PPNNError
from ppnn.eval.binned_sums import WEIGHT_BLOCK, bootstrap_weights
from ppnn.eval.evaluation import evaluate_trackset
from ppnn.eval.rmse_tables import rmse_summary
from ppnn.io.trackset import write_trackset
from ppnn.reco.csp import CSPEstimator
from ppnn.reco.registry import make_estimator
from ppnn.sim.synthetic import make_synthetic_trackset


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


def test_separate_evaluations_share_bootstrap_weights():
    """Evaluating methods one at a time (as the app does) gives the same replicates as together."""
    ts = _tracks(n=2500, seed=9)
    a, b = _Line(ts.z_mm), _Line(ts.z_mm, bend=30.0)
    both = evaluate_trackset(ts, {"a": a, "b": b}, seed=5, n_boot=12, chunk=900)
    only_b = evaluate_trackset(ts, {"b": b}, seed=5, n_boot=12, chunk=2500)
    assert np.array_equal(both.boot_count, only_b.boot_count)
    assert np.allclose(both.boot_sq_sum["b"], only_b.boot_sq_sum["b"], rtol=1e-6)
    assert np.allclose(both.rmse_curve("b", 2.0)[3], only_b.rmse_curve("b", 2.0)[3], rtol=1e-6)


def test_bootstrap_is_the_per_track_poisson_bootstrap():
    """Replicate b of the cut is sum_i w_bi e_i / sum_i w_bi over the kept tracks, w from the seed."""
    ts = _tracks(n=5000, seed=11)
    est = _Line(ts.z_mm, bend=25.0)
    ev = evaluate_trackset(ts, {"b": est}, seed=3, n_boot=10, chunk=1700)
    px = est.predict(ts.x_mm[:, 0], ts.theta_in_rad, ts.x_mm[:, -1], ts.theta_out_rad)
    py = est.predict(ts.y_mm[:, 0], ts.phi_in_rad, ts.y_mm[:, -1], ts.phi_out_rad)
    e = 0.5 * ((px - ts.x_mm) ** 2 + (py - ts.y_mm) ** 2)
    w = bootstrap_weights(3, 0, 5000, 10).astype(np.float64)
    for k in (None, 2.0):
        keep = ev.kept_mask(k)
        direct = np.sqrt((w[:, keep] @ e[keep]) / w[:, keep].sum(axis=1)[:, None])
        assert np.allclose(ev.rmse_curve("b", k)[3], direct, rtol=1e-5)
    # the weights of a track do not depend on the block asked for
    assert np.array_equal(bootstrap_weights(3, 4000, 4200, 10), w[:, 4000:4200])
    assert WEIGHT_BLOCK < 5000


def test_file_and_memory_evaluations_agree_and_csp_gets_its_energies(tmp_path):
    ts = make_synthetic_trackset(1200, seed=13, nuclear_fraction=0.2)
    path = tmp_path / "t.h5"
    write_trackset(path, ts)
    ests = {"mlp": make_estimator("mlp", ts.z_mm, energy_MeV=200.0),
            "csp": make_estimator("csp", ts.z_mm, energy_MeV=200.0)}
    mem = evaluate_trackset(ts, ests, seed=1, n_boot=8, chunk=500)
    disk = evaluate_trackset(path, ests, seed=1, n_boot=8, chunk=300)
    for m in ests:
        assert np.allclose(mem.rmse_curve(m, 2.0)[0], disk.rmse_curve(m, 2.0)[0], rtol=1e-9)
        assert np.allclose(mem.boot_sq_sum[m], disk.boot_sq_sum[m], rtol=1e-5)
    assert disk.meta["tracks_file"] == str(path) and mem.dataset == disk.dataset == "water200_synthetic"
    csp = CSPEstimator(ts.z_mm, 200.0)
    kw = {"energy_in_MeV": ts.energy_in_MeV, "energy_out_MeV": ts.energy_out_MeV}
    px = csp.predict(ts.x_mm[:, 0], ts.theta_in_rad, ts.x_mm[:, -1], ts.theta_out_rad, **kw)
    direct = np.sqrt(np.mean((px - ts.x_mm)[:, 1:-1] ** 2, axis=1))
    assert np.allclose(mem.rmse_x["csp"], direct, rtol=1e-5)


def test_rmse_result_is_json_and_consistent():
    ts = _tracks(n=2000, seed=12)
    ev = evaluate_trackset(ts, {"b": _Line(ts.z_mm, bend=30.0)}, seed=2, n_boot=20)
    r = ev.rmse_result("b", 3.0)
    assert r["n_tracks"] == int(ev.kept_mask(3.0).sum()) and r["k_effective"] == pytest.approx(3.0)
    assert r["mean_rmse_ci_mm"][0] < r["mean_rmse_mm"] < r["mean_rmse_ci_mm"][1]
    assert r["mean_rmse_mm"] == pytest.approx(float(np.mean(r["rmse_mm"][1:-1])))
    none = evaluate_trackset(ts, {"b": _Line(ts.z_mm)}, n_boot=0).rmse_result("b", None)
    assert none["ci_low_mm"][3] is None and none["mean_rmse_ci_mm"] == [None, None]
    with pytest.raises(PPNNError, match="n_boot"):
        evaluate_trackset(ts, {"b": _Line(ts.z_mm)}, n_boot=-1)
