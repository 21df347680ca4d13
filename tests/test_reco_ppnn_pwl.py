"""The fast PPNN estimators (ppnn.reco.ppnn_fused, ppnn.reco.ppnn_pwl; kernels in ppnn.nn.pwl) compute the torch network's paths."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from estfix import Z, measurements, random_ppnn
from estfix import args_of as _args
from ppnn.nn.modelio import LoadedModel
from ppnn.nn.network import PPNN, PPNNConfig
from ppnn.nn.pwl import activation_patterns, affine_maps, dense_weights, linear_skip
from ppnn.reco.ppnn_fused import FusedPPNN
from ppnn.reco.ppnn_pwl import PiecewiseLinearPPNN
from ppnn.reco.registry import make_estimator


@pytest.fixture(scope="module")
def data():
    return measurements()


@pytest.fixture(scope="module")
def net():
    return random_ppnn()


def _owner_ppnn(net):
    loaded = LoadedModel.from_net(net, meta={"model_id": "test", "energy_MeV": 200.0,
                                        "architecture": {"features": ["dx", "dtheta"]}},
                         z_mm=Z, path=Path("."))
    return make_estimator("ppnn", Z, model=loaded)


def test_fused_and_piecewise_ppnn_equal_owner(net, data):
    owner = _owner_ppnn(net).predict(*_args(data))
    fused = FusedPPNN(net, ("dx", "dtheta"), Z).predict(*_args(data))
    pwl = PiecewiseLinearPPNN(net, ("dx", "dtheta"), Z, grid=64, subgrid=4)
    got = pwl.predict(*_args(data))
    assert pwl.n_mixed_cells > 0 and pwl.n_regions > 10  # the look-up is really exercised
    assert np.max(np.abs(fused - owner)) < 1e-4       # mm; the goal is 1 micrometre
    assert np.max(np.abs(got - owner)) < 1e-4
    assert np.array_equal(got[:, 0], data["x_in_mm"]) and np.array_equal(got[:, -1], data["x_out_mm"])


def test_piecewise_fallback_outside_grid_is_exact(net):
    # tracks far outside the +-5 sigma grid take the dense fallback
    d = measurements(200, seed=11)
    d["x_out_mm"] = (d["x_out_mm"] + 60.0).astype(np.float32)  # dx ~ 17 sigma
    pwl = PiecewiseLinearPPNN(net, ("dx", "dtheta"), Z, grid=32, subgrid=2)
    got = pwl.predict(*_args(d))
    assert pwl.last_fallback_fraction == 1.0
    assert np.max(np.abs(got - _owner_ppnn(net).predict(*_args(d)))) < 1e-4


def test_piecewise_region_maps_equal_network_at_random_points(net):
    """Independent check of the affine maps: torch float64 forward at region interiors."""
    ws, bs = dense_weights(net)
    rng = np.random.default_rng(5)
    f = np.stack([rng.normal(0, 3.6, 500), rng.normal(0, 0.0385, 500)], axis=1)
    maps, pre, on = affine_maps(ws, bs, activation_patterns(ws, bs, f))
    lin = maps[:, 0] + maps[:, 1] * f[:, :1] + maps[:, 2] * f[:, 1:]
    net64 = net.double()
    try:
        with torch.no_grad():
            ref = net64.predict(torch.from_numpy(f)).numpy()
    finally:
        net.float()
    assert np.max(np.abs(lin - ref)) < 1e-9
    # each point satisfies its own region's sign conditions
    z = pre[:, 0] + pre[:, 1] * f[:, :1] + pre[:, 2] * f[:, 1:]
    assert np.all((z > 0) == on)


def test_fastpath_ppnn_with_linear_baseline_equals_owner(data):
    """Networks with the owner's optional linear skip (``linear_baseline``) too."""
    g = torch.Generator().manual_seed(8)
    m = PPNN(PPNNConfig(linear_baseline=True), generator=g).eval()
    with torch.no_grad():
        for layer in m.layers:
            layer.bias.copy_(0.3 * torch.randn(layer.bias.shape, generator=g))
        m.out_linear.copy_(torch.randn(m.out_linear.shape, generator=g))
    m.set_normalisation(torch.tensor([0.1, 0.0]), torch.tensor([3.6, 0.0385]),
                        torch.zeros(199), torch.full((199,), 1.5))
    owner = _owner_ppnn(m).predict(*_args(data))
    assert np.max(np.abs(FusedPPNN(m, ("dx", "dtheta"), Z).predict(*_args(data)) - owner)) < 1e-4
    pwl = PiecewiseLinearPPNN(m, ("dx", "dtheta"), Z, grid=48, subgrid=4)
    assert np.max(np.abs(pwl.predict(*_args(data)) - owner)) < 1e-4


def test_tracks_in_mixed_subcells_get_their_own_region_from_the_short_test_lists(net):
    """Tracks in sub-cells that region boundaries cross are resolved by the per-sub-cell test lists
    (a few pre-activation signs, not all hidden units): their paths are the float64 affine map of
    their own activation pattern, to float32 rounding."""
    pwl = PiecewiseLinearPPNN(net, ("dx", "dtheta"), Z, grid=32, subgrid=4)
    rng = np.random.default_rng(12)
    n = 40_000
    f = np.stack([rng.normal(0.1, 3.0, n), rng.normal(0.0, 0.03, n)], axis=1).astype(np.float32)
    x_in = rng.uniform(-20, 20, n).astype(np.float32)
    th_in = np.zeros(n, dtype=np.float32)
    args = (x_in, th_in, x_in + f[:, 0], th_in + f[:, 1])
    f = np.stack([args[2] - args[0], args[3] - args[1]], axis=1).astype(np.float64)  # the features as the kernel sees them
    u = (f - pwl._lo) * pwl._inv_h
    cell = pwl._table[u[:, 0].astype(int), u[:, 1].astype(int)]
    j = np.minimum(((u - np.floor(u)) * pwl.subgrid).astype(int), pwl.subgrid - 1)
    sub = np.where(cell < 0, pwl._sub[np.maximum(-cell - 2, 0), j[:, 0], j[:, 1]], 0)
    tested = (cell < 0) & (sub < 0)
    assert tested.mean() > 0.1  # many tracks go through the test lists
    ws, bs = dense_weights(net)
    maps, _, _ = affine_maps(ws, bs, activation_patterns(ws, bs, f))
    lw, lb = linear_skip(net)
    ref = args[0][:, None] + maps[:, 0] + lb + (maps[:, 1] + lw[0]) * f[:, :1] + (maps[:, 2] + lw[1]) * f[:, 1:]
    got = pwl.predict(*args)
    assert np.abs(got[:, 1:-1] - ref).max() < 1e-4  # mm (a neighbouring region's map is off by ~0.1 mm)
    assert np.abs(got[tested, 1:-1] - ref[tested]).max() < 1e-4
    # the lists are short: most units keep their sign over a sub-cell
    hidden = sum(w.shape[1] for w in ws[:-1])
    offsets = -pwl._sub[pwl._sub < 0] - 2
    n_cand = pwl._tests[offsets]
    first_units = pwl._tests[offsets + 2]  # the first candidate's number of listed units
    assert np.all(n_cand >= 1) and first_units.mean() < hidden / 10
