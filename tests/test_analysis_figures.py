"""Figure families: tables against analytic fixtures, figures carry their tables."""

from __future__ import annotations

import numpy as np
import pytest

from ppnn.analysis.delta_rmse import delta_rmse_figure, delta_rmse_tables
from ppnn.analysis.deviations import deviation_figure, deviation_tables
from ppnn.analysis.error_vs_deviation import error_vs_deviation_figure, error_vs_deviation_table
from ppnn.analysis.examples import examples_figure, examples_table, pick_tracks_by_quantile, quantile_groups
from ppnn.analysis.history import history_figure, history_from_meta, history_table
from ppnn.analysis.second_derivative import second_derivative, second_derivative_tables
from ppnn.analysis.slab import percentage_reduction, slab_reduction_table
from ppnn.eval.rmse_tables import rmse_curve_frame
from ppnn.analysis.timing_figures import timing_figure, timing_table
from ppnn.core.errors import ModelError, PPNNError

import pandas as pd


def test_deviation_fits_give_sigma_and_gaussian_fractions_outside():
    rng = np.random.default_rng(0)
    samples = {"em": {"dtheta_rad": rng.normal(0, 0.03, 100_000), "dx_mm": rng.normal(0, 2.0, 100_000)}}
    hist, summ = deviation_tables(samples)
    row = summ[summ["variable"] == "dtheta_rad"].iloc[0]
    assert row["sigma"] == pytest.approx(0.03, rel=0.01)
    assert row["frac_outside_1sigma"] == pytest.approx(0.3173, abs=0.006)
    assert row["frac_outside_3sigma"] == pytest.approx(0.0027, abs=0.0008)
    h = hist[hist["variable"] == "dx_mm"]
    assert h["count"].sum() + summ.iloc[1]["n_underflow"] + summ.iloc[1]["n_overflow"] == 100_000
    # the drawn Gaussian integrates to about the number of tracks (Gaussian data)
    assert h["gauss_count"].sum() == pytest.approx(100_000, rel=0.02)
    fig = deviation_figure(hist, summ)
    hist_traces = [t for t in fig.data if "Gaussian" not in t.name]
    # drawn on a log axis: empty bins become gaps (NaN), the table keeps 0
    drawn = np.nan_to_num(np.asarray(hist_traces[0].y, dtype=float), nan=0.0)
    assert np.array_equal(drawn, hist[hist["variable"] == "dtheta_rad"]["count"].to_numpy())


def test_error_vs_deviation_bins_keep_empty_bins_and_errors():
    rng = np.random.default_rng(1)
    dev = rng.normal(0, 2.0, 20_000)
    dev = dev[np.abs(dev - 5.5) > 0.6]  # an empty 1 mm bin at [5, 6)
    rmse = {"mlp": 1.0 + 0.1 * dev**2 + rng.normal(0, 0.1, dev.size), "ppnn": np.full(dev.size, 2.0)}
    df = error_vs_deviation_table(dev, rmse, variable="dx_mm", mu=0.0, sigma=2.0)
    assert df.attrs["bin_width"] == 1.0
    mlp = df[df["method"] == "mlp"]
    empty = mlp[mlp["bin_lo"] == 5.0].iloc[0]
    assert empty["n"] == 0 and np.isnan(empty["rmse_mean_mm"])
    assert mlp["n"].sum() == dev.size  # full range by default: nothing outside
    pp = df[(df["method"] == "ppnn") & (df["n"] > 1)]
    assert np.allclose(pp["rmse_mean_mm"], 2.0) and np.allclose(pp["rmse_sem_mm"], 0.0, atol=1e-12)
    fig = error_vs_deviation_figure(df)
    named = {t.name: t for t in fig.data}
    drawn_n = np.nan_to_num(np.asarray(named["tracks per bin"].y, dtype=float), nan=0.0)
    assert np.array_equal(drawn_n, mlp["n"].to_numpy().astype(float))
    assert np.allclose(np.asarray(named["MLP RMSE"].error_y.array), np.nan_to_num(mlp["rmse_sem_mm"].to_numpy()))
    assert np.allclose(np.asarray(named["MLP RMSE"].y), mlp["rmse_mean_mm"].to_numpy(), equal_nan=True)
    assert fig.layout.yaxis.type == "log" and fig.layout.yaxis2.type == "log"
    # dtheta default width: sigma / 4
    d2 = error_vs_deviation_table(dev * 0.01, rmse, variable="dtheta_rad", sigma=0.02)
    assert d2.attrs["bin_width"] == pytest.approx(0.005)


