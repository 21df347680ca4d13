"""PPNN+: features and symmetries, the MLP baseline, training with sigma, model files, estimator."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from ppnn.core.errors import ModelError, PPNNError
from ppnn.nn.modelio import META_FILE, load_model
from ppnn.nn.plus import (
    PLUS_FEATURES,
    PPNNPlus,
    PPNNPlusConfig,
    mlp_baseline_operator,
    plus_features,
)
from ppnn.nn.plus_training import ONE_SIGMA_COVERAGE, fit_linear_baseline, plus_samples
from ppnn.nn.training import TrainConfig, train, train_to_dir, training_data_from_arrays
from ppnn.reco.mlp import MLPEstimator, mlp_operator
from ppnn.reco.mlp_coefficients import builtin_coefficients
from ppnn.reco.ppnn_plus import PPNNPlusEstimator

Z51 = np.linspace(0.0, 200.0, 51)


def _mlp_base(z=Z51):
    return mlp_baseline_operator(mlp_operator(z, builtin_coefficients(200.0)), z)


def test_config_validates_and_round_trips():
    cfg = PPNNPlusConfig(hidden=(8, 4), n_outputs=49, baseline="linear")
    assert PPNNPlusConfig.from_json_dict(cfg.to_json_dict()) == cfg
    assert cfg.features == PLUS_FEATURES and cfg.n_inputs == 5 and "ang_in_own" not in cfg.to_json_dict()["net_inputs"]
    with pytest.raises(ModelError, match="baseline"):
        PPNNPlusConfig(baseline="spline")
    with pytest.raises(ModelError, match="hidden"):
        PPNNPlusConfig(hidden=(0,))
    with pytest.raises(ModelError, match="not a ppnn-plus"):
        PPNNPlusConfig.from_json_dict({"type": "dense-relu", "features": ["dx", "dtheta"]})
    with pytest.raises(ModelError, match="features"):
        PPNNPlusConfig.from_json_dict(cfg.to_json_dict() | {"features": ["dx"]})
    with pytest.raises(PPNNError, match="TrainConfig.arch"):
        TrainConfig(arch="resnet")
    with pytest.raises(PPNNError, match="TrainConfig.baseline"):
        TrainConfig(arch="ppnn-plus", baseline="spline")
    # from_recipe gives PPNN+ its own trunk unless hidden is given
    assert TrainConfig.from_recipe("fast", arch="ppnn-plus").hidden == (64, 128, 128)
    assert TrainConfig.from_recipe("fast", arch="ppnn-plus", hidden=(8,)).hidden == (8,)
    assert TrainConfig.from_recipe("fast").hidden == (24, 48, 96)


def test_features_are_translation_rotation_and_mirror_invariant():
    from ppnn.nn.plus import NET_INPUTS

    rng = np.random.default_rng(3)
    a = [rng.normal(0, 3, 20), rng.normal(0, 0.02, 20), rng.normal(0, 3, 20), rng.normal(0, 0.04, 20)] * 2
    e = rng.uniform(60, 90, 20)
    f = plus_features(*a, e, length_mm=200.0)
    assert f.shape == (20, 6) and f.dtype == np.float32
    np.testing.assert_allclose(f[:, 0], a[2] - a[0] - 200.0 * a[1], rtol=1e-6)
    np.testing.assert_allclose(f[:, 2], a[3] - a[1], rtol=1e-6)
    # shifting both entry and exit of either projection changes nothing
    shifted = [a[0] + 7.5, a[1], a[2] + 7.5, a[3], a[4] - 3.0, a[5], a[6] - 3.0, a[7]]
    np.testing.assert_allclose(plus_features(*shifted, e, length_mm=200.0), f, atol=3e-6)
    # tilting either projection's entry (theta_in + t, exit moved by t L, exit angle + t) changes only
    # ang_in_own, which the network does not read
    t = 0.015
    tilted = [a[0], a[1] + t, a[2] + 200.0 * t, a[3] + t, a[4], a[5] - t, a[6] - 200.0 * t, a[7] - t]
    g = plus_features(*tilted, e, length_mm=200.0)
    np.testing.assert_allclose(g[:, NET_INPUTS], f[:, NET_INPUTS], atol=1e-5)
    np.testing.assert_allclose(g[:, 1], f[:, 1] + t, atol=1e-7)
    # mirroring the other projection (y -> -y) gives exactly the same features
    mirrored = a[:4] + [-a[4], -a[5], -a[6], -a[7]]
    np.testing.assert_array_equal(plus_features(*mirrored, e, length_mm=200.0), f)
    assert np.all(f[:, 4] >= 0)  # the other projection enters with a deflection >= 0
    np.testing.assert_allclose(f[:, 5], e.astype(np.float32))
    with pytest.raises(ModelError, match="length_mm"):
        plus_features(*a, e, length_mm=0.0)


def test_mlp_baseline_is_the_mlp_offset_from_the_entry():
    """Independent check: the MLP estimator's path minus x_in equals (dev, theta_in, defl) @ base."""
    base = _mlp_base()
    assert base.shape == (3, 49)
    # the MLP is rotation invariant for small angles: its entry-angle row is the straight line z - z_in
    np.testing.assert_allclose(base[1], Z51[1:-1], atol=1e-9)
    rng = np.random.default_rng(5)
    x_in, th_in = rng.normal(0, 3, 50), rng.normal(0, 0.02, 50)
    x_out, th_out = x_in + rng.normal(0, 3.5, 50), rng.normal(0, 0.04, 50)
    path = MLPEstimator(Z51, builtin_coefficients(200.0)).predict(x_in, th_in, x_out, th_out)
    f = plus_features(x_in, th_in, x_out, th_out, x_in, th_in, x_out, th_out, np.full(50, 80.0), length_mm=200.0)
    np.testing.assert_allclose(f[:, :3].astype(np.float64) @ base, path[:, 1:-1] - x_in[:, None], atol=2e-5)
    broken = mlp_operator(Z51, builtin_coefficients(200.0)).copy()
    broken[0, 10] += 0.01
    with pytest.raises(ModelError, match="translation invariant"):
        mlp_baseline_operator(broken, Z51)


