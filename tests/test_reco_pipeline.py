"""The one chunked reconstruction pipeline: in memory and file to file give the same paths."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from ppnn.bench.streaming import write_synthetic_trackset
from ppnn.cli.main import main
from ppnn.core.errors import PPNNError
from ppnn.eval.cuts import CutDefinition
from ppnn.eval.evaluation import evaluate_trackset
from ppnn.io.trackset import open_trackset, read_trackset, write_trackset
from ppnn.reco.csp import CSPEstimator
from ppnn.reco.measured import MEASURED_READ_FIELDS, entry_energy_of, has_measurement
from ppnn.reco.pipeline import (
    entry_energy_for,
    fields_for,
    iter_track_chunks,
    predict_xy,
    reconstruct,
    reconstruct_file,
)
from ppnn.reco.registry import estimator_for_tracks, make_estimator
from ppnn.reco.scanner_methods import predict_measured
from ppnn.sim.synthetic import make_synthetic_trackset


@pytest.fixture(scope="module")
def ts():
    return make_synthetic_trackset(900, seed=7, nuclear_fraction=0.2)


@pytest.fixture(scope="module")
def track_file(ts, tmp_path_factory):
    path = tmp_path_factory.mktemp("tracks") / "syn.h5"
    write_trackset(path, ts)
    return path


def test_reconstruct_in_memory_mlp_equals_reference(ts):
    px, py = reconstruct(ts, make_estimator("mlp", ts.z_mm, energy_MeV=200.0))
    assert px.shape == ts.x_mm.shape
    assert np.array_equal(px[:, 0], ts.x_mm[:, 0]) and np.array_equal(py[:, -1], ts.y_mm[:, -1])
    qx, qy = reconstruct(ts, make_estimator("mlp-reference", ts.z_mm, energy_MeV=200.0))
    assert np.abs(px - qx).max() < 1e-6 and np.abs(py - qy).max() < 1e-6
    with pytest.raises(PPNNError, match="differs"):
        reconstruct(ts, make_estimator("slp", ts.z_mm[:-1]))


def test_predict_xy_uses_endpoints_only(ts):
    f = {k: getattr(ts, k) for k in ("theta_in_rad", "theta_out_rad", "phi_in_rad", "phi_out_rad")}
    f.update(x_in_mm=ts.x_mm[:, 0], x_out_mm=ts.x_mm[:, -1], y_in_mm=ts.y_mm[:, 0], y_out_mm=ts.y_mm[:, -1])
    est = make_estimator("slp", ts.z_mm)
    a = predict_xy(est, f)
    b = reconstruct(ts, est)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])


def test_predict_xy_refuses_csp_without_energies(ts):
    f = {k: getattr(ts, k) for k in ("x_mm", "y_mm", "theta_in_rad", "theta_out_rad", "phi_in_rad", "phi_out_rad")}
    with pytest.raises(PPNNError, match="per-track energies"):
        predict_xy(make_estimator("csp", ts.z_mm, energy_MeV=200.0), f)


def test_csp_through_the_file_pipeline_uses_per_track_energies(ts, track_file, tmp_path):
    """CSP file to file == CSP called directly with each track's energies (not the fixed WEPL)."""
    out = tmp_path / "csp.h5"
    reconstruct_file(track_file, out, "csp", chunk_size=250, dtype=np.float64, progress=False)
    csp = CSPEstimator(ts.z_mm, 200.0)
    kw = {"energy_in_MeV": ts.energy_in_MeV, "energy_out_MeV": ts.energy_out_MeV}
    ref_x = csp.predict(ts.x_mm[:, 0], ts.theta_in_rad, ts.x_mm[:, -1], ts.theta_out_rad, **kw)
    ref_y = csp.predict(ts.y_mm[:, 0], ts.phi_in_rad, ts.y_mm[:, -1], ts.phi_out_rad, **kw)
    fixed = csp.predict(ts.x_mm[:, 0], ts.theta_in_rad, ts.x_mm[:, -1], ts.theta_out_rad)
    with h5py.File(out, "r") as h5:
        got_x, got_y = h5["x_pred_mm"][()], h5["y_pred_mm"][()]
        meta = json.loads(h5.attrs["metadata_json"])
    assert np.abs(got_x - ref_x).max() < 1e-9 and np.abs(got_y - ref_y).max() < 1e-9
    assert np.abs(got_x - fixed).max() > 1e-3  # the fixed-WEPL path differs: the energies were used
    assert meta["method"] == "csp" and meta["estimator"]["range_table"].startswith("ppnn.physics.stopping")


