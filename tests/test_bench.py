"""Benchmarks run on a tiny N and every timed kernel returns its reference's paths.

No timings are asserted (speed is measured by ``python -m ppnn bench``).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from ppnn.bench.harness import (  # noqa: E402
    ALL_METHODS,
    BenchConfig,
    build_method,
    format_table,
    measure_peak_rss,
    memory_bound,
    run_benchmark,
    synthetic_measurements,
    write_json,
)
from ppnn.core.errors import PPNNError  # noqa: E402
from ppnn.reco.registry import make_estimator  # noqa: E402
from ppnn.reco.mlp_coefficients import builtin_coefficients  # noqa: E402
from ppnn.core.parallel import fill_parallel  # noqa: E402
from ppnn.nn.pwl import FusedPPNN, PiecewiseLinearPPNN  # noqa: E402
from ppnn.reco.mlp_numba import FastMLPEstimator, mlp_apply  # noqa: E402

Z = np.linspace(0.0, 200.0, 201)  # the study's planes, mm


@pytest.fixture(scope="module")
def data():
    return synthetic_measurements(3000, seed=7)


def _args(d, rows=slice(None)):
    return (d["x_in_mm"][rows], d["theta_in_rad"][rows], d["x_out_mm"][rows], d["theta_out_rad"][rows])


@pytest.fixture(scope="module")
def net():
    """A PPNN of the study's shape with random weights *and biases*, so that ReLU
    boundaries cross the data domain everywhere (harder for the piecewise form
    than zero-bias initialisation, whose boundaries all meet at the origin)."""
    from ppnn.nn.network import PPNN, PPNNConfig

    g = torch.Generator().manual_seed(3)
    m = PPNN(PPNNConfig(), generator=g).eval()
    with torch.no_grad():
        for layer in m.layers:
            layer.bias.copy_(0.5 * torch.randn(layer.bias.shape, generator=g))
    m.set_normalisation(torch.tensor([0.1, 0.0]), torch.tensor([3.6, 0.0385]),
                        torch.linspace(0.0, 1.0, 199), torch.full((199,), 2.0))
    return m


def _owner_ppnn(net):
    from ppnn.reco.ppnn_estimator import PPNNEstimator
    from ppnn.nn.modelio import LoadedModel

    loaded = LoadedModel(net=net, meta={"model_id": "test", "energy_MeV": 200.0,
                                        "architecture": {"features": ["dx", "dtheta"]}},
                         z_mm=Z, path=__import__("pathlib").Path("."))
    return PPNNEstimator(loaded)


# ----------------------------------------------------------------------------- equality
def test_mlp_fast_equals_reference_to_1um_thousandth(data):
    coeffs = builtin_coefficients(200.0)
    ref = make_estimator("mlp-reference", Z, energy_MeV=200.0).predict(*_args(data))
    fast = make_estimator("mlp", Z, energy_MeV=200.0).predict(*_args(data), out=np.empty((3000, 201)))
    numba64 = FastMLPEstimator(Z, coeffs).predict(*_args(data), out=np.empty((3000, 201)))
    assert np.max(np.abs(fast - ref)) < 1e-6
    assert np.max(np.abs(numba64 - ref)) < 1e-6
    # float32 output: exact up to the float32 rounding of the stored value
    numba32 = FastMLPEstimator(Z, coeffs).predict(*_args(data))
    assert numba32.dtype == np.float32
    assert np.all(np.abs(numba32 - ref) <= np.abs(ref) * 2.0**-23 + 1e-9)
    # endpoints are the measurements, bit for bit
    assert np.array_equal(numba32[:, 0], data["x_in_mm"]) and np.array_equal(numba32[:, -1], data["x_out_mm"])


def test_mlp_apply_matches_matrix_product():
    rng = np.random.default_rng(0)
    op = rng.normal(size=(4, 11))
    xs = [rng.normal(size=50) for _ in range(4)]
    out = mlp_apply(op, *xs, out=np.empty((50, 11)))
    assert np.allclose(out, np.stack(xs, axis=1) @ op, rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="operator"):
        mlp_apply(op[:3], *xs)
    with pytest.raises(ValueError, match="out"):
        mlp_apply(op, *xs, out=np.empty((50, 12)))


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
    d = synthetic_measurements(200, seed=11)
    d["x_out_mm"] = (d["x_out_mm"] + 60.0).astype(np.float32)  # dx ~ 17 sigma
    pwl = PiecewiseLinearPPNN(net, ("dx", "dtheta"), Z, grid=32, subgrid=2)
    got = pwl.predict(*_args(d))
    assert pwl.last_fallback_fraction == 1.0
    assert np.max(np.abs(got - _owner_ppnn(net).predict(*_args(d)))) < 1e-4


def test_piecewise_region_maps_equal_network_at_random_points(net):
    """Independent check of the affine maps: torch float64 forward at region interiors."""
    from ppnn.nn.pwl import _affine_maps, _patterns, dense_weights

    ws, bs = dense_weights(net)
    rng = np.random.default_rng(5)
    f = np.stack([rng.normal(0, 3.6, 500), rng.normal(0, 0.0385, 500)], axis=1)
    maps, pre, on = _affine_maps(ws, bs, _patterns(ws, bs, f))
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


def test_fill_and_memory_bound():
    out = np.empty((500, 201), dtype=np.float32)
    fill_parallel(out, 2.5)
    assert np.all(out == 2.5)
    res = memory_bound(out, 2)
    assert {"numpy-fill", "copyto-scalar", "numba-parallel-fill"} <= set(res["variants"])
    out[...] = 1.0
    fn = __import__("ppnn.bench.harness", fromlist=["_memset_threads"])._memset_threads(out, 2)
    fn()
    assert np.all(out == 0.0)  # the memset variant really writes every byte
    assert res["variant"] in res["variants"] and res["bytes"] == out.nbytes
    assert res["min_s"] <= res["median_s"] <= res["max_s"]
    assert "first_touch" in res
    with pytest.raises(ValueError, match="C-contiguous"):
        fill_parallel(out[:, ::2])


# ----------------------------------------------------------------------------- harness
def test_benchmark_tiny_run_writes_required_json(tmp_path):
    cfg = BenchConfig(n_tracks=2000, repeats=2, simulator_protons=0, check_tracks=500, pwl_grid=48, pwl_subgrid=4)
    res = run_benchmark(cfg)
    path = write_json(res, tmp_path / "bench.json")
    d = json.loads(path.read_text())
    for key in ("memory_bound", "methods", "cpu_model", "threads", "n_tracks", "numpy_version",
                "torch_version", "blas", "env", "study"):
        assert key in d, key
    assert d["n_tracks"] == 2000 and "OPENBLAS_CORETYPE" in d["env"]
    for key in ("min_s", "median_s", "max_s"):
        assert d["memory_bound"][key] > 0
    assert set(d["methods"]) == set(cfg.methods)
    for name in ("mlp", "mlp-reference", "slp", "csp", "ppnn", "mlp-numba", "ppnn-pwl"):
        e = d["methods"][name]
        assert "error" not in e, (name, e.get("error"))
        assert e["min_s"] <= e["median_s"] <= e["max_s"]
        assert e["ratio_to_memory_bound"] == pytest.approx(e["median_s"] / d["memory_bound"]["median_s"])
    # the timed methods reproduce their references on the checked tracks
    assert d["methods"]["mlp"]["max_abs_dev_mm"] < 1e-6
    assert d["methods"]["mlp-numba"]["max_abs_dev_mm"] < 1e-4    # float32 output of ~50 mm values
    assert d["methods"]["ppnn-pwl"]["max_abs_dev_mm"] < 1e-3      # the 1 micrometre criterion
    assert "max_abs_dev_mm" in d["methods"]["ppnn-bf16"]           # recorded, whatever it is
    table = format_table(d)
    assert "memory bound" in table and "ppnn-pwl" in table


def test_cli_bench_writes_json(tmp_path, capsys):
    from ppnn.cli.main import main

    out = tmp_path / "b.json"
    rc = main(["bench", "--tracks", "1000", "--repeats", "1", "--methods", "mlp,mlp-numba,slp",
               "--sim-protons", "0", "--no-first-touch", "--json", str(out)])
    assert rc == 0
    d = json.loads(out.read_text())
    assert set(d["methods"]) == {"mlp", "mlp-numba", "slp"}
    assert "x bound" in capsys.readouterr().out


def test_bench_config_is_validated():
    with pytest.raises(PPNNError, match="n_tracks"):
        BenchConfig(n_tracks=0)
    with pytest.raises(PPNNError, match="methods"):
        BenchConfig(methods=("mlp", "nonsense"))
    with pytest.raises(PPNNError, match="threads"):
        BenchConfig(threads=0)
    with pytest.raises(PPNNError, match="not known"):
        build_method("nope", BenchConfig.__new__(BenchConfig))


def test_every_listed_method_is_buildable():
    cfg = BenchConfig(n_tracks=10, methods=tuple(ALL_METHODS), pwl_grid=16, pwl_subgrid=2)
    cache: dict = {}
    d = synthetic_measurements(10, seed=1)
    for name in ALL_METHODS:
        out = build_method(name, cfg, cache=cache).predict(*_args(d), out=np.empty((10, 201), np.float32))
        assert out.shape == (10, 201) and np.all(np.isfinite(out)), name


@pytest.mark.slow
def test_peak_rss_subprocess(tmp_path):
    cfg = BenchConfig(n_tracks=20_000, methods=("mlp-numba",))
    res = measure_peak_rss(cfg)
    for name in ("floor", "mlp-numba"):
        assert "error" not in res[name], res[name]
        # the process at least holds its 20000 x 201 float32 output (16 MB)
        assert res[name]["peak_rss_MB"] >= res[name]["floor_MB"] > 16.0


# ----------------------------------------------------------------------------- streaming
def test_reconstruct_file_streams_equal_to_in_memory(tmp_path):
    import h5py

    from ppnn.bench.streaming import write_synthetic_trackset
    from ppnn.reco.pipeline import reconstruct_file
    from ppnn.io.trackset import read_trackset

    src = write_synthetic_trackset(tmp_path / "syn.h5", 2500, seed=4, chunk_size=1000, progress=False)
    seen: list[int] = []
    st = reconstruct_file(src, tmp_path / "paths.h5", "mlp-numba", chunk_size=700,
                          progress=lambda done, total: seen.append(done))
    assert st.n_tracks == 2500 and st.chunk_size == 700 and seen[-1] == 2500 and len(seen) == 4
    ts = read_trackset(src)
    mlp = make_estimator("mlp", ts.z_mm, energy_MeV=200.0)
    ref_x = mlp.predict(ts.x_mm[:, 0], ts.theta_in_rad, ts.x_mm[:, -1], ts.theta_out_rad)
    ref_y = mlp.predict(ts.y_mm[:, 0], ts.phi_in_rad, ts.y_mm[:, -1], ts.phi_out_rad)
    with h5py.File(tmp_path / "paths.h5", "r") as h5:
        assert h5.attrs["format"] == "ppnn-paths"
        assert json.loads(h5.attrs["metadata_json"])["method"] == "mlp-numba"
        assert np.max(np.abs(h5["x_pred_mm"][:] - ref_x)) < 1e-4
        assert np.max(np.abs(h5["y_pred_mm"][:] - ref_y)) < 1e-4
    assert not list(tmp_path.glob(".paths.h5.tmp*"))


def test_stream_synthetic_is_seeded_and_complete():
    from ppnn.bench.streaming import stream_synthetic

    est = FastMLPEstimator(Z, builtin_coefficients(200.0))
    sums = []
    for _ in range(2):
        acc = {"rows": 0, "sum": 0.0}

        def sink(x, y, acc=acc):
            acc["rows"] += x.shape[0]
            acc["sum"] += float(x[:, 100].sum() + y[:, 100].sum())

        st = stream_synthetic(2300, est, chunk_size=1000, seed=9, sink=sink, progress=False)
        assert acc["rows"] == 2300 and st.n_tracks == 2300
        sums.append(acc["sum"])
    assert sums[0] == sums[1]
    with pytest.raises(PPNNError, match="chunk_size"):
        stream_synthetic(10, est, chunk_size=0, progress=False)


def test_fastpath_ppnn_with_linear_baseline_equals_owner(data):
    """Networks with the owner's optional linear skip (``linear_baseline``) too."""
    from ppnn.nn.network import PPNN, PPNNConfig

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
