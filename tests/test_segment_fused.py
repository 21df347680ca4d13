"""The fused evaluation of the learned path on segments reproduces the torch reference (1e-5 mm)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ppnn.core.errors import PPNNError
from ppnn.nn.segment_net import SegmentNet, SegmentNetConfig
from ppnn.nn.shipped import segment_model_dir
from ppnn.reco.ppnn_plus_fused import flops_per_sample
from ppnn.reco.ppnn_segment import FusedSegment, SegmentEstimator, grid_to_planes, segment_coefficients
from ppnn.reco.segments import segment_paths

Z = np.linspace(0.0, 200.0, 201)


def _segments(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Random segments, some on plane depths exactly, some the whole box, some 20 mm short."""
    rng = np.random.default_rng(seed)
    za = rng.uniform(0.0, 150.0, n)
    zb = np.minimum(za + rng.uniform(20.0, 200.0, n), 200.0)
    za[:5], zb[:5] = np.round(za[:5]), np.round(zb[:5])  # hull points on planes
    za[5:8], zb[5:8] = 0.0, 200.0
    return za, zb


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_interpolation_kernel_equals_grid_to_planes(dtype):
    n, k = 400, 49
    rng = np.random.default_rng(1)
    za, zb = _segments(n, 2)
    length = zb - za
    head = rng.normal(0.0, 1.0, (n, 2 * k)).astype(np.float32)
    scale = rng.uniform(0.5, 5.0, n)
    base = rng.normal(0.0, 30.0, (n, Z.size)).astype(dtype)
    t = (Z[None, :] - za[:, None]) / length[:, None]
    want = base + scale[:, None] * grid_to_planes(head[:, :k].astype(np.float64), t)  # float64
    want_sig = scale[:, None] * grid_to_planes(head[:, k:].astype(np.float64), t)
    net = SegmentNet(SegmentNetConfig(hidden=(8,)))
    fused = FusedSegment(net, Z)
    for workers in (1, 3):
        out, sig = base.copy(), np.full((n, Z.size), np.nan, dtype)
        fused.interpolate(head, scale, za, length, out, sig, workers=workers)
        # float64: rounding only; float32: the store's rounding (one float32 spacing)
        tol = 1e-9 if dtype == np.float64 else np.spacing(np.abs(want).astype(np.float32)).astype(np.float64)
        assert np.all(np.abs(out - want) <= tol)
        assert np.all(np.abs(sig - want_sig) <= (1e-9 if dtype == np.float64 else np.spacing(
            np.abs(want_sig).astype(np.float32)).astype(np.float64) + 1e-12))
        assert np.all(sig[(Z[None, :] <= za[:, None]) | (Z[None, :] >= zb[:, None])] == 0.0)
        out2 = base.copy()
        fused.interpolate(np.ascontiguousarray(head[:, :k]), scale, za, length, out2, workers=workers)
        np.testing.assert_array_equal(out2, out)  # the sigma outputs do not change the positions
    # outside the segment nothing is added: the baseline stays bit-for-bit
    outside = (Z[None, :] <= za[:, None]) | (Z[None, :] >= zb[:, None])
    assert np.array_equal(out2[outside], base[outside])


def _random_net(seed: int) -> SegmentNet:
    gen = torch.Generator().manual_seed(seed)
    net = SegmentNet(SegmentNetConfig(hidden=(16, 32)), generator=gen)
    with torch.no_grad():  # non-trivial heads, normalisation and scales (zero heads would hide a fold error)
        for head in (net.head_mu, net.head_s):
            head.weight.normal_(0, 0.3, generator=gen)
            head.bias.normal_(0, 0.3, generator=gen)
        net.in_mean.copy_(torch.tensor([0.0, 0.1, 0.5, 1.5, 0.5, 1.0, 1.0]))
        net.in_std.copy_(torch.tensor([2.0, 3.5, 1.9, 3.2, 0.3, 0.5, 0.13]))
        net.mu_scale.copy_(torch.linspace(0.5, 1.0, 49))
        net.sigma_scale.copy_(torch.linspace(0.8, 1.2, 49))
    return net.eval()


