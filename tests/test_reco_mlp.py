"""MLP (Schulte 2008): invariants, published numbers, and independent computations."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import integrate

from ppnn.core.errors import PhysicsConfigError, TrackSetError
from ppnn.reco.mlp import MLPEstimator, mlp_operator, mlp_posterior_sigma_mm
from ppnn.reco.mlp_coefficients import (
    SCHULTE_200MEV_WATER_PER_CM,
    MLPCoefficients,
    builtin_coefficients,
    fit_mlp_coefficients,
    schulte_200MeV_water,
    water_230MeV,
)
from ppnn.reco.mlp_reference import MLPReferenceEstimator

Z = np.linspace(0.0, 200.0, 201)
C200 = schulte_200MeV_water()


def exit_covariance(coeffs: MLPCoefficients, length_mm: float = 200.0) -> np.ndarray:
    """Scattering covariance of (x, theta) at the exit, by quadrature (independent code)."""
    k0 = coeffs.e0_MeV**2 / coeffs.x0_mm
    fac = (1 + 0.038 * np.log(length_mm / coeffs.x0_mm)) ** 2 if coeffs.log_factor else 1.0
    f = lambda u: np.polyval(coeffs.a[::-1], u)  # noqa: E731
    m = [integrate.quad(lambda u, k=k: (length_mm - u) ** k * f(u), 0, length_mm,
                        epsabs=0, epsrel=1e-13)[0] for k in range(3)]
    return k0 * fac * np.array([[m[2], m[1]], [m[1], m[0]]])


def realistic_tracks(n: int, seed: int, coeffs: MLPCoefficients = C200):
    """Entry offsets/angles plus exit states drawn from the MLP's own prior."""
    rng = np.random.default_rng(seed)
    x_in = rng.normal(0, 2.0, n)
    th_in = rng.normal(0, 0.005, n)
    w = rng.multivariate_normal([0, 0], exit_covariance(coeffs), n)
    x_out = x_in + 200.0 * th_in + w[:, 0]
    th_out = th_in + w[:, 1]
    return x_in, th_in, x_out, th_out


def test_published_exit_spread_200MeV():
    # REFERENCE.md section 3: Schulte eq. 8 gives 38.5 mrad and 3.60 mm, correlation ~0.80
    cov = exit_covariance(C200)
    assert np.sqrt(cov[1, 1]) * 1e3 == pytest.approx(38.5, abs=0.2)
    assert np.sqrt(cov[0, 0]) == pytest.approx(3.60, abs=0.02)
    assert cov[0, 1] / np.sqrt(cov[0, 0] * cov[1, 1]) == pytest.approx(0.80, abs=0.01)


def test_cm_to_mm_conversion():
    u_cm = np.array([0.0, 3.3, 10.0, 20.0])
    per_cm = np.polynomial.polynomial.polyval(u_cm, SCHULTE_200MEV_WATER_PER_CM)
    assert C200.evaluate(10 * u_cm) == pytest.approx(per_cm, rel=1e-12)
    assert C200.evaluate(0.0) == pytest.approx(7.457e-6)
    assert C200.per_cm() == pytest.approx(SCHULTE_200MEV_WATER_PER_CM, rel=1e-12)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_endpoints_exact(dtype):
    x_in, th_in, x_out, th_out = realistic_tracks(777, 1)
    out = np.empty((777, Z.size), dtype=dtype)
    p = MLPEstimator(Z, C200).predict(x_in, th_in, x_out, th_out, out=out)
    assert p is out
    assert np.array_equal(p[:, 0], x_in.astype(dtype))
    assert np.array_equal(p[:, -1], x_out.astype(dtype))
    r = MLPReferenceEstimator(Z, C200).predict(x_in, th_in, x_out, th_out)
    assert np.array_equal(r[:, 0], x_in) and np.array_equal(r[:, -1], x_out)


def test_zero_input_gives_zero_path():
    z = np.zeros(5)
    for est in (MLPEstimator(Z, C200), MLPReferenceEstimator(Z, C200)):
        assert np.all(est.predict(z, z, z, z) == 0.0)


