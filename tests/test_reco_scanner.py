"""Estimators for measured data: each against an independent computation (to 1e-6 mm) and on simulated scans."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad

from ppnn.reco.csp_optimised import OptimisedCSPEstimator, bragg_kleeman_range_mm, optimised_lambda
from ppnn.reco.measured import entry_energy_of, measured_inputs, scanner_of
from ppnn.reco.mlp import MLPEstimator
from ppnn.reco.mlp_coefficients import builtin_coefficients
from ppnn.reco.mlp_energy_adaptive import EnergyAdaptiveMLPEstimator, inverse_scattering_power_mm
from ppnn.reco.mlp_tracker import TrackerMLPEstimator, tracker_measurement_covariances
from ppnn.reco.slp import SLPEstimator
from ppnn.sim.phantom import water_phantom
from ppnn.sim.scanner import TrackerUncertainty, load_scanner
from ppnn.sim.transport import SimulationConfig, simulate

Z = np.linspace(0.0, 200.0, 41)
RNG = np.random.default_rng(5)
N = 7
X_IN, X_OUT = RNG.normal(0, 2, N), RNG.normal(0, 4, N)
TH_IN, TH_OUT = RNG.normal(0, 0.01, N), RNG.normal(0, 0.04, N)


def _schulte_sigma(lo: float, hi: float, about: float, coeffs) -> np.ndarray:
    """Scattering moments over [lo, hi] about ``about`` by numerical quadrature (Schulte 2008 eqs. 8-10)."""
    f = lambda u: sum(a * u**k for k, a in enumerate(coeffs.a))  # noqa: E731 - 1/(beta^2 p^2), MeV^-2
    k0 = coeffs.e0_MeV**2 / coeffs.x0_mm * (1 + 0.038 * math.log((hi - lo) / coeffs.x0_mm)) ** 2
    m = [quad(lambda u, j=j: (about - u) ** j * f(u), lo, hi, epsabs=0, epsrel=1e-13)[0] for j in range(3)]
    return k0 * np.array([[m[2], m[1]], [m[1], m[0]]])


def _drift(length: float) -> np.ndarray:
    return np.array([[1.0, length], [0.0, 1.0]])


# --------------------------------------------------------------------------- tracker MLP
def _map_by_information_form(z: float, y_in: np.ndarray, y_out: np.ndarray, coeffs, tracker) -> float:
    """Independent: MAP of (y0, y1, y2) given noisy measurements m0 = y0 + e0, m2 = y2 + e2.

    Negative log posterior (flat prior on y0): |m0 - y0|^2_E0 + |y1 - R0 y0|^2_S1 +
    |y2 - R1 y1|^2_S2 + |m2 - y2|^2_E2, minimised by one 6 x 6 linear solve; E0, E2 are the
    tracker covariances carried to the faces, S1, S2 by quadrature."""
    length = Z[-1] - Z[0]
    sig_in, sig_out = tracker.tracker_covariances()
    s_in, s_out = _drift(tracker.distance_in_mm), _drift(tracker.distance_out_mm)
    e0 = s_in @ sig_in @ s_in.T
    s_out_inv = np.linalg.inv(s_out)
    e2 = s_out_inv @ sig_out @ s_out_inv.T
    if 0.0 < z < length:
        s1 = _schulte_sigma(0.0, z, z, coeffs)
        s2 = _schulte_sigma(z, length, length, coeffs)
        r0, r1 = _drift(z), _drift(length - z)
        blocks = [(np.linalg.inv(e0), [(0, np.eye(2))], y_in),
                  (np.linalg.inv(s1), [(1, np.eye(2)), (0, -r0)], np.zeros(2)),
                  (np.linalg.inv(s2), [(2, np.eye(2)), (1, -r1)], np.zeros(2)),
                  (np.linalg.inv(e2), [(2, np.eye(2))], y_out)]
        want = 1
    else:  # at a face y1 is y0 (entrance) or y2 (exit): one scattering term over the whole depth
        s = _schulte_sigma(0.0, length, length, coeffs)
        blocks = [(np.linalg.inv(e0), [(0, np.eye(2))], y_in),
                  (np.linalg.inv(s), [(2, np.eye(2)), (0, -_drift(length))], np.zeros(2)),
                  (np.linalg.inv(e2), [(2, np.eye(2))], y_out),
                  (np.eye(2), [(1, np.eye(2))], np.zeros(2))]  # y1 unused: pinned to 0
        want = 0 if z == 0.0 else 2
    a = np.zeros((6, 6))
    b = np.zeros(6)
    for w, terms, target in blocks:  # residual = sum_j M_j y_j - target
        for i, mi in terms:
            b[2 * i:2 * i + 2] += mi.T @ w @ target
            for j, mj in terms:
                a[2 * i:2 * i + 2, 2 * j:2 * j + 2] += mi.T @ w @ mj
    return float(np.linalg.solve(a, b)[2 * want])


@pytest.mark.parametrize("tracker", [
    TrackerUncertainty(0.066, 100.0, 50.0, 8.8e-6, 0.066, 100.0, 50.0, 1.75e-5),
    TrackerUncertainty(0.15, 50.0, 30.0, 1.4e-5, 0.3, 40.0, 100.0, 5e-5),
])
def test_tracker_mlp_equals_gaussian_conditioning_by_quadrature(tracker) -> None:
    coeffs = builtin_coefficients(200.0)
    est = TrackerMLPEstimator(Z, coeffs, tracker)
    pred = est.predict(X_IN, TH_IN, X_OUT, TH_OUT)
    for j in (0, 1, 7, 20, 33, 39, 40):
        z = Z[j]
        for i in range(N):
            want = _map_by_information_form(z, np.array([X_IN[i], TH_IN[i]]), np.array([X_OUT[i], TH_OUT[i]]),
                                            coeffs, tracker)
            assert pred[i, j] == pytest.approx(want, abs=1e-6), (j, i)
    # the endpoints are estimates, pulled away from the measured values by the exit information
    assert np.max(np.abs(pred[:, 0] - X_IN)) > 1e-3


def test_tracker_mlp_without_uncertainty_is_the_plain_mlp() -> None:
    coeffs = builtin_coefficients(200.0)
    perfect = TrackerUncertainty(0.0, 100.0, 0.0, 0.0, 0.0, 100.0, 0.0, 0.0)
    a = TrackerMLPEstimator(Z, coeffs, perfect).predict(X_IN, TH_IN, X_OUT, TH_OUT)
    b = MLPEstimator(Z, coeffs).predict(X_IN, TH_IN, X_OUT, TH_OUT)
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)
    e0, e2 = tracker_measurement_covariances(TrackerUncertainty(0.1, 100.0, 50.0, 0.0, 0.1, 100.0, 50.0, 0.0))
    # x at the face = x_near + 50 theta: var = s^2 (1 + 2*50/100 + 2*50^2/100^2)
    assert e0[0, 0] == pytest.approx(0.01 * (1 + 1.0 + 0.5))
    assert e2[0, 0] == pytest.approx(0.01 * (1 + 1.0 + 0.5))  # the sign flips twice downstream


# --------------------------------------------------------------------------- energy-adaptive MLP
def _conditioned_energy_mlp(z: float, y_in, y_out, e_in: float, e_out: float) -> float:
    """Independent: Schulte's Gaussian conditioning with T(u) = 1/(a u + b), integrals by quadrature."""
    length = Z[-1] - Z[0]
    b = float(inverse_scattering_power_mm(e_in))
    a = (float(inverse_scattering_power_mm(e_out)) - b) / length

    def sig(lo, hi, about):
        m = [quad(lambda u, j=j: (about - u) ** j / (a * u + b), lo, hi, epsabs=0, epsrel=1e-13)[0] for j in range(3)]
        return np.array([[m[2], m[1]], [m[1], m[0]]])

    s1, s2 = sig(0.0, z, z), sig(z, length, length)
    r0, r1 = _drift(z), _drift(length - z)
    s1i, s2i = np.linalg.inv(s1), np.linalg.inv(s2)
    y = np.linalg.solve(s1i + r1.T @ s2i @ r1, s1i @ r0 @ y_in + r1.T @ s2i @ y_out)
    return float(y[0])


