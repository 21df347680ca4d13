"""The fused PPNN+ evaluation reproduces the torch reference (exact to 1e-5 mm)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ppnn.core.errors import PPNNError
from ppnn.nn.modelio import load_model
from ppnn.nn.plus import PPNNPlus, PPNNPlusConfig
from ppnn.nn.shipped import SHIPPED_MODELS_DIR
from ppnn.reco.ppnn_plus import PPNNPlusEstimator
from ppnn.reco.ppnn_plus_fused import FusedPlus, flops_per_sample

SHIPPED = [d for d in ("ppnn-plus-water200-full", "ppnn-plus-water200-em")
           if (SHIPPED_MODELS_DIR / d / "model.safetensors").is_file()]


def _fields(n: int, seed: int) -> dict[str, np.ndarray]:
    """Measurements with the spreads of 200 MeV / 200 mm water (3.6 mm, 38.5 mrad) and a divergent entry."""
    rng = np.random.default_rng(seed)
    f = {}
    for ax, ang in (("x", "theta"), ("y", "phi")):
        x_in = rng.uniform(-50, 50, n)
        th_in = rng.normal(0, 0.01, n)
        u = rng.standard_normal((2, n))
        f[f"{ax}_in_mm"] = x_in
        f[f"{ax}_out_mm"] = x_in + 200 * th_in + 3.6 * (0.8 * u[0] + 0.6 * u[1])
        f[f"{ang}_in_rad"] = th_in
        f[f"{ang}_out_rad"] = th_in + 0.0385 * u[0]
    f["energy_out_MeV"] = rng.normal(85.0, 4.0, n)
    return f


@pytest.mark.parametrize("name", SHIPPED)
def test_fused_matches_torch_to_1e5_mm_on_the_shipped_models(name):
    model = load_model(SHIPPED_MODELS_DIR / name)
    z = model.z_mm
    fields = _fields(30_000, 4)
    ref = PPNNPlusEstimator(model, z, engine="torch", num_threads=2)
    fast = PPNNPlusEstimator(model, z, num_threads=2)
    assert fast.engine == "fused" and fast.metadata()["engine"] == "fused"
    rx, ry, rsx, rsy = ref.predict_xy_sigma(fields)
    fx, fy, fsx, fsy = fast.predict_xy_sigma(fields)
    for a, b in ((rx, fx), (ry, fy), (rsx, fsx), (rsy, fsy)):
        assert a.shape == b.shape
        assert np.max(np.abs(a.astype(np.float64) - b)) < 1e-5  # mm
    # paths only (no sigma head) give the same paths; endpoints are the measured ones
    px, py = fast.predict_xy(fields)
    assert np.max(np.abs(px.astype(np.float64) - rx)) < 1e-5 and np.max(np.abs(py.astype(np.float64) - ry)) < 1e-5
    assert np.array_equal(px[:, 0], fields["x_in_mm"].astype(np.float32))
    # the paths are not trivial: PPNN+ moves them by millimetres from the straight line
    assert np.std(rx[:, 100] - 0.5 * (rx[:, 0] + rx[:, -1])) > 0.5


def test_fused_matches_a_random_network_for_any_worker_count_and_batch():
    gen = torch.Generator().manual_seed(7)
    net = PPNNPlus(PPNNPlusConfig(hidden=(16, 32), n_outputs=9), generator=gen)
    with torch.no_grad():  # non-trivial heads, normalisation and scales (zero heads would hide a fold error)
        for head in (net.head_mu, net.head_s):
            head.weight.normal_(0, 0.3, generator=gen)
            head.bias.normal_(0, 0.3, generator=gen)
    net.set_buffers(in_mean=np.array([0.1, 0.0, 2.0, 0.05, 80.0]), in_std=np.array([3.0, 0.04, 2.5, 0.03, 6.0]),
                    base_op=np.random.default_rng(1).normal(0, 1, (3, 9)), out_mean=np.linspace(-0.2, 0.2, 9),
                    out_std=np.linspace(0.3, 1.1, 9), mu_scale=np.linspace(0.2, 1.0, 9),
                    sigma_scale=np.linspace(0.8, 1.3, 9))
    rng = np.random.default_rng(2)
    feats = np.column_stack([rng.normal(0, 3, 5000), rng.normal(0, 0.01, 5000), rng.normal(0, 0.04, 5000),
                             np.abs(rng.normal(0, 3, 5000)), np.abs(rng.normal(0, 0.04, 5000)),
                             rng.normal(80, 6, 5000)]).astype(np.float32)
    with torch.inference_mode():
        off, sig = net.predict(torch.from_numpy(feats))
    pos = rng.uniform(-50, 50, 5000)
    want = off.numpy().astype(np.float64) + pos[:, None]
    for workers, bs in ((1, 5000), (2, 333), (3, 64)):
        fused = FusedPlus(net, batch_size=bs)
        out = np.empty((5000, 9))
        sigma = np.empty((5000, 9), dtype=np.float32)
        fused.run(feats, pos, out, sigma, workers=workers)
        assert np.max(np.abs(out - want)) < 1e-5
        np.testing.assert_allclose(sigma, sig.numpy(), rtol=1e-5, atol=1e-6)  # sigmas up to 200 mm here: relative
        out2 = np.empty((5000, 9), dtype=np.float32)
        fused.run(feats, pos, out2, None, workers=workers)  # paths only
        assert np.max(np.abs(out2 - want)) < 1e-5
    assert torch.get_num_threads() >= 1
    # multiply-adds of 5->16->32 trunk, two 32->9 heads, 3->9 baseline
    assert flops_per_sample(net) == 2 * (5 * 16 + 16 * 32 + 2 * 32 * 9 + 3 * 9)
    assert flops_per_sample(net, sigma=False) == 2 * (5 * 16 + 16 * 32 + 32 * 9 + 3 * 9)
    with pytest.raises(PPNNError, match="features must be"):
        FusedPlus(net).run(feats[:, :5], pos, out, None)
    with pytest.raises(PPNNError, match="engine"):
        PPNNPlusEstimator(net, np.linspace(0, 200, 11), engine="numba")
