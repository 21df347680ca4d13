"""GATE import, planes through the phantom: ROOT files written here by uproot in GATE 10 / GATE 9
layouts, values checked against the true paths the test wrote (see ``tests/gatefiles.py`` for the
two-plane protonct layouts)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import uproot

from ppnn.cli.main import main
from ppnn.core.errors import TrackSetError
from ppnn.io.gate import GateImportWarning, import_gate_phasespace
from ppnn.io.trackset import NUCLEAR_ELASTIC, NUCLEAR_NONE, NUCLEAR_NONELASTIC, read_trackset
from ppnn.sim.synthetic import bragg_kleeman_energy_MeV, make_synthetic_trackset

Z0_MM = -100.0  # GATE frame: phantom centred at the origin, beam along +z
N_EVENTS, P_IN, SPACING_MM = 40, 21, 10.0
NONEL = range(0, 8)  # exiting proton is a secondary created between planes 8 and 9
CHAIN = 8  # a secondary of a secondary (TrackID 3 from 1 at plane 5, TrackID 7 from 3 at plane 9)
STOPPED = range(10, 14)  # primary stops before the exit: no track
LOW_SECONDARY = range(14, 18)  # a slow secondary proton also reaches the exit: the primary is chosen
REENTRY = 20  # the primary re-enters plane 12 later (backscatter): the first entry counts


class Truth:
    """The true paths, and the GATE-like entries that record them."""

    def __init__(self) -> None:
        t = make_synthetic_trackset(N_EVENTS, n_planes=P_IN, thickness_mm=SPACING_MM * (P_IN - 1), seed=5)
        self.z_rel = t.z_mm
        self.x = t.x_mm.astype(np.float64)
        self.y = t.y_mm.astype(np.float64)
        # projected angles at every plane: truth at the ends, centred differences inside
        def angles(a, a_in, a_out):
            th = np.empty_like(a)
            th[:, 1:-1] = np.arctan((a[:, 2:] - a[:, :-2]) / (2 * SPACING_MM))
            th[:, 0], th[:, -1] = a_in, a_out
            return th

        self.th = angles(self.x, t.theta_in_rad, t.theta_out_rad)
        self.ph = angles(self.y, t.phi_in_rad, t.phi_out_rad)
        self.e = np.tile(bragg_kleeman_energy_MeV(200.0, self.z_rel), (N_EVENTS, 1))
        self.e[:, -1] = t.energy_out_MeV
        self.e[list(NONEL) + [CHAIN], 9:] *= 0.6
        self.event_ids = 1000 + 3 * np.arange(N_EVENTS)  # arbitrary, increasing
        rows: list[tuple] = []  # (event, track, parent, pdg, plane, x, y, E, th, ph, uz_sign)
        for i in range(N_EVENTS):
            ev = self.event_ids[i]
            for k in range(P_IN):
                if i in STOPPED and k > 15:
                    continue
                if i in NONEL:
                    track, parent = (1, 0) if k <= 8 else (7, 1)
                elif i == CHAIN:
                    track, parent = (1, 0) if k <= 4 else ((3, 1) if k <= 8 else (7, 3))
                else:
                    track, parent = 1, 0
                rows.append((ev, track, parent, 2212, k, self.x[i, k], self.y[i, k], self.e[i, k], self.th[i, k], self.ph[i, k], 1))
                if k % 5 == 2:  # electrons with a large energy, to be ignored
                    rows.append((ev, 40 + k, track, 11, k, 50.0, -50.0, 500.0, 0.3, 0.3, 1))
            if i in LOW_SECONDARY:
                rows.append((ev, 2, 1, 2212, P_IN - 1, 9.0, 9.0, 20.0, 0.5, 0.5, 1))
                rows.append((ev, 5, 1, 2112, P_IN - 1, 1.0, 1.0, 150.0, 0.0, 0.0, 1))  # a neutron
            if i == REENTRY:
                rows.append((ev, 1, 0, 2212, 12, 77.0, 77.0, 10.0, 0.1, 0.1, 1))
            if i == 30:  # a backward proton on the exit plane with the highest energy: not "exiting"
                rows.append((ev, 9, 1, 2212, P_IN - 1, 3.0, 3.0, 199.0, 0.0, 0.0, -1))
        r = list(zip(*rows))
        self.cols = {
            "event": np.array(r[0]), "track": np.array(r[1]), "parent": np.array(r[2]), "pdg": np.array(r[3]),
            "plane": np.array(r[4]), "x": np.array(r[5]), "y": np.array(r[6]), "e": np.array(r[7]),
            "th": np.array(r[8]), "ph": np.array(r[9]), "sign": np.array(r[10]),
        }
        self.kept = np.array([i for i in range(N_EVENTS) if i not in STOPPED])

    def branches(self, sel: np.ndarray, *, pos: str = "PrePosition", direction: str = "Direction",
                 float_t=np.float64, names: bool = False, drop: str | None = None) -> dict[str, np.ndarray]:
        """GATE 10 branches (``pos="", direction="d"``: GATE 9's X, Y, Z, dX, dY, dZ)."""
        c = {k: v[sel] for k, v in self.cols.items()}
        tx, ty = np.tan(c["th"]), np.tan(c["ph"])
        norm = np.sqrt(1 + tx**2 + ty**2) * c["sign"]
        sep = "_" if pos else ""
        b = {
            "EventID": c["event"].astype(np.int32),
            "TrackID": c["track"].astype(np.int32),
            "ParentID": c["parent"].astype(np.int32),
            "KineticEnergy": c["e"].astype(float_t),
            f"{pos}{sep}X": c["x"].astype(float_t),
            f"{pos}{sep}Y": c["y"].astype(float_t),
            f"{pos}{sep}Z": (Z0_MM + SPACING_MM * c["plane"]).astype(float_t),
            f"{direction}{sep}X": (tx / norm).astype(float_t),
            f"{direction}{sep}Y": (ty / norm).astype(float_t),
            f"{direction}{sep}Z": (1 / norm).astype(float_t),
        }
        if names:
            b["ParticleName"] = np.array([{2212: "proton", 11: "e-", 2112: "neutron"}[p] for p in c["pdg"]])
        else:
            b["PDGCode"] = c["pdg"].astype(np.int32)
        if drop:
            del b[drop]
        return b


def _write_tree(path: Path, trees: dict[str, dict[str, np.ndarray]]) -> Path:
    """Write ``{tree: {branch: array}}`` with the arrays' dtypes."""
    with uproot.recreate(path) as f:
        for name, b in trees.items():
            f.mktree(name, {k: ("string" if v.dtype.kind == "U" else v.dtype) for k, v in b.items()})
            f[name].extend(b)
    return path


@pytest.fixture(scope="module")
def truth() -> Truth:
    return Truth()


@pytest.fixture
def one_tree(tmp_path: Path, truth: Truth) -> Path:
    every = np.arange(truth.cols["event"].size)
    return _write_tree(tmp_path / "phsp.root", {"PhaseSpace": truth.branches(every)})


def _check_against_truth(ts, truth: Truth, *, atol: float, kept: np.ndarray | None = None) -> None:
    k = truth.kept if kept is None else kept
    assert ts.n_tracks == k.size
    np.testing.assert_array_equal(ts.event_id, truth.event_ids[k])
    assert ts.meta.interior_truth and ts.has_interior_truth
    np.testing.assert_allclose(ts.z_mm, truth.z_rel, atol=1e-9)
    np.testing.assert_allclose(ts.x_mm, truth.x[k], atol=atol)
    np.testing.assert_allclose(ts.y_mm, truth.y[k], atol=atol)
    np.testing.assert_allclose(ts.theta_in_rad, truth.th[k, 0], atol=atol)
    np.testing.assert_allclose(ts.theta_out_rad, truth.th[k, -1], atol=atol)
    np.testing.assert_allclose(ts.phi_out_rad, truth.ph[k, -1], atol=atol)
    np.testing.assert_allclose(ts.energy_in_MeV, 200.0, rtol=1e-6)
    np.testing.assert_allclose(ts.energy_out_MeV, truth.e[k, -1], rtol=1e-6)
    expected_code = np.where(np.isin(k, [*NONEL, CHAIN]), NUCLEAR_NONELASTIC, NUCLEAR_NONE)
    np.testing.assert_array_equal(ts.nuclear, expected_code)
    t = truth.e[k]  # independent 1/(beta^2 p^2) = (T + m)^2 / (T (T + 2m))^2, m = 938.272 MeV
    m = 938.272
    np.testing.assert_allclose(ts.mean_inv_beta2p2_MeV2, ((t + m) ** 2 / (t * (t + 2 * m)) ** 2).mean(axis=0), rtol=1e-5)


def test_one_tree_for_all_planes(one_tree: Path, truth: Truth, tmp_path: Path) -> None:
    out = tmp_path / "tracks.h5"
    ts = import_gate_phasespace(one_tree, out, energy_MeV=200.0, physics="gate:QGSP_BIC")
    _check_against_truth(ts, truth, atol=2e-5)
    back = read_trackset(out)
    np.testing.assert_array_equal(back.x_mm, ts.x_mm)
    assert back.meta.source == "gate-import" and back.meta.physics == "gate:QGSP_BIC"
    assert back.meta.protons_simulated == N_EVENTS  # every event has its primary on the entrance plane
    assert back.meta.extra["entrance_w_mm"] == pytest.approx(Z0_MM) and back.meta.extra["beam_axis"] == "+z"
    assert back.run_id is None and back.angle_rad is None  # no RunID branch: no run per track
    np.testing.assert_array_equal(back.event_id, truth.event_ids[truth.kept])
    assert back.meta.extra["exiting_secondaries"] == len(NONEL) + 1


def test_one_float32_file_per_plane_with_particle_names(tmp_path: Path, truth: Truth) -> None:
    files = []
    order = np.argsort(truth.cols["plane"], kind="stable")
    for k in range(P_IN):
        sel = order[truth.cols["plane"][order] == k]
        b = truth.branches(sel, pos="Position", direction="PreDirection", float_t=np.float32, names=True)
        files.append(_write_tree(tmp_path / f"plane{k:03d}.root", {f"PhaseSpacePlane{k}": b}))
    ts = import_gate_phasespace(files[::-1], None)  # file order does not matter; energy inferred
    _check_against_truth(ts, truth, atol=2e-4)
    assert ts.meta.energy_MeV == pytest.approx(200.0)
    assert ts.meta.extra["energy_MeV_inferred"] is True


def test_several_trees_in_one_file(tmp_path: Path, truth: Truth) -> None:
    planes = truth.cols["plane"]
    trees = {f"plane_{k}": truth.branches(np.flatnonzero(planes == k)) for k in range(P_IN)}
    ts = import_gate_phasespace(_write_tree(tmp_path / "all.root", trees), None, energy_MeV=200.0)
    _check_against_truth(ts, truth, atol=2e-5)


def test_resampling_is_linear_interpolation_in_z(one_tree: Path, truth: Truth) -> None:
    z_out = np.arange(0.0, 201.0, 4.0)
    ts = import_gate_phasespace(one_tree, None, z_planes_mm=z_out, energy_MeV=200.0)
    expected = np.array([np.interp(z_out, truth.z_rel, row) for row in truth.x[truth.kept]])
    np.testing.assert_allclose(ts.x_mm, expected, atol=2e-5)
    np.testing.assert_array_equal(ts.z_mm, z_out)
    ts3 = import_gate_phasespace(one_tree, None, plane_spacing_mm=3.0, energy_MeV=200.0)
    assert ts3.z_mm[-1] == pytest.approx(200.0) and ts3.z_mm[-2] == pytest.approx(198.0)
    with pytest.raises(TrackSetError, match="within the recorded planes"):
        import_gate_phasespace(one_tree, None, z_planes_mm=[0.0, 250.0], energy_MeV=200.0)


def test_cli_import_then_summary(one_tree: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "cli.h5"
    rc = main(["import-gate", "--root", str(one_tree), "--energy-MeV", "200", "--out", str(out)])
    assert rc == 0 and out.exists()
    assert f"{N_EVENTS - len(STOPPED)} tracks x {P_IN} planes" in capsys.readouterr().out
    assert main(["summary", str(out)]) == 0
    text = capsys.readouterr().out
    assert f"nonelastic {len(NONEL) + 1} (" in text and "beam energy        200 MeV" in text
    assert main(["import-gate", "--root", str(tmp_path / "absent.root"), "--out", str(out)]) == 2
    assert "absent.root: no such file" in capsys.readouterr().err


# ------------------------------------------------------------------ malformed input
def test_missing_branch(tmp_path: Path, truth: Truth) -> None:
    b = truth.branches(np.arange(200), drop="Direction_Z")
    path = _write_tree(tmp_path / "nodir.root", {"PhaseSpace": b})
    with pytest.raises(TrackSetError, match=r"nodir\.root:PhaseSpace: direction branches missing: expected PreDirection_X"):
        import_gate_phasespace(path, None)
    b = truth.branches(np.arange(200), drop="TrackID")
    path = _write_tree(tmp_path / "notrack.root", {"PhaseSpace": b})
    with pytest.raises(TrackSetError, match=r"notrack\.root:PhaseSpace: branch for the track missing: expected TrackID"):
        import_gate_phasespace(path, None)


# ------------------------------------------------------------------ GATE 10 as written: no ParentID, no PDGCode
def test_gate10_without_parent_and_particle_branches(tmp_path: Path, truth: Truth) -> None:
    """The protonct attribute set on many planes: a proton filter instead of a particle branch, no ParentID.

    The primary is TrackID 1; a secondary's planes before its first one come from the primary, so the
    NONEL events (primary on planes 0..8, secondary from 9) are complete; the CHAIN event (1 on 0..4,
    an unrecorded intermediate on 5..8) is dropped with a warning naming the first missing plane.
    """
    c = truth.cols
    protons = np.flatnonzero(c["pdg"] == 2212)
    b = truth.branches(protons, pos="Position", direction="Direction")
    del b["ParentID"], b["PDGCode"]
    b = {"RunID": np.zeros(protons.size, np.int32), **b, "LocalTime": np.zeros(protons.size)}
    path = _write_tree(tmp_path / "PhaseSpace.root", {"PhaseSpace": b})
    with pytest.warns(GateImportWarning, match=r"dropped 1 of 36 exiting protons .*first missing: plane 5 \(w = -50 mm"):
        ts = import_gate_phasespace(path, None, energy_MeV=200.0)
    kept = np.array([i for i in truth.kept if i != CHAIN])
    # the low-energy secondary (TrackID 2) and the backward one on the exit plane are not chosen: same truth
    _check_against_truth(ts, truth, atol=2e-5, kept=kept)
    assert ts.meta.extra["tracks_filled_from_primary"] == len(NONEL)
    assert any("no ParentID: the primary is TrackID 1" in n for n in ts.meta.extra["notes"])
    np.testing.assert_array_equal(ts.run_id, 0)


def test_stray_depths_are_dropped_with_a_warning(tmp_path: Path, truth: Truth) -> None:
    every = np.arange(truth.cols["event"].size)
    b = truth.branches(every)
    extra = truth.branches(np.flatnonzero(truth.cols["plane"] == 3)[:2])
    extra["PrePosition_Z"][:] = 37.5  # two entries between the planes (a plane-volume boundary, say)
    merged = {k: np.concatenate([b[k], extra[k]]) for k in b}
    path = _write_tree(tmp_path / "stray.root", {"PhaseSpace": merged})
    with pytest.warns(GateImportWarning, match=r"ignored 2 proton entries at 1 stray depth\(s\).*w = 37\.5 mm \(2\)"):
        ts = import_gate_phasespace(path, None, energy_MeV=200.0, min_plane_fraction=0.1)
    _check_against_truth(ts, truth, atol=2e-5)


# ------------------------------------------------------------------ GATE 9 PhaseSpace tree
def test_gate9_float32_tree_with_pdg_and_nuclear_flags(tmp_path: Path, truth: Truth) -> None:
    """GATE 9 names and dtypes (float32 Ekine, X, dX ..., int64 PDGCode, int32 NuclearProcess):
    a primary flagged hadElastic (1) gets code 1, one flagged inelastic (2) code 2."""
    every = np.arange(truth.cols["event"].size)
    b = truth.branches(every, pos="", direction="d", float_t=np.float32)
    b["Ekine"] = b.pop("KineticEnergy")
    b["PDGCode"] = b["PDGCode"].astype(np.int64)  # GATE 9 writes a long
    b["RunID"] = np.zeros(every.size, np.int32)
    elastic, inelastic = 20, 21  # kept events whose primary exits
    nuc = np.zeros(every.size, np.int32)
    ev = truth.cols["event"]
    nuc[(ev == truth.event_ids[elastic]) & (truth.cols["plane"] >= 11)] = 1
    nuc[(ev == truth.event_ids[inelastic]) & (truth.cols["plane"] >= 15)] = 2
    b["NuclearProcess"], b["Order"] = nuc, (nuc > 0).astype(np.int32)
    b["CreatorProcess"] = np.where(truth.cols["parent"] == 0, 0, 2).astype(np.int32)
    path = _write_tree(tmp_path / "gate9.root", {"PhaseSpace": b})
    ts = import_gate_phasespace(path, None, energy_MeV=200.0)
    k = truth.kept
    np.testing.assert_allclose(ts.x_mm, truth.x[k], atol=2e-4)
    np.testing.assert_allclose(ts.theta_out_rad, truth.th[k, -1], atol=2e-4)
    expected = np.where(np.isin(k, [*NONEL, CHAIN, inelastic]), NUCLEAR_NONELASTIC,
                        np.where(k == elastic, NUCLEAR_ELASTIC, NUCLEAR_NONE))
    np.testing.assert_array_equal(ts.nuclear, expected)
    assert ts.meta.extra["branches"]["nuclear"] == "NuclearProcess"


def test_truncated_root_file(one_tree: Path) -> None:
    data = one_tree.read_bytes()
    bad = one_tree.with_name("cut.root")
    bad.write_bytes(data[: int(len(data) * 0.6)])
    with pytest.raises(TrackSetError, match=r"cut\.root.*truncated"):
        import_gate_phasespace(bad, None)


def test_text_file_named_root(tmp_path: Path) -> None:
    bad = tmp_path / "notes.root"
    bad.write_text("EventID TrackID\n1 1\n")
    with pytest.raises(TrackSetError, match=r"notes\.root: not a readable ROOT file"):
        import_gate_phasespace(bad, None)


def test_nan_value(tmp_path: Path, truth: Truth) -> None:
    b = truth.branches(np.arange(truth.cols["event"].size))
    b["KineticEnergy"][5] = np.nan
    path = _write_tree(tmp_path / "nan.root", {"PhaseSpace": b})
    with pytest.raises(TrackSetError, match="branch KineticEnergy contains NaN"):
        import_gate_phasespace(path, None)


def test_no_proton_reaches_the_exit(tmp_path: Path, truth: Truth) -> None:
    c = truth.cols
    sel = np.flatnonzero((c["plane"] < P_IN - 1) | (c["pdg"] != 2212))
    path = _write_tree(tmp_path / "stopped.root", {"PhaseSpace": truth.branches(sel)})
    with pytest.raises(TrackSetError, match=r"no proton reaches the last plane going forward along the beam axis \+z \(plane 20 \(w = 100 mm"):
        import_gate_phasespace(path, None, energy_MeV=200.0)


def test_wrong_tree_name(one_tree: Path) -> None:
    with pytest.raises(TrackSetError, match="no tree named 'Hits'"):
        import_gate_phasespace(one_tree, None, tree="Hits")
