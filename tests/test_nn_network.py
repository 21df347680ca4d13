"""PPNN network and estimator: architecture as the study, normalisation, endpoints."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from ppnn.core.errors import ModelError
from ppnn.reco.ppnn_estimator import PPNNEstimator
from ppnn.nn.network import PPNN, PPNNConfig, count_parameters, feature_matrix
from ppnn.nn.modelio import LoadedModel, load_model, save_model
from ppnn.sim.synthetic import make_synthetic_trackset

Z_MM = np.linspace(0.0, 200.0, 201)


def _random_net(seed: int = 0, features=("dx", "dtheta")) -> PPNN:
    """A PPNN with seeded random weights and non-trivial normalisation."""
    g = torch.Generator().manual_seed(seed)
    net = PPNN(PPNNConfig(features=features), generator=g)
    f = len(features)
    net.set_normalisation(
        torch.randn(f, generator=g) * 0.1,
        torch.rand(f, generator=g) + 0.5,
        torch.randn(199, generator=g),
        torch.rand(199, generator=g) * 3 + 0.1,
    )
    return net.eval()


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("models") / "ppnn-test"
    save_model(d, _random_net(1), z_mm=Z_MM, energy_MeV=200.0, phantom={"name": "water"}, physics="synthetic")
    return d


def test_parameter_count_matches_the_study_architecture():
    # dense 2 -> 24 -> 48 -> 96 -> 199: sum of (fan_in + 1) * fan_out
    widths = [2, 24, 48, 96, 199]
    expected = sum((a + 1) * b for a, b in zip(widths[:-1], widths[1:]))
    net = PPNN(PPNNConfig())
    assert count_parameters(net) == expected == 25279
    assert [layer.out_features for layer in net.layers] == [24, 48, 96, 199]


def test_forward_shape_and_equals_numpy_relu_network():
    net = _random_net(2)
    u = torch.randn(17, 2, generator=torch.Generator().manual_seed(3))
    got = net(u)
    assert got.shape == (17, 199)
    # independent evaluation: ReLU after the first three layers, linear output
    h = u.numpy().astype(np.float64)
    for i, layer in enumerate(net.layers):
        h = h @ layer.weight.detach().numpy().T.astype(np.float64) + layer.bias.detach().numpy()
        if i < 3:
            h = np.maximum(h, 0.0)
    np.testing.assert_allclose(got.detach().numpy(), h, rtol=1e-5, atol=1e-5)


def test_predict_applies_input_and_output_normalisation():
    net = _random_net(4)
    f = torch.randn(9, 2, generator=torch.Generator().manual_seed(5))
    expected = net((f - net.in_mean) / net.in_std) * net.out_std + net.out_mean
    np.testing.assert_allclose(net.predict(f).numpy(), expected.detach().numpy(), rtol=1e-6, atol=1e-6)


def test_config_rejects_unknown_feature_and_bad_normalisation():
    with pytest.raises(ModelError, match="features.*unknown"):
        PPNNConfig(features=("dx", "energy"))
    with pytest.raises(ModelError, match="out_std.*> 0"):
        PPNN(PPNNConfig()).set_normalisation(torch.zeros(2), torch.ones(2), torch.zeros(199), torch.zeros(199))


def test_feature_matrix_is_the_study_difference_inputs():
    x_in, th_in = np.array([1.0, -2.0]), np.array([0.01, 0.0])
    x_out, th_out = np.array([4.0, -1.5]), np.array([0.03, -0.02])
    f = feature_matrix(("dx", "dtheta"), x_in, th_in, x_out, th_out)
    assert f.dtype == np.float32
    np.testing.assert_allclose(f, [[3.0, 0.02], [0.5, -0.02]], rtol=1e-6)


def _inputs(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    return (rng.normal(0, 2, n), rng.normal(0, 0.01, n), rng.normal(0, 4, n), rng.normal(0, 0.04, n))


def test_estimator_shape_endpoints_equal_measurements(model_dir):
    est = PPNNEstimator(model_dir, Z_MM, energy_MeV=200.0)
    x_in, th_in, x_out, th_out = _inputs(1000)
    pred = est.predict(x_in, th_in, x_out, th_out)
    assert pred.shape == (1000, 201)
    np.testing.assert_array_equal(pred[:, 0], x_in.astype(np.float32))
    np.testing.assert_array_equal(pred[:, -1], x_out.astype(np.float32))
    out = np.zeros((1000, 201))
    back = est.predict(x_in, th_in, x_out, th_out, out=out)
    assert back is out
    np.testing.assert_array_equal(out[:, 0], x_in)
    np.testing.assert_array_equal(out[:, -1], x_out)


def test_estimator_interior_equals_network_plus_entry_and_is_batch_independent(model_dir):
    loaded = load_model(model_dir)
    x_in, th_in, x_out, th_out = _inputs(333, seed=1)
    f = np.stack([x_out - x_in, th_out - th_in], 1).astype(np.float32)
    expected = loaded.net.predict(torch.from_numpy(f)).numpy() + x_in[:, None]
    small = PPNNEstimator(loaded, batch_size=7).predict(x_in, th_in, x_out, th_out, out=np.empty((333, 201)))
    big = PPNNEstimator(loaded).predict(x_in, th_in, x_out, th_out, out=np.empty((333, 201)))
    np.testing.assert_allclose(big[:, 1:-1], expected, rtol=1e-5, atol=5e-5)
    np.testing.assert_allclose(small, big, rtol=1e-5, atol=5e-5)  # float32 rounding only


def test_estimator_is_translation_invariant(model_dir):
    # the study's inputs are differences: shifting entry and exit shifts the whole path
    est = PPNNEstimator(model_dir)
    x_in, th_in, x_out, th_out = _inputs(200, seed=2)
    a = est.predict(x_in, th_in, x_out, th_out, out=np.empty((200, 201)))
    b = est.predict(x_in + 7.5, th_in, x_out + 7.5, th_out, out=np.empty((200, 201)))
    np.testing.assert_allclose(b - a, 7.5, atol=1e-5)


def test_estimator_restores_thread_count_and_metadata_is_json(model_dir):
    before = torch.get_num_threads()
    est = PPNNEstimator(model_dir, num_threads=1)
    est.predict(*_inputs(10))
    assert torch.get_num_threads() == before
    meta = json.loads(json.dumps(est.metadata()))
    assert meta["method"] == "ppnn"
    assert meta["model_id"].startswith("ppnn-test-")
    assert meta["energy_MeV"] == 200.0


def test_estimator_refuses_other_energy_and_planes(model_dir):
    with pytest.raises(ModelError, match="230 MeV"):
        PPNNEstimator(model_dir, Z_MM, energy_MeV=230.0)
    with pytest.raises(ModelError, match="plane count"):
        PPNNEstimator(model_dir, np.linspace(0.0, 200.0, 101))
    with pytest.raises(ModelError, match="plane count"):
        PPNNEstimator(load_model(model_dir), np.linspace(0.0, 200.0, 101))


def test_estimator_rejects_bad_inputs(model_dir):
    est = PPNNEstimator(model_dir)
    x_in, th_in, x_out, th_out = _inputs(5)
    with pytest.raises(ValueError, match="theta_in_rad"):
        est.predict(x_in, th_in[:3], x_out, th_out)
    with pytest.raises(ValueError, match="out"):
        est.predict(x_in, th_in, x_out, th_out, out=np.empty((5, 100)))


@pytest.mark.slow
def test_trained_ppnn_approaches_gaussian_optimum():
    """On Gaussian random-walk tracks the conditional mean of the path is linear in
    (dx, dtheta): a trained PPNN must come close to the least-squares affine fit."""
    from ppnn.nn.training import TrainConfig, split_tracks, train, training_data_from_trackset

    ts = make_synthetic_trackset(8000, seed=11)
    data = training_data_from_trackset(ts)
    cfg = TrainConfig.from_recipe("fast", epochs=25, batch_size=256, patience=None, seed=3, num_threads=1)
    result = train(data, cfg, progress=False)
    tr, va, _, _ = split_tracks(data.n_tracks, 2, 0.2, 3)

    def design(idx):
        return np.stack([np.ones(len(idx)), data.pos_out_mm[idx] - data.pos_in_mm[idx],
                         data.ang_out_rad[idx] - data.ang_in_rad[idx]], 1)

    coef, *_ = np.linalg.lstsq(design(tr), data.offsets_mm[tr].astype(np.float64), rcond=None)
    lin_mse = np.mean((data.offsets_mm[va] - design(va) @ coef) ** 2)
    est = PPNNEstimator(LoadedModel.from_net(result.net, meta={"model_id": "tmp"}, z_mm=data.z_mm, path=Path(".")))
    pred = est.predict(data.pos_in_mm[va], data.ang_in_rad[va], data.pos_out_mm[va], data.ang_out_rad[va])
    ppnn_mse = np.mean((pred[:, 1:-1] - (data.offsets_mm[va] + data.pos_in_mm[va, None])) ** 2)
    assert ppnn_mse < 1.05 * lin_mse
    assert ppnn_mse == pytest.approx(result.best_val_mse_mm2, rel=1e-3)


def test_linear_baseline_is_applied_saved_and_loaded(tmp_path):
    """The optional linear baseline adds u @ out_linear to the de-normalised output,
    and survives a save/load round trip (meta.json records it)."""
    g = torch.Generator().manual_seed(7)
    net = PPNN(PPNNConfig(linear_baseline=True), generator=g)
    net.set_normalisation(torch.tensor([0.1, -0.01]), torch.tensor([3.0, 0.05]),
                          torch.randn(199, generator=g), torch.rand(199, generator=g) + 0.1)
    b = torch.randn(2, 199, generator=g)
    net.set_linear_baseline(b)
    net.eval()
    f = torch.randn(11, 2, generator=g)
    u = (f - net.in_mean) / net.in_std
    expected = net(u) * net.out_std + net.out_mean + u @ b
    np.testing.assert_allclose(net.predict(f).numpy(), expected.detach().numpy(), rtol=1e-5, atol=1e-5)
    d = tmp_path / "lb"
    save_model(d, net, z_mm=Z_MM, energy_MeV=200.0, phantom={"name": "water"}, physics="synthetic")
    assert json.loads((d / "meta.json").read_text())["architecture"]["linear_baseline"] is True
    loaded = load_model(d)
    np.testing.assert_array_equal(loaded.net.predict(f).numpy(), net.predict(f).numpy())
    with pytest.raises(ModelError, match="linear_baseline=False"):
        PPNN(PPNNConfig()).set_linear_baseline(b)


def test_linear_baseline_training_reaches_gaussian_optimum_quickly():
    """With the least-squares baseline, 3 epochs already sit at the affine optimum of
    Gaussian tracks (the network learns only the non-linear remainder)."""
    from ppnn.nn.training import TrainConfig, split_tracks, train, training_data_from_trackset

    ts = make_synthetic_trackset(6000, seed=12)
    data = training_data_from_trackset(ts)
    cfg = TrainConfig.from_recipe("fast", epochs=3, batch_size=512, seed=4, num_threads=1, linear_baseline=True)
    result = train(data, cfg, progress=False)
    tr, va, _, _ = split_tracks(data.n_tracks, 2, 0.2, 4)
    x = np.stack([np.ones(len(tr)), data.pos_out_mm[tr] - data.pos_in_mm[tr], data.ang_out_rad[tr] - data.ang_in_rad[tr]], 1)
    coef, *_ = np.linalg.lstsq(x, data.offsets_mm[tr].astype(np.float64), rcond=None)
    xv = np.stack([np.ones(len(va)), data.pos_out_mm[va] - data.pos_in_mm[va], data.ang_out_rad[va] - data.ang_in_rad[va]], 1)
    lin_mse = np.mean((data.offsets_mm[va] - xv @ coef) ** 2)
    assert result.best_val_mse_mm2 < 1.02 * lin_mse
