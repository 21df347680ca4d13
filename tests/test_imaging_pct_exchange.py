"""PCT pair files (ppnn.io.pct_pairs, ppnn.imaging.pct_exchange, ``ppnn export-pct`` / ``import-pct``):
real MetaImage files written and read back by ITK, the round trip, WEPL files, malformed files."""

from __future__ import annotations

import h5py
import itk
import numpy as np
import pytest

from ppnn import __version__
from ppnn.cli.main import main
from ppnn.imaging.pct_exchange import PCTImportOptions, export_pct, import_pct
from ppnn.imaging.wepl import wepl_mm
from ppnn.io.pct_pairs import PairFileError, read_pair_file, write_pair_file
from ppnn.io.trackset import TrackSet, TrackSetMeta, read_trackset, write_trackset


def _tracks(n: int = 600, runs: int = 3, seed: int = 4) -> TrackSet:
    rng = np.random.default_rng(seed)
    z = np.array([0.0, 100.0, 200.0])
    x = rng.normal(0.0, 20.0, (n, 3)).astype(np.float32)
    y = rng.normal(0.0, 10.0, (n, 3)).astype(np.float32)
    ang = rng.normal(0.0, 0.05, (4, n)).astype(np.float32)
    meta = TrackSetMeta(phantom={"name": "water", "thickness_mm": 200.0}, energy_MeV=200.0, physics="full",
                        seed=seed, protons_simulated=n, software_version=__version__, source="synthetic")
    return TrackSet(z_mm=z, x_mm=x, y_mm=y, theta_in_rad=ang[0], theta_out_rad=ang[1], phi_in_rad=ang[2],
                    phi_out_rad=ang[3], energy_in_MeV=np.full(n, 200.0, np.float32),
                    energy_out_MeV=rng.uniform(90.0, 130.0, n).astype(np.float32),
                    nuclear=rng.choice([0, 2], n, p=[0.9, 0.1]).astype(np.int8), meta=meta,
                    run_id=np.sort(rng.integers(0, runs, n)).astype(np.int32))


@pytest.fixture()
def trackfile(tmp_path):
    ts = _tracks()
    return ts, write_trackset(tmp_path / "t.h5", ts)


def test_export_writes_one_pct_file_per_run_that_itk_reads_back(trackfile, tmp_path):
    ts, path = trackfile
    files = export_pct(path, tmp_path / "pairs.mhd")
    assert [f.name for f in files] == ["pairs0000.mhd", "pairs0001.mhd", "pairs0002.mhd"]
    assert (tmp_path / "pairs0001.raw").stat().st_size == 12 * 5 * int((ts.run_id == 1).sum())
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary left behind
    image = itk.imread(str(files[1]))
    assert itk.template(image)[1] == (itk.Vector[itk.F, 3], 2)
    a = itk.array_view_from_image(image)
    sel = ts.run_id == 1
    assert a.shape == (int(sel.sum()), 5, 3)
    np.testing.assert_array_equal(a[:, 0, 0], ts.x_mm[sel, 0])
    np.testing.assert_array_equal(a[:, 1, 1], ts.y_mm[sel, -1])
    assert set(a[:, 0, 2].tolist()) == {-100.0} and set(a[:, 1, 2].tolist()) == {100.0}
    # directions: unit vectors whose projected slopes are tan(theta), tan(phi)
    np.testing.assert_allclose(np.linalg.norm(a[:, 2], axis=1), 1.0, atol=2e-7)
    np.testing.assert_allclose(a[:, 3, 0] / a[:, 3, 2], np.tan(ts.theta_out_rad[sel].astype(np.float64)), atol=3e-7)
    np.testing.assert_array_equal(a[:, 4, 0], ts.energy_in_MeV[sel])
    np.testing.assert_array_equal(a[:, 4, 1], ts.energy_out_MeV[sel])
    np.testing.assert_array_equal(a[:, 4, 2], np.where(ts.nuclear[sel] == 2, 2.0, 1.0))


def test_round_trip_is_exact_but_for_float32_directions(trackfile, tmp_path):
    ts, path = trackfile
    files = export_pct(path, tmp_path / "pairs.mhd", w_entrance_mm=-110.0)
    back = import_pct(files[::-1], tmp_path / "back.h5", PCTImportOptions(angle_step_deg=0.5))
    assert back.meta.interior_truth is False and back.n_planes == 2
    np.testing.assert_array_equal(back.z_mm, [0.0, 200.0])
    for f in ("energy_in_MeV", "energy_out_MeV", "nuclear", "run_id"):
        np.testing.assert_array_equal(getattr(back, f), getattr(ts, f), err_msg=f)
    np.testing.assert_array_equal(back.x_mm, ts.x_mm[:, [0, -1]])
    np.testing.assert_array_equal(back.y_mm, ts.y_mm[:, [0, -1]])
    for f in ("theta_in_rad", "theta_out_rad", "phi_in_rad", "phi_out_rad"):
        ulps = np.abs(getattr(back, f) - getattr(ts, f)) / np.spacing(np.abs(getattr(ts, f)))
        assert ulps.max() <= 4, f
    np.testing.assert_allclose(back.angle_rad, np.deg2rad(0.5 * ts.run_id), rtol=1e-6)
    assert back.meta.extra["planes_w_mm"] == [-110.0, 90.0]
    again = read_trackset(tmp_path / "back.h5")
    np.testing.assert_array_equal(again.run_id, ts.run_id)
    # and once more: pairs -> tracks -> pairs gives the same positions and energies, byte for byte
    files2 = export_pct(tmp_path / "back.h5", tmp_path / "again.mhd", w_entrance_mm=-110.0)
    for f1, f2 in zip(files, files2, strict=True):
        a1, a2 = read_pair_file(f1), read_pair_file(f2)
        np.testing.assert_array_equal(a1[:, [0, 1, 4]], a2[:, [0, 1, 4]])


