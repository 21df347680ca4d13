"""``ppnn reconstruct``, ``ppnn evaluate`` and ``ppnn calibrate-mlp`` on a synthetic track file."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
import torch

from ppnn.cli.main import main
from ppnn.eval.cuts import SigmaCut, cut_deviations
from ppnn.io.trackset import read_trackset, write_trackset
from ppnn.nn.modelio import save_model
from ppnn.nn.network import PPNN, PPNNConfig
from ppnn.reco.mlp_coefficients import schulte_200MeV_water
from ppnn.reco.pipeline import reconstruct
from ppnn.reco.registry import make_estimator
from ppnn.sim.synthetic import make_synthetic_trackset

Z = np.linspace(0.0, 200.0, 201)


@pytest.fixture(scope="module")
def track_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("tracks") / "syn.h5"
    write_trackset(path, make_synthetic_trackset(900, seed=7, nuclear_fraction=0.2))
    return path


@pytest.mark.parametrize("method", ["slp", "csp", "mlp", "mlp-reference", "mlp-numba"])
def test_reconstruct_command(track_file, tmp_path, method):
    out = tmp_path / "paths.h5"
    assert main(["reconstruct", "--tracks", str(track_file), "--method", method, "--out", str(out),
                 "--chunk-size", "250", "--no-progress"]) == 0
    ts = read_trackset(track_file)
    px, py = reconstruct(ts, make_estimator(method, ts.z_mm, energy_MeV=200.0))
    with h5py.File(out) as h5:
        meta = json.loads(h5.attrs["metadata_json"])
        assert meta["method"] == method
        assert np.abs(h5["x_pred_mm"][()] - px).max() < 1e-5
        assert np.abs(h5["y_pred_mm"][()] - py).max() < 1e-5
    if method.startswith("mlp"):
        assert meta["estimator"]["mlp_coefficients"]["a_MeV-2_mm-k"] == list(schulte_200MeV_water().a)
        assert meta["estimator"]["log_factor"] is True
    assert [p.name for p in tmp_path.iterdir()] == ["paths.h5"]      # no temp file left


def test_evaluate_command(track_file, tmp_path):
    out = tmp_path / "eval.json"
    assert main(["evaluate", "--tracks", str(track_file), "--methods", "slp,mlp,mlp-reference,csp",
                 "--cut", "2", "--n-boot", "50", "--json", str(out), "--chunk-size", "300",
                 "--no-progress"]) == 0
    res = json.loads(out.read_text())
    assert 0.5 < res["cut"]["fraction_kept"] < 1.0
    m, r, s, c = (res["methods"][k] for k in ("mlp", "mlp-reference", "slp", "csp"))
    assert np.allclose(m["rmse_mm"], r["rmse_mm"], atol=1e-6)
    assert m["mean_rmse_mm"] < s["mean_rmse_mm"] and c["mean_rmse_mm"] < s["mean_rmse_mm"]
    assert all(lo <= v <= hi for lo, v, hi in zip(m["ci_low_mm"][1:-1], m["rmse_mm"][1:-1], m["ci_high_mm"][1:-1]))
    assert m["rmse_mm"][0] == 0.0 and m["n_tracks"] == res["cut"]["n_kept"]
    # the numbers are the evaluation's: RMSE per depth of the kept tracks, computed here directly
    ts = read_trackset(track_file)
    keep = SigmaCut.fit_tracks(ts).mask(2.0, cut_deviations(ts))
    assert keep.sum() == res["cut"]["n_kept"]
    px, py = reconstruct(ts, make_estimator("csp", ts.z_mm, energy_MeV=200.0))
    direct = np.sqrt(np.mean(((px - ts.x_mm) ** 2 + (py - ts.y_mm) ** 2)[keep] / 2, axis=0))
    assert np.allclose(c["rmse_mm"], direct, rtol=1e-6, atol=1e-9)


def test_calibrate_command(track_file, tmp_path):
    out = tmp_path / "coeffs.json"
    assert main(["calibrate-mlp", "--tracks", str(track_file), "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    a = doc["coefficients"]["a_MeV-2_mm-k"]
    # the synthetic set's 1/(beta^2 p^2) at the entrance: 7.51e-6 MeV^-2 at 200 MeV (REFERENCE.md 3)
    assert a[0] == pytest.approx(7.512e-6, rel=0.02)
    out2 = tmp_path / "p.h5"
    assert main(["reconstruct", "--tracks", str(track_file), "--method", "mlp", "--mlp-coeffs",
                 str(out), "--out", str(out2), "--no-progress"]) == 0
    with h5py.File(out2) as h5:
        meta = json.loads(h5.attrs["metadata_json"])
    assert meta["estimator"]["mlp_coefficients"]["a_MeV-2_mm-k"] == a
    assert meta["mlp_calibration"] == f"from file {out}"


def test_ppnn_through_reconstruct_and_evaluate(track_file, tmp_path):
    net = PPNN(PPNNConfig(), generator=torch.Generator().manual_seed(0)).eval()
    d = tmp_path / "model"
    save_model(d, net, z_mm=Z, energy_MeV=200.0, phantom={"name": "water"}, physics="synthetic")
    out = tmp_path / "e.json"
    assert main(["evaluate", "--tracks", str(track_file), "--methods", "mlp,ppnn", "--model", str(d),
                 "--n-boot", "20", "--json", str(out), "--no-progress"]) == 0
    res = json.loads(out.read_text())
    assert set(res["methods"]) == {"mlp", "ppnn"} and res["cut"]["fraction_kept"] == 1.0
    paths = tmp_path / "pwl.h5"
    assert main(["reconstruct", "--tracks", str(track_file), "--method", "ppnn-pwl", "--model", str(d),
                 "--out", str(paths), "--no-progress"]) == 0
    ts = read_trackset(track_file)
    px, _ = reconstruct(ts, make_estimator("ppnn", ts.z_mm, model=d))
    with h5py.File(paths) as h5:
        assert np.abs(h5["x_pred_mm"][()] - px).max() < 1e-4
