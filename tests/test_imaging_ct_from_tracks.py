"""CT slices of existing track sets (imported scans, one run per projection): ``ppnn ct --tracks``
against the phantom CT of the same protons, through GATE 10 protonct ROOT files, and its refusals.

The scan: the project's voxel simulator, the CTP404-like phantom rotated to each of 36 angles
(10 deg apart over 360 deg), 1000 protons per angle, stored as a two-plane track set with one
RunID per angle (what ``import-gate`` gives for a GATE 10 protonct scan).  The phantom path
(:func:`ppnn.imaging.ct.make_ct`) simulates the same protons (same seeds) and reconstructs them
with the same functions, so both images must agree to floating-point rounding.
"""

from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path

import h5py
import numpy as np
import pytest
from gatefiles import HALF_NM_MM, write_root

from ppnn.cli.main import main
from ppnn.core.errors import PPNNError
from ppnn.imaging.ct import CTConfig, make_ct_multi, read_ct
from ppnn.imaging.ct_from_tracks import ScanCTConfig, angle_weights_rad, check_angle_coverage, ct_from_tracks
from ppnn.io.trackset import concat_tracksets, write_trackset
from ppnn.sim.voxel_transport import simulate_voxel


N_ANGLES = 36
PROTONS = 36_000
PIXEL_MM = 4.0
#: same protons, same paths, same binning and back-projection: the images differ only by float
#: rounding (the depth grid 0..200 mm built two ways, the weight pi/36 per angle computed two ways);
#: measured 9e-16; 1e-12 RSP is far below the noise (2.7 % per 4 mm pixel here) and above rounding
SAME_PROTONS_ATOL = 1e-12


@pytest.fixture(scope="module")
def scan(tmp_path_factory):
    """(config, the phantom CT per method, the two-plane track set file, the track set)."""
    cfg = CTConfig("ctp404", "slp", n_protons=PROTONS, n_angles=N_ANGLES, seed=3, physics="em", pixel_mm=PIXEL_MM,
                   sart_iterations=1)  # fmt: skip
    ref = make_ct_multi(cfg, ["slp", "mlp"])
    parts = []
    for k in range(N_ANGLES):
        ts = simulate_voxel(cfg.simulation(k))  # the phantom CT's projection k: its seed, its field
        parts.append(dataclasses.replace(ts, run_id=np.full(ts.n_tracks, k, np.int32),
                                         event_id=np.arange(ts.n_tracks, dtype=np.int64)))
    full = concat_tracksets(parts)
    assert full.z_mm.tolist() == [0.0, 200.0]  # two planes: entry and exit only
    full = dataclasses.replace(full, run_id=np.concatenate([p.run_id for p in parts]),
                               event_id=np.concatenate([p.event_id for p in parts]),
                               meta=dataclasses.replace(full.meta, interior_truth=False, source="gate-import"))
    path = write_trackset(tmp_path_factory.mktemp("scan_ct") / "scan.h5", full)
    return cfg, ref, path, full


def _scan_cfg(method: str, **kw) -> ScanCTConfig:
    return ScanCTConfig(method=method, angle_step_deg=360.0 / N_ANGLES, depth_step_mm=1.0, pixel_mm=PIXEL_MM,
                        field_half_mm=80.0, sart_iterations=1, **kw)


@pytest.mark.parametrize("method", ["slp", "mlp"])
def test_track_set_ct_equals_the_phantom_ct_of_the_same_protons(scan, method: str) -> None:
    cfg, ref, path, full = scan
    r = ref[method]
    ct = ct_from_tracks(path, _scan_cfg(method, background_rsp=r.meta["background_rsp"]))
    assert ct.rsp.shape == r.rsp.shape == (cfg.n_u, cfg.n_u)
    assert ct.meta["protons_kept"] == r.meta["protons_kept"]
    assert ct.meta["protons_used"] == full.n_tracks == r.meta["protons_exited"]
    np.testing.assert_allclose(ct.sinogram_central, r.sinogram_central, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ct.rsp, r.rsp, rtol=0, atol=SAME_PROTONS_ATOL)
    np.testing.assert_allclose(ct.extra["rsp_sart"], r.extra["rsp_sart"], rtol=0, atol=SAME_PROTONS_ATOL)
    np.testing.assert_array_equal(ct.x_centres_mm, r.x_centres_mm)
    # and the slice is the phantom: the water of the 150 mm cylinder at 1 (1000 protons per angle: noisy)
    water = r.rsp_true == 1.0
    assert abs(float(np.median(ct.rsp[water])) - 1.0) < 0.05
    assert ct.rsp_true is None and "no phantom map" in ct.meta["truth"]


