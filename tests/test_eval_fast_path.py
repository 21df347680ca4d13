"""The evaluation's numba kernels and the app's joint pass give the numbers of direct numpy computations.

* the per-track RMSE is bit for bit numpy's ``sqrt(mean(d * d, axis=1))`` (numpy's pairwise
  summation order, :func:`ppnn.eval._accumulate.pairwise_plan`);
* the binned squared-error sums are bit for bit numpy's per-bin ``sum(axis=0)`` (one block);
* the bootstrap sums equal float64 ``w @ e`` per bin to 1e-12 relative (the former float32
  products were 1e-6);
* the Poisson weights equal ``numpy.searchsorted`` of the same uniforms;
* evaluating several methods in one pass and selecting one (the app's first evaluation) gives
  the arrays of evaluating that method alone, exactly; merging the selections gives the pass back.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from ppnn.core.errors import PPNNError
from ppnn.eval._accumulate import accumulate_block, pairwise_plan, rmse_plan
from ppnn.eval.cuts import CutDefinition
from ppnn.eval.binned_sums import bootstrap_weights
from ppnn.eval.evaluation import Evaluation, evaluate_trackset
from ppnn.eval.stats import POISSON1_CDF, poisson_bootstrap_weights


class _Bent:
    """Straight line between the endpoints plus ``bend * sin(pi t) * dtheta`` (a method with errors)."""

    def __init__(self, z, bend):
        self.z_mm, self.bend, self.name = np.asarray(z, float), float(bend), f"bent{bend:g}"

    def predict(self, x_in, th_in, x_out, th_out, *, out=None):
        t = (self.z_mm - self.z_mm[0]) / (self.z_mm[-1] - self.z_mm[0])
        x = np.asarray(x_in, float)[:, None] * (1 - t) + np.asarray(x_out, float)[:, None] * t
        x = x + self.bend * np.sin(np.pi * t)[None, :] * (np.asarray(th_out, float) - th_in)[:, None]
        if out is not None:
            out[...] = x
            return out
        return x

    def metadata(self):
        return {"method": self.name}


def _tracks(n, p, seed):
    rng = np.random.default_rng(seed)
    z = np.linspace(0.0, 200.0, p)
    dz = z[1] - z[0]

    def walk():
        th = np.cumsum(rng.normal(0, 0.003, (n, p)), axis=1)
        kink = rng.random(n) < 0.05
        th[kink, p // 2:] += rng.normal(0, 0.05, kink.sum())[:, None]
        x = np.concatenate([np.zeros((n, 1)), np.cumsum(th[:, :-1], axis=1) * dz], axis=1)
        return x + rng.normal(0, 1.0, (n, 1)), th

    x, th = walk()
    y, ph = walk()
    return SimpleNamespace(
        z_mm=z, x_mm=x.astype(np.float32), y_mm=y.astype(np.float32),
        theta_in_rad=th[:, 0].astype(np.float32), theta_out_rad=th[:, -1].astype(np.float32),
        phi_in_rad=ph[:, 0].astype(np.float32), phi_out_rad=ph[:, -1].astype(np.float32),
        energy_in_MeV=np.full(n, 200.0, np.float32),
        energy_out_MeV=(60.0 + rng.normal(0, 2.0, n) - 40 * (rng.random(n) < 0.03)).astype(np.float32),
    )


@pytest.mark.parametrize("n", [1, 5, 8, 9, 100, 128, 129, 199, 256, 1000, 4097])
def test_pairwise_plan_is_numpy_summation(n):
    rng = np.random.default_rng(n)
    a = rng.lognormal(0.0, 3.0, n + 3)  # widely spread magnitudes: the order of the additions shows
    plan = pairwise_plan(2, n)
    stack = []
    for lo, cnt in plan:  # run the program here; the kernel runs the same one
        if lo >= 0:
            stack.append(float(np.sum(a[lo:lo + cnt])))
        else:
            right = stack.pop()
            stack.append(stack.pop() + right)
    assert len(stack) == 1 and stack[0] == np.sum(a[2:2 + n])
    assert rmse_plan(2).tolist() == [[0, 2]] and rmse_plan(201)[0].tolist() == [1, 96]


@pytest.mark.parametrize("p, groups", [(201, 1), (41, 2), (2, 1), (3, 2)])
def test_kernel_is_the_numpy_computation(p, groups):
    """One block through the kernel against numpy (RMSE and bin sums bit for bit)."""
    rng = np.random.default_rng(p)
    c, nbins, b_n = 700, 13, 9
    xt = rng.normal(0, 3, (c, p)).astype(np.float32)
    yt = rng.normal(0, 3, (c, p)).astype(np.float32)
    px = xt + rng.normal(0, 0.5, (c, p)) * rng.lognormal(0, 1, (c, 1))
    py = (yt + rng.normal(0, 0.5, (c, p))).astype(np.float32)  # a float32 method too
    bins = rng.integers(0, nbins, (groups, c))
    w = poisson_bootstrap_weights(c, b_n, rng)
    rx, ry = np.empty(c, np.float32), np.empty(c, np.float32)
    block = np.zeros((groups, nbins, p))
    boot = np.zeros((groups, nbins, b_n, p))
    accumulate_block(px, py, xt, yt, bins, w, rx, ry, block, boot, rmse_plan(p))
    dx = px.astype(np.float64) - xt
    dy = py.astype(np.float64) - yt
    inner = slice(1, -1) if p > 2 else slice(None)
    assert np.array_equal(rx, np.sqrt(np.mean((dx * dx)[:, inner], axis=1)).astype(np.float32))
    assert np.array_equal(ry, np.sqrt(np.mean((dy * dy)[:, inner], axis=1)).astype(np.float32))
    errs = [0.5 * (dx * dx + dy * dy)] if groups == 1 else [dx * dx, dy * dy]
    for g, e in enumerate(errs):
        for j in range(nbins):
            sel = bins[g] == j
            assert np.array_equal(block[g, j], e[sel].sum(axis=0))
            assert np.allclose(boot[g, j], w[:, sel].astype(np.float64) @ e[sel], rtol=1e-12, atol=0)


def test_kernel_sums_do_not_depend_on_the_thread_count():
    """Each bootstrap row is summed by one thread in track order: 1 and 2 threads, the same bytes."""
    import numba

    rng = np.random.default_rng(11)
    c, p, nbins, b_n = 3000, 41, 17, 12
    xt = rng.normal(0, 3, (c, p)).astype(np.float32)
    px = xt + rng.normal(0, 0.5, (c, p)).astype(np.float32)
    bins = rng.integers(0, nbins, (2, c))
    w = poisson_bootstrap_weights(c, b_n, rng)
    results = []
    old = numba.get_num_threads()
    try:
        for threads in (1, min(2, numba.config.NUMBA_NUM_THREADS)):
            numba.set_num_threads(threads)
            rx, ry = np.empty(c, np.float32), np.empty(c, np.float32)
            block, boot = np.zeros((2, nbins, p)), np.zeros((2, nbins, b_n, p))
            accumulate_block(px, px[::-1].copy(), xt, xt[::-1].copy(), bins, w, rx, ry, block, boot, rmse_plan(p))
            results.append((rx, ry, block, boot))
    finally:
        numba.set_num_threads(old)
    for a, b in zip(*results):
        assert np.array_equal(a, b)
    assert results[0][3].any()


def test_poisson_weights_are_the_inverse_cdf():
    u = np.random.default_rng([4, 2]).random((7, 5000), dtype=np.float32)
    expect = np.searchsorted(POISSON1_CDF, u, side="right").astype(np.float32)
    got = poisson_bootstrap_weights(5000, 7, np.random.default_rng([4, 2]))
    assert got.dtype == np.float32 and np.array_equal(got, expect)
    assert abs(got.mean() - 1.0) < 0.02 and abs(got.var() - 1.0) < 0.05  # Poisson(1)


@pytest.mark.parametrize("cut", [CutDefinition("core", "all"), CutDefinition("rms", "study")])
def test_one_block_evaluation_is_the_numpy_evaluation(cut):
    """A one-block evaluation: bin sums bit for bit numpy's, bootstrap sums float64-exact."""
    ts = _tracks(2000, 31, seed=3)
    est = _Bent(ts.z_mm, 20.0)
    ev = evaluate_trackset(ts, {"b": est}, seed=2, n_boot=6, chunk=2000, cut=cut)
    px = est.predict(ts.x_mm[:, 0], ts.theta_in_rad, ts.x_mm[:, -1], ts.theta_out_rad)
    py = est.predict(ts.y_mm[:, 0], ts.phi_in_rad, ts.y_mm[:, -1], ts.phi_out_rad)
    dx, dy = px - ts.x_mm, py - ts.y_mm
    errs = [0.5 * (dx * dx + dy * dy)] if not cut.per_projection else [dx * dx, dy * dy]
    w = bootstrap_weights(2, 0, 2000, 6).astype(np.float64)
    bins = np.searchsorted(ev.score_edges, ev.group_score, side="left")
    for g, e in enumerate(errs):
        for j in np.unique(bins[g]):
            sel = bins[g] == j
            assert np.array_equal(ev.bin_sq_sum["b"][g, j], e[sel].sum(axis=0))
            # stored float32: to float32 rounding of the float64 sums
            assert np.allclose(ev.boot_sq_sum["b"][g, j], w[:, sel] @ e[sel], rtol=1e-6, atol=0)
    assert np.array_equal(ev.rmse_x["b"], np.sqrt(np.mean((dx * dx)[:, 1:-1], axis=1)).astype(np.float32))