def _tracks(n: int, seed: int):
    rng = np.random.default_rng(seed)

    def proj():
        x_in, th_in = rng.uniform(-50, 50, n), rng.normal(0, 0.01, n)
        return x_in, th_in, x_in + 200 * th_in + rng.normal(0, 3.6, n), th_in + rng.normal(0, 0.0385, n)

    return proj(), proj(), rng.normal(85.0, 4.0, n)


def test_fused_engine_matches_the_torch_reference_for_any_worker_count_and_batch():
    net = _random_net(3)
    meta = {"name": "t", "energy_range_MeV": [150.0, 250.0]}
    own, other, e_out = _tracks(3000, 4)
    za, zb = _segments(3000, 5)
    ref = SegmentEstimator((net, meta), Z, energy_MeV=200.0, engine="torch", num_threads=1)
    rpos, rsig = ref.segment(own, other, e_out, za, zb, with_sigma=True)
    for workers, bs in ((1, 3000), (2, 333), (3, 64)):
        fast = SegmentEstimator((net, meta), Z, energy_MeV=200.0, num_threads=workers, batch_size=bs)
        pos, sig = fast.segment(own, other, e_out, za, zb, with_sigma=True)
        assert np.max(np.abs(pos - rpos)) < 1e-5  # mm
        np.testing.assert_allclose(sig, rsig, rtol=2e-5, atol=1e-7)
        assert np.array_equal(fast.segment(own, other, e_out, za, zb)[0], pos)  # paths only: same paths
        out = np.empty((3000, Z.size), np.float32)
        sigma = np.empty((3000, Z.size), np.float32)
        got, got_sig = fast.segment(own, other, e_out, za, zb, out=out, sigma_out=sigma)
        assert got is out and got_sig is sigma
        assert np.max(np.abs(out - rpos)) < 1e-5 and np.allclose(sigma, rsig, rtol=2e-5, atol=1e-6)
    assert fast.metadata()["engine"] == "fused" and ref.fused is None
    # multiply-adds of 7 -> 16 -> 32 and two 32 -> 49 heads, from the layer shapes
    assert fast.fused.flops_per_sample == flops_per_sample(net) == 2 * (7 * 16 + 16 * 32 + 2 * 32 * 49)
    assert fast.fused.flops_per_sample_paths == 2 * (7 * 16 + 16 * 32 + 32 * 49)
    assert fast.fused.trunk.gemm_shapes == ((7, 16), (16, 32), (32, 98))
    with pytest.raises(PPNNError, match="engine"):
        SegmentEstimator((net, meta), Z, energy_MeV=200.0, engine="numba")
    with pytest.raises(PPNNError, match="expected a SegmentNet"):
        FusedSegment(torch.nn.Linear(2, 2), Z)


@pytest.mark.skipif(segment_model_dir(energy_MeV=200.0) is None, reason="no shipped segment model")
def test_fused_engine_matches_torch_to_1e5_mm_on_the_shipped_model():
    model = segment_model_dir(energy_MeV=200.0)
    own, other, e_out = _tracks(8000, 6)
    za, zb = _segments(8000, 7)
    ref = SegmentEstimator(model, Z, energy_MeV=200.0, engine="torch", num_threads=2)
    fast = SegmentEstimator(model, Z, energy_MeV=200.0, num_threads=2)
    rpos, rsig = ref.segment(own, other, e_out, za, zb, with_sigma=True)
    pos, sig = fast.segment(own, other, e_out, za, zb, with_sigma=True)
    assert np.max(np.abs(pos - rpos)) < 1e-5
    np.testing.assert_allclose(sig, rsig, rtol=2e-5, atol=1e-7)
    # the correction is not trivial: the learned path moves off the segment MLP inside the segments
    mlp = segment_paths("mlp", Z, *own, za, zb, coefficients=segment_coefficients(200.0))
    inside = (Z[None, :] > za[:, None]) & (Z[None, :] < zb[:, None])
    assert np.sqrt(np.mean((pos - mlp)[inside] ** 2)) > 0.01 and np.array_equal(pos[~inside], mlp[~inside])