def test_reconstruct_file_equals_in_memory(tmp_path):
    src = write_synthetic_trackset(tmp_path / "syn.h5", 2500, seed=4, chunk_size=1000, progress=False)
    seen: list[int] = []
    st = reconstruct_file(src, tmp_path / "paths.h5", "mlp-numba", chunk_size=700,
                          progress=lambda done, total: seen.append(done))
    assert st.n_tracks == 2500 and st.chunk_size == 700 and seen == [700, 1400, 2100, 2500]
    ts = read_trackset(src)
    ref_x, ref_y = reconstruct(ts, make_estimator("mlp", ts.z_mm, energy_MeV=200.0))
    with h5py.File(tmp_path / "paths.h5", "r") as h5:
        assert h5.attrs["format"] == "ppnn-paths"
        meta = json.loads(h5.attrs["metadata_json"])
        assert meta["method"] == "mlp-numba" and meta["mlp_calibration"].startswith("built-in")
        assert np.max(np.abs(h5["x_pred_mm"][:] - ref_x)) < 1e-4
        assert np.max(np.abs(h5["y_pred_mm"][:] - ref_y)) < 1e-4
    assert sorted(p.name for p in tmp_path.iterdir()) == ["paths.h5", "syn.h5"]  # no temporary left


def test_a_failed_run_leaves_nothing(track_file, tmp_path):
    out = tmp_path / "p.h5"
    with pytest.raises(PPNNError, match="differs"):
        reconstruct_file(track_file, out, estimator=make_estimator("slp", np.linspace(0, 200, 11)), progress=False)
    assert list(tmp_path.iterdir()) == []


def test_chunks_are_the_same_in_memory_and_from_file(ts, track_file):
    fields = ("x_mm", "theta_out_rad", "energy_out_MeV")
    mem = list(iter_track_chunks(ts, 400, fields))
    with open_trackset(track_file) as r:
        disk = list(iter_track_chunks(r, 400, fields))
    assert [s for s, _ in mem] == [s for s, _ in disk] == [0, 400, 800]
    for (_, a), (_, b) in zip(mem, disk):
        assert all(np.array_equal(a[f], b[f]) for f in fields)
    with pytest.raises(PPNNError, match="chunk_size"):
        next(iter_track_chunks(ts, 0, fields))


# --------------------------------------------------------------------------- scanner data (measured inputs)
@pytest.fixture(scope="module")
def scan_file(tmp_path_factory):
    """A small silicon-strip scan, simulated by the command line (``ppnn simulate --scanner silicon-strip``)."""
    path = tmp_path_factory.mktemp("scan") / "scan.h5"
    assert main(["simulate", "--phantom", "water", "--energy-MeV", "200", "--physics", "full", "--protons", "1500",
                 "--seed", "4", "--scanner", "silicon-strip", "--out", str(path)]) == 0
    return path