def test_untrained_network_is_its_baseline_and_buffers_are_checked():
    net = PPNNPlus(PPNNPlusConfig(hidden=(8, 8), n_outputs=49))
    base = _mlp_base()
    out_std = np.linspace(0.1, 0.5, 49).astype(np.float32)
    net.set_buffers(base_op=base.astype(np.float32), out_mean=np.full(49, 0.25, np.float32), out_std=out_std,
                    sigma_scale=np.full(49, 2.0, np.float32))
    f = torch.from_numpy(plus_features(*[np.random.default_rng(1).normal(size=6) for _ in range(8)], np.full(6, 80.0),
                                       length_mm=200.0))
    off, sig = net.predict(f)
    np.testing.assert_allclose(off.numpy(), f[:, :3].numpy() @ base.astype(np.float32) + 0.25, atol=1e-5)
    np.testing.assert_allclose(sig.numpy(), np.broadcast_to(2 * out_std, (6, 49)), rtol=1e-6)
    with pytest.raises(ModelError, match="shape"):
        net.set_buffers(base_op=np.zeros((4, 49)))
    with pytest.raises(ModelError, match="> 0"):
        net.set_buffers(out_std=np.zeros(49))
    with pytest.raises(ModelError, match="unknown buffer"):
        net.set_buffers(weights=np.zeros(3))


