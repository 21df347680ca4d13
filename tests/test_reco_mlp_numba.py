"""The numba MLP kernel (ppnn.reco.mlp_numba) computes the MLP operator's paths."""

from __future__ import annotations

import numpy as np
import pytest

from estfix import Z, measurements
from estfix import args_of as _args
from ppnn.reco.mlp_coefficients import builtin_coefficients
from ppnn.reco.mlp_numba import FastMLPEstimator, mlp_apply
from ppnn.reco.registry import make_estimator


@pytest.fixture(scope="module")
def data():
    return measurements()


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
