"""ppnn.distributed.exact, partials and result: exact fixed-point sums, counter-based bootstrap, finalisation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ppnn.core.errors import PPNNError
from ppnn.distributed.exact import (INV_BITS, SQ_BITS, bin_squared_errors, checked_add, exact_column_totals,
                             inv_beta2p2_fixed, poisson_weights, tree_sum)
from ppnn.distributed.jobs import BinSpec, RecoSpec
from ppnn.distributed.partials import add_partials, empty_bin_partial, load_partial, save_partial
from ppnn.distributed.result import finalize, load_result
from ppnn.eval.metrics import squared_error_per_track
from ppnn.physics.scattering import inv_beta2p2_MeV2


def _paths(n: int, p: int, seed: int) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    tx, ty = (rng.normal(0, 3, (n, p)).astype(np.float32) for _ in range(2))
    px = (tx + rng.normal(0, 0.5, (n, p))).astype(np.float32)
    py = (ty + rng.normal(0, 0.5, (n, p))).astype(np.float32)
    return px, py, tx, ty


def test_binning_equals_an_independent_integer_reference() -> None:
    px, py, tx, ty = _paths(3000, 7, 1)
    keys = np.arange(10, 3010, dtype=np.int64)
    part = empty_bin_partial(16, 7)
    bin_squared_errors(px, py, tx, ty, keys, part["sq_fixed"], part["count"])
    e = squared_error_per_track(px, py, tx, ty)  # the evaluation's definition, float64
    q = np.floor(e * 2.0**SQ_BITS + 0.5).astype(np.int64)
    ref = np.zeros((16, 7), np.int64)
    np.add.at(ref, keys % 16, q)
    assert np.array_equal(part["sq_fixed"], ref)
    assert np.array_equal(part["count"], np.bincount(keys % 16, minlength=16))
    # within half a fixed-point unit per track of the float64 sum
    assert np.all(np.abs(part["sq_fixed"].sum(0) / 2.0**SQ_BITS - e.sum(0)) <= 3000 * 2.0 ** -(SQ_BITS + 1))


def test_any_split_and_any_order_give_the_same_integers() -> None:
    px, py, tx, ty = _paths(2000, 5, 2)
    keys = np.arange(2000, dtype=np.int64)
    whole = empty_bin_partial(8, 5)
    bin_squared_errors(px, py, tx, ty, keys, whole["sq_fixed"], whole["count"])
    rng = np.random.default_rng(0)
    cuts = np.sort(rng.choice(np.arange(1, 2000), 9, replace=False))
    parts = []
    for lo, hi in zip(np.r_[0, cuts], np.r_[cuts, 2000]):
        p = empty_bin_partial(8, 5)
        bin_squared_errors(px[lo:hi], py[lo:hi], tx[lo:hi], ty[lo:hi], keys[lo:hi], p["sq_fixed"], p["count"])
        parts.append(p)
    for order in (parts, parts[::-1], [parts[i] for i in rng.permutation(len(parts))]):
        total = tree_sum(order, add_partials)
        assert all(np.array_equal(total[k], whole[k]) for k in whole)


def test_tree_sum_is_a_fixed_pairwise_tree() -> None:
    assert tree_sum(list("abcde"), lambda a, b: f"({a}{b})") == "(((ab)(cd))e)"
    assert tree_sum([7], lambda a, b: a + b) == 7
    with pytest.raises(PPNNError, match="nothing"):
        tree_sum([], lambda a, b: a)


def test_overflow_and_nan_are_refused() -> None:
    px, py, tx, ty = _paths(4, 3, 3)
    part = empty_bin_partial(2, 3)
    big = px.copy()
    big[2, 1] = 1e4  # a 1e4 mm error: 5e7 mm^2 > 65536 mm^2
    with pytest.raises(PPNNError, match="key 2 "):
        bin_squared_errors(big, py, tx, ty, np.arange(4), part["sq_fixed"], part["count"])
    nan = px.copy()
    nan[0, 0] = np.nan
    with pytest.raises(PPNNError, match="NaN"):
        bin_squared_errors(nan, py, tx, ty, np.arange(4), part["sq_fixed"], part["count"])
    a = np.array([2**62, 1], np.int64)
    with pytest.raises(PPNNError, match="overflow"):
        checked_add(a, a)
    assert checked_add(a, np.array([2**62 - 1, 1], np.int64)).tolist() == [2**63 - 1, 2]
    assert exact_column_totals(np.full((4, 1), 2**62, np.int64)) == [2**64]


def test_inv_beta2p2_fixed_matches_the_physics_formula() -> None:
    rng = np.random.default_rng(4)
    e = rng.uniform(60.0, 200.0, (500, 11)).astype(np.float32)
    alive = rng.random(500) < 0.8
    got = inv_beta2p2_fixed(e, alive).astype(np.float64) / 2.0**INV_BITS
    ref = inv_beta2p2_MeV2(e[alive].astype(np.float64)).sum(axis=0)
    assert np.allclose(got, ref, rtol=1e-9, atol=0)
    assert inv_beta2p2_MeV2(200.0) == pytest.approx(7.512e-6, rel=1e-3)  # docstring value (1/(beta^2 p^2) at 200 MeV)


def test_poisson_weights_are_counter_based_and_poisson() -> None:
    w = poisson_weights(5, 1000, 200)
    assert w.shape == (200, 1000) and w.dtype == np.int64
    assert np.array_equal(poisson_weights(5, 300, 20), w[:20, :300])  # no dependence on the sizes asked for
    assert not np.array_equal(poisson_weights(6, 300, 20), w[:20, :300])
    n = w.size  # 2e5 draws: mean 1, variance 1, P(0) = 1/e within 5 sigma
    assert abs(w.mean() - 1.0) < 5 / math.sqrt(n)
    assert abs(w.var() - 1.0) < 5 * math.sqrt(2.0 / n)
    assert abs((w == 0).mean() - math.exp(-1)) < 5 * math.sqrt(0.25 / n)
    with pytest.raises(PPNNError, match="seed"):
        poisson_weights(-1, 3, 3)


def test_partial_files_round_trip_and_refuse_garbage(tmp_path) -> None:
    part = {"sq_fixed": np.arange(6, dtype=np.int64).reshape(2, 3), "count": np.array([4, 5], np.int64)}
    p = save_partial(tmp_path / "c.safetensors", part, {"job": "abc", "chunk": 3})
    arrays, meta = load_partial(p)
    assert meta == {"job": "abc", "chunk": 3}
    assert all(np.array_equal(arrays[k], part[k]) for k in part)
    assert [f.name for f in tmp_path.iterdir()] == ["c.safetensors"]  # no temporary left
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(p.read_bytes()[:40])
    with pytest.raises(PPNNError, match="not a readable partial"):
        load_partial(bad)


def test_finalize_rmse_and_bootstrap_against_direct_computation(tmp_path) -> None:
    n, p = 20_000, 5
    px, py, tx, ty = _paths(n, p, 7)
    keys = np.arange(n, dtype=np.int64)
    bins = BinSpec(n_groups=n, n_boot=200, seed=3)  # one track per group: the per-track Poisson bootstrap
    part = empty_bin_partial(bins.n_groups, p)
    bin_squared_errors(px, py, tx, ty, keys, part["sq_fixed"], part["count"])
    res = finalize(part, np.linspace(0, 4, p), bins, {"what": "test"})
    e = squared_error_per_track(px, py, tx, ty)
    assert np.allclose(res.rmse_mm, np.sqrt(e.mean(0)), rtol=1e-9)
    # bootstrap spread of sqrt(mean e): delta method sd(e) / (2 sqrt(N mean e)), within 25 % (B = 200)
    sd = e.std(0) / (2 * np.sqrt(n * e.mean(0)))
    assert np.allclose(res.replicates_mm.std(0), sd, rtol=0.25)
    assert np.all(res.ci_lo_mm < res.rmse_mm) and np.all(res.rmse_mm < res.ci_hi_mm)
    res.save(tmp_path)
    back = load_result(tmp_path)
    assert all(np.array_equal(a, b) for a, b in zip(back.arrays().values(), res.arrays().values()))
    assert back.meta == res.meta and back.meta["bootstrap_product"] == "exact int64"
    none = finalize(part, np.linspace(0, 4, p), BinSpec(n_groups=n, n_boot=0), {})
    assert np.isnan(none.ci_lo_mm).all() and none.replicates_mm.shape == (0, p)


def test_specs_are_validated() -> None:
    with pytest.raises(PPNNError, match="method"):
        RecoSpec(method="nope")
    with pytest.raises(PPNNError, match="device"):
        RecoSpec(device="tpu")
    with pytest.raises(PPNNError, match="n_groups"):
        BinSpec(n_groups=0)
    with pytest.raises(PPNNError, match="ci"):
        BinSpec(ci=1.5)


def test_torch_backend_bins_like_the_cpu_backend() -> None:
    """The CUDA code path (run on the CPU here: no GPU needed) gives the CPU backend's sums to rounding."""
    from ppnn.distributed.backend import CPUStep, make_step, torch_capable
    from ppnn.reco.registry import make_estimator

    z = np.linspace(0.0, 200.0, 21)
    est = make_estimator("mlp-numba", z, energy_MeV=200.0)
    assert torch_capable(est) and not torch_capable(make_estimator("csp", z, energy_MeV=200.0))
    rng = np.random.default_rng(9)
    n = 5000
    fields = {"x_mm": rng.normal(0, 3, (n, 21)).astype(np.float32), "y_mm": rng.normal(0, 3, (n, 21)).astype(np.float32)}
    for k in ("theta_in_rad", "theta_out_rad", "phi_in_rad", "phi_out_rad"):
        fields[k] = rng.normal(0, 0.03, n).astype(np.float32)
    keys = np.arange(n, dtype=np.int64)
    sums = []
    for step in (CPUStep(est, 2048), make_step(est, 2048, "torch-cpu", 32)):
        part = empty_bin_partial(32, 21)
        for a in range(0, n, 2048):
            step.bin_block({k: v[a:a + 2048] for k, v in fields.items()}, keys[a:a + 2048], part)
        sums.append(step.finish(part))
    assert np.array_equal(sums[0]["count"], sums[1]["count"])
    assert np.allclose(sums[0]["sq_fixed"], sums[1]["sq_fixed"], rtol=1e-6, atol=2 * 2**SQ_BITS * 1e-9)
    assert sums[0]["sq_fixed"][:, 0].sum() == 0 == sums[1]["sq_fixed"][:, -1].sum()  # endpoints exact on both
