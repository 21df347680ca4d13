"""The segment estimators (ppnn.reco.segments) against the plain estimators run on each proton's own planes."""

from __future__ import annotations

import numpy as np
import pytest

from ppnn.reco.csp import CSPEstimator, lambda_factors
from ppnn.reco.mlp import MLPEstimator
from ppnn.reco.mlp_coefficients import schulte_200MeV_water
from ppnn.reco.segments import segment_paths
from ppnn.reco.slp import SLPEstimator

Z = np.linspace(0.0, 200.0, 201)


def _tracks(n: int, seed: int):
    rng = np.random.default_rng(seed)
    return rng.normal(0, 20, n), rng.normal(0, 0.03, n), rng.normal(0, 20, n), rng.normal(0, 0.05, n)


def test_full_box_segments_give_the_plain_estimators():
    args = _tracks(2000, 1)
    za, zb = np.full(2000, 0.0), np.full(2000, 200.0)
    c = schulte_200MeV_water()
    mlp = segment_paths("mlp", Z, *args, za, zb, coefficients=c)
    assert np.abs(mlp - MLPEstimator(Z, c).predict(*args)).max() < 1e-12  # mm
    est = CSPEstimator(Z, 200.0, wepl_mm=150.0)
    ref = est.predict(*args)
    csp = segment_paths("csp", Z, *args, za, zb, lambdas=lambda_factors(np.full(2000, 150.0), est.r0_mm))
    assert np.array_equal(csp, ref)  # the same Hermite curve and Newton steps
    assert np.abs(segment_paths("slp", Z, *args, za, zb) - SLPEstimator(Z).predict(*args)).max() < 1e-12


@pytest.mark.parametrize("kind", ["mlp", "csp", "slp"])
def test_random_segments_equal_the_plain_estimator_on_the_segments_own_planes(kind):
    """Each proton's segment [z_a, z_b] (off the plane grid): the plain estimator built on the planes
    [z_a, interior planes, z_b] and fed the hull points gives the same interior positions; outside
    the segment the measured lines."""
    n = 40
    x_in, th_in, x_out, th_out = _tracks(n, 2)
    rng = np.random.default_rng(3)
    length = rng.uniform(20.0, 200.0, n)
    za = rng.uniform(0.0, 1.0, n) * (200.0 - length)
    zb = za + length
    c = schulte_200MeV_water()
    r0 = CSPEstimator(Z, 200.0).r0_mm
    wepl = np.minimum(length, r0)
    opts = {"mlp": {"coefficients": c}, "csp": {"lambdas": lambda_factors(wepl, r0)}, "slp": {}}[kind]
    got = segment_paths(kind, Z, x_in, th_in, x_out, th_out, za, zb, **opts)
    got32 = segment_paths(kind, Z, x_in, th_in, x_out, th_out, za, zb, out=np.empty((n, Z.size), np.float32),
                          **opts)
    assert np.array_equal(got32, got.astype(np.float32))  # float64 arithmetic, stored as float32
    xa = x_in + np.tan(th_in) * za
    xb = x_out - np.tan(th_out) * (200.0 - zb)
    for i in range(n):
        inner = (Z > za[i] + 1e-9) & (Z < zb[i] - 1e-9)
        planes = np.concatenate([[za[i]], Z[inner], [zb[i]]])
        one = (xa[i:i + 1], th_in[i:i + 1], xb[i:i + 1], th_out[i:i + 1])
        if kind == "mlp":
            ref = MLPEstimator(planes, c).predict(*one)
        elif kind == "csp":
            ref = CSPEstimator(planes, 200.0, wepl_mm=float(wepl[i])).predict(*one)
        else:
            ref = SLPEstimator(planes).predict(*one)
        assert np.abs(got[i, inner] - ref[0, 1:-1]).max() < 1e-10, i  # mm
        before, after = Z <= za[i] + 1e-9, Z >= zb[i] - 1e-9
        assert np.allclose(got[i, before], x_in[i] + np.tan(th_in[i]) * Z[before], atol=1e-12)
        assert np.allclose(got[i, after], x_out[i] - np.tan(th_out[i]) * (200.0 - Z[after]), atol=1e-12)