def test_energy_adaptive_mlp_equals_conditioning_by_quadrature() -> None:
    e_in = np.full(N, 198.6)
    e_out = RNG.uniform(70.0, 100.0, N)
    est = EnergyAdaptiveMLPEstimator(Z, 200.0)
    pred = est.predict(X_IN, TH_IN, X_OUT, TH_OUT, energy_in_MeV=e_in, energy_out_MeV=e_out)
    for j in (1, 5, 20, 36, 39):
        for i in range(N):
            want = _conditioned_energy_mlp(Z[j], np.array([X_IN[i], TH_IN[i]]), np.array([X_OUT[i], TH_OUT[i]]),
                                           e_in[i], e_out[i])
            assert pred[i, j] == pytest.approx(want, abs=1e-6), (i, j)
    np.testing.assert_array_equal(pred[:, 0], X_IN)
    np.testing.assert_array_equal(pred[:, -1], X_OUT)
    # no energy loss: the cubic of a constant scattering power (the limit), continuous with a tiny loss
    flat = est.predict(X_IN, TH_IN, X_OUT, TH_OUT, energy_in_MeV=e_in, energy_out_MeV=e_in)
    near = est.predict(X_IN, TH_IN, X_OUT, TH_OUT, energy_in_MeV=e_in, energy_out_MeV=e_in - 0.01)
    np.testing.assert_allclose(flat, near, atol=2e-4)


