"""The learned path for any object (PPNN+ on segments): grid, baseline, samples, training, model files, selection."""

from __future__ import annotations

import json
import pickle
import subprocess
import sys

import numpy as np
import pytest
import torch

from ppnn.core.errors import ModelError, PhysicsConfigError
from ppnn.nn.segment_net import SegmentNet, SegmentNetConfig, load_segment_model, save_segment_model, segment_grid
from ppnn.nn.segment_training import train_segment
from ppnn.nn.shipped import segment_model_dir, select_shipped_model
from ppnn.nn.shipped import is_segment_model
from ppnn.reco.ppnn_segment import SegmentEstimator, grid_to_planes, segment_coefficients
from ppnn.reco.segment_model import segment_train_config
from ppnn.reco.segment_samples import family_samples, object_samples
from ppnn.reco.segments import segment_paths
from ppnn.sim.phantom import water_phantom
from ppnn.sim.random_objects import ObjectFamily, RandomObject, random_objects


def _meta() -> dict:
    return {"name": "seg-test", "physics": "full", "energy_range_MeV": [150.0, 250.0]}


def _zero_model(tmp_path):
    net = SegmentNet(SegmentNetConfig(hidden=(8,)))
    return save_segment_model(tmp_path / "seg", net, _meta())


def test_grid_to_planes_matches_numpy_interp_per_row():
    rng = np.random.default_rng(3)
    vals = rng.normal(size=(5, 49))
    t = rng.uniform(-0.2, 1.2, size=(5, 30))
    got = grid_to_planes(vals, t)
    grid = np.r_[0.0, segment_grid(), 1.0]
    h = grid[1]
    for i in range(5):
        want = np.interp(t[i], grid, np.r_[0.0, vals[i], 0.0])
        first, last = (t[i] > 0) & (t[i] < h), (t[i] > 1 - h) & (t[i] < 1)
        want[first] = vals[i, 0] * (t[i][first] / h) ** 1.5
        want[last] = vals[i, -1] * ((1 - t[i][last]) / h) ** 1.5
        want[(t[i] <= 0) | (t[i] >= 1)] = 0.0
        np.testing.assert_allclose(got[i], want, atol=1e-12)


def test_zero_network_is_the_segment_mlp_and_air_lines_are_straight(tmp_path):
    model = _zero_model(tmp_path)
    z = np.linspace(0.0, 200.0, 201)
    est = SegmentEstimator(model, z, energy_MeV=200.0)
    rng = np.random.default_rng(1)
    n = 50
    own = (rng.normal(0, 5, n), rng.normal(0, 0.01, n), rng.normal(0, 5, n), rng.normal(0, 0.02, n))
    other = (rng.normal(0, 5, n), rng.normal(0, 0.01, n), rng.normal(0, 5, n), rng.normal(0, 0.02, n))
    za, zb = rng.uniform(10, 60, n), rng.uniform(120, 190, n)
    pos, sig = est.segment(own, other, np.full(n, 120.0), za, zb, with_sigma=True)
    want = segment_paths("mlp", z, *own, za, zb, coefficients=segment_coefficients(200.0))
    np.testing.assert_allclose(pos, want, atol=1e-12)
    before = z[None, :] < za[:, None]
    line = own[0][:, None] + np.tan(own[1])[:, None] * z[None, :]
    np.testing.assert_allclose(pos[before], line[before], atol=1e-9)
    assert np.all(sig[before] == 0) and np.all(sig[(z[None, :] > za[:, None]) & (z[None, :] < zb[:, None])] > 0)


def test_model_round_trip_is_exact_and_refuses_pickles(tmp_path):
    torch.manual_seed(0)
    net = SegmentNet(SegmentNetConfig(hidden=(16, 16)))
    with torch.no_grad():
        net.head_mu.weight.normal_(0, 0.1)
        net.head_s.weight.normal_(0, 0.1)
    path = save_segment_model(tmp_path / "m", net, _meta())
    loaded, meta = load_segment_model(path)
    x = np.random.default_rng(2).normal(size=(40, 7)).astype(np.float32)
    for a, b in zip(net.eval().predict(x), loaded.predict(x)):
        np.testing.assert_array_equal(a, b)
    assert meta["architecture"]["type"] == "ppnn-plus-segment" and is_segment_model(path)
    (path / "model.safetensors").write_bytes(pickle.dumps({"evil": 1}))
    with pytest.raises(ModelError, match="not a readable segment model"):
        load_segment_model(path)


def test_random_family_is_seeded_and_physical():
    fam = ObjectFamily(n_objects=30, protons_per_object=10, seed=5)
    a, b = random_objects(fam), random_objects(fam)
    assert [o.phantom.to_json_dict() for o in a] == [o.phantom.to_json_dict() for o in b]
    assert random_objects(ObjectFamily(n_objects=30, seed=6))[0].phantom != a[0].phantom
    for o in a:
        assert o.phantom.slabs[0].material != "G4_AIR" and o.phantom.slabs[-1].material != "G4_AIR"
        assert 150.0 <= o.energy_MeV <= 250.0
        cap = 0.93 * segment_coefficients(o.energy_MeV).depth_range_mm[1] / 0.97 * 1.03
        assert o.phantom.thickness_mm <= cap
    with pytest.raises(PhysicsConfigError, match="n_objects"):
        ObjectFamily(n_objects=0)