def test_measured_estimators_get_the_measurement_and_others_the_truth(scan_file, tmp_path):
    with open_trackset(scan_file) as r:
        assert has_measurement(r)
        tracker, _ = estimator_for_tracks("mlp-tracker", r)
        mlp, _ = estimator_for_tracks("mlp", r)
        e_in = entry_energy_for(r)
        assert e_in == pytest.approx(entry_energy_of(r.meta)) and e_in < 200.0  # upstream tracker loss
        assert set(MEASURED_READ_FIELDS) <= set(fields_for(tracker, r))
        assert not set(MEASURED_READ_FIELDS) & set(fields_for(mlp, r)) and fields_for(tracker) == fields_for(mlp)
    ts = read_trackset(scan_file)
    want_x, want_y = predict_measured(tracker, ts, energy_in_MeV=e_in)  # the scanner module's own mapping
    got_x, got_y = reconstruct(ts, tracker)
    assert np.array_equal(got_x, want_x) and np.array_equal(got_y, want_y)
    true_x, _ = reconstruct(ts, mlp)  # an estimator of true inputs: the ideal scanner's face values
    assert np.array_equal(true_x[:, 0], ts.x_mm[:, 0]) and not np.allclose(got_x[:, 0], ts.x_mm[:, 0])
    block = {f: getattr(ts, f) for f in fields_for(tracker, ts)}
    with pytest.raises(PPNNError, match="entry energy"):
        predict_xy(tracker, block)
    # file to file: the same paths, the metadata says so
    out = tmp_path / "paths.h5"
    reconstruct_file(scan_file, out, "mlp-tracker", chunk_size=600, dtype=np.float64, progress=False)
    with h5py.File(out, "r") as h5:
        assert np.abs(h5["x_pred_mm"][()] - want_x).max() < 1e-9
        meta = json.loads(h5.attrs["metadata_json"])
    assert meta["measured_inputs"] is True and meta["entry_energy_MeV"] == pytest.approx(e_in)


def test_evaluate_a_scan_rmse_of_measured_inputs_against_the_true_path(scan_file, tmp_path):
    ts = read_trackset(scan_file)
    with open_trackset(scan_file) as r:
        ests = {m: estimator_for_tracks(m, r)[0] for m in ("mlp-tracker", "mlp")}
    ev = evaluate_trackset(scan_file, ests, n_boot=0, chunk=500)
    e_in = entry_energy_of(ts.meta)
    px, py = predict_measured(ests["mlp-tracker"], ts, energy_in_MeV=e_in)
    expect = np.sqrt(0.5 * (((px - ts.x_mm) ** 2).mean(axis=0) + ((py - ts.y_mm) ** 2).mean(axis=0)))
    assert np.allclose(ev.rmse_curve("mlp-tracker", None)[0], expect, rtol=1e-9)
    qx, qy = reconstruct(ts, ests["mlp"])
    expect_true = np.sqrt(0.5 * (((qx - ts.x_mm) ** 2).mean(axis=0) + ((qy - ts.y_mm) ** 2).mean(axis=0)))
    assert np.allclose(ev.rmse_curve("mlp", None)[0], expect_true, rtol=1e-9)
    # the tracker's blur costs accuracy at the faces: measured inputs are not the truth
    assert ev.rmse_curve("mlp-tracker", None)[0][0] > 0.01 and ev.rmse_curve("mlp", None)[0][0] < 1e-6
    # the cut is on what the scanner measured
    assert ev.meta["cut_on"] == "measured"
    dth = (ts.theta_out_meas_rad.astype(np.float64) - ts.theta_in_meas_rad).astype(np.float32)
    assert np.array_equal(ev.deviations["dtheta_rad"], dth)
    assert np.array_equal(ev.deviations["energy_out_MeV"], ts.energy_out_meas_MeV)
    # and the command line evaluates the scan with any cut definition
    js = tmp_path / "eval.json"
    assert main(["evaluate", "--tracks", str(scan_file), "--methods", "mlp-tracker,mlp", "--cut", "2",
                 "--cut-sigma", "rms", "--cut-vars", "study", "--n-boot", "0", "--json", str(js),
                 "--no-progress"]) == 0
    res = json.loads(js.read_text())
    ev2 = evaluate_trackset(scan_file, ests, n_boot=0, cut=CutDefinition("rms", "study"))
    assert res["cut"]["sigma"] == "rms" and res["cut"]["kept_unit"] == "projection"
    assert res["cut"]["fraction_kept"] == pytest.approx(ev2.fraction_kept(2.0))
    assert res["methods"]["mlp-tracker"]["mean_rmse_mm"] == pytest.approx(
        ev2.rmse_result("mlp-tracker", 2.0)["mean_rmse_mm"], rel=1e-12)
