"""Benchmarks run on a tiny N and every timed kernel returns its reference's paths.

No timings are asserted (speed is measured by ``python -m ppnn bench``).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from ppnn.bench.config import ALL_METHODS, BENCH_ONLY, DEFAULT_METHODS, BenchConfig
from ppnn.bench.harness import format_table, run_benchmark, write_json
from ppnn.bench.memory_bound import memory_bound, memset_threads
from ppnn.bench.methods import bench_method
from ppnn.bench.peak_rss import measure_peak_rss
from ppnn.bench.plus_timing import PLUS_METHODS
from ppnn.cli.main import main
from ppnn.core.errors import PPNNError
from ppnn.core.parallel import fill_parallel
from ppnn.reco.registry import ESTIMATORS
from ppnn.sim.synthetic import measurement_args, synthetic_measurements


def test_fill_and_memory_bound():
    out = np.empty((500, 201), dtype=np.float32)
    fill_parallel(out, 2.5)
    assert np.all(out == 2.5)
    res = memory_bound(out, 2)
    assert {"numpy-fill", "copyto-scalar", "numba-parallel-fill"} <= set(res["variants"])
    out[...] = 1.0
    fn = memset_threads(out, 2)
    fn()
    assert np.all(out == 0.0)  # the memset variant really writes every byte
    assert res["variant"] in res["variants"] and res["bytes"] == out.nbytes
    assert res["min_s"] <= res["median_s"] <= res["max_s"]
    assert res["first_touch"]["variant"] == "np.empty + numba-parallel-fill" and res["first_touch"]["min_s"] > 0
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
    # bfloat16 keeps 8 significant bits: a deviation from ppnn-torch that shows, but below 0.5 mm
    assert 1e-4 < d["methods"]["ppnn-bf16"]["max_abs_dev_mm"] < 0.5
    assert d["study"]["ppnn_s"] == 0.47 and d["study"]["mlp_optimised_s"] == 7.11  # the study's sec:times
    table = format_table(d)
    assert "memory bound" in table and "ppnn-pwl" in table


def test_cli_bench_writes_json(tmp_path, capsys):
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
        bench_method("nope", BenchConfig.__new__(BenchConfig))


def test_the_benchmark_times_the_registry_and_names_its_own_wrappers():
    one_projection = {n for n, e in ESTIMATORS.items() if not e.both_projections}
    assert set(ALL_METHODS) == one_projection | set(BENCH_ONLY) | set(PLUS_METHODS)
    assert set(DEFAULT_METHODS) <= set(ALL_METHODS)
    # PPNN+ reads x and y at once: timed through its own wrapper (fused default, torch reference)
    assert set(PLUS_METHODS) == {"ppnn-plus", "ppnn-plus-torch"} and ESTIMATORS["ppnn-plus"].both_projections
    assert set(BENCH_ONLY) == {"ppnn-bf16"}


def test_every_listed_method_is_buildable():
    cfg = BenchConfig(n_tracks=10, methods=tuple(ALL_METHODS), pwl_grid=16, pwl_subgrid=2)
    cache: dict = {}
    d = synthetic_measurements(10, seed=1)
    for name in ALL_METHODS:
        out = bench_method(name, cfg, cache=cache).predict(*measurement_args(d), out=np.empty((10, 201), np.float32))
        assert out.shape == (10, 201) and np.all(np.isfinite(out)), name


def test_ppnn_plus_rows_report_the_goal_and_the_compute_bound(tmp_path, capsys):
    out = tmp_path / "b.json"
    rc = main(["bench", "--tracks", "3000", "--repeats", "1", "--methods", "ppnn-plus,ppnn-plus-torch",
               "--threads", "2", "--sim-protons", "0", "--no-first-touch", "--json", str(out)])
    assert rc == 0
    d = json.loads(out.read_text())
    e = d["methods"]["ppnn-plus"]
    assert "error" not in e, e.get("error")
    assert e["engine"] == "fused" and d["methods"]["ppnn-plus-torch"]["engine"] == "torch"
    assert e["reference"] == "ppnn-plus-torch" and e["max_abs_dev_mm"] < 1e-5  # exact to 1e-5 mm
    pp = d["ppnn_plus"]
    assert pp["goal_s"] == pytest.approx(10 * d["memory_bound"]["median_s"])
    assert pp["ppnn-plus_ratio_to_memory_bound"] == pytest.approx(e["ratio_to_memory_bound"])
    c = pp["compute"]
    # 5 -> 64 -> 128 -> 128 trunk, two 128 -> 199 heads, 3 -> 199 baseline (multiply-adds x 2)
    assert c["flops_per_path"] == 2 * (5 * 64 + 64 * 128 + 128 * 128 + 2 * 128 * 199 + 3 * 199)
    assert c["compute_bound_s"] == pytest.approx(c["flops_per_path"] * 3000 / 1e9
                                                 / max(c["gemm_rate_network_GFLOP_s"], c["gemm_rate_square_GFLOP_s"]))
    assert pp["goal_reachable"] == (c["compute_bound_s"] <= pp["goal_s"])
    assert "compute bound" in capsys.readouterr().out


@pytest.mark.slow
def test_peak_rss_subprocess(tmp_path):
    cfg = BenchConfig(n_tracks=20_000, methods=("mlp-numba",))
    res = measure_peak_rss(cfg)
    for name in ("floor", "mlp-numba"):
        assert "error" not in res[name], res[name]
        # the process at least holds its 20000 x 201 float32 output (16 MB)
        assert res[name]["peak_rss_MB"] >= res[name]["floor_MB"] > 16.0


def test_segment_rows_time_the_segment_estimators_on_seeded_segments():
    from ppnn.bench.segment_timing import random_segments

    z = np.linspace(0.0, 200.0, 201)
    za, zb = random_segments(5000, z, min_mm=20.0, seed=4)
    assert np.all(za >= 0.0) and np.all(zb <= 200.0) and np.all(zb - za >= 20.0 - 1e-9)
    assert (zb - za).max() > 190.0 and (zb - za).min() < 25.0  # lengths spread over [20, 200]
    assert np.array_equal(random_segments(5000, z, min_mm=20.0, seed=4)[0], za)  # seeded
    cfg = BenchConfig(n_tracks=3000, repeats=2, methods=("mlp", "slp"), simulator_protons=0, check_tracks=500,
                      first_touch=False, segments=True, segment_min_mm=30.0)
    res = run_benchmark(cfg)
    seg = res["segments"]
    assert set(seg["methods"]) == {"segment-slp", "segment-csp", "segment-mlp", "segment-ppnn-plus",
                                   "segment-ppnn-plus-sigma"}
    assert seg["methods"]["segment-ppnn-plus"]["kind"] == "ppnn-plus"
    assert seg["seed"] == cfg.seed and seg["length_mm"]["min"] >= 30.0 - 1e-9
    for e in seg["methods"].values():
        assert len(e["times_s"]) == 2
        assert e["ratio_to_mlp"] == pytest.approx(e["median_s"] / res["methods"]["mlp"]["median_s"])
        assert e["ratio_to_regular_store_bound"] == pytest.approx(
            e["median_s"] / res["memory_bound"]["regular_store"]["median_s"])
    dev = seg["full_box_max_abs_dev_mm"]  # full-box segments give the plain estimators' paths
    assert dev["mlp"] < 1e-11 and dev["slp"] < 1e-11 and dev["csp"] == 0.0
    lr = seg["learned"]
    assert "error" not in lr, lr.get("error")
    ck = lr["check"]  # the learned path: finite, the measured lines in air, the torch reference to 1e-5 mm
    assert ck["finite"] and ck["sigma_zero_in_air"] and ck["sigma_positive_inside_fraction"] == 1.0
    assert ck["air_lines_max_abs_dev_mm"] < 1e-9 and ck["vs_torch_reference_max_abs_dev_mm"] < 1e-5
    assert ck["float32_out_max_abs_dev_mm"] < 1e-5 and ck["check_tracks"] == 500
    c = lr["compute"]
    # the shipped segment network: 7 -> 64 -> 128 -> 128 trunk, two 128 -> 49 heads (multiply-adds x 2)
    assert c["flops_per_path"] == 2 * (7 * 64 + 64 * 128 + 128 * 128 + 2 * 128 * 49)
    assert c["flops_per_path_paths_only"] == 2 * (7 * 64 + 64 * 128 + 128 * 128 + 128 * 49)
    rate = max(c["gemm_rate_network_GFLOP_s"], c["gemm_rate_square_GFLOP_s"]) * 1e9
    assert c["compute_bound_s"] == min(lr["compute_measurements_s"])  # the better of two measurements
    assert c["compute_bound_paths_only_s"] == pytest.approx(c["flops_per_path_paths_only"] * 3000 / rate)
    rows = seg["methods"]
    assert lr["ratio_to_compute_bound"] == pytest.approx(rows["segment-ppnn-plus"]["median_s"]
                                                         / c["compute_bound_paths_only_s"])
    assert lr["sigma_ratio_to_compute_bound"] == pytest.approx(rows["segment-ppnn-plus-sigma"]["median_s"]
                                                               / c["compute_bound_s"])
    assert lr["goal_met"] == (lr["ratio_to_compute_bound"] <= 2.0)
    steps = lr["breakdown"]["steps_s"]
    assert set(steps) == {"features", "baseline_mlp", "network", "network_sigma", "interpolation",
                          "interpolation_sigma"} and min(steps.values()) > 0
    assert lr["breakdown"]["sum_s"] == pytest.approx(steps["features"] + steps["baseline_mlp"] + steps["network"]
                                                     + steps["interpolation"])
    table = format_table(res)
    assert "segment-mlp" in table and "segment-ppnn-plus-sigma" in table and "learned path" in table
    with pytest.raises(PPNNError, match="segment_min_mm"):
        BenchConfig(segment_min_mm=300.0)
