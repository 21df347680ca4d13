"""The one estimator registry: names, metadata, constructors, errors, the MLP calibration policy."""

from __future__ import annotations

import json
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest

from estfix import Z, random_ppnn
from ppnn.core.errors import ModelError, PhysicsConfigError, PPNNError
from ppnn.nn.modelio import LoadedModel, load_model, save_model
from ppnn.reco.mlp_coefficients import (
    coefficients_for,
    csda_inv_beta2p2_MeV2,
    fit_mlp_coefficients,
    schulte_200MeV_water,
    water_230MeV,
)
from ppnn.reco.registry import ESTIMATORS, STUDY_METHODS, estimator_for_tracks, make_estimator


def measurements(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    return (rng.normal(0, 3, n), rng.normal(0, 0.03, n), rng.normal(0, 4, n), rng.normal(0, 0.04, n))


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    """A saved PPNN of the study's shape with random weights and biases (ReLU kinks in the data)."""
    d = tmp_path_factory.mktemp("model") / "m"
    save_model(d, random_ppnn(), z_mm=Z, energy_MeV=200.0, phantom={"name": "water"}, physics="synthetic")
    return d


def test_every_method_is_listed_with_its_needs():
    assert set(STUDY_METHODS) <= set(ESTIMATORS)
    assert set(ESTIMATORS) == {"slp", "csp", "mlp", "mlp-reference", "ppnn", "ppnn-torch", "mlp-numba", "ppnn-pwl", "ppnn-fused",
                               "mlp-tracker", "mlp-energy", "csp-opt", "slp-meas", "mlp-meas",  # scanner
                               "ppnn-plus"}  # PPNN+
    for name, info in ESTIMATORS.items():
        assert info.name == name and info.description
        if info.fast_variant_of is not None:
            assert info.fast_variant_of in (*STUDY_METHODS, "ppnn-torch") and info.fast_variant_of != name
    assert [n for n, e in ESTIMATORS.items() if e.needs_model] == ["ppnn", "ppnn-torch", "ppnn-plus", "ppnn-pwl",
                                                                    "ppnn-fused"]
    assert [n for n, e in ESTIMATORS.items() if e.accepts_track_energies] == ["csp", "mlp-energy", "csp-opt"]


def test_built_estimators_match_their_entries(model_dir):
    for name, info in ESTIMATORS.items():
        if name == "ppnn-plus":
            continue  # needs a PPNN+ model: built by name in tests/test_nn_plus.py
        est = make_estimator(name, Z, energy_MeV=200.0, model=model_dir if info.needs_model else None,
                             **({"grid": 16, "subgrid": 2} if name == "ppnn-pwl" else {}),
                             **({"grid": 16, "subgrid": 2, "use_cache": False} if name == "ppnn" else {}))
        assert est.name == name
        assert bool(getattr(est, "accepts_energy", False)) == info.accepts_track_energies
        assert np.array_equal(est.z_mm, Z)
        json.dumps(est.metadata())


def test_errors_name_the_problem(model_dir):
    with pytest.raises(PPNNError, match="method: expected one of"):
        make_estimator("spline", Z, energy_MeV=200.0)
    with pytest.raises(PPNNError, match="model directory is required"):
        make_estimator("ppnn", Z, energy_MeV=200.0)
    with pytest.raises(PPNNError, match="energy_MeV"):
        make_estimator("csp", Z)
    with pytest.raises(PhysicsConfigError, match="no built-in MLP coefficients"):
        make_estimator("mlp", Z, energy_MeV=180.0)
    with pytest.raises(ModelError, match="200 MeV"):
        make_estimator("ppnn-pwl", Z, energy_MeV=230.0, model=model_dir)
    with pytest.raises(ModelError, match="plane count differs"):
        make_estimator("ppnn", Z[:101], model=model_dir)


def test_registry_imports_without_torch():
    """torch (4-5 s) is imported only when a PPNN is built."""
    code = "import sys, ppnn.reco.registry, ppnn.reco.pipeline; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_fast_variants_reproduce_their_method(model_dir):
    args = measurements(2000, 1)
    ref = make_estimator("mlp-reference", Z, energy_MeV=200.0).predict(*args)
    assert np.abs(make_estimator("mlp", Z, energy_MeV=200.0).predict(*args) - ref).max() < 1e-6
    numba64 = make_estimator("mlp-numba", Z, energy_MeV=200.0).predict(*args, out=np.empty((2000, Z.size)))
    assert np.abs(numba64 - ref).max() < 1e-6
    loaded = load_model(model_dir)
    owner = make_estimator("ppnn-torch", Z, model=loaded).predict(*args)
    for name, opts in (("ppnn-fused", {}), ("ppnn-pwl", {"grid": 48, "subgrid": 4}),
                       ("ppnn", {"grid": 48, "subgrid": 4, "use_cache": False})):
        fast = make_estimator(name, Z, model=loaded, **opts).predict(*args)
        assert np.abs(fast - owner).max() < 1e-4, name  # mm; the criterion is 1 micrometre


def test_a_loaded_model_is_checked_like_a_directory(model_dir):
    loaded = load_model(model_dir)
    est = make_estimator("ppnn-torch", Z, energy_MeV=200.0, model=loaded, batch_size=100)
    assert est.model is loaded and est.batch_size == 100
    with pytest.raises(ModelError, match="230 MeV"):
        make_estimator("ppnn", Z, energy_MeV=230.0, model=loaded)
    with pytest.raises(ModelError, match="LoadedModel"):
        make_estimator("ppnn", Z, model=42)
    assert isinstance(loaded, LoadedModel)


def _tracks(energy_MeV: float, phantom: dict, beta=None) -> SimpleNamespace:
    return SimpleNamespace(z_mm=Z, mean_inv_beta2p2_MeV2=beta,
                           meta=SimpleNamespace(energy_MeV=energy_MeV, phantom=phantom))


WATER = {"name": "water", "slabs": [{"material": "G4_WATER", "thickness_mm": 200.0}]}
SLAB = {"name": "slab", "slabs": [{"material": "G4_WATER", "thickness_mm": 20.0},
                                  {"material": "Skull", "thickness_mm": 70.0}]}


def test_calibration_policy_slab_uses_230MeV_water():
    c, note = coefficients_for(230.0, phantom=SLAB)
    assert c == water_230MeV() and "built-in" in note
    # no built-in set at 180 MeV: a water track set is fitted from its own table ...
    f = water_230MeV().evaluate(Z)
    c2, note2 = coefficients_for(180.0, phantom=WATER, z_mm=Z, mean_inv_beta2p2_MeV2=f)
    assert c2.a == pytest.approx(water_230MeV().a, rel=1e-6) and "fitted" in note2
    # ... but a slab set is calibrated as water of its thickness from the stopping powers
    c3, note3 = coefficients_for(180.0, phantom=SLAB, z_mm=Z, mean_inv_beta2p2_MeV2=f)
    assert "stopping powers" in note3 and c3.a != pytest.approx(c2.a, rel=1e-3)
    # and without the plane depths nothing can be fitted
    with pytest.raises(PhysicsConfigError, match="calibrate-mlp"):
        coefficients_for(180.0, phantom=SLAB)


def test_stopping_power_calibration_reproduces_the_published_water_sets():
    """The CSDA fit at 200 MeV against Schulte et al. 2008's coefficients (and 230 MeV against
    the pRad water set): the polynomials agree to 1.5 % over the depths both describe."""
    u = np.linspace(0.0, 195.0, 40)
    for energy, ref in ((200.0, schulte_200MeV_water()), (230.0, water_230MeV())):
        c = fit_mlp_coefficients(Z, csda_inv_beta2p2_MeV2(Z, energy), 5.0, energy_MeV=energy)
        assert np.max(np.abs(c.evaluate(u) / ref.evaluate(u) - 1.0)) < 0.015
    with pytest.raises(PhysicsConfigError, match="stops in water"):
        csda_inv_beta2p2_MeV2(Z, 150.0)


def test_estimator_for_tracks_applies_the_policy():
    est, note = estimator_for_tracks("mlp", _tracks(200.0, WATER))
    assert est.coefficients == schulte_200MeV_water() and "built-in" in note
    f = water_230MeV().evaluate(Z)
    est, note = estimator_for_tracks("mlp-reference", _tracks(180.0, WATER, f), log_factor=False)
    assert est.coefficients.a == pytest.approx(water_230MeV().a, rel=1e-6) and not est.coefficients.log_factor
    assert "fitted" in note
    est, note = estimator_for_tracks("csp", _tracks(200.0, WATER))
    assert note is None and est.energy_MeV == 200.0