# --------------------------------------------------------------------------- CSP, TIGRE's Lambda
def test_optimised_csp_equals_tigre_polynomial() -> None:
    assert bragg_kleeman_range_mm(200.0) == pytest.approx(259.6, abs=0.2)  # PSTAR CSDA range: 259.6 mm
    lam0, lam1 = optimised_lambda(np.array([0.0, 259.6]), 259.6)
    np.testing.assert_allclose(lam0, [1.01, 1.44]) and np.testing.assert_allclose(lam1, [0.99, 0.53])
    e_out = RNG.uniform(70.0, 100.0, N)
    est = OptimisedCSPEstimator(Z, 200.0)
    pred = est.predict(X_IN, TH_IN, X_OUT, TH_OUT, energy_in_MeV=np.full(N, 200.0), energy_out_MeV=e_out)
    wepl = est.track_wepl_mm(np.full(N, 200.0), e_out)
    ref = 10 * 0.00244 * 200.0**1.75
    length = Z[-1]
    for i in range(N):
        # TIGRE ParticleKernel (no hull): dir = dx/dz, turned into sin by dir / sqrt(dir^2 + 1)
        l0 = 1.01 + 0.43 * (wepl[i] / ref) ** 2
        l1 = 0.99 - 0.46 * (wepl[i] / ref) ** 2
        len_x = math.sqrt((X_OUT[i] - X_IN[i]) ** 2 + length**2)
        d_in, d_out = math.tan(TH_IN[i]), math.tan(TH_OUT[i])
        c_in = d_in / math.sqrt(d_in**2 + 1) * len_x * l0
        c_out = d_out / math.sqrt(d_out**2 + 1) * len_x * l1
        a = 2 * X_IN[i] + c_in - 2 * X_OUT[i] + c_out
        b = -3 * X_IN[i] - 2 * c_in + 3 * X_OUT[i] - c_out
        t = Z / length
        np.testing.assert_allclose(pred[i], a * t**3 + b * t**2 + c_in * t + X_IN[i], rtol=0, atol=1e-6)
    assert np.all((wepl > 180) & (wepl < 220))  # R(200) - R(70..100 MeV) = 259.6 - (40.8..77.2) mm (PSTAR)


# --------------------------------------------------------------------------- on simulated scans
@pytest.fixture(scope="module")
def thick_scan():
    cfg = SimulationConfig(phantom=water_phantom(200.0), energy_MeV=200.0, physics="em", n_protons=3000, seed=21,
                           scanner=load_scanner("thick-tracker"))  # fmt: skip
    return simulate(cfg)


def _rmse(pred_x, pred_y, ts) -> np.ndarray:
    return np.sqrt(0.5 * (np.mean((pred_x - ts.x_mm) ** 2, axis=0) + np.mean((pred_y - ts.y_mm) ** 2, axis=0)))


