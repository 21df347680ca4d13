"""GATE 10 protonct output as pCT users have it: two planes, runs as projections, any beam axis.

Files are written by uproot in the exact layout of opengate ``contrib/protonct/protonct.py`` /
RTKConsortium/PCT ``gate/protonct.py`` (``tests/gatefiles.py``); every imported value is checked
against the truth the test wrote.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gatefiles import BEAM_TO_GATE, PLANES_W_MM, make_scan, write_protonct, write_root, gate10_protonct_trees
from ppnn.cli.main import main
from ppnn.core.errors import TrackSetError
from ppnn.io.gate import import_gate_phasespace, read_angle_table
from ppnn.io.trackset import NUCLEAR_NONE, NUCLEAR_NONELASTIC, read_trackset, summarize_trackset

F32 = 1e-5  # mm / rad: the track set stores float32 (positions up to 130 mm: ulp 8e-6 mm)


@pytest.fixture(scope="module")
def scan():
    return make_scan(runs=3, per_run=400, seed=3)


def _check(ts, scan, *, angle_step_deg: float | None = 0.5) -> None:
    k = scan.kept
    assert ts.n_tracks == k.size
    np.testing.assert_allclose(ts.z_mm, [0.0, PLANES_W_MM[1] - PLANES_W_MM[0]], atol=2e-6)
    np.testing.assert_allclose(ts.x_mm[:, 0], scan.u_in[k], atol=F32)
    np.testing.assert_allclose(ts.x_mm[:, 1], scan.u_out[k], atol=F32)
    np.testing.assert_allclose(ts.y_mm[:, 0], scan.v_in[k], atol=F32)
    np.testing.assert_allclose(ts.y_mm[:, 1], scan.v_out[k], atol=F32)
    d_in, d_out = scan.d_in[k], scan.d_out[k]
    np.testing.assert_allclose(ts.theta_in_rad, np.arctan(d_in[:, 0] / d_in[:, 2]), atol=1e-7)
    np.testing.assert_allclose(ts.phi_in_rad, np.arctan(d_in[:, 1] / d_in[:, 2]), atol=1e-7)
    np.testing.assert_allclose(ts.theta_out_rad, np.arctan(d_out[:, 0] / d_out[:, 2]), atol=1e-7)
    np.testing.assert_allclose(ts.phi_out_rad, np.arctan(d_out[:, 1] / d_out[:, 2]), atol=1e-7)
    np.testing.assert_allclose(ts.energy_in_MeV, scan.e_in[k], rtol=1e-7)
    np.testing.assert_allclose(ts.energy_out_MeV, scan.e_out[k], rtol=1e-7)
    np.testing.assert_array_equal(ts.nuclear, np.where(scan.secondary[k], NUCLEAR_NONELASTIC, NUCLEAR_NONE))
    np.testing.assert_array_equal(ts.run_id, scan.run[k])
    np.testing.assert_array_equal(ts.event_id, scan.event[k])
    if angle_step_deg is not None:
        np.testing.assert_allclose(ts.angle_rad, np.deg2rad(angle_step_deg * scan.run[k]), rtol=1e-6)
    assert not ts.meta.interior_truth and not ts.has_interior_truth
    assert ts.meta.protons_simulated == scan.run.size  # every primary crosses the entrance plane
    assert ts.meta.energy_MeV == pytest.approx(200.0)


def test_exact_protonct_layout(tmp_path: Path, scan) -> None:
    """RunID, EventID, TrackID, KineticEnergy, LocalTime, Position, Direction; no ParentID, no particle branch."""
    fin, fout = write_protonct(tmp_path, scan)
    out = tmp_path / "scan.h5"
    ts = import_gate_phasespace([fin, fout], out, angle_step_deg=0.5)
    _check(ts, scan)
    back = read_trackset(out)
    _check(back, scan)
    assert back.meta.extra["position_point"] == "post-step" and back.meta.extra["energy_point"] == "pre-step"
    assert back.meta.extra["branches"]["time"] == "LocalTime"
    assert back.meta.extra["beam_axis"] == "+z"
    s = summarize_trackset(out)
    assert s["n_runs"] == 3 and s["interior_truth"] is False
    assert set(s["optional_fields"]) == {"run_id", "event_id", "angle_rad"}


@pytest.mark.parametrize("variant", ["PreGlobalTime", "parent", "pdg", "default-names", "files-reversed"])
def test_protonct_variants_import_the_same(tmp_path: Path, scan, variant: str) -> None:
    """PCT's copy (PreGlobalTime), ParentID present (exiting secondaries from a neutron that crossed no
    plane are kept, their entrance from the primary), PDGCode present, GATE's default file names
    (``root_output_from_phasespaceactor_<actor>.root``), file order."""
    kw: dict = {}
    if variant == "PreGlobalTime":
        kw["time"] = "PreGlobalTime"
    elif variant == "parent":
        kw["parent"] = True
    elif variant == "pdg":
        kw["pdg"] = True
    b_in, b_out = gate10_protonct_trees(scan, **kw)
    if variant == "default-names":
        files = [write_root(tmp_path / "root_output_from_phasespaceactor_PhaseSpaceIn.root", {"PhaseSpaceIn": b_in}),
                 write_root(tmp_path / "root_output_from_phasespaceactor_PhaseSpaceOut.root", {"PhaseSpaceOut": b_out})]
    else:
        files = [write_root(tmp_path / "PhaseSpaceIn.root", {"PhaseSpaceIn": b_in}),
                 write_root(tmp_path / "PhaseSpaceOut.root", {"PhaseSpaceOut": b_out})]
    if variant == "files-reversed":
        files = files[::-1]
    ts = import_gate_phasespace(files, None, angle_step_deg=0.5)
    _check(ts, scan)
    if variant == "parent":
        assert ts.meta.extra["tracks_filled_from_primary"] == int(scan.secondary[scan.kept].sum()) > 0


def test_run_selection_and_angle_table(tmp_path: Path, scan) -> None:
    fin, fout = write_protonct(tmp_path, scan)
    table = tmp_path / "angles.txt"
    table.write_text("# run angle_deg\n0, 0.0\n1 90.0\n2 180\n")
    ts = import_gate_phasespace([fin, fout], None, runs=(1, 3), angles_deg=read_angle_table(table))
    k = scan.kept[scan.run[scan.kept] >= 1]
    np.testing.assert_array_equal(ts.event_id, scan.event[k])
    np.testing.assert_array_equal(ts.run_id, scan.run[k])
    np.testing.assert_allclose(ts.angle_rad, np.deg2rad(np.where(scan.run[k] == 1, 90.0, 180.0)), rtol=1e-7)
    np.testing.assert_allclose(ts.x_mm[:, 1], scan.u_out[k], atol=F32)
    assert ts.meta.protons_simulated == 2 * 400 and ts.meta.extra["runs"] == [1, 2]
    table.write_text("0 0\n2 180\n")
    with pytest.raises(TrackSetError, match=r"the angle table has no angle for run\(s\) \[1\]"):
        import_gate_phasespace([fin, fout], None, angles_deg=read_angle_table(table))
    table.write_text("0 0\n1 x\n")
    with pytest.raises(TrackSetError, match=r"angles\.txt:2: expected 'RUN ANGLE_DEG'"):
        read_angle_table(table)


def test_rotations_are_proper() -> None:
    """The beam-to-GATE frames of the test are rotations (det +1) taking w onto the named axis."""
    for axis, r in BEAM_TO_GATE.items():
        assert np.linalg.det(r) == pytest.approx(1.0)
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
        w = r @ np.array([0.0, 0.0, 1.0])
        assert w["xyz".index(axis[1])] == (1.0 if axis[0] == "+" else -1.0)


@pytest.mark.parametrize("axis", ["-z", "+x", "-x", "+y", "-y"])
def test_any_beam_axis_and_sign(tmp_path: Path, scan, axis: str) -> None:
    """The same scan rotated in GATE's world: the axis is detected (a note says so) and the
    imported beam-frame values are the truth's."""
    fin, fout = write_protonct(tmp_path, scan, axis=axis)
    ts = import_gate_phasespace([fin, fout], None, angle_step_deg=0.5)
    assert ts.meta.extra["beam_axis"] == axis
    assert any(n.startswith(f"beam axis {axis} detected") for n in ts.meta.extra["notes"])
    _check(ts, scan)
    ts2 = import_gate_phasespace([fin, fout], None, beam_axis=axis)
    np.testing.assert_array_equal(ts2.x_mm, ts.x_mm)
    wrong = "+z" if axis == "-z" else "-" + axis[1] if axis[0] == "+" else "+" + axis[1]
    with pytest.raises(TrackSetError, match=rf"beam axis \{wrong} given, but the protons travel along \{axis}"):
        import_gate_phasespace([fin, fout], None, beam_axis=wrong)