def _hetero_data(n=3000, seed=0):
    """Straight tracks + noise whose std is 3x larger for a low exit energy (known truth)."""
    rng = np.random.default_rng(seed)
    p = Z51.size
    t = Z51 / Z51[-1]
    noisy = rng.random(n) < 0.5
    e_out = np.where(noisy, 70.0, 90.0) + rng.normal(0, 0.5, n)
    level = np.where(noisy, 0.6, 0.2)  # mm
    paths = []
    ang = []
    for _ in range(2):
        x_in = rng.normal(0, 2, n)
        slope = rng.normal(0, 0.02, n)
        bump = level[:, None] * rng.normal(size=(n, 1)) * np.sin(np.pi * t)[None, :]  # (n, P)
        x = x_in[:, None] + slope[:, None] * Z51[None, :] + bump
        paths.append(x.astype(np.float32))
        ang.append((slope, slope))
    data = training_data_from_arrays(Z51, paths[0], ang[0][0], ang[0][1], paths[1], ang[1][0], ang[1][1],
                                     energy_MeV=200.0, physics="synthetic", energy_out_MeV=e_out)
    return data, noisy, level


def test_sigma_learns_the_known_noise_level_and_is_calibrated():
    data, noisy, level = _hetero_data()
    cfg = TrainConfig.from_recipe("fast", arch="ppnn-plus", baseline="linear", hidden=(16, 16), epochs=12,
                                  batch_size=256, lr=1e-2, num_threads=1)
    res = train(data, cfg, progress=False)
    net = res.net
    assert isinstance(net, PPNNPlus) and res.best_epoch >= 1
    feats = torch.from_numpy(plus_samples(data, data.energy_out_MeV))
    off, sig = net.predict(feats)
    s_mid = sig.numpy()[:, 24]  # the bump's maximum (sin = 1): true std = level
    lv = np.r_[level, level]
    hi, lo = np.median(s_mid[lv > 0.4]), np.median(s_mid[lv < 0.4])
    assert hi / lo == pytest.approx(3.0, rel=0.25)
    assert hi == pytest.approx(0.6, rel=0.2) and lo == pytest.approx(0.2, rel=0.25)
    # the per-depth calibration scale stays near 1 for Gaussian noise
    ex = res.extra_validation
    assert ex["baseline"] == "linear" and 0.5 < ex["sigma_scale_min"] <= ex["sigma_scale_max"] < 2.0
    hist = res.history
    assert {"val_nll", "val_objective", "val_coverage_1sigma", "val_mse_mm2"} <= set(hist[0])
    assert hist[-1]["val_objective"] < hist[0]["val_objective"]
    assert ONE_SIGMA_COVERAGE == pytest.approx(0.6826894921, abs=1e-10)  # erf(1/sqrt 2)