def test_measured_inputs_and_tracker_gain_on_a_thick_tracker_scan(thick_scan) -> None:
    ts = thick_scan
    sc = scanner_of(ts.meta)
    assert sc == load_scanner("thick-tracker")
    e_in = entry_energy_of(ts.meta)
    assert 197.0 < e_in < 199.5  # two planes of 1 % X0 silicon and 80 mm of air
    f = measured_inputs(ts, energy_in_MeV=e_in)
    np.testing.assert_array_equal(f["x_in_mm"], ts.x_in_meas_mm)
    np.testing.assert_array_equal(f["energy_out_MeV"], ts.energy_out_meas_MeV)
    coeffs = builtin_coefficients(200.0)
    tracker = sc.tracker_uncertainty(e_in, float(np.mean(f["energy_out_MeV"])))
    res = {}
    for name, est in (("slp", SLPEstimator(ts.z_mm)), ("mlp", MLPEstimator(ts.z_mm, coeffs)),
                      ("mlp-tracker", TrackerMLPEstimator(ts.z_mm, coeffs, tracker))):
        px = est.predict(f["x_in_mm"], f["theta_in_rad"], f["x_out_mm"], f["theta_out_rad"])
        py = est.predict(f["y_in_mm"], f["phi_in_rad"], f["y_out_mm"], f["phi_out_rad"])
        res[name] = _rmse(px, py, ts)
    # Krah 2018: the tracker-aware MLP beats the plain MLP on measured data, most at the faces
    assert np.all(res["mlp-tracker"] <= res["mlp"] + 1e-3)
    # (20 000 tracks: 0.273 -> 0.255 mm at the entrance face, 0.342 -> 0.314 mm at the exit face)
    assert res["mlp-tracker"][0] < 0.96 * res["mlp"][0] and res["mlp-tracker"][-1] < 0.95 * res["mlp"][-1]
    assert np.mean(res["mlp-tracker"]) < np.mean(res["mlp"])
    assert np.mean(res["mlp"]) < np.mean(res["slp"])
    # the energy-adaptive MLP and the optimised CSP run on the measured energies
    for est in (EnergyAdaptiveMLPEstimator(ts.z_mm, e_in), OptimisedCSPEstimator(ts.z_mm, 200.0)):
        kw = {"energy_in_MeV": f["energy_in_MeV"], "energy_out_MeV": f["energy_out_MeV"]}
        px = est.predict(f["x_in_mm"], f["theta_in_rad"], f["x_out_mm"], f["theta_out_rad"], **kw)
        py = est.predict(f["y_in_mm"], f["phi_in_rad"], f["y_out_mm"], f["phi_out_rad"], **kw)
        r = _rmse(px, py, ts)
        assert np.mean(r) < np.mean(res["slp"]), est.name


def test_measured_inputs_of_an_ideal_set_are_the_truth() -> None:
    ts = simulate(SimulationConfig(phantom=water_phantom(50.0), energy_MeV=150.0, n_protons=200, seed=3))
    f = measured_inputs(ts)
    np.testing.assert_array_equal(f["x_in_mm"], ts.x_mm[:, 0])
    np.testing.assert_array_equal(f["energy_in_MeV"], ts.energy_in_MeV)
    assert entry_energy_of(ts.meta) == 150.0 and scanner_of(ts.meta) is None


def test_registry_builds_the_scanner_methods(thick_scan) -> None:
    from ppnn.reco.registry import ESTIMATORS, make_estimator
    from ppnn.reco.scanner_methods import predict_measured

    ts = thick_scan
    sc = scanner_of(ts.meta)
    e_in = entry_energy_of(ts.meta)
    e_out = float(np.mean(ts.energy_out_meas_MeV))
    coeffs = builtin_coefficients(200.0)
    direct = {
        "mlp-tracker": TrackerMLPEstimator(ts.z_mm, coeffs, sc.tracker_uncertainty(e_in, e_out)),
        "mlp-energy": EnergyAdaptiveMLPEstimator(ts.z_mm, e_in),
        "csp-opt": OptimisedCSPEstimator(ts.z_mm, 200.0),
        "slp-meas": SLPEstimator(ts.z_mm),
        "mlp-meas": MLPEstimator(ts.z_mm, coeffs),
    }
    for name, ref in direct.items():
        opts = {"scanner": ts.meta.extra["scanner"], "energy_out_MeV": e_out} if name == "mlp-tracker" else {}
        if name == "mlp-energy":
            opts = {"scanner": sc}
        est = make_estimator(name, ts.z_mm, energy_MeV=200.0, **opts)
        assert est.name == name and getattr(est, "inputs", None) == "measured" and name in ESTIMATORS
        a = predict_measured(est, ts, energy_in_MeV=e_in)
        b = predict_measured(ref, ts, energy_in_MeV=e_in)
        np.testing.assert_array_equal(a[0], b[0])
        np.testing.assert_array_equal(a[1], b[1])
    # without a scanner the tracker model defaults to the shipped silicon-strip scanner
    default = make_estimator("mlp-tracker", ts.z_mm, energy_MeV=200.0)
    assert default.tracker.sigma_p_in_mm == load_scanner("silicon-strip").upstream[0].sigma_p_mm
