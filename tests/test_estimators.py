"""SLP, CSP, the estimator registry, reconstruct, and the reconstruct/evaluate/calibrate-mlp commands."""

from __future__ import annotations

import json
import subprocess
import sys

import h5py
import numpy as np
import pytest

from ppnn.cli.main import main
from ppnn.core.errors import PhysicsConfigError, PPNNError
from ppnn.reco.registry import ESTIMATORS, make_estimator, predict_xy, reconstruct
from ppnn.reco.csp import CSPEstimator, _pstar_range_mm, csda_range_water_mm, lambda_factors
from ppnn.reco.mlp_coefficients import schulte_200MeV_water
from ppnn.reco.slp import SLPEstimator

Z = np.linspace(0.0, 200.0, 201)


def tracks(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    return (rng.normal(0, 3, n), rng.normal(0, 0.03, n), rng.normal(0, 4, n), rng.normal(0, 0.04, n))


def test_slp_is_the_chord():
    x_in, th_in, x_out, th_out = tracks(100)
    p = SLPEstimator(Z).predict(x_in, th_in, x_out, th_out)
    expect = x_in[:, None] + (x_out - x_in)[:, None] * Z / 200.0
    assert np.abs(p - expect).max() < 1e-12
    assert np.array_equal(p[:, 0], x_in) and np.array_equal(p[:, -1], x_out)


def test_pstar_fallback_table():
    # REFERENCE.md section 1 (PSTAR): 259.6 mm at 200 MeV, 77.18 mm at 100 MeV
    assert _pstar_range_mm(np.array([200.0, 100.0])) == pytest.approx([259.6, 77.18], rel=1e-9)
    assert _pstar_range_mm(np.array([230.0]))[0] == pytest.approx(329.5, rel=2e-3)
    r, _ = csda_range_water_mm(np.array([200.0]))      # whichever table is in use
    assert r[0] == pytest.approx(259.6, rel=0.01)


def test_lambda_factors_published_form():
    lam0, lam1 = lambda_factors(np.array([0.0, 259.6, 200.0]), 259.6)
    assert lam0 == pytest.approx([1.01, 1.44, 1.01 + 0.43 * (200 / 259.6) ** 2])
    assert lam1 == pytest.approx([0.99, 0.53, 0.99 - 0.46 * (200 / 259.6) ** 2])


def test_csp_endpoints_and_tangents():
    z = np.concatenate([[0.0, 1e-4], np.linspace(1, 199, 50), [200 - 1e-4, 200.0]])
    x_in, th_in, x_out, th_out = tracks(200, 1)
    est = CSPEstimator(z, 200.0)
    p = est.predict(x_in, th_in, x_out, th_out)
    assert np.array_equal(p[:, 0], x_in) and np.array_equal(p[:, -1], x_out)
    slope_in = (p[:, 1] - p[:, 0]) / 1e-4
    slope_out = (p[:, -1] - p[:, -2]) / 1e-4
    assert np.abs(slope_in - np.tan(th_in)).max() < 1e-4
    assert np.abs(slope_out - np.tan(th_out)).max() < 1e-4


def test_csp_stays_on_a_straight_line():
    # both tangents parallel to the chord: the Hermite curve stays on the line for any Lambda
    rng = np.random.default_rng(2)
    x_in, th = rng.normal(0, 3, 30), rng.normal(0, 0.05, 30)
    x_out = x_in + 200.0 * np.tan(th)
    p = CSPEstimator(Z, 200.0).predict(x_in, th, x_out, th,
                                       energy_in_MeV=np.full(30, 200.0), energy_out_MeV=np.full(30, 87.0))
    assert np.abs(p - (x_in[:, None] + Z * np.tan(th)[:, None])).max() < 1e-9


def test_csp_wepl_changes_the_path_between_the_ends():
    x_in, th_in, x_out, th_out = tracks(50, 3)
    est = CSPEstimator(Z, 200.0)
    a = est.predict(x_in, th_in, x_out, th_out, energy_in_MeV=np.full(50, 200.0),
                    energy_out_MeV=np.full(50, 190.0))
    b = est.predict(x_in, th_in, x_out, th_out, energy_in_MeV=np.full(50, 200.0),
                    energy_out_MeV=np.full(50, 60.0))
    assert np.abs(a - b)[:, 1:-1].max() > 1e-3
    assert np.array_equal(a[:, [0, -1]], b[:, [0, -1]])
    w = est.track_wepl_mm(np.array([200.0]), np.array([86.5]))
    assert w[0] == pytest.approx(200.0, rel=0.02)     # CSDA: 200 MeV -> 86.5 MeV after 200 mm


def test_registry_and_errors():
    assert set(ESTIMATORS) == {"slp", "csp", "mlp", "mlp-reference", "ppnn"}
    for m in ("slp", "csp", "mlp", "mlp-reference"):
        est = make_estimator(m, Z, energy_MeV=200.0)
        assert est.name == m
        json.dumps(est.metadata())
    with pytest.raises(PPNNError, match="method: expected one of"):
        make_estimator("spline", Z, energy_MeV=200.0)
    with pytest.raises(PPNNError, match="model directory is required"):
        make_estimator("ppnn", Z, energy_MeV=200.0)
    with pytest.raises(PhysicsConfigError, match="no built-in MLP coefficients"):
        make_estimator("mlp", Z, energy_MeV=180.0)
    with pytest.raises(PPNNError, match="x_out_mm: expected length 3"):
        SLPEstimator(Z).predict(np.zeros(3), np.zeros(3), np.zeros(4), np.zeros(3))
    with pytest.raises(PPNNError, match="contains NaN"):
        SLPEstimator(Z).predict(np.array([np.nan]), np.zeros(1), np.zeros(1), np.zeros(1))


def test_estimators_import_without_torch():
    code = "import sys, ppnn.reco.registry; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def synthetic(n: int = 400, seed: int = 5):
    from ppnn.sim.synthetic import make_synthetic_trackset

    return make_synthetic_trackset(n, seed=seed, nuclear_fraction=0.2)


def test_reconstruct_trackset():
    ts = synthetic()
    est = make_estimator("mlp", ts.z_mm, energy_MeV=200.0)
    px, py = reconstruct(ts, est)
    assert px.shape == ts.x_mm.shape
    assert np.array_equal(px[:, 0], ts.x_mm[:, 0]) and np.array_equal(py[:, -1], ts.y_mm[:, -1])
    ref = make_estimator("mlp-reference", ts.z_mm, energy_MeV=200.0)
    qx, qy = reconstruct(ts, ref)
    assert np.abs(px - qx).max() < 1e-6 and np.abs(py - qy).max() < 1e-6


@pytest.fixture(scope="module")
def track_file(tmp_path_factory):
    from ppnn.io.trackset import write_trackset

    path = tmp_path_factory.mktemp("tracks") / "syn.h5"
    write_trackset(path, synthetic(900, 7))
    return path


@pytest.mark.parametrize("method", ["slp", "csp", "mlp", "mlp-reference"])
def test_reconstruct_command(track_file, tmp_path, method):
    from ppnn.io.trackset import read_trackset

    out = tmp_path / "paths.h5"
    assert main(["reconstruct", "--tracks", str(track_file), "--method", method, "--out", str(out),
                 "--chunk-size", "250", "--no-progress"]) == 0
    ts = read_trackset(track_file)
    est = make_estimator(method, ts.z_mm, energy_MeV=200.0)
    px, py = reconstruct(ts, est)
    with h5py.File(out) as h5:
        meta = json.loads(h5.attrs["metadata_json"])
        assert meta["method"] == method
        assert np.abs(h5["x_pred_mm"][()] - px).max() < 1e-5
        assert np.abs(h5["y_pred_mm"][()] - py).max() < 1e-5
    if method.startswith("mlp"):
        assert meta["estimator"]["mlp_coefficients"]["a_MeV-2_mm-k"] == list(schulte_200MeV_water().a)
        assert meta["estimator"]["log_factor"] is True
    assert [p.name for p in tmp_path.iterdir()] == ["paths.h5"]      # no temp file left


def test_evaluate_command(track_file, tmp_path):
    out = tmp_path / "eval.json"
    assert main(["evaluate", "--tracks", str(track_file), "--methods", "slp,mlp,mlp-reference",
                 "--cut", "2", "--n-boot", "50", "--json", str(out), "--chunk-size", "300",
                 "--no-progress"]) == 0
    res = json.loads(out.read_text())
    assert 0.5 < res["cut"]["fraction_kept"] < 1.0
    m, r, s = (res["methods"][k] for k in ("mlp", "mlp-reference", "slp"))
    assert np.allclose(m["rmse_mm"], r["rmse_mm"], atol=1e-6)
    assert m["mean_rmse_mm"] < s["mean_rmse_mm"]
    assert all(lo <= v <= hi for lo, v, hi in zip(m["ci_low_mm"], m["rmse_mm"], m["ci_high_mm"]))
    assert m["rmse_mm"][0] == 0.0 and m["n_tracks"] == res["cut"]["n_kept"]


def test_calibrate_command(track_file, tmp_path):
    out = tmp_path / "coeffs.json"
    assert main(["calibrate-mlp", "--tracks", str(track_file), "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    a = doc["coefficients"]["a_MeV-2_mm-k"]
    # the synthetic set's 1/(beta^2 p^2) at the entrance: 7.51e-6 MeV^-2 at 200 MeV (REFERENCE.md 3)
    assert a[0] == pytest.approx(7.512e-6, rel=0.02)
    out2 = tmp_path / "p.h5"
    assert main(["reconstruct", "--tracks", str(track_file), "--method", "mlp", "--mlp-coeffs",
                 str(out), "--out", str(out2), "--no-progress"]) == 0
    with h5py.File(out2) as h5:
        meta = json.loads(h5.attrs["metadata_json"])
    assert meta["estimator"]["mlp_coefficients"]["a_MeV-2_mm-k"] == a


def test_predict_xy_uses_endpoints_only():
    ts = synthetic(50, 9)
    f = {k: getattr(ts, k) for k in ("theta_in_rad", "theta_out_rad", "phi_in_rad", "phi_out_rad")}
    f.update(x_in_mm=ts.x_mm[:, 0], x_out_mm=ts.x_mm[:, -1], y_in_mm=ts.y_mm[:, 0], y_out_mm=ts.y_mm[:, -1])
    est = make_estimator("slp", ts.z_mm, energy_MeV=200.0)
    a = predict_xy(est, f)
    b = reconstruct(ts, est)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])


def test_ppnn_through_registry_and_evaluate(track_file, tmp_path):
    torch = pytest.importorskip("torch")
    from ppnn.nn.network import PPNN, PPNNConfig
    from ppnn.nn.modelio import save_model

    net = PPNN(PPNNConfig(), generator=torch.Generator().manual_seed(0)).eval()
    d = tmp_path / "model"
    save_model(d, net, z_mm=Z, energy_MeV=200.0, phantom={"name": "water"}, physics="synthetic")
    est = make_estimator("ppnn", Z, energy_MeV=200.0, model_dir=str(d))
    assert est.name == "ppnn"
    with pytest.raises(PPNNError):
        make_estimator("ppnn", Z, energy_MeV=230.0, model_dir=str(d))
    out = tmp_path / "e.json"
    assert main(["evaluate", "--tracks", str(track_file), "--methods", "mlp,ppnn", "--model", str(d),
                 "--n-boot", "20", "--json", str(out), "--no-progress"]) == 0
    res = json.loads(out.read_text())
    assert set(res["methods"]) == {"mlp", "ppnn"} and res["cut"]["fraction_kept"] == 1.0


def test_csp_backends_agree():
    x_in, th_in, x_out, th_out = tracks(3000, 11)
    e_in, e_out = np.full(3000, 200.0), np.random.default_rng(0).uniform(70, 100, 3000)
    a = CSPEstimator(Z, 200.0, backend="numba", threads=2).predict(
        x_in, th_in, x_out, th_out, energy_in_MeV=e_in, energy_out_MeV=e_out)
    out = np.empty((3000, Z.size), dtype=np.float32)
    b = CSPEstimator(Z, 200.0, backend="numpy").predict(
        x_in, th_in, x_out, th_out, energy_in_MeV=e_in, energy_out_MeV=e_out, out=out)
    assert b is out and np.abs(a - b).max() < 1e-5


def test_calibration_policy_slab_uses_230MeV_water():
    from ppnn.reco.mlp_coefficients import coefficients_for, water_230MeV

    slab = {"name": "slab", "slabs": [{"material": "G4_WATER", "thickness_mm": 20.0},
                                      {"material": "Skull", "thickness_mm": 70.0}]}
    c, note = coefficients_for(230.0, phantom=slab)
    assert c == water_230MeV() and "built-in" in note
    # no built-in set at 180 MeV: a water track set is fitted from its own table ...
    water = {"name": "water", "slabs": [{"material": "G4_WATER", "thickness_mm": 200.0}]}
    f = water_230MeV().evaluate(Z)
    c2, note2 = coefficients_for(180.0, phantom=water, z_mm=Z, mean_inv_beta2p2_MeV2=f)
    assert c2.a == pytest.approx(water_230MeV().a, rel=1e-6) and "fitted" in note2
    # ... but a slab set is refused
    with pytest.raises(PhysicsConfigError, match="calibrate-mlp"):
        coefficients_for(180.0, phantom=slab, z_mm=Z, mean_inv_beta2p2_MeV2=f)
    with pytest.raises(PPNNError, match="energy_MeV"):
        make_estimator("csp", Z)
