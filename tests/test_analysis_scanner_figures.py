"""Scanner figures: RMSE vs depth on measured data, tracker and divergence sweeps (pure functions)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from ppnn.analysis.report import ReportInputs, build_report
from ppnn.analysis.rmse import rmse_vs_depth_figure
from ppnn.analysis.scanner_figures import (
    bootstrap_rmse,
    comparison_table,
    degradation_figure,
    divergence_sweep_table,
    measured_rmse_table,
    scanner_variant,
    sweep_figure,
    tracker_sweep_table,
)
from ppnn.core.errors import ModelError, PPNNError
from ppnn.nn.shipped import SHIPPED_MODELS_DIR, describe_shipped_model, scanner_name, select_shipped_model
from ppnn.reco.measured import entry_energy_of, measured_inputs
from ppnn.reco.pipeline import fields_for, predict_xy
from ppnn.reco.registry import make_estimator
from ppnn.reco.scanner_methods import predict_measured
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


# ------------------------------------------------------------------ comparison and degradation
IDEAL_MODEL = SHIPPED_MODELS_DIR / "ppnn-water200-full"


def test_comparison_table_names_each_model_and_pairs_the_bootstrap(si_scan) -> None:
    """Each model's rows carry its key; a model listed twice gives the same curve and the same CIs (same seed)."""
    t = comparison_table(si_scan, ("mlp-tracker",), models={"a": IDEAL_MODEL, "b": (IDEAL_MODEL, "ppnn")},
                         ks=(None, 3.0), n_boot=16)
    assert list(dict.fromkeys(t["method"])) == ["mlp-tracker", "a", "b"]
    a, b = (t[t["method"] == m].reset_index(drop=True) for m in ("a", "b"))
    pd.testing.assert_frame_equal(a.drop(columns="method"), b.drop(columns="method"))
    direct = measured_rmse_table(si_scan, ("ppnn",), ks=(None, 3.0), model=IDEAL_MODEL, n_boot=16)
    np.testing.assert_array_equal(a["rmse_mm"].to_numpy(), direct["rmse_mm"].to_numpy())
    with pytest.raises(PPNNError, match="no method and no model"):
        comparison_table(si_scan, (), models={})


def _curve(method: str, r: np.ndarray, cut: str = "no cut") -> pd.DataFrame:
    z = np.linspace(0.0, 200.0, r.size)
    return pd.DataFrame({"method": method, "cut": cut, "z_mm": z, "rmse_mm": r, "ci_lo_mm": 0.9 * r,
                         "ci_hi_mm": 1.1 * r})


def test_degradation_figure_ratio_panel_divides_by_the_reference() -> None:
    ref = np.array([0.2, 0.5, 0.9, 0.5, 0.3])
    study = np.array([0.25, 0.6, 0.95, 0.6, 0.4])
    meas = np.array([0.2, 0.45, 0.8, 0.45, 0.3])
    table = pd.concat([_curve("mlp-tracker", ref), _curve("ppnn-study", study), _curve("ppnn-measured", meas),
                       _curve("mlp-tracker", 2 * ref, cut="3 sigma")], ignore_index=True)
    fig = degradation_figure(table)
    lines = {(t.name, t.yaxis): np.asarray(t.y) for t in fig.data if t.fill is None}
    np.testing.assert_allclose(lines[("PPNN trained on ideal data", "y2")], study / ref)
    np.testing.assert_allclose(lines[("PPNN trained on the scanner", "y2")], meas / ref)
    np.testing.assert_allclose(lines[("MLP with tracker errors", "y2")], 1.0)
    np.testing.assert_allclose(lines[("PPNN trained on ideal data", "y")], study)
    bands = [t for t in fig.data if t.fill == "toself" and t.yaxis == "y2" and "ideal" in t.name]
    np.testing.assert_allclose(np.asarray(bands[0].y), np.concatenate([1.1 * study / ref, (0.9 * study / ref)[::-1]]))
    with pytest.raises(PPNNError, match="no 'mlp-tracker' rows"):
        degradation_figure(table, cut="1 sigma")
    with pytest.raises(PPNNError, match="different planes"):
        degradation_figure(pd.concat([_curve("mlp-tracker", ref), _curve("ppnn-study", study[:3])]))


# ------------------------------------------------------------------ the shipped-model rule and scanners
@pytest.fixture(scope="module")
def models_dir(tmp_path_factory) -> Path:
    """The shipped ideal full-physics model and a copy marked as trained on the silicon-strip measurement."""
    root = tmp_path_factory.mktemp("models")
    shutil.copytree(IDEAL_MODEL, root / "ppnn-water200-full")
    d = root / "ppnn-water200-full-silicon-strip"
    shutil.copytree(IDEAL_MODEL, d)
    meta = json.loads((d / "meta.json").read_text())
    meta["name"] = d.name
    meta["training_data"] = {**meta["training_data"], "inputs": "measured", "scanner": "silicon-strip"}
    (d / "meta.json").write_text(json.dumps(meta))
    return root