def test_two_planes_cannot_be_resampled(tmp_path: Path, scan) -> None:
    fin, fout = write_protonct(tmp_path, scan)
    with pytest.raises(TrackSetError, match=r"two recorded planes: the path between them is unknown.*--depth-step-mm"):
        import_gate_phasespace([fin, fout], None, plane_spacing_mm=1.0)
    with pytest.raises(TrackSetError, match=r"two recorded planes: no interior planes"):
        import_gate_phasespace([fin, fout], None, z_planes_mm=[0.0, 100.0, 220.0])


def test_cli_protonct_scan(tmp_path: Path, scan, capsys) -> None:
    fin, fout = write_protonct(tmp_path, scan)
    out = tmp_path / "scan.h5"
    rc = main(["import-gate", "--root", str(fin), str(fout), "--angle-step-deg", "0.5", "--runs", "0:2",
               "--physics", "gate:QGSP_BIC_EMZ", "--out", str(out)])
    cap = capsys.readouterr()
    assert rc == 0
    n = int((scan.run[scan.kept] < 2).sum())
    assert f"wrote {out}: {n} tracks x 2 planes over 220.00 mm, 2 run(s), beam 200 MeV, 800 events" in cap.out
    assert "note: beam axis +z detected from the mean proton direction" in cap.err
    assert "note: two planes 220 mm apart: entry and exit measurements only" in cap.err
    assert "warning:" not in cap.err
    ts = read_trackset(out)
    assert ts.meta.physics == "gate:QGSP_BIC_EMZ" and set(np.unique(ts.run_id)) == {0, 1}
    assert main(["import-gate", "--root", str(fin), str(fout), "--run", "2", "--out", str(out)]) == 0
    capsys.readouterr()
    np.testing.assert_array_equal(np.unique(read_trackset(out).run_id), [2])
    assert main(["summary", str(out)]) == 0
    assert "tracks" in capsys.readouterr().out
