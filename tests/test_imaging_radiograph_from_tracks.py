"""Radiographs of existing track sets (imported scans): the CLI's --tracks path against an
independent binning of the same protons along the same estimator's paths."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from ppnn.cli.main import main
from ppnn.imaging.radiograph import read_radiograph
from ppnn.imaging.radiograph_from_tracks import radiograph_from_tracks
from ppnn.imaging.wepl import wepl_mm
from ppnn.io.trackset import tracks_from_arrays, write_trackset
from ppnn.reco.slp import SLPEstimator
from ppnn.sim.synthetic import make_synthetic_trackset


@pytest.fixture(scope="module")
def two_plane_scan(tmp_path_factory) -> tuple[Path, object]:
    """A two-plane (entry/exit only, no interior truth) 200 mm scan with a broad field."""
    full = make_synthetic_trackset(4000, n_planes=201, thickness_mm=200.0, seed=5)
    rng = np.random.default_rng(6)
    shift = rng.uniform(-20.0, 20.0, (full.n_tracks, 2)).astype(np.float32)  # a broad parallel field
    x = full.x_mm[:, [0, -1]] + shift[:, :1]
    y = full.y_mm[:, [0, -1]] + shift[:, 1:]
    ts = tracks_from_arrays(np.array([0.0, 200.0]), x, y, energy_in_MeV=full.energy_in_MeV,
                            energy_out_MeV=full.energy_out_MeV, meta=full.meta,
                            theta_in_rad=full.theta_in_rad, theta_out_rad=full.theta_out_rad,
                            phi_in_rad=full.phi_in_rad, phi_out_rad=full.phi_out_rad)
    run = (np.arange(ts.n_tracks) % 4).astype(np.int32)  # four projections
    ts = dataclasses.replace(ts, run_id=run, event_id=np.arange(ts.n_tracks) // 4, angle_rad=np.deg2rad(90.0 * run),
                             meta=dataclasses.replace(ts.meta, interior_truth=False))
    path = write_trackset(tmp_path_factory.mktemp("scan") / "scan.h5", ts)
    return path, ts


def test_slp_radiograph_of_a_two_plane_scan_matches_an_independent_binning(two_plane_scan) -> None:
    path, ts = two_plane_scan
    rad = radiograph_from_tracks(path, method="slp", depth_mm=100.0, pixel_mm=4.0, n_sigma=0.0,
                                 field_x_mm=(-20.0, 20.0), field_y_mm=(-20.0, 20.0), depth_step_mm=10.0)
    # independent: the straight line at mid-depth is the mean of entry and exit, then a plain histogram
    xm = 0.5 * (ts.x_mm[:, 0].astype(np.float64) + ts.x_mm[:, -1])
    ym = 0.5 * (ts.y_mm[:, 0].astype(np.float64) + ts.y_mm[:, -1])
    w = wepl_mm(ts.energy_in_MeV, ts.energy_out_MeV)
    edges = np.arange(-20.0, 20.0 + 1e-9, 4.0)
    s, _, _ = np.histogram2d(ym, xm, bins=(edges, edges), weights=w)
    n, _, _ = np.histogram2d(ym, xm, bins=(edges, edges))
    np.testing.assert_array_equal(rad.counts, n)
    np.testing.assert_allclose(rad.wepl_mm, s / n, rtol=1e-9)
    assert np.isnan(rad.wepl_true_mm).all() and "no phantom map" in rad.meta["truth"]
    assert SLPEstimator(np.linspace(0, 200, 21)).z_mm[10] == 100.0  # the grid the test assumes


def test_cli_radiograph_of_a_scan_writes_hdf5_and_refuses_a_missing_grid(two_plane_scan, tmp_path, capsys) -> None:
    path, _ = two_plane_scan
    out = tmp_path / "rad.h5"
    assert main(["radiograph", "--tracks", str(path), "--method", "mlp", "--depth-mm", "100", "--depth-step-mm", "5",
                 "--pixel-mm", "5", "--out", str(out), "--no-progress"]) == 0
    back = read_radiograph(out)
    assert back.counts.sum() > 0.9 * 4000 and np.nanmedian(back.wepl_mm) == pytest.approx(200.0, rel=0.05)
    capsys.readouterr()
    out2 = tmp_path / "rad2.h5"
    assert main(["radiograph", "--tracks", str(path), "--method", "mlp", "--depth-mm", "100",
                 "--out", str(out2), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "depth" in err[0] and not out2.exists()


def test_one_run_of_a_scan_is_binned_alone(two_plane_scan) -> None:
    path, ts = two_plane_scan
    kw = dict(method="slp", depth_mm=100.0, pixel_mm=4.0, n_sigma=0.0, field_x_mm=(-20.0, 20.0),
              field_y_mm=(-20.0, 20.0), depth_step_mm=10.0)
    every = radiograph_from_tracks(path, **kw)
    runs = [radiograph_from_tracks(path, run=r, **kw) for r in range(4)]
    np.testing.assert_array_equal(sum(r.counts for r in runs), every.counts)
    assert runs[2].meta["run"] == 2 and runs[2].meta["protons_in_file"] == int((ts.run_id == 2).sum())
    with pytest.raises(Exception, match="no tracks in run 7"):
        radiograph_from_tracks(path, run=7, **kw)
