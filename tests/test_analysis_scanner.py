"""Scanner figures: RMSE vs depth on measured data, tracker and divergence sweeps (pure functions)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from ppnn.analysis.rmse import rmse_vs_depth_figure
from ppnn.analysis.scanner import (
    bootstrap_rmse,
    divergence_sweep_table,
    measured_rmse_table,
    scanner_variant,
    sweep_figure,
    tracker_sweep_table,
)
from ppnn.core.errors import PPNNError
from ppnn.sim.phantom import water_phantom
from ppnn.sim.scanner import load_scanner
from ppnn.sim.transport import SimulationConfig, simulate


@pytest.fixture(scope="module")
def si_scan():
    cfg = SimulationConfig(phantom=water_phantom(200.0), energy_MeV=200.0, physics="full", n_protons=3000, seed=8,
                           scanner=load_scanner("silicon-strip"))  # fmt: skip
    return simulate(cfg)


def test_bootstrap_rmse_against_direct_numbers() -> None:
    se = np.array([[1.0, 4.0], [9.0, 16.0]])
    rmse, lo, hi = bootstrap_rmse(se, n_boot=0)
    np.testing.assert_allclose(rmse, [np.sqrt(5.0), np.sqrt(10.0)])
    assert np.isnan(lo).all() and np.isnan(hi).all()
    rng = np.random.default_rng(0)
    se = rng.exponential(1.0, size=(4000, 3))
    rmse, lo, hi = bootstrap_rmse(se, n_boot=200, seed=1)
    assert np.all(lo < rmse) and np.all(rmse < hi)
    # delta method: sd(RMSE) = sd(se) / (2 RMSE sqrt(N)); the 95 % band is about +-1.96 of it
    half = 1.96 * se.std(axis=0) / (2 * rmse * np.sqrt(4000))
    np.testing.assert_allclose(0.5 * (hi - lo), half, rtol=0.25)


def test_measured_rmse_table_orders_the_methods(si_scan) -> None:
    df = measured_rmse_table(si_scan, ks=(None, 3.0), dataset="si", n_boot=16)
    assert set(df["method"]) == {"slp-meas", "mlp-meas", "mlp-tracker", "mlp-energy", "csp-opt"}
    assert set(df["cut"]) == {"no cut", "3 sigma"}
    p = si_scan.n_planes
    assert len(df) == 5 * 2 * p
    nocut = df[df["cut"] == "no cut"].pivot(index="z_mm", columns="method", values="rmse_mm")
    # every method beats the straight line inside the phantom; with a 3 sigma cut the tracker-aware
    # MLP is at or below the plain MLP on measured data at every depth (without a cut, full physics,
    # the nuclear tails pull its face estimates: 10 000 tracks give 0.504 vs 0.425 mm at the exit)
    assert (nocut["mlp-meas"].mean() < nocut["slp-meas"].mean()) and (nocut["csp-opt"].mean() < nocut["slp-meas"].mean())
    cut3 = df[df["cut"] == "3 sigma"].pivot(index="z_mm", columns="method", values="rmse_mm")
    assert np.all(cut3["mlp-tracker"].to_numpy() <= cut3["mlp-meas"].to_numpy() + 2e-3)
    assert cut3["mlp-tracker"].iloc[-1] < 0.95 * cut3["mlp-meas"].iloc[-1]
    # at the faces the measured inputs carry the tracker error: RMSE > 0 at z = 0
    assert nocut["slp-meas"].iloc[0] > 0.1
    cut = df[df["cut"] == "3 sigma"]
    assert 0.8 < cut["fraction_kept"].iloc[0] < 1.0
    fig = rmse_vs_depth_figure(df)  # the study's figure plots the table
    assert len(fig.data) >= 10


def test_measured_rmse_table_of_an_ideal_set_is_zero_at_the_faces() -> None:
    ts = simulate(SimulationConfig(phantom=water_phantom(100.0), energy_MeV=150.0, n_protons=300, seed=2))
    df = measured_rmse_table(ts, ("slp-meas", "mlp-meas"), n_boot=0)
    g = df[df["method"] == "mlp-meas"]["rmse_mm"].to_numpy()
    assert g[0] == 0.0 and g[-1] == 0.0 and g[g.size // 2] > 0.1


def test_sweeps_are_monotone_in_the_tracker_error() -> None:
    df = tracker_sweep_table("sigma_p_mm", (0.0, 0.3), methods=("mlp-meas", "mlp-tracker"), n_protons=1500,
                             physics="em")  # fmt: skip
    assert list(df.columns[:3]) == ["parameter", "value", "method"]
    m = df.set_index(["value", "method"])["entry_rmse_mm"]
    assert m[(0.3, "mlp-meas")] > 2 * m[(0.0, "mlp-meas")]  # 0.3 mm resolution dominates the entry error
    assert m[(0.3, "mlp-tracker")] < m[(0.3, "mlp-meas")]
    dx = tracker_sweep_table("x_over_X0", (0.0, 0.01), methods=("mlp-meas",), n_protons=1500, physics="em")
    e = dx.set_index("value")["exit_rmse_mm"]
    assert e[0.01] > e[0.0]
    dv = divergence_sweep_table((0.0, 0.01), methods=("mlp-meas",), n_protons=800, physics="em")
    assert set(dv["parameter"]) == {"divergence_sigma_rad"} and len(dv) == 2
    fig = sweep_figure(pd.concat([df]), metric="entry_rmse_mm")
    assert len(fig.data) == 2 and fig.layout.xaxis.title.text.startswith("tracker resolution")
    with pytest.raises(PPNNError, match="sweep parameter"):
        tracker_sweep_table("pitch", (0.1,))
    with pytest.raises(PPNNError, match="no tracker planes"):
        tracker_sweep_table("sigma_p_mm", (0.1,), base="ideal")


def test_scanner_variant_replaces_every_plane() -> None:
    sc = scanner_variant(load_scanner("silicon-strip"), sigma_p_mm=0.2, x_over_X0=0.005)
    assert all(p.sigma_p_mm == 0.2 and p.radiation_lengths == pytest.approx(0.005) for p in (*sc.upstream, *sc.downstream))
    assert [p.distance_mm for p in sc.upstream] == [150.0, 50.0]