def test_linear_baseline_is_least_squares():
    rng = np.random.default_rng(2)
    depth = np.linspace(10, 190, 7)
    own = np.c_[rng.normal(0, 3, 500), rng.normal(0, 0.02, 500), rng.normal(0, 0.04, 500)]
    true = rng.normal(size=(3, 7))
    true[1] = depth  # a straight line along the entry direction
    y = (own @ true + 0.3 + rng.normal(0, 1e-3, (500, 7))).astype(np.float32)
    got = fit_linear_baseline(own, y, depth)
    np.testing.assert_array_equal(got[1], depth)  # the entry-angle row is geometry, not fitted
    # the other rows: numpy's least squares with an intercept on y - theta_in * depth
    ref = np.linalg.lstsq(np.c_[np.ones(500), own[:, [0, 2]]], y.astype(np.float64) - np.outer(own[:, 1], depth),
                          rcond=None)[0]
    np.testing.assert_allclose(got[[0, 2]], ref[1:], rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(got, true, atol=5e-3)
    # a constant input (theta_in = 0: the study's pencil beam) leaves the fit well defined
    own[:, 1] = 0.0
    assert np.all(np.isfinite(fit_linear_baseline(own, y, depth)))


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    from ppnn.sim.synthetic import make_synthetic_trackset
    from ppnn.nn.training import training_data_from_trackset

    ts = make_synthetic_trackset(1200, n_planes=51, seed=7, nuclear_fraction=0.15)
    cfg = TrainConfig.from_recipe("fast", arch="ppnn-plus", baseline="mlp", hidden=(16, 16), epochs=3,
                                  batch_size=256, num_threads=1)
    out = tmp_path_factory.mktemp("m") / "ppnn-plus-test"
    train_to_dir(training_data_from_trackset(ts, file="synthetic"), out, cfg, progress=False,
                 baseline_operator=_mlp_base(ts.z_mm))
    return out, ts


def test_model_file_round_trip_and_meta(model_dir):
    out, ts = model_dir
    meta = json.loads((out / META_FILE).read_text())
    assert meta["architecture"]["type"] == "ppnn-plus" and meta["architecture"]["baseline"] == "mlp"
    assert meta["training"]["config"]["arch"] == "ppnn-plus"
    v = meta["validation"]
    assert {"nll_normalised", "coverage_1sigma_uncalibrated", "sigma_scale_min", "rmse_mm"} <= set(v)
    loaded = load_model(out, expect_energy_MeV=200.0, expect_z_mm=ts.z_mm)
    assert isinstance(loaded.net, PPNNPlus)
    np.testing.assert_allclose(loaded.net.base_op.numpy(), _mlp_base(ts.z_mm), rtol=1e-6, atol=1e-7)
    # a tensor of the wrong shape in the architecture is refused with the tensor named
    meta["architecture"]["hidden"] = [16, 8]
    (out / META_FILE).write_text(json.dumps(meta))
    try:
        with pytest.raises(ModelError, match="tensor"):
            load_model(out)
    finally:
        meta["architecture"]["hidden"] = [16, 16]
        (out / META_FILE).write_text(json.dumps(meta))


def test_estimator_paths_sigmas_and_invariances(model_dir):
    out, ts = model_dir
    est = PPNNPlusEstimator(out, ts.z_mm, energy_MeV=200.0)
    fields = {f: getattr(ts, f) for f in ("x_mm", "y_mm", "theta_in_rad", "theta_out_rad", "phi_in_rad",
                                          "phi_out_rad", "energy_out_MeV")}
    px, py, sx, sy = est.predict_xy_sigma(fields)
    n, p = ts.x_mm.shape
    assert px.shape == (n, p) and sx.shape == (n, p - 2) and np.all(sx > 0) and np.all(sy > 0)
    np.testing.assert_array_equal(px[:, 0], ts.x_mm[:, 0])
    np.testing.assert_array_equal(py[:, -1], ts.y_mm[:, -1])
    # one projection at a time gives the same numbers
    one = est.predict(ts.x_mm[:, 0], ts.theta_in_rad, ts.x_mm[:, -1], ts.theta_out_rad, other_in_mm=ts.y_mm[:, 0],
                      other_ang_in_rad=ts.phi_in_rad, other_out_mm=ts.y_mm[:, -1], other_ang_out_rad=ts.phi_out_rad,
                      energy_out_MeV=ts.energy_out_MeV)
    np.testing.assert_array_equal(one, px)
    # a shifted x entry shifts the x path and leaves its sigmas alone; so does mirroring y (exactly even)
    moved = dict(fields, x_mm=ts.x_mm + 4.0, y_mm=-ts.y_mm, phi_in_rad=-ts.phi_in_rad, phi_out_rad=-ts.phi_out_rad)
    mx, _, msx, _ = est.predict_xy_sigma(moved)
    np.testing.assert_allclose(mx, px + 4.0, atol=2e-5)
    np.testing.assert_allclose(msx, sx, rtol=1e-5)
    # a tilted entry direction tilts the predicted path by the same angle (small-angle rotation invariance)
    t = 0.02
    tilted = dict(fields, x_mm=ts.x_mm + t * ts.z_mm[None, :].astype(np.float32), theta_in_rad=ts.theta_in_rad + t,
                  theta_out_rad=ts.theta_out_rad + t)
    tx, _, tsx, _ = est.predict_xy_sigma(tilted)
    np.testing.assert_allclose(tx, px + t * ts.z_mm[None, :], atol=5e-5)
    np.testing.assert_allclose(tsx, sx, rtol=1e-4)
    with pytest.raises(PPNNError, match="energy_out_MeV"):
        est.predict_xy({k: v for k, v in fields.items() if k != "energy_out_MeV"})
    assert est.metadata()["method"] == "ppnn-plus"


def test_estimator_refuses_a_study_model(tmp_path):
    from ppnn.sim.synthetic import make_synthetic_trackset
    from ppnn.nn.training import training_data_from_trackset

    ts = make_synthetic_trackset(300, n_planes=51, seed=1)
    out = tmp_path / "ppnn-small"
    train_to_dir(training_data_from_trackset(ts), out, TrainConfig(epochs=1, batch_size=64), progress=False)
    with pytest.raises(ModelError, match="not a PPNN\\+"):
        PPNNPlusEstimator(out)
    assert math.isfinite(load_model(out).meta["validation"]["rmse_mm"])


def test_shipped_selection_keeps_the_families_apart(model_dir, tmp_path):
    """A PPNN+ model in the models folder is never picked for ``ppnn`` and the reverse."""
    import shutil

    from ppnn.nn.shipped import list_shipped_models, select_shipped_model
    from ppnn.nn.training import training_data_from_trackset
    from ppnn.reco.ppnn_estimator import PPNNEstimator
    from ppnn.sim.synthetic import make_synthetic_trackset

    plus_dir, ts = model_dir
    root = tmp_path / "models"
    shutil.copytree(plus_dir, root / "a-ppnn-plus")  # sorts before the PPNN
    train_to_dir(training_data_from_trackset(make_synthetic_trackset(200, n_planes=51, seed=2)), root / "b-ppnn",
                 TrainConfig(epochs=1, batch_size=64), progress=False)
    assert {m["name"]: m["arch"] for m in list_shipped_models(root)} == {"a-ppnn-plus": "ppnn-plus",
                                                                         "b-ppnn": "ppnn-study"}
    kw = dict(energy_MeV=200.0, z_mm=ts.z_mm, phantom=ts.meta.phantom, physics=ts.meta.physics, models_dir=root)
    assert select_shipped_model(**kw, arch="ppnn").name == "b-ppnn"
    assert select_shipped_model(**kw, arch="ppnn-study").name == "b-ppnn"
    assert select_shipped_model(**kw, arch="ppnn-plus").name == "a-ppnn-plus"
    with pytest.raises(ModelError, match="PPNN\\+ model: use method ppnn-plus"):
        PPNNEstimator(root / "a-ppnn-plus")


def test_mu_scale_is_the_clipped_least_squares_shrinkage():
    from ppnn.nn.plus_training import fit_mu_scale

    gen = torch.Generator().manual_seed(0)
    net = PPNNPlus(PPNNPlusConfig(hidden=(8,), n_outputs=3), generator=gen)
    with torch.no_grad():
        net.head_mu.weight.normal_(generator=gen)
    x = torch.randn(4000, 5, generator=gen)
    with torch.no_grad():
        mu, _ = net(x)
    noise = 0.1 * torch.randn(4000, 3, generator=gen)
    # depth 0: half the correction is real; depth 1: none of it; depth 2: more than all of it
    r = torch.stack([0.5 * mu[:, 0], torch.zeros(4000), 2.0 * mu[:, 2]], dim=1) + noise
    alpha = fit_mu_scale(net, x, r, batch=1000)
    ref = float((mu[:, 0] * r[:, 0]).sum() / mu[:, 0].square().sum())
    assert alpha[0] == pytest.approx(ref, rel=1e-5) and alpha[0] == pytest.approx(0.5, abs=0.05)
    assert 0.0 <= alpha[1] < 0.05 and alpha[2] == 1.0
    net.set_buffers(mu_scale=alpha.astype(np.float32))
    with pytest.raises(ModelError, match="mu_scale"):
        net.set_buffers(mu_scale=np.full(3, 1.5, np.float32))


def test_registry_builds_ppnn_plus_and_the_pipeline_uses_both_projections(model_dir):
    from ppnn.reco.pipeline import fields_for, predict_xy, reconstruct
    from ppnn.reco.registry import ESTIMATORS, make_estimator

    out, ts = model_dir
    assert ESTIMATORS["ppnn-plus"].needs_model
    est = make_estimator("ppnn-plus", ts.z_mm, energy_MeV=200.0, model=out)
    assert isinstance(est, PPNNPlusEstimator) and "energy_out_MeV" in fields_for(est)
    with pytest.raises(ModelError, match="200 MeV"):
        make_estimator("ppnn-plus", ts.z_mm, energy_MeV=230.0, model=out)
    px, py = reconstruct(ts, est)
    fx, fy = predict_xy(est, {f: getattr(ts, f) for f in fields_for(est)})
    np.testing.assert_array_equal(px, fx)
    np.testing.assert_array_equal(py, fy)


def test_reconstruct_file_writes_the_sigmas(model_dir, tmp_path):
    import h5py

    from ppnn.io.trackset import write_trackset
    from ppnn.reco.pipeline import reconstruct_file

    out, ts = model_dir
    tracks = write_trackset(tmp_path / "t.h5", ts)
    st = reconstruct_file(tracks, tmp_path / "paths.h5", "ppnn-plus", model=out, chunk_size=500, progress=False)
    assert st.n_tracks == ts.x_mm.shape[0]
    est = PPNNPlusEstimator(out, ts.z_mm)
    px, py, sx, sy = est.predict_xy_sigma({f: getattr(ts, f) for f in ("x_mm", "y_mm", "theta_in_rad",
                                                                        "theta_out_rad", "phi_in_rad",
                                                                        "phi_out_rad", "energy_out_MeV")})
    with h5py.File(tmp_path / "paths.h5") as h5:
        assert h5["x_sigma_mm"].shape == (ts.x_mm.shape[0], ts.z_mm.size - 2)
        assert h5["y_sigma_mm"].attrs["units"] == "mm"
        np.testing.assert_allclose(h5["x_pred_mm"][:], px, atol=1e-5)
        np.testing.assert_allclose(h5["x_sigma_mm"][:], sx, rtol=1e-6)
        np.testing.assert_allclose(h5["y_sigma_mm"][:], sy, rtol=1e-6)
        assert "x_sigma_mm" in json.loads(h5.attrs["metadata_json"])["sigma"]
    # a per-projection method writes no sigmas
    reconstruct_file(tracks, tmp_path / "mlp.h5", "mlp", progress=False)
    with h5py.File(tmp_path / "mlp.h5") as h5:
        assert "x_sigma_mm" not in h5


def test_cli_trains_and_reconstructs_ppnn_plus(tmp_path, capsys):
    import h5py

    from ppnn.cli.main import main
    from ppnn.io.trackset import write_trackset
    from ppnn.sim.synthetic import make_synthetic_trackset

    tracks = write_trackset(tmp_path / "t.h5", make_synthetic_trackset(400, n_planes=51, seed=9, nuclear_fraction=0.1))
    out = tmp_path / "plus"
    assert main(["train", "--arch", "ppnn-plus", "--tracks", str(tracks), "--out", str(out), "--epochs", "1",
                 "--batch-size", "128", "--hidden", "8,8", "--quiet"]) == 0
    meta = json.loads((out / META_FILE).read_text())
    assert meta["architecture"]["type"] == "ppnn-plus" and meta["architecture"]["hidden"] == [8, 8]
    np.testing.assert_allclose(load_model(out).net.base_op.numpy(), _mlp_base(), rtol=1e-6, atol=1e-7)
    capsys.readouterr()
    assert main(["reconstruct", "--tracks", str(tracks), "--method", "ppnn-plus", "--model", str(out),
                 "--out", str(tmp_path / "p.h5"), "--no-progress"]) == 0
    with h5py.File(tmp_path / "p.h5") as h5:
        assert h5["x_sigma_mm"].shape == (400, 49)
    assert main(["train", "--arch", "ppnn-plus", "--tracks", str(tracks), "--out", str(tmp_path / "bad"),
                 "--hidden", "8,x"]) == 2
    assert "--hidden" in capsys.readouterr().err and not (tmp_path / "bad").exists()
