"""GATE 9 PhaseSpace trees (the version the study used), as RTKConsortium/PCT's GATE 9 macros write them.

Beam along -X with ``enableXPosition false`` and ``enableParticleName false``, float32 values, int32
ids; optional ``PDGCode`` (long), nuclear flags, the volume frame.  Truth from ``tests/gatefiles.py``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gatefiles import gate9_trees, make_scan, write_root
from ppnn.cli.main import main
from ppnn.core.errors import TrackSetError
from ppnn.io.gate import import_gate_phasespace
from ppnn.io.trackset import NUCLEAR_ELASTIC, NUCLEAR_NONE, NUCLEAR_NONELASTIC

F32 = 2e-5  # mm: float32 positions (and float32 in the ROOT file)


@pytest.fixture(scope="module")
def scan():
    return make_scan(runs=2, per_run=300, seed=9)


def _write(tmp_path: Path, scan, **kw) -> list[Path]:
    b_in, b_out = gate9_trees(scan, **kw)
    return [write_root(tmp_path / "phsp_in.root", {"PhaseSpace": b_in}),
            write_root(tmp_path / "phsp_out.root", {"PhaseSpace": b_out})]


def _check(ts, scan) -> None:
    k = scan.kept
    assert ts.n_tracks == k.size
    np.testing.assert_allclose(ts.z_mm, [0.0, 220.0], atol=1e-4)
    np.testing.assert_allclose(ts.x_mm[:, 0], scan.u_in[k], atol=F32)
    np.testing.assert_allclose(ts.x_mm[:, 1], scan.u_out[k], atol=F32)
    np.testing.assert_allclose(ts.y_mm[:, 1], scan.v_out[k], atol=F32)
    np.testing.assert_allclose(ts.theta_out_rad, np.arctan(scan.d_out[k, 0] / scan.d_out[k, 2]), atol=1e-6)
    np.testing.assert_allclose(ts.phi_in_rad, np.arctan(scan.d_in[k, 1] / scan.d_in[k, 2]), atol=1e-6)
    np.testing.assert_allclose(ts.energy_out_MeV, scan.e_out[k], rtol=1e-6)
    np.testing.assert_array_equal(ts.run_id, scan.run[k])


def test_pct_gate9_macro_beam_along_minus_x_without_x(tmp_path: Path, scan) -> None:
    """No X branch: the planes are placed by --plane-z-mm (world x of each tree: +110 in, -110 out);
    electrons, neutrons and deuterons are told from protons by AtomicNumber and Mass."""
    files = _write(tmp_path, scan)
    with pytest.raises(TrackSetError, match=r"phsp_in\.root:PhaseSpace: no position along the beam axis -x "
                                            r"\(x branch missing, e\.g\. GATE 9 enableXPosition false\): give --plane-z-mm"):
        import_gate_phasespace(files, None)
    ts = import_gate_phasespace(files, None, plane_z_mm=[110.0, -110.0])
    _check(ts, scan)
    assert ts.meta.extra["beam_axis"] == "-x" and ts.meta.extra["branches"]["particle"] == "AtomicNumber+Mass"
    np.testing.assert_array_equal(ts.nuclear, np.where(scan.secondary[scan.kept], NUCLEAR_NONELASTIC, NUCLEAR_NONE))
    with pytest.raises(TrackSetError, match=r"--plane-z-mm gives 1 position\(s\) for 2 plane tree\(s\)"):
        import_gate_phasespace(files, None, plane_z_mm=[110.0])


@pytest.mark.parametrize("flags", [{"x_position": True, "particle_name": True}, {"x_position": True, "pdg": True}])
def test_gate9_world_frame_with_particle_branches(tmp_path: Path, scan, flags: dict) -> None:
    files = _write(tmp_path, scan, **flags)
    ts = import_gate_phasespace(files, None)
    _check(ts, scan)
    assert ts.meta.extra["position_point"] == "pre-step"
    assert ts.meta.extra["recorded_planes_w_mm"] == pytest.approx([-110.0 - 0.5e-6, 110.0 - 0.5e-6], abs=1e-4)


def test_gate9_nuclear_flags(tmp_path: Path, scan) -> None:
    """enableNuclearFlag: a primary whose NuclearProcess is 1 (hadElastic) gets code 1, 2 gets code 2,
    a secondary code 2."""
    rng = np.random.default_rng(1)
    flag = rng.choice([0, 1, 2], size=scan.run.size, p=[0.8, 0.15, 0.05])
    files = _write(tmp_path, scan, x_position=True, nuclear=flag)
    ts = import_gate_phasespace(files, None)
    k = scan.kept
    expected = np.where(scan.secondary[k] | (flag[k] == 2), NUCLEAR_NONELASTIC,
                        np.where(flag[k] == 1, NUCLEAR_ELASTIC, NUCLEAR_NONE))
    np.testing.assert_array_equal(ts.nuclear, expected)
    assert (ts.nuclear == NUCLEAR_ELASTIC).sum() > 20


def test_volume_frame(tmp_path: Path, scan, capsys) -> None:
    """useVolumeFrame: every tree records the same local depth; refused with a hint, then placed."""
    files = _write(tmp_path, scan, x_position=True, volume_frame=True)
    with pytest.raises(TrackSetError, match=r"all 2 trees record the same depth .*useVolumeFrame.*--plane-z-mm"):
        import_gate_phasespace(files, None)
    ts = import_gate_phasespace(files, None, plane_z_mm=(110.0, -110.0))
    _check(ts, scan)
    rc = main(["import-gate", "--root", *map(str, files), "--out", str(tmp_path / "v.h5")])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "useVolumeFrame" in err
    rc = main(["import-gate", "--root", *map(str, files), "--plane-z-mm", "110", "-110", "--beam-axis=-x",
               "--out", str(tmp_path / "v.h5")])
    assert rc == 0 and "note: planes placed by --plane-z-mm" in capsys.readouterr().err