def test_joint_pass_selects_to_the_single_method_evaluations():
    """The app's first evaluation (methods together, then split) = each method alone, exactly."""
    ts = _tracks(3100, 21, seed=5)
    ests = {"a": _Bent(ts.z_mm, 0.0), "b": _Bent(ts.z_mm, 35.0)}
    cut = CutDefinition("core", "study")
    joint = evaluate_trackset(ts, ests, seed=1, n_boot=5, chunk=1000, cut=cut)
    for m in ests:
        alone = evaluate_trackset(ts, {m: ests[m]}, seed=1, n_boot=5, chunk=1000, cut=cut)
        part = joint.select((m,))
        assert part.methods == (m,) and part.meta["methods"] == [m] and list(part.meta["estimators"]) == [m]
        for name in ("score", "bin_count", "boot_count", "group_score"):
            assert np.array_equal(getattr(part, name), getattr(alone, name))
        for name in ("rmse_x", "rmse_y", "bin_sq_sum", "boot_sq_sum"):
            assert list(getattr(part, name)) == [m]
            assert np.array_equal(getattr(part, name)[m], getattr(alone, name)[m])
        for k in (None, 1.0, 2.5):
            for x, y in zip(part.rmse_curve(m, k), alone.rmse_curve(m, k)):
                assert np.array_equal(x, y, equal_nan=True)
    back = Evaluation.merge([joint.select(("b",)), joint.select(("a",))])
    assert back.methods == ("b", "a")
    assert np.array_equal(back.rmse_curve("a", 2.0)[0], joint.rmse_curve("a", 2.0)[0])
    assert joint.select(("a", "b")) is joint
    with pytest.raises(PPNNError, match="not in the evaluation"):
        joint.select(("c",))


def test_merge_roles_cover_every_field():
    """Every Evaluation field says how it merges; a dataclass field without a role is refused."""
    import dataclasses

    from ppnn.eval.merge_roles import PER_METHOD, merge_roles

    roles = merge_roles(Evaluation)
    assert list(roles) == [f.name for f in dataclasses.fields(Evaluation)]
    assert [f for f, r in roles.items() if r == PER_METHOD] == ["rmse_x", "rmse_y", "bin_sq_sum", "boot_sq_sum"]

    @dataclasses.dataclass
    class _NoRole:
        x: int = 0

    with pytest.raises(PPNNError, match=r"\['x'\] have no merge role"):
        merge_roles(_NoRole)