def test_samples_targets_are_truth_minus_mlp_over_scale():
    obj = RandomObject(water_phantom(80.0), 200.0, 11, 80.0)
    s = object_samples(obj, physics="em", n_protons=400)
    n = s["features"].shape[0] // 2
    assert s["targets"].shape == (2 * n, 49)
    # truth - mlp = scale * target, and mlp - truth is the stored MLP error: two records of one quantity
    np.testing.assert_allclose(-s["mlp_error_mm"], s["targets"] * s["scale_mm"][:, None], rtol=2e-5, atol=2e-5)
    # the MLP in 80 mm of water is close to the truth: RMSE a few tenths of a mm at mid-depth
    mid = float(np.sqrt(np.mean(s["mlp_error_mm"][:, 24] ** 2)))
    assert 0.1 < mid < 0.6
    assert np.allclose(s["length_mm"], 80.0) and np.all(s["wepl_mm"] > 70) and np.all(s["wepl_mm"] < 90)


def test_training_calibrates_sigma_to_one_sigma_coverage():
    fam = ObjectFamily(n_objects=4, protons_per_object=600, seed=2, physics="em")
    s = family_samples(fam)
    res = train_segment(s.features, s.targets, s.n_tracks, segment_train_config(epochs=2, batch_size=512,
                                                                                 num_threads=1), progress=False)
    assert res.best_epoch >= 1 and 0.0 <= res.validation["mu_scale_min"] <= 1.0
    # per-depth sigma_scale is the 68.27 % quantile on the validation split: coverage there is 68.3 %
    net = res.net
    u = (torch.from_numpy(s.features) - net.in_mean) / net.in_std
    with torch.no_grad():
        mu, ls = net(u)
    ratio = (torch.from_numpy(s.targets) - mu * net.mu_scale).abs() / (torch.exp(ls.clamp(-9, 6)) * net.sigma_scale)
    cov = float((ratio <= 1).float().mean())
    assert abs(cov - 0.6827) < 0.05


def test_selection_takes_the_segment_model_where_no_study_model_fits(tmp_path):
    seg = _zero_model(tmp_path)
    assert segment_model_dir(tmp_path, 200.0) == seg and segment_model_dir(tmp_path, 300.0) is None
    z100 = np.linspace(0, 100, 101)
    got = select_shipped_model(energy_MeV=200.0, z_mm=z100, phantom=water_phantom(100.0).to_json_dict(),
                               physics="full", models_dir=tmp_path, arch="ppnn-plus")
    assert got == seg
    assert select_shipped_model(energy_MeV=200.0, z_mm=z100, phantom={}, physics="full", models_dir=tmp_path,
                                arch="ppnn-plus", in_air=True) == seg
    with pytest.raises(ModelError):  # the study's PPNN is never replaced by the segment model
        select_shipped_model(energy_MeV=200.0, z_mm=z100, phantom=water_phantom(100.0).to_json_dict(),
                             physics="full", models_dir=tmp_path, arch="ppnn")
    # the shipped folder: the 200 mm water PPNN+ still wins in its own geometry
    z200 = np.linspace(0, 200, 201)
    study = select_shipped_model(energy_MeV=200.0, z_mm=z200, phantom=water_phantom(200.0).to_json_dict(),
                                 physics="full", arch="ppnn-plus")
    assert json.loads((study / "meta.json").read_text())["architecture"]["type"] == "ppnn-plus"


def test_cli_train_segment_bad_input_is_one_line(tmp_path):
    r = subprocess.run([sys.executable, "-m", "ppnn", "train-segment", "--out", str(tmp_path / "m"), "--objects", "0"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "n_objects" in r.stderr


def test_cli_uses_the_shipped_segment_model_for_another_thickness(tmp_path, capsys):
    from ppnn.cli.main import main

    tracks = tmp_path / "w100.h5"
    assert main(["simulate", "--phantom", "water", "--thickness-mm", "100", "--physics", "full", "--protons", "1500",
                 "--seed", "4", "--out", str(tracks), "--no-progress"]) == 0
    capsys.readouterr()
    assert main(["evaluate", "--tracks", str(tracks), "--methods", "mlp,ppnn-plus", "--json", str(tmp_path / "e.json"),
                 "--no-progress", "--n-boot", "2"]) == 0
    err = capsys.readouterr().err
    assert "using shipped model ppnn-plus-segment-full (PPNN+ on segments" in err
    res = json.loads((tmp_path / "e.json").read_text())
    mlp, plus = (res["methods"][k]["mean_rmse_mm"] for k in ("mlp", "ppnn-plus"))
    # full physics without cuts: the learned path's tails are far smaller than the MLP's (held-out: 0.57 of it)
    assert plus < 0.8 * mlp
