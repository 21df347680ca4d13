"""Selection and weighting policies (ppnn.imaging.policies) and the weighted distance-driven binning."""

from __future__ import annotations

import numpy as np
import pytest

from ppnn.cli.main import main
from ppnn.core.errors import PhysicsConfigError, PPNNError
from ppnn.imaging.binning import MAD_TO_SIGMA, robust_keep
from ppnn.imaging.ct import CTConfig, make_ct, read_ct
from ppnn.imaging.distance_driven import bin_along_paths, mean_projection
from ppnn.imaging.policies import POLICIES, ProtonBlock, policy_info, proton_weights

# three detector bins; bin 0 has an outlier at 130 mm, bin 2 a single proton
WEPL = np.array([100.0, 101.0, 99.0, 100.5, 130.0, 80.0, 82.0, 81.0, 79.0, 60.0])
BINS = np.array([0, 0, 0, 0, 0, 1, 1, 1, 1, 2])
ANGLE = np.array([0.0, 0.01, -0.01, 0.0, 0.0, 0.0, 0.02, -0.02, 0.9, 0.0])
BLOCK = ProtonBlock(WEPL, [WEPL, ANGLE], BINS, 3)


def _keep_by_hand(k: float) -> np.ndarray:
    """Per-bin median/MAD cut written out proton by proton."""
    keep = np.ones(WEPL.size, dtype=bool)
    for v in (WEPL, ANGLE):
        for b in range(3):
            sel = BINS == b
            med = np.median(v[sel])
            sig = MAD_TO_SIGMA * np.median(np.abs(v[sel] - med))
            if sig > 0:
                keep[sel] &= np.abs(v[sel] - med) <= k * sig
    return keep


def test_registry_lists_the_policies() -> None:
    assert list(POLICIES) == ["none", "sigma-3", "sigma-2", "sigma-1", "inverse-variance", "oracle", "path-variance",
                              "learned-filter", "prior-likelihood"]
    assert [POLICIES[n].n_sigma for n in POLICIES] == [0.0, 3.0, 2.0, 1.0, 3.0, 0.0, 3.0, 3.0, 3.0]
    assert policy_info("sigma-2.5").n_sigma == 2.5


def test_none_keeps_every_proton() -> None:
    np.testing.assert_array_equal(proton_weights("none", BLOCK), np.ones(10))


@pytest.mark.parametrize("k", [3, 2, 1])
def test_sigma_k_is_the_robust_keep_mask(k: int) -> None:
    w = proton_weights(f"sigma-{k}", BLOCK)
    np.testing.assert_array_equal(w, _keep_by_hand(k).astype(float))
    np.testing.assert_array_equal(w, robust_keep(BINS, [WEPL, ANGLE], 3, float(k)).astype(float))
    # bin 0: median 100.5, MAD 0.5 -> sigma 0.741 mm; 130 is out at every k, 99 (2.02 sigma) out at k <= 2
    assert w[4] == 0.0 and w[8] == 0.0 and w[9] == 1.0
    assert w[2] == (1.0 if k >= 3 else 0.0)


def test_inverse_variance_weights_by_hand() -> None:
    w = proton_weights("inverse-variance", BLOCK)
    keep = _keep_by_hand(3)
    v0 = np.var(WEPL[keep & (BINS == 0)], ddof=1)
    v1 = np.var(WEPL[keep & (BINS == 1)], ddof=1)
    v2 = np.median([v0, v1])  # a single proton: the median of the other bins' variances
    expected = np.where(keep, 1.0 / np.array([v0, v1, v2])[BINS], 0.0)
    np.testing.assert_allclose(w, expected, rtol=1e-12)
    assert w[4] == 0.0 and w[0] == pytest.approx(1.0 / np.var([100.0, 101.0, 99.0, 100.5], ddof=1))


def _old_binning(xs, w, cuts, d_c, u0, du, n_sigma, n_u):
    """The binning before weights: 0/1 keep mask, WEPL sums and counts in proton order."""
    ic = np.clip(np.floor((xs[:, d_c] - u0) / du).astype(np.int64), 0, n_u - 1)
    keep = robust_keep(ic, cuts, n_u, n_sigma)
    s_w = np.zeros((xs.shape[1], n_u))
    s_n = np.zeros_like(s_w)
    for i in np.flatnonzero(keep):
        for d in range(xs.shape[1]):
            j = int(np.floor((xs[i, d] - u0) * (1.0 / du)))
            if 0 <= j < n_u:
                s_w[d, j] += w[i]
                s_n[d, j] += 1.0
    return s_w, s_n, int(keep.sum())


def _random_block(m: int = 3000, p: int = 5, n_u: int = 21, seed: int = 4):
    rng = np.random.default_rng(seed)
    x0 = rng.uniform(-10.5, 10.5, m)
    xs = x0[:, None] + np.cumsum(rng.normal(0, 0.3, (m, p)), axis=1)
    w = 150.0 + 5 * np.cos(x0 / 3) + rng.normal(0, 1.5, m) + np.where(rng.random(m) < 0.05, 20.0, 0.0)
    cuts = [w, rng.normal(0, 0.01, m), rng.normal(0, 0.01, m)]
    return xs, w, cuts, -10.5, 1.0, n_u


