"""SLP and CSP against their definitions and the published range table."""

from __future__ import annotations

import numpy as np
import pytest

from ppnn.core.errors import PPNNError
from ppnn.physics.materials import get_material
from ppnn.physics.stopping import csda_range_mm
from ppnn.reco.csp import CSPEstimator, csda_range_water_mm, lambda_factors
from ppnn.reco.slp import SLPEstimator

Z = np.linspace(0.0, 200.0, 201)


def tracks(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    return (rng.normal(0, 3, n), rng.normal(0, 0.03, n), rng.normal(0, 4, n), rng.normal(0, 0.04, n))


def test_slp_is_the_chord():
    x_in, th_in, x_out, th_out = tracks(100)
    p = SLPEstimator(Z).predict(x_in, th_in, x_out, th_out)
    expect = x_in[:, None] + (x_out - x_in)[:, None] * Z / 200.0
    assert np.abs(p - expect).max() < 1e-12
    assert np.array_equal(p[:, 0], x_in) and np.array_equal(p[:, -1], x_out)


def test_csp_range_table_is_the_physics_one():
    r, name = csda_range_water_mm(np.array([100.0, 200.0, 230.0]))
    assert name == "ppnn.physics.stopping.csda_range_mm(G4_WATER)"
    assert np.array_equal(r, csda_range_mm(np.array([100.0, 200.0, 230.0]), get_material("G4_WATER")))
    # REFERENCE.md section 1 (PSTAR, I = 75 eV): 77.18 / 259.6 / 329.4 mm; G4_WATER has I = 78 eV (+0.5 %)
    assert r == pytest.approx([77.18, 259.6, 329.4], rel=0.01)


def test_slp_checks_its_inputs():
    with pytest.raises(PPNNError, match="x_out_mm: expected length 3"):
        SLPEstimator(Z).predict(np.zeros(3), np.zeros(3), np.zeros(4), np.zeros(3))
    with pytest.raises(PPNNError, match="contains NaN"):
        SLPEstimator(Z).predict(np.array([np.nan]), np.zeros(1), np.zeros(1), np.zeros(1))


def test_lambda_factors_published_form():
    lam0, lam1 = lambda_factors(np.array([0.0, 259.6, 200.0]), 259.6)
    assert lam0 == pytest.approx([1.01, 1.44, 1.01 + 0.43 * (200 / 259.6) ** 2])
    assert lam1 == pytest.approx([0.99, 0.53, 0.99 - 0.46 * (200 / 259.6) ** 2])


def test_csp_endpoints_and_tangents():
    z = np.concatenate([[0.0, 1e-4], np.linspace(1, 199, 50), [200 - 1e-4, 200.0]])
    x_in, th_in, x_out, th_out = tracks(200, 1)
    est = CSPEstimator(z, 200.0)
    p = est.predict(x_in, th_in, x_out, th_out)
    assert np.array_equal(p[:, 0], x_in) and np.array_equal(p[:, -1], x_out)
    slope_in = (p[:, 1] - p[:, 0]) / 1e-4
    slope_out = (p[:, -1] - p[:, -2]) / 1e-4
    assert np.abs(slope_in - np.tan(th_in)).max() < 1e-4
    assert np.abs(slope_out - np.tan(th_out)).max() < 1e-4


def test_csp_stays_on_a_straight_line():
    # both tangents parallel to the chord: the Hermite curve stays on the line for any Lambda
    rng = np.random.default_rng(2)
    x_in, th = rng.normal(0, 3, 30), rng.normal(0, 0.05, 30)
    x_out = x_in + 200.0 * np.tan(th)
    p = CSPEstimator(Z, 200.0).predict(x_in, th, x_out, th,
                                       energy_in_MeV=np.full(30, 200.0), energy_out_MeV=np.full(30, 87.0))
    assert np.abs(p - (x_in[:, None] + Z * np.tan(th)[:, None])).max() < 1e-9


def test_csp_wepl_changes_the_path_between_the_ends():
    x_in, th_in, x_out, th_out = tracks(50, 3)
    est = CSPEstimator(Z, 200.0)
    a = est.predict(x_in, th_in, x_out, th_out, energy_in_MeV=np.full(50, 200.0),
                    energy_out_MeV=np.full(50, 190.0))
    b = est.predict(x_in, th_in, x_out, th_out, energy_in_MeV=np.full(50, 200.0),
                    energy_out_MeV=np.full(50, 60.0))
    assert np.abs(a - b)[:, 1:-1].max() > 1e-3
    assert np.array_equal(a[:, [0, -1]], b[:, [0, -1]])
    w = est.track_wepl_mm(np.array([200.0]), np.array([86.5]))
    assert w[0] == pytest.approx(200.0, rel=0.02)     # CSDA: 200 MeV -> 86.5 MeV after 200 mm


def test_csp_backends_agree():
    x_in, th_in, x_out, th_out = tracks(3000, 11)
    e_in, e_out = np.full(3000, 200.0), np.random.default_rng(0).uniform(70, 100, 3000)
    a = CSPEstimator(Z, 200.0, backend="numba", threads=2).predict(
        x_in, th_in, x_out, th_out, energy_in_MeV=e_in, energy_out_MeV=e_out)
    out = np.empty((3000, Z.size), dtype=np.float32)
    b = CSPEstimator(Z, 200.0, backend="numpy").predict(
        x_in, th_in, x_out, th_out, energy_in_MeV=e_in, energy_out_MeV=e_out, out=out)
    assert b is out and np.abs(a - b).max() < 1e-5