def _pick(models_dir: Path, scanner) -> str:
    z = np.linspace(0.0, 200.0, 201)
    return select_shipped_model(energy_MeV=200.0, z_mm=z, phantom=water_phantom(200.0).to_json_dict(),
                                physics="full", models_dir=models_dir, scanner=scanner).name


def test_shipped_rule_picks_the_scanner_model_only_for_that_scanner(models_dir) -> None:
    assert _pick(models_dir, None) == "ppnn-water200-full"
    assert _pick(models_dir, "ideal") == "ppnn-water200-full"
    assert _pick(models_dir, "silicon-strip") == "ppnn-water200-full-silicon-strip"
    assert _pick(models_dir, load_scanner("silicon-strip").to_json_dict()) == "ppnn-water200-full-silicon-strip"
    assert _pick(models_dir, "thick-tracker") == "ppnn-water200-full"  # no model for it: the ideal-data one
    text = describe_shipped_model(models_dir / "ppnn-water200-full", scanner="thick-tracker")
    assert "scanner is thick-tracker" in text and "ideal data" in text
    assert "measurement of scanner silicon-strip" in describe_shipped_model(
        models_dir / "ppnn-water200-full-silicon-strip", scanner="silicon-strip")
    assert [scanner_name(v) for v in (None, "", "ideal", {"name": "ideal"}, {}, " silicon-strip ")] == \
        [None, None, None, None, None, "silicon-strip"]


def test_shipped_rule_never_gives_an_ideal_set_a_scanner_model(models_dir, tmp_path) -> None:
    only = tmp_path / "only"
    shutil.copytree(models_dir / "ppnn-water200-full-silicon-strip", only / "ppnn-water200-full-silicon-strip")
    with pytest.raises(ModelError, match="trained on ideal data"):
        _pick(only, None)
    assert _pick(only, "silicon-strip") == "ppnn-water200-full-silicon-strip"


def test_report_shows_the_committed_scanner_comparison() -> None:
    """fig-scanner of the report from docs/scanner_quality.json: both cuts, the summary is the mean over 10-190 mm."""
    path = Path(__file__).resolve().parents[1] / "docs" / "scanner_quality.json"
    q = json.loads(path.read_text())
    res = build_report(ReportInputs(scanner_quality=q))
    items = [it for it in res.items if it.figure_id.startswith("fig-scanner")]
    assert [it.figure_id for it in items] == ["fig-scanner", "fig-scanner-3sigma"] and "fig-scanner" not in res.skipped
    summ = items[0].tables["summary"]
    t = pd.DataFrame(q["table"])
    g = t[(t["method"] == "mlp-tracker") & (t["cut"] == "3 sigma") & (t["z_mm"] >= 10) & (t["z_mm"] <= 190)]
    row = summ[(summ["method"] == "mlp-tracker") & (summ["cut"] == "3 sigma")]
    assert row["mean_rmse_mm"].item() == pytest.approx(g["rmse_mm"].mean(), rel=1e-12)
    assert {"ppnn-measured", "ppnn-study"} <= set(summ["method"])
    assert res.key_numbers["scanner"]["goals"] == q["goals"]


@pytest.mark.parametrize(("name", "method"), [("ppnn-water200-full-silicon-strip", "ppnn"),
                                              ("ppnn-plus-water200-full-silicon-strip", "ppnn-plus")])
def test_scanner_trained_models_get_the_measurement_in_the_pipeline(si_scan, name, method) -> None:
    """The shipped scanner-trained models take measured inputs: the CLI's pipeline feeds them what
    predict_measured feeds them (not the true face values), and the rule picks them for the scanner."""
    model = SHIPPED_MODELS_DIR / name
    if not model.is_dir():
        pytest.skip(f"{name} not shipped")
    est = make_estimator(method, si_scan.z_mm, energy_MeV=200.0, model=model)
    assert est.inputs == "measured"
    fields = {k: getattr(si_scan, k) for k in fields_for(est, si_scan)}
    e_in = entry_energy_of(si_scan.meta)
    px, py = predict_xy(est, fields, energy_in_MeV=e_in)
    f = measured_inputs(si_scan, energy_in_MeV=e_in)
    qx, qy = est.predict_xy(f) if method == "ppnn-plus" else predict_measured(est, si_scan, energy_in_MeV=e_in)
    np.testing.assert_array_equal(px, qx)
    np.testing.assert_array_equal(py, qy)
    assert np.array_equal(px[:, 0], f["x_in_mm"].astype(px.dtype))  # the measured entry, not the true one
    arch = "ppnn-plus" if method == "ppnn-plus" else "ppnn"
    chosen = select_shipped_model(energy_MeV=200.0, z_mm=si_scan.z_mm, phantom=si_scan.meta.phantom,
                                  physics="full", arch=arch, scanner=si_scan.meta.extra["scanner"])
    assert chosen.name == name
