"""Reconstruction on a user depth grid: the only way to get paths from a two-plane GATE scan."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest

from gatefiles import make_scan, write_protonct
from ppnn.cli.main import main
from ppnn.core.errors import PPNNError
from ppnn.io.gate import import_gate_phasespace
from ppnn.reco.grid import depth_grid_mm, on_depth_grid, per_plane_on_grid, reconstruction_depths_mm
from ppnn.reco.mlp import MLPEstimator
from ppnn.physics.materials import get_material
from ppnn.physics.scattering import inv_beta2p2_MeV2
from ppnn.physics.stopping import csda_energy_after_MeV
from ppnn.reco.mlp_coefficients import fit_mlp_coefficients
from ppnn.reco.slp import SLPEstimator


def test_depth_grid() -> None:
    np.testing.assert_array_equal(depth_grid_mm(220.0, 1.0), np.arange(221.0))
    z = depth_grid_mm(100.0, 3.0)
    assert z.size == 35 and z[-2] == pytest.approx(99.0) and z[-1] == 100.0
    np.testing.assert_allclose(depth_grid_mm(0.3, 0.1), [0.0, 0.1, 0.2, 0.3])  # 0.3 / 0.1 = 2.9999999999999996
    for bad in (0.0, -1.0, 300.0, float("nan")):
        with pytest.raises(PPNNError, match="--depth-step-mm must be > 0 and at most the thickness 220 mm"):
            depth_grid_mm(220.0, bad)


def test_depths_for_sets_with_and_without_truth() -> None:
    planes = np.linspace(0.0, 200.0, 201)
    np.testing.assert_array_equal(reconstruction_depths_mm(planes), planes)
    np.testing.assert_array_equal(reconstruction_depths_mm([0.0, 10.0]), [0.0, 10.0])  # two planes with truth
    np.testing.assert_array_equal(reconstruction_depths_mm(planes, 5.0), np.arange(0.0, 201.0, 5.0))
    with pytest.raises(PPNNError, match=r"scan\.h5: the track set has only entrance and exit planes \(220 mm apart\): "
                                        r"give a depth grid with --depth-step-mm"):
        reconstruction_depths_mm([0.0, 220.0], interior_truth=False, where="scan.h5: ")
    beta = np.array([1.0, 3.0])
    np.testing.assert_allclose(per_plane_on_grid(beta, [0.0, 220.0], [0.0, 55.0, 220.0]), [1.0, 1.5, 3.0])
    assert per_plane_on_grid(None, [0.0, 1.0], [0.0, 1.0]) is None


def test_two_plane_scan_reconstructs_on_a_grid(tmp_path: Path) -> None:
    """Import a protonct scan, then SLP and MLP on a 1 mm grid: SLP is the straight line between the
    measured ends (computed independently here); MLP (coefficients fitted for 220 mm of water: the
    built-in 200 MeV set covers 200 mm only) starts and ends on the measured positions and leaves
    the entrance along the measured direction."""
    scan = make_scan(runs=1, per_run=300, seed=5)
    ts = import_gate_phasespace(list(write_protonct(tmp_path, scan)), None)
    grid = on_depth_grid(ts, 1.0)
    z = grid.z_mm
    assert z.size == 221 and z[-1] == pytest.approx(220.0, abs=1e-5) and grid.meta is ts.meta
    assert grid.mean_inv_beta2p2_MeV2.shape == (221,)
    np.testing.assert_allclose(grid.mean_inv_beta2p2_MeV2[[0, -1]], ts.mean_inv_beta2p2_MeV2)
    with pytest.raises(PPNNError, match="give a depth grid with --depth-step-mm"):
        on_depth_grid(ts)
    xi, xo = ts.x_mm[:, 0], ts.x_mm[:, -1]
    slp = SLPEstimator(z).predict(xi, ts.theta_in_rad, xo, ts.theta_out_rad)
    t = z / z[-1]
    np.testing.assert_allclose(slp, xi[:, None] * (1 - t) + xo[:, None] * t, atol=1e-4)
    energy = csda_energy_after_MeV(200.0, z, get_material("G4_WATER"))
    coeffs = fit_mlp_coefficients(z, inv_beta2p2_MeV2(energy), 5.0, energy_MeV=200.0)
    mlp = MLPEstimator(z, coeffs).predict(xi, ts.theta_in_rad, xo, ts.theta_out_rad)
    assert mlp.shape == (ts.n_tracks, 221)
    np.testing.assert_allclose(mlp[:, 0], xi, atol=1e-4)
    np.testing.assert_allclose(mlp[:, -1], xo, atol=1e-4)
    # near the entrance the MLP follows the entry direction (slope atan(theta_in)), unlike the SLP
    slope0 = (mlp[:, 1] - mlp[:, 0]) / (z[1] - z[0])
    assert np.corrcoef(slope0, np.tan(ts.theta_in_rad))[0, 1] > 0.95


def test_cli_scan_to_paths_on_a_grid(tmp_path: Path, capsys) -> None:
    """import-gate, then reconstruct --depth-step-mm; reconstruct without a grid and evaluate refuse
    in one line (exit 2) and write nothing."""
    scan = make_scan(runs=2, per_run=200, seed=6)
    fin, fout = write_protonct(tmp_path, scan)
    tracks, out = tmp_path / "scan.h5", tmp_path / "paths.h5"
    assert main(["import-gate", "--root", str(fin), str(fout), "--angle-step-deg", "0.5", "--out", str(tracks)]) == 0
    capsys.readouterr()
    assert main(["reconstruct", "--tracks", str(tracks), "--method", "slp", "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "give a depth grid with --depth-step-mm" in err and not out.exists()
    assert main(["reconstruct", "--tracks", str(tracks), "--method", "csp", "--depth-step-mm", "2",
                 "--out", str(out), "--no-progress"]) == 0
    with h5py.File(out) as f:
        z, x = f["z_mm"][()], f["x_pred_mm"][()]
    assert z.size == 111 and z[-1] == pytest.approx(220.0, abs=1e-5)
    k = scan.kept
    assert x.shape == (k.size, 111)
    np.testing.assert_allclose(x[:, 0], scan.u_in[k], atol=1e-4)
    np.testing.assert_allclose(x[:, -1], scan.u_out[k], atol=1e-4)
    capsys.readouterr()
    js = tmp_path / "eval.json"
    assert main(["evaluate", "--tracks", str(tracks), "--methods", "slp", "--json", str(js), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "needs the true path between the planes" in err and not js.exists()


def test_training_refuses_a_two_plane_scan(tmp_path: Path) -> None:
    from ppnn.nn.training import load_training_data  # here: torch costs 4-5 s of import (python -X importtime)

    scan = make_scan(runs=1, per_run=100, seed=8)
    tracks = tmp_path / "scan.h5"
    import_gate_phasespace(list(write_protonct(tmp_path, scan)), tracks)
    with pytest.raises(PPNNError, match=r"scan\.h5: training \(the true path is the target\) needs the true path"):
        load_training_data(tracks)
