"""The default PPNN inference (method ``ppnn``): exact piecewise-affine form, equal to torch, tables cached."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from estfix import Z, random_ppnn
from ppnn.core.errors import ModelError
from ppnn.nn.modelio import LoadedModel, load_model
from ppnn.reco.ppnn_exact import exact_ppnn, table_key
from ppnn.reco.registry import make_estimator

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = "ppnn/models/ppnn-water200-full"


def _args(n: int, seed: int = 1):
    rng = np.random.default_rng(seed)
    return (rng.normal(0, 3, n), rng.normal(0, 0.03, n), rng.normal(0, 4, n), rng.normal(0, 0.04, n))


@pytest.fixture(scope="module")
def loaded():
    return LoadedModel.from_net(random_ppnn(), meta={"model_id": "t"}, z_mm=Z, path=None)


def test_default_ppnn_equals_torch(loaded, tmp_path, monkeypatch):
    monkeypatch.setenv("PPNN_CACHE_DIR", str(tmp_path))
    args = _args(5000)
    torch_paths = make_estimator("ppnn-torch", Z, model=loaded).predict(*args)
    est = make_estimator("ppnn", Z, model=loaded, grid=48, subgrid=4)
    assert est.name == "ppnn" and est.inference == "piecewise-affine" and est.model is loaded
    first = est.predict(*args)
    # float32 both: a few ulp of |x| <= 10 mm (the random net's biases make regions everywhere)
    assert np.abs(first - torch_paths).max() < 3e-5  # mm
    assert len(list((tmp_path / "pwl").glob("*.tables"))) == 1
    # the second build reads the cached tables: the same paths bit for bit
    again = make_estimator("ppnn", Z, model=loaded, grid=48, subgrid=4)
    assert np.array_equal(again.predict(*args), first)
    assert again.n_regions == est.n_regions and np.allclose(again.domain, est.domain)


def test_cache_key_depends_on_weights_and_grid(loaded):
    k = table_key(loaded.net, loaded.features, grid=48, subgrid=4, half_width_sigma=5.0)
    assert k != table_key(loaded.net, loaded.features, grid=64, subgrid=4, half_width_sigma=5.0)
    other = random_ppnn(seed=4)
    assert k != table_key(other, loaded.features, grid=48, subgrid=4, half_width_sigma=5.0)


def test_a_corrupt_cache_file_is_rebuilt(loaded, tmp_path, monkeypatch):
    monkeypatch.setenv("PPNN_CACHE_DIR", str(tmp_path))
    key = table_key(loaded.net, loaded.features, grid=16, subgrid=2, half_width_sigma=5.0)
    (tmp_path / "pwl" / f"{key}.tables").mkdir(parents=True)
    for name in ("scalars", "_maps"):  # one table not an .npy file, the others missing
        (tmp_path / "pwl" / f"{key}.tables" / f"{name}.npy").write_bytes(b"not an npy")
    est = exact_ppnn(loaded, Z, grid=16, subgrid=2)
    ref = make_estimator("ppnn-torch", Z, model=loaded).predict(*_args(500))
    assert np.abs(est.predict(*_args(500)) - ref).max() < 1e-5


@pytest.mark.slow
@pytest.mark.skipif(not (ROOT / SHIPPED).is_dir(), reason="shipped model not in this checkout")
def test_default_ppnn_equals_torch_within_1e5_mm_on_the_shipped_model(tmp_path, monkeypatch):
    """The exactness criterion on a trained model (building its tables: ~10-90 s on 2 cores)."""
    monkeypatch.setenv("PPNN_CACHE_DIR", str(tmp_path))
    model = load_model(ROOT / SHIPPED)
    rng = np.random.default_rng(7)
    n = 200_000
    args = (rng.uniform(-50, 50, n), rng.normal(0, 0.002, n), rng.normal(0, 3.6, n), rng.normal(0, 0.0385, n))
    args = (args[0], args[1], args[0] + args[2], args[3])
    ref = make_estimator("ppnn-torch", model.z_mm, model=model).predict(*args)
    fast = make_estimator("ppnn", model.z_mm, model=model).predict(*args)
    assert np.abs(fast - ref).max() < 1e-5  # mm


def test_wrong_planes_are_a_model_error(loaded):
    with pytest.raises(ModelError, match="planes"):
        exact_ppnn(loaded, Z[:101], grid=16, subgrid=2, use_cache=False)