def test_straight_line_reproduced():
    # x_out = x_in + L theta and theta_out = theta_in: the residual of the exit state
    # against the prior mean is zero, so the posterior mean is the prior straight line.
    rng = np.random.default_rng(2)
    x_in, th = rng.normal(0, 5, 50), rng.normal(0, 0.05, 50)
    x_out = x_in + 200.0 * th
    line = x_in[:, None] + Z[None, :] * th[:, None]
    for est in (MLPEstimator(Z, C200), MLPReferenceEstimator(Z, C200)):
        assert np.abs(est.predict(x_in, th, x_out, th) - line).max() < 1e-9


def test_fast_equals_reference():
    tracks = realistic_tracks(3000, 3)
    for c in (C200, water_230MeV(), C200.with_log_factor(False)):
        f = MLPEstimator(Z, c).predict(*tracks)
        r = MLPReferenceEstimator(Z, c).predict(*tracks)
        assert np.abs(f - r).max() < 1e-6
    r = MLPReferenceEstimator(Z, C200).predict(*tracks)
    f32 = MLPEstimator(Z, C200, dtype=np.float32).predict(*tracks)
    assert f32.dtype == np.float32
    assert np.abs(f32 - r).max() < 1e-5


def test_fast_on_irregular_grid_and_odd_chunks():
    z = np.concatenate([[0.0, 0.3], np.linspace(2.0, 150.0, 37), [151.7]])
    c = schulte_200MeV_water()
    tracks = realistic_tracks(10_001, 4)
    est = MLPEstimator(z, c)
    out = np.empty((10_001, 2 * z.size))[:, ::2]              # non-contiguous output
    a = est.predict(*tracks, out=out)
    b = MLPReferenceEstimator(z, c).predict(*tracks)
    assert np.abs(a - b).max() < 1e-6
    assert np.array_equal(est.predict_interior(*tracks), est.predict(*tracks)[:, 1:-1])


@pytest.mark.parametrize("backend,threads", [("blas", 1), ("numba", 1), ("numba", 3)])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_backends_agree(backend, threads, dtype):
    tracks = realistic_tracks(20_000, 8)
    est = MLPEstimator(Z, C200, dtype=dtype, backend=backend, threads=threads)
    ref = MLPReferenceEstimator(Z, C200).predict(*tracks)
    got = est.predict(*tracks)
    assert got.dtype == dtype and est.metadata()["backend"] == backend
    assert np.abs(got - ref).max() < (1e-6 if dtype == np.float64 else 1e-5)
    assert np.array_equal(got[:, 0], tracks[0].astype(dtype))


def conditioned_mean(z: np.ndarray, j: int, coeffs: MLPCoefficients, y_in, y_out) -> np.ndarray:
    """Brute-force Gaussian conditioning at plane j (independent of the closed forms).

    Joint Gaussian of (t, theta) at z_j and (t, theta) at the exit given the entry
    state: y = R0 y_in + w1, y_out = R1 y + w2, w1 ~ N(0, S1), w2 ~ N(0, S2), S1 and S2
    from numerical quadrature of E0^2/X0 (c - u)^k f(u) with the per-interval log factor.
    """
    k0 = coeffs.e0_MeV**2 / coeffs.x0_mm
    f = lambda u: np.polyval(coeffs.a[::-1], u)  # noqa: E731

    def cov(lo: float, hi: float) -> np.ndarray:
        fac = (1 + 0.038 * np.log((hi - lo) / coeffs.x0_mm)) ** 2 if coeffs.log_factor else 1.0
        m = [integrate.quad(lambda u, k=k: (hi - u) ** k * f(u), lo, hi, epsabs=0, epsrel=1e-13)[0]
             for k in range(3)]
        return k0 * fac * np.array([[m[2], m[1]], [m[1], m[0]]])

    s, total = z[j] - z[0], z[-1] - z[0]
    s1, s2 = cov(0.0, s), cov(s, total)
    r0 = np.array([[1.0, s], [0.0, 1.0]])
    r1 = np.array([[1.0, total - s], [0.0, 1.0]])
    joint = np.block([[s1, s1 @ r1.T], [r1 @ s1, r1 @ s1 @ r1.T + s2]])  # cov of (y, y_out)
    mean_y = r0 @ y_in
    mean_out = r1 @ mean_y
    cond = mean_y + joint[:2, 2:] @ np.linalg.solve(joint[2:, 2:], y_out - mean_out)
    return cond[0]