def test_delta_rmse_groups_and_poisson_errors():
    rng = np.random.default_rng(2)
    dtheta = rng.normal(0, 1.0, 10_000)
    delta = np.where(np.abs(dtheta) > 1, -1.0, 0.5) + rng.normal(0, 0.1, dtheta.size)
    hist, summ = delta_rmse_tables(delta, dtheta, mu=0.0, sigma=1.0, k=1.0)
    out = summ[summ["group"] == "outside"].iloc[0]
    assert out["n"] == np.sum(np.abs(dtheta) > 1)
    assert out["frac_negative"] > 0.99 and summ[summ["group"] == "inside"].iloc[0]["frac_negative"] < 0.01
    h = hist[hist["group"] == "outside"]
    assert np.allclose(h["count_err"], np.sqrt(h["count"]))
    fig = delta_rmse_figure(hist)
    line = [t for t in fig.data if t.name.startswith("outside the")][0]
    assert np.array_equal(np.nan_to_num(np.asarray(line.y, dtype=float)), h["count"].to_numpy().astype(float))


def test_pick_tracks_one_per_quantile_reproducibly():
    rng = np.random.default_rng(3)
    delta = rng.normal(0.0, 1.0, 5000)
    idx = pick_tracks_by_quantile(delta, 10, seed=7)
    assert idx.size == 10 and np.all(delta[idx] < 0)
    groups = quantile_groups(delta, 10)
    assert np.array_equal(groups[idx], np.arange(10))
    neg = np.sort(-delta[delta < 0])
    counts = np.bincount(groups[groups >= 0])
    assert counts.max() - counts.min() <= 1
    # group g holds the g-th tenth of the improvements (ranked): boundaries agree
    assert np.all(np.diff(-delta[idx]) > 0)
    assert -delta[idx][0] <= neg[counts[0] - 1]
    assert np.array_equal(idx, pick_tracks_by_quantile(delta, 10, seed=7))
    assert not np.array_equal(idx, pick_tracks_by_quantile(delta, 10, seed=8))
    q = pick_tracks_by_quantile(delta, "quartiles-split", seed=1)
    gq = quantile_groups(delta, "quartiles-split")
    assert np.array_equal(gq[q], np.arange(5))
    c = np.bincount(gq[gq >= 0])
    assert abs(c[3] - c[0] / 2) <= 2 and abs(c[4] - c[0] / 2) <= 2
    with pytest.raises(PPNNError, match="cannot fill"):
        pick_tracks_by_quantile(np.array([-1.0, -2.0, 3.0]), 10)


def test_examples_table_and_figure():
    z = np.linspace(0, 200, 21)
    idx = np.array([4, 9])
    true = np.vstack([z * 0.01, z * 0.02])
    df = examples_table(z, idx, true, {"mlp": true + 0.1, "ppnn": true - 0.1}, delta_rmse=np.array([-0.1, -0.5]))
    assert len(df) == 3 * 2 * 21
    fig = examples_figure(df)
    assert len(fig.data) == 6
    assert np.allclose(np.asarray(fig.data[0].y), true[0])


def test_second_derivative_of_a_parabola_is_its_constant():
    z = np.linspace(0.0, 200.0, 201)
    x = 3.0e-4 * z**2 - 0.1 * z + 2.0
    d2 = second_derivative(z, np.vstack([x, 2 * x]))
    assert np.allclose(d2[0], 6.0e-4, rtol=1e-8) and np.allclose(d2[1], 1.2e-3, rtol=1e-8)
    zn = np.sort(np.random.default_rng(4).uniform(0, 200, 50))
    assert np.allclose(second_derivative(zn, 0.5 * zn**2 + zn), 1.0, rtol=1e-7)