def test_sigma_3_through_the_weighted_path_is_bit_identical() -> None:
    xs, w, cuts, u0, du, n_u = _random_block()
    ref_w, ref_n, ref_k = _old_binning(xs, w, cuts, 2, u0, du, 3.0, n_u)
    for policy in (None, "sigma-3"):
        s_w, s_n = np.zeros((5, n_u)), np.zeros((5, n_u))
        kept = bin_along_paths(xs, w, cuts, 2, u0, du, 3.0, s_w, s_n, policy=policy)
        assert kept == ref_k < 3000
        assert s_w.tobytes() == ref_w.tobytes() and s_n.tobytes() == ref_n.tobytes()
    s_w, s_n = np.zeros((5, n_u)), np.zeros((5, n_u))
    assert bin_along_paths(xs, w, cuts, 2, u0, du, 3.0, s_w, s_n, policy="none") == 3000
    assert s_n.sum() == pytest.approx(np.count_nonzero((xs >= u0) & (xs < u0 + n_u * du)))


def test_inverse_variance_binning_is_numpy_weighted_average() -> None:
    xs, w, cuts, u0, du, n_u = _random_block(p=1)
    s_w, s_n = np.zeros((1, n_u)), np.zeros((1, n_u))
    bin_along_paths(xs, w, cuts, 0, u0, du, 3.0, s_w, s_n, policy="inverse-variance")
    q = mean_projection(s_w, s_n, 0.0)[0]
    ic = np.clip(np.floor((xs[:, 0] - u0) / du).astype(np.int64), 0, n_u - 1)
    wt = proton_weights("inverse-variance", ProtonBlock(w, cuts, ic, n_u))
    j = np.floor((xs[:, 0] - u0) / du).astype(np.int64)
    for b in range(n_u):
        sel = (j == b) & (wt > 0)
        assert q[b] == pytest.approx(np.average(w[sel], weights=wt[sel]), rel=1e-12)
    # a sum of weights below 1 divides as it is (no clipping at one proton)
    assert mean_projection(np.array([[0.5]]), np.array([[0.25]]), 0.5)[0, 0] == 1.5


def test_ct_config_policy_default_and_validation() -> None:
    kw = dict(n_protons=100, n_angles=2, physics="em", pixel_mm=4.0)
    assert CTConfig(**kw).policy == "sigma-3"
    assert CTConfig(n_sigma=0, **kw).policy == "none"
    c = CTConfig(policy="none", **kw)
    assert (c.policy, c.n_sigma) == ("none", 0.0)
    with pytest.raises(PhysicsConfigError, match="known: none, sigma-3, sigma-2, sigma-1, inverse-variance"):
        CTConfig(policy="sigma-zero", **kw)


def test_ct_with_inverse_variance_end_to_end(tmp_path, capsys) -> None:
    out = tmp_path / "ct.h5"
    args = ["ct", "--phantom", "ctp404", "--method", "slp", "--protons", "24000", "--angles", "6", "--physics", "em",
            "--pixel-mm", "4", "--sart-iterations", "1", "--no-progress"]
    assert main([*args, "--policy", "inverse-variance", "--out", str(out)]) == 0
    assert "(policy inverse-variance)" in capsys.readouterr().out
    ct = read_ct(out)
    assert ct.meta["policy"] == ct.meta["config"]["policy"] == "inverse-variance"
    assert ct.meta["config"]["n_sigma"] == 3.0
    ref = make_ct(CTConfig("ctp404", "slp", 24000, 6, physics="em", pixel_mm=4.0, sart_iterations=1))
    assert ct.meta["protons_kept"] == ref.meta["protons_kept"]  # the same 3-sigma keep mask, other weights
    water = ref.rsp_true == 1.0
    assert abs(float(np.median(ct.rsp[water])) - 1.0) < 0.05
    assert not np.array_equal(ct.rsp, ref.rsp)


@pytest.mark.parametrize("extra, needle", [
    (["--policy", "sigma-7"], "--policy: unknown policy 'sigma-7'; known: none, sigma-3, sigma-2, sigma-1, inverse-variance"),
    (["--policy", "none", "--cut-sigma", "3"], "--cut-sigma 3 contradicts --policy none"),
])
def test_bad_policy_is_one_line_exit_2(tmp_path, capsys, extra, needle) -> None:
    try:
        rc = main(["ct", "--protons", "100", "--angles", "2", *extra, "--out", str(tmp_path / "c.h5"), "--no-progress"])
    except SystemExit as e:
        rc = e.code
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and needle in err
    assert list(tmp_path.iterdir()) == []