def test_angle_weights_and_coverage() -> None:
    a = np.arange(36) * 10.0
    np.testing.assert_allclose(angle_weights_rad(a), np.pi / 36, rtol=1e-12)
    np.testing.assert_allclose(angle_weights_rad(np.arange(18) * 10.0), np.pi / 18, rtol=1e-12)  # 180 deg
    irregular = np.array([0.0, 10.0, 30.0, 60.0, 100.0, 150.0])
    w = angle_weights_rad(irregular)
    assert w.sum() == pytest.approx(np.pi) and w[0] == pytest.approx(np.deg2rad((10 + 30) / 2))
    check_angle_coverage(a)
    check_angle_coverage(np.arange(720) * 0.5)
    with pytest.raises(PPNNError, match="do not cover 180 or 360"):
        check_angle_coverage(np.arange(36) * 2.5)  # 0-87.5 deg
    with pytest.raises(PPNNError, match="all one line"):
        check_angle_coverage(np.array([0.0, 180.0]))


def _digest(d: Path) -> dict[str, str]:
    return {str(p.relative_to(d)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(d.rglob("*"))
            if p.is_file()}


def test_cli_ct_of_a_scan_writes_the_ct_format_without_truth(scan, tmp_path, capsys) -> None:
    cfg, ref, path, _ = scan
    angles = tmp_path / "angles.txt"
    angles.write_text("".join(f"{k} {10.0 * k:g}\n" for k in range(N_ANGLES)))
    out = tmp_path / "ct.h5"
    assert main(["ct", "--tracks", str(path), "--method", "slp", "--angles", str(angles), "--depth-step-mm", "1",
                 "--pixel-mm", "4", "--background-rsp", str(ref["slp"].meta["background_rsp"]),
                 "--sart-iterations", "1", "--out", str(out), "--mha", str(tmp_path / "ct.mha"), "--no-progress"]) == 0
    o, e = capsys.readouterr()
    assert o.count("\n") == 1 and "36 angles" in o and str(out) in o
    assert e.count("\n") == 1 and "rsp_true" in e  # the one-line note: no truth
    back = read_ct(out)
    np.testing.assert_allclose(back.rsp, ref["slp"].rsp, rtol=0, atol=SAME_PROTONS_ATOL)
    assert back.rsp_true is None and back.meta["angle_source"] == "table"
    with h5py.File(out) as f:
        assert "rsp_true" not in f and "no phantom map" in f.attrs["truth"]
        assert list(f.attrs["voxel_mm"]) == [4.0, 4.0] and f["rsp"].attrs["units"] == "1"
    assert (tmp_path / "ct.mha").stat().st_size > 0


def _bad_sets(full, d: Path) -> dict[str, Path]:
    f = {}
    f["no_run"] = write_trackset(d / "no_run.h5", dataclasses.replace(full, run_id=None, event_id=None))
    keep = full.run_id != 5
    f["gap"] = write_trackset(d / "gap.h5", full.subset(keep))
    table = d / "angles_short.txt"
    table.write_text("".join(f"{k} {10.0 * k:g}\n" for k in range(N_ANGLES - 1)))
    f["table"] = table
    return f


@pytest.mark.parametrize("case, extra, words", [
    ("no_run", ["--angle-step-deg", "10"], ("no run_id",)),
    ("gap", ["--angle-step-deg", "10"], ("run(s) [5] have no protons",)),
    ("good", ["--angle-step-deg", "10", "--runs", "40:50"], ("no run in --runs 40:50",)),
    ("good", ["--angle-step-deg", "10", "--runs", "30:40"], ("run(s) [36, 37, 38, 39] have no protons",)),
    ("good", ["--angles", "{table}"], ("no angle for run(s) [35]",)),
    ("good", ["--angles", "{missing}"], ("--angles", "no such file")),
    ("good", ["--angle-step-deg", "10", "--angles", "{table}"], ("not both",)),
    ("good", ["--angle-step-deg", "2"], ("do not cover 180 or 360",)),
    ("good", [], ("stores no projection angles",)),
    ("good", ["--angle-step-deg", "10", "--depth-step-mm", "3"], ("not equally spaced",)),
    ("good", ["--angle-step-deg", "10", "--phantom", "ctp404"], ("not allowed with",)),
])
def test_bad_scan_input_is_one_line_exit_2_nothing_written(scan, tmp_path, capsys, case, extra, words) -> None:
    _, _, path, full = scan
    files = _bad_sets(full, tmp_path)
    src = path if case == "good" else files[case]
    argv = ["ct", "--tracks", str(src), "--method", "slp", "--pixel-mm", "4", "--out", str(tmp_path / "o" / "ct.h5"),
            "--no-progress", *[a.format(table=files["table"], missing=tmp_path / "nope.txt") for a in extra]]
    if "--depth-step-mm" not in argv:
        argv += ["--depth-step-mm", "1"]
    before = _digest(tmp_path)
    capsys.readouterr()
    assert main(argv) == 2
    o, e = capsys.readouterr()
    assert o == "" and e.count("\n") == 1 and e.startswith("ppnn ct: error:"), e
    for w in words:
        assert w in e, e
    assert _digest(tmp_path) == before and not (tmp_path / "o").exists()


# ----------------------------------------------------------------------------- GATE 10 protonct ROOT files
def _protonct_trees(full, z_in_mm: float, z_out_mm: float) -> tuple[dict, dict]:
    """PhaseSpaceIn / PhaseSpaceOut branches as GATE 10 protonct writes them (beam along +z, post-step
    positions 0.5 nm past the plane centres, no ParentID, no particle branch) for the exiting protons."""
    n = full.n_tracks
    out = []
    for col, z, th, ph, e, t in ((0, z_in_mm, full.theta_in_rad, full.phi_in_rad, full.energy_in_MeV, 1.0),
                                 (-1, z_out_mm, full.theta_out_rad, full.phi_out_rad, full.energy_out_MeV, 2.0)):
        d = np.stack([np.tan(th.astype(np.float64)), np.tan(ph.astype(np.float64)), np.ones(n)], axis=1)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        out.append({"RunID": full.run_id.astype(np.int32), "EventID": full.event_id.astype(np.int32),
                    "TrackID": np.ones(n, np.int32), "KineticEnergy": e.astype(np.float64),
                    "LocalTime": np.full(n, t),
                    "Position_X": full.x_mm[:, col].astype(np.float64), "Position_Y": full.y_mm[:, col].astype(np.float64),
                    "Position_Z": np.full(n, z + HALF_NM_MM),
                    "Direction_X": d[:, 0], "Direction_Y": d[:, 1], "Direction_Z": d[:, 2]})
    return out[0], out[1]


def test_gate10_protonct_root_import_then_ct(scan, tmp_path, capsys) -> None:
    """ROOT (uproot, the protonct layout) -> import-gate --angle-step-deg -> ct (angles from the file)."""
    _, ref, path, full = scan
    b_in, b_out = _protonct_trees(full, -100.0, 100.0)
    f_in = write_root(tmp_path / "PhaseSpaceIn.root", {"PhaseSpaceIn": b_in})
    f_out = write_root(tmp_path / "PhaseSpaceOut.root", {"PhaseSpaceOut": b_out})
    imported = tmp_path / "scan.h5"
    assert main(["import-gate", "--root", str(f_in), str(f_out), "--angle-step-deg", "10", "--physics", "em",
                 "--out", str(imported)]) == 0
    capsys.readouterr()
    out = tmp_path / "ct.h5"
    b = ref["mlp"].meta["background_rsp"]
    assert main(["ct", "--tracks", str(imported), "--method", "mlp", "--depth-step-mm", "1", "--pixel-mm", "4",
                 "--background-rsp", str(b), "--sart-iterations", "1", "--out", str(out), "--no-progress"]) == 0
    assert "36 angles" in capsys.readouterr().out
    ct = read_ct(out)
    assert ct.meta["angle_source"] == "the track set's angle_rad" and ct.meta["n_angles"] == N_ANGLES
    direct = ct_from_tracks(path, _scan_cfg("mlp", background_rsp=b))
    # the round trip float32 -> ROOT float64 -> float32 gives the same positions and energies, the
    # angles to 1.5e-8 rad (arctan of the direction): measured max |delta RSP| 3.3e-7, the same protons
    # kept.  Allowed: 1e-3 and 2 protons (a proton exactly at a cut or bin edge may flip; one of ~900
    # per bin moves its bin's mean WEPL by ~0.003 mm), still far below the 2.7 % per-pixel noise
    assert ct.meta["protons_used"] == full.n_tracks
    assert abs(ct.meta["protons_kept"] - direct.meta["protons_kept"]) <= 2
    assert np.abs(ct.rsp - direct.rsp).max() < 1e-3
    assert np.abs(ct.rsp - ref["mlp"].rsp).max() < 1e-3


@pytest.mark.slow
def test_ppnn_paths_without_a_model_take_the_shipped_one_as_the_phantom_ct_does(scan) -> None:
    """PPNN (torch, ~10 s): the track-set CT picks the shipped model and matches the phantom CT."""
    cfg, ref, path, _ = scan
    r = make_ct_multi(cfg, ["ppnn"])["ppnn"]
    ct = ct_from_tracks(path, _scan_cfg("ppnn", background_rsp=r.meta["background_rsp"]))
    assert ct.meta["estimator"]["model_dir"] == r.meta["estimator"]["model_dir"]
    assert ct.meta["protons_kept"] == r.meta["protons_kept"]
    # float32 network outputs computed in other batches: agreement to float32 rounding, not double
    np.testing.assert_allclose(ct.rsp, r.rsp, rtol=0, atol=1e-4)