def test_wepl_pairs_need_the_beam_energy_and_give_back_the_wepl(trackfile, tmp_path):
    ts, path = trackfile
    files = export_pct(path, tmp_path / "w.mhd", wepl=True)
    a = read_pair_file(files[0])
    sel = ts.run_id == 0
    assert np.all(a[:, 4, 0] == 0)
    np.testing.assert_allclose(a[:, 4, 1], wepl_mm(ts.energy_in_MeV[sel], ts.energy_out_MeV[sel]), rtol=1e-6)
    with pytest.raises(PairFileError, match="carry WEPL.*--energy-MeV"):
        import_pct(files)
    back = import_pct(files, options=PCTImportOptions(energy_MeV=200.0))
    assert back.meta.extra["measurement"] == "wepl"
    np.testing.assert_allclose(wepl_mm(back.energy_in_MeV, back.energy_out_MeV), wepl_mm(ts.energy_in_MeV,
                               ts.energy_out_MeV), atol=0.02)


def test_imported_pairs_reconstruct_with_an_estimator(trackfile, tmp_path, capsys):
    _, path = trackfile
    assert main(["export-pct", "--tracks", str(path), "--out", str(tmp_path / "p.mhd")]) == 0
    files = sorted(str(p) for p in tmp_path.glob("p*.mhd"))
    assert main(["import-pct", *files, "--out", str(tmp_path / "imp.h5")]) == 0
    assert "600 tracks from 3 run(s) (0..2)" in capsys.readouterr().out
    assert main(["reconstruct", "--tracks", str(tmp_path / "imp.h5"), "--method", "mlp", "--depth-step-mm", "10",
                 "--out", str(tmp_path / "paths.h5"), "--no-progress"]) == 0
    with h5py.File(tmp_path / "paths.h5") as f:
        x = f["x_pred_mm"][()]
    assert x.shape == (600, 21)


def _write_image(path, array, ttype):
    itk.imwrite(itk.GetImageFromArray(np.ascontiguousarray(array, dtype=np.float32), ttype=ttype), str(path))


@pytest.mark.parametrize("case, message", [
    ("scalar", "pixel type"),
    ("four", "4 columns; a pair file has 5"),
    ("text", "ITK cannot read"),
    ("noname", "cannot tell the run"),
    ("backward", "does not point along \\+w"),
    ("truncated", "data not read completely"),
])
def test_malformed_pair_files_are_one_line_and_exit_2(tmp_path, capsys, case, message):
    good = np.zeros((4, 5, 3), np.float32)
    good[:, 0, 2], good[:, 1, 2], good[:, 2, 2], good[:, 3, 2], good[:, 4, :2] = -100, 100, 1, 1, (200, 120)
    p = tmp_path / "pairs0000.mhd"
    if case == "scalar":
        _write_image(p, np.zeros((4, 5)), itk.Image[itk.F, 2])
    elif case == "four":
        _write_image(p, good[:, :4], itk.Image[itk.Vector[itk.F, 3], 2])
    elif case == "text":
        p.write_text("not a MetaImage\n")
    elif case == "noname":
        p = tmp_path / "pairs.mhd"
        write_pair_file(p, good)
    elif case == "truncated":  # the .raw cut short: ITK's own complaint comes back inside our one line
        write_pair_file(p, good)
        raw = p.with_suffix(".raw")
        raw.write_bytes(raw.read_bytes()[:100])
    else:
        good[1, 3, 2] = -1.0
        write_pair_file(p, good)
    assert main(["import-pct", str(p), "--out", str(tmp_path / "x.h5")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("ppnn import-pct: error:")
    assert __import__("re").search(message, err), err
    assert not (tmp_path / "x.h5").exists()


def test_no_runs_and_a_repeated_run_are_refused(tmp_path):
    with pytest.raises(PairFileError, match="no runs"):
        import_pct([])
    a = np.zeros((2, 5, 3), np.float32)
    a[:, 0, 2], a[:, 1, 2], a[:, 2:4, 2], a[:, 4, :2] = -1, 1, 1, (200, 190)
    write_pair_file(tmp_path / "a7.mhd", a)
    write_pair_file(tmp_path / "b007.mhd", a)
    with pytest.raises(PairFileError, match="run 7 is also"):
        import_pct([tmp_path / "a7.mhd", tmp_path / "b007.mhd"])