@pytest.mark.parametrize("log_factor", [True, False])
def test_mlp_equals_brute_force_conditioning(log_factor):
    c = schulte_200MeV_water(log_factor)
    x_in, th_in, x_out, th_out = realistic_tracks(40, 5, c)
    fast = MLPEstimator(Z, c).predict(x_in, th_in, x_out, th_out)
    for j in (1, 2, 7, 50, 112, 150, 198, 199):
        ref = conditioned_mean(Z, j, c, np.stack([x_in, th_in]), np.stack([x_out, th_out]))
        assert np.abs(fast[:, j] - ref).max() < 1e-6, j


def test_posterior_sigma_peak():
    # REFERENCE.md section 4: sqrt(tt) of the posterior covariance peaks at ~0.52 mm near 112 mm
    s = mlp_posterior_sigma_mm(Z, C200)
    assert s[0] == 0 and s[-1] == 0
    assert s.max() == pytest.approx(0.52, abs=0.01)
    assert 105.0 <= Z[s.argmax()] <= 118.0


def test_log_factor_effect_is_small():
    # REFERENCE.md section 4: dropping the log factor moves the MLP ~0.01 mm, < 0.06 mm at most
    tracks = realistic_tracks(20_000, 6)
    d = np.abs(MLPEstimator(Z, C200).predict(*tracks)
               - MLPEstimator(Z, C200.with_log_factor(False)).predict(*tracks)).max(axis=1)
    assert 0.003 < np.median(d) < 0.03
    assert np.percentile(d, 99.9) < 0.06


def test_scaling_polynomial_changes_nothing():
    scaled = MLPCoefficients(a=tuple(3.7 * v for v in C200.a), energy_MeV=200.0, source="x3.7")
    assert np.abs(mlp_operator(Z, scaled) - mlp_operator(Z, C200)).max() < 1e-12
    tracks = realistic_tracks(100, 7)
    r1 = MLPReferenceEstimator(Z, scaled).predict(*tracks)
    assert np.abs(r1 - MLPReferenceEstimator(Z, C200).predict(*tracks)).max() < 1e-9


def test_fit_recovers_known_polynomial():
    z = np.linspace(0.0, 200.0, 201)
    f = C200.evaluate(z)
    fit = fit_mlp_coefficients(z, f, 5.0, energy_MeV=200.0)
    assert fit.a == pytest.approx(C200.a, rel=1e-6)
    assert fit.depth_range_mm == (0.0, 200.0)
    # only the 5 mm samples are used: corrupting the other planes changes nothing
    g = f.copy()
    g[1::5] *= 2.0
    assert fit_mlp_coefficients(z, g, 5.0, energy_MeV=200.0).a == pytest.approx(C200.a, rel=1e-6)


def test_fit_from_trackset_like():
    class TS:  # duck-typed track set
        z_mm = np.linspace(0.0, 200.0, 101)
        mean_inv_beta2p2_MeV2 = water_230MeV().evaluate(z_mm)

        class meta:  # noqa: N801
            energy_MeV = 230.0

    fit = fit_mlp_coefficients(TS())
    assert fit.energy_MeV == 230.0
    assert fit.a == pytest.approx(water_230MeV().a, rel=1e-6)


def test_errors():
    with pytest.raises(PhysicsConfigError, match="MLPCoefficients.a"):
        MLPCoefficients(a=(1.0, 2.0), energy_MeV=200.0, source="bad")
    with pytest.raises(PhysicsConfigError, match="energy_MeV"):
        MLPCoefficients(a=C200.a, energy_MeV=-1.0, source="bad")
    with pytest.raises(PhysicsConfigError, match="no built-in MLP coefficients for energy_MeV=150"):
        builtin_coefficients(150.0)
    with pytest.raises(PhysicsConfigError, match="fitted over depths 0-200 mm but the geometry spans 250"):
        MLPEstimator(np.linspace(0, 250, 11), C200)
    with pytest.raises(TrackSetError, match="finite positive"):
        fit_mlp_coefficients(Z, -C200.evaluate(Z), energy_MeV=200.0)


def test_json_round_trip():
    c = water_230MeV(log_factor=False)
    assert MLPCoefficients.from_json_dict(c.to_json_dict()) == c