def test_second_derivative_tables_find_the_kink_depth():
    z = np.linspace(0.0, 200.0, 201)
    n = 40
    kinks = np.where(np.arange(n) < 20, 50.0, 150.0)  # group 0: kink at 50 mm, group 1: at 150 mm
    x = np.where(z[None, :] > kinks[:, None], 0.05 * (z[None, :] - kinks[:, None]), 0.0)
    groups = (np.arange(n) >= 20).astype(int)
    d2, zmax = second_derivative_tables(z, x, groups, group_labels=["a", "b"], depth_bin_mm=10.0)
    for g, zk in (("a", 50.0), ("b", 150.0)):
        h = zmax[zmax["group"] == g]
        top = h.loc[h["count"].idxmax()]
        assert top["bin_lo"] <= zk < top["bin_hi"] and top["count"] == 20
    assert np.allclose(d2.groupby("group")["fraction"].sum(), 1.0)
    assert "central second difference" in d2.attrs["scheme"]


def test_slab_percentage_reduction():
    assert np.allclose(percentage_reduction([2.0, 4.0, 0.0], [1.5, 4.0, 0.0]), [25.0, 0.0, np.nan], equal_nan=True)
    z = np.array([0.0, 100.0, 200.0])
    df = pd.concat([
        rmse_curve_frame(z, [0, 2.0, 0], [np.nan] * 3, [np.nan] * 3, dataset="slab", method="mlp", k=None,
                         fraction_kept=1, n_kept=10),
        rmse_curve_frame(z, [0, 1.5, 0], [np.nan] * 3, [np.nan] * 3, dataset="slab", method="ppnn", k=None,
                         fraction_kept=1, n_kept=10)])
    red = slab_reduction_table(df)
    assert red["reduction_pct"].iloc[1] == pytest.approx(25.0) and np.isnan(red["reduction_pct"].iloc[0])


def test_timing_table_from_bench_dict_with_study_rows():
    bench = {"n_tracks": 200_000, "memory_bound": {"seconds": 0.01},
             "methods": {"mlp": {"min_s": 0.9, "median_s": 1.0, "max_s": 1.2, "ratio_to_memory_bound": 100.0},
                         "ppnn": {"min_s": 0.1, "median_s": 0.125, "max_s": 0.2, "ratio_to_memory_bound": 12.5}}}
    df = timing_table(bench)
    here = df[df["source"] == "this machine"].set_index("method")
    assert here.loc["ppnn", "seconds_per_million_tracks"] == pytest.approx(0.625)
    assert here.loc["ppnn", "speedup_vs_mlp"] == pytest.approx(8.0)
    study = df[df["source"] == "study"].set_index("method")
    assert study.loc["ppnn", "median_s"] == 0.47 and study.loc["mlp", "median_s"] == 7.11
    assert study.loc["ppnn", "speedup_vs_mlp"] == pytest.approx(7.11 / 0.47)
    fig = timing_figure(df)
    assert np.allclose(np.asarray(fig.data[0].y), here["seconds_per_million_tracks"].to_numpy())
    with pytest.raises(PPNNError, match="lacks 'median_s'"):
        timing_table({"methods": {"mlp": {"min_s": 1, "max_s": 2}}})


def test_history_table_and_meta():
    df = history_table([1.0, 0.5, 0.25], [1.1, 0.6, 0.3])
    assert len(df) == 6 and np.allclose(df[df["split"] == "validation"]["ratio_val_train"], [1.1, 1.2, 1.2])
    m = history_from_meta({"history": [{"epoch": 1, "train_loss": 2.0, "val_loss": 3.0},
                                       {"epoch": 2, "train_loss": 1.0, "val_loss": 1.5}]})
    assert m[m["split"] == "train"]["loss"].tolist() == [2.0, 1.0]
    fig = history_figure(m)
    assert fig.layout.yaxis.type == "log" and np.allclose(np.asarray(fig.data[1].y), [3.0, 1.5])
    with pytest.raises(ModelError, match="no 'history'"):
        history_from_meta({"architecture": {}})