def test_volume_rows_take_the_policy() -> None:
    xs, w, cuts, u0, du, n_u = _random_block(p=1)
    v = np.random.default_rng(9).uniform(0.0, 3.0, w.size)  # three rows of 1 mm
    sums = {}
    for policy in (None, "sigma-3", "inverse-variance"):
        s_w, s_n = np.zeros((1, 3, n_u)), np.zeros((1, 3, n_u))
        kept = bin_along_paths(xs[:, :1], w, cuts, 0, u0, du, 3.0, s_w, s_n, policy=policy, ys=v[:, None], v0_mm=0.0)
        sums[policy] = (s_w[0], s_n[0], kept)
    assert sums[None][0].tobytes() == sums["sigma-3"][0].tobytes() and sums[None][2] == sums["sigma-3"][2]
    row = np.floor(v).astype(np.int64) == 1
    s_w, s_n = np.zeros((1, n_u)), np.zeros((1, n_u))
    bin_along_paths(xs[row], w[row], [c[row] for c in cuts], 0, u0, du, 3.0, s_w, s_n, policy="inverse-variance")
    np.testing.assert_array_equal(sums["inverse-variance"][0][1], s_w[0])
    np.testing.assert_array_equal(sums["inverse-variance"][1][1], s_n[0])


def test_path_variance_weights_are_inverse_variance_on_the_kept_protons() -> None:
    var = np.linspace(0.5, 2.0, BLOCK.bin_index.size)
    block = ProtonBlock(BLOCK.wepl_mm, BLOCK.cuts, BLOCK.bin_index, BLOCK.n_bins, var)
    keep = proton_weights("sigma-3", block) > 0
    w = proton_weights("path-variance", block)
    np.testing.assert_array_equal(w > 0, keep)
    np.testing.assert_allclose(w[keep], (1 / var[keep]) / np.mean(1 / var[keep]), rtol=1e-12)
    with pytest.raises(PPNNError, match="predicted path variance"):
        proton_weights("path-variance", BLOCK)


def test_learned_filter_keeps_the_smallest_variances_after_the_wepl_cut() -> None:
    rng = np.random.default_rng(4)
    n = 200
    w = 200 + rng.standard_normal(n)
    w[:5] += 50  # WEPL outliers: cut whatever their variance
    var = rng.uniform(0.1, 1.0, n)
    var[:5] = 0.01
    angle = rng.standard_normal(n) * 1e-3
    angle[5:10] = 1.0  # angle outliers: the learned filter does not cut on angles
    block = ProtonBlock(w, [w, angle], np.zeros(n, np.int64), 1, var)
    out = proton_weights("learned-filter-0.5", block)
    kept = np.flatnonzero(out)
    assert set(range(5)).isdisjoint(kept) and kept.size == round(0.5 * (n - 5))
    assert var[kept].max() <= np.sort(var[5:])[kept.size - 1]
    assert policy_info("learned-filter").needs_variance and not policy_info("sigma-3").needs_variance
    with pytest.raises(PPNNError, match="unknown policy"):
        policy_info("learned-filter-1.5")


def test_wepl_through_image_is_the_line_integral_of_a_known_image() -> None:
    from ppnn.imaging.prior import wepl_through_image

    x = z = np.arange(-40, 40.5, 1.0) + 0.5  # pixel centres; image covers [-40, 41] mm
    img = np.zeros((z.size, x.size))
    zz, xx = np.meshgrid(z, x, indexing="ij")
    img[(np.abs(xx) < 20) & (np.abs(zz) < 10)] = 1.5  # a 40 x 20 mm block of RSP 1.5
    t = np.linspace(-60.0, 60.0, 241)  # beam depth; rotation centre (0, 0)
    xs = np.array([[0.0] * t.size, [30.0] * t.size, [5.0] * t.size])
    # angle 0: straight down z through the block's 20 mm at x = 0 and 5, and past it at x = 30;
    # outside the image the background 1.0 (2 x 19.5 mm of the 120 mm), air inside it
    w = wepl_through_image(xs, t, img, x, z, 0.0, (0.0, 0.0), 1.0)
    assert w[1] == pytest.approx(2 * 19.5 * 1.0, abs=0.6)
    assert w[0] == pytest.approx(2 * 19.5 + 1.5 * 20, abs=1.0)
    assert w[2] == pytest.approx(w[0], abs=1e-9)
    # a quarter turn: the same line now crosses the block's 40 mm side
    w90 = wepl_through_image(xs[:1], t, img, x, z, np.pi / 2, (0.0, 0.0), 1.0)
    assert w90[0] == pytest.approx(2 * 19.5 + 1.5 * 40, abs=1.0)


def test_prior_likelihood_cuts_the_residual_not_the_structure() -> None:
    rng = np.random.default_rng(2)
    n = 400
    expected = np.where(np.arange(n) % 2 == 0, 150.0, 200.0)  # an edge inside the bin: two WEPL levels
    w = expected + rng.standard_normal(n)
    w[:6] += 25.0  # nuclear-like outliers
    angle = rng.standard_normal(n) * 1e-3
    block = ProtonBlock(w, [w, angle], np.zeros(n, np.int64), 1, expected_wepl_mm=expected)
    keep = proton_weights("prior-likelihood", block) > 0
    assert not keep[:6].any() and keep[6:].mean() > 0.97
    # the plain WEPL cut sees the edge as spread and keeps the outliers
    assert (proton_weights("sigma-3", block) > 0)[:6].all()
    with pytest.raises(PPNNError, match="first-pass image"):
        proton_weights("prior-likelihood", BLOCK)
