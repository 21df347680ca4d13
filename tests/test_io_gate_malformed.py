"""GATE files that used to import silently wrong, or with a misleading message: each is refused in
one line (exit status 2 from the CLI) naming the problem."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gatefiles import gate10_protonct_trees, make_scan, write_protonct, write_root
from ppnn.cli.main import main
from ppnn.core.errors import TrackSetError
from ppnn.io.gate import import_gate_phasespace


@pytest.fixture(scope="module")
def scan():
    return make_scan(runs=4, per_run=500, seed=11)


def _files(tmp_path: Path, b_in: dict, b_out: dict) -> list[Path]:
    return [write_root(tmp_path / "PhaseSpaceIn.root", {"PhaseSpaceIn": b_in}),
            write_root(tmp_path / "PhaseSpaceOut.root", {"PhaseSpaceOut": b_out})]


def _refused(files: list[Path], pattern: str, capsys, tmp_path: Path, *extra: str) -> None:
    """Refused by the library with ``pattern``, and by the CLI with exit 2 and one stderr line, no file."""
    out = tmp_path / "never.h5"
    with pytest.raises(TrackSetError, match=pattern):
        import_gate_phasespace(files, None, **_kw(extra))
    rc = main(["import-gate", "--root", *map(str, files), *extra, "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert err.count("\n") == 1 and err.startswith("ppnn import-gate: error: "), err
    assert not out.exists() and not list(tmp_path.glob(".never.h5*"))


def _kw(extra: tuple[str, ...]) -> dict:
    kw: dict = {}
    if "--runs" in extra:
        a, b = extra[extra.index("--runs") + 1].split(":")
        kw["runs"] = (int(a), int(b))
    if "--angle-step-deg" in extra:
        kw["angle_step_deg"] = float(extra[extra.index("--angle-step-deg") + 1])
    return kw


def test_empty_exit_plane_tree(tmp_path: Path, scan, capsys) -> None:
    """Used to make the previous plane the exit silently."""
    b_in, b_out = gate10_protonct_trees(scan)
    empty = {k: v[:0] for k, v in b_out.items()}
    _refused(_files(tmp_path, b_in, empty), r"PhaseSpaceOut\.root:PhaseSpaceOut: the tree is empty \(0 entries\)",
             capsys, tmp_path)


def test_plane_files_from_two_jobs(tmp_path: Path, scan, capsys) -> None:
    """Entrance plane of one job, exit plane of another (same runs and event numbers): used to give
    garbage pairs.  A fan beam tells: the exit positions no longer follow from the entrance."""
    other = make_scan(runs=4, per_run=500, seed=12)
    b_in, b_out = gate10_protonct_trees(scan, out_of=other)
    _refused(_files(tmp_path, b_in, b_out), r"plane 1 \(w = 110 mm, .*PhaseSpaceOut\): positions do not follow from "
             r"the entrance \(correlation -?0\.\d\d over \d+ primaries.*different jobs", capsys, tmp_path)


def test_two_jobs_pencil_beam_told_by_global_time(tmp_path: Path, capsys) -> None:
    """A pencil beam gives no position correlation to test; global event times do."""
    a = make_scan(runs=2, per_run=400, seed=1, fan=False, event_times=True)
    b = make_scan(runs=2, per_run=400, seed=2, fan=False, event_times=True)
    b_in, b_out = gate10_protonct_trees(a, out_of=b, time="PreGlobalTime")
    _refused(_files(tmp_path, b_in, b_out), r"time runs backwards between plane 0 .* and plane 1 .* for \d+ % of "
             r"the protons \(PreGlobalTime\): plane files from different jobs", capsys, tmp_path)
    ok_in, ok_out = gate10_protonct_trees(a, time="PreGlobalTime")  # the right pair imports
    assert import_gate_phasespace(_files(tmp_path, ok_in, ok_out), None).n_tracks == a.kept.size


def test_runs_written_without_run_id(tmp_path: Path, scan, capsys) -> None:
    """Four runs without RunID: events 0..499 four times; used to pair across runs into far fewer tracks
    than the truth's."""
    b_in, b_out = gate10_protonct_trees(scan)
    for b in (b_in, b_out):
        del b["RunID"]
    _refused(_files(tmp_path, b_in, b_out), r"plane 0 \(w = -110 mm, .*PhaseSpaceIn\): 500 of \d+ \(EventID, TrackID\) "
             r"have several entries: runs written without RunID", capsys, tmp_path)


def test_the_same_plane_file_twice(tmp_path: Path, scan, capsys) -> None:
    fin, fout = write_protonct(tmp_path, scan)
    copy = tmp_path / "PhaseSpaceIn_job2.root"
    copy.write_bytes(fin.read_bytes())
    _refused([fin, copy, fout], r"\(RunID, EventID, TrackID\) have several entries: files of several jobs", capsys,
             tmp_path)


def test_disagreeing_event_ranges(tmp_path: Path, scan, capsys) -> None:
    b_in, b_out = gate10_protonct_trees(scan)
    shifted = dict(b_out, EventID=(b_out["EventID"] + 500).astype(np.int32))
    _refused(_files(tmp_path, b_in, shifted), r"the planes disagree on the events: \d+ of \d+ events with a proton on "
             r"plane 1 .*\(events 500\.\.999 \(runs 0\.\.3\)\) have no entry on plane 0 .*\(events 0\.\.499", capsys,
             tmp_path)
    cut = {k: v[b_out["EventID"] < 250] for k, v in b_out.items()}  # an exit file cut in the middle of each run
    _refused(_files(tmp_path, b_in, cut), r"the planes disagree on the event range: \d+ of 2000 events on plane 0 .* "
             r"lie outside the range of plane 1", capsys, tmp_path)


def test_run_id_in_one_file_only(tmp_path: Path, scan, capsys) -> None:
    b_in, b_out = gate10_protonct_trees(scan)
    del b_out["RunID"]
    _refused(_files(tmp_path, b_in, b_out), r"PhaseSpaceIn has a RunID branch but .*PhaseSpaceOut has none", capsys,
             tmp_path)


def test_run_options_need_run_id(tmp_path: Path, scan, capsys) -> None:
    b_in, b_out = gate10_protonct_trees(scan)
    for b in (b_in, b_out):
        del b["RunID"]
    files = _files(tmp_path, b_in, b_out)
    _refused(files, r"PhaseSpaceIn: a run selection was given but the tree has no RunID branch", capsys, tmp_path,
             "--runs", "0:2")


def test_angles_need_run_id(tmp_path: Path, capsys) -> None:
    single = make_scan(runs=1, per_run=300, seed=4)
    b_in, b_out = gate10_protonct_trees(single)
    for b in (b_in, b_out):
        del b["RunID"]
    files = _files(tmp_path, b_in, b_out)
    assert import_gate_phasespace(files, None).run_id is None
    _refused(files, r"projection angles were given but the phase space has no RunID", capsys, tmp_path,
             "--angle-step-deg", "0.5")


def test_damaged_files_give_one_line(tmp_path: Path, scan, capsys) -> None:
    """uproot's multi-line messages are flattened."""
    fin, fout = write_protonct(tmp_path, scan)
    cut = tmp_path / "cut.root"
    cut.write_bytes(fout.read_bytes()[: int(fout.stat().st_size * 0.5)])
    with pytest.raises(TrackSetError) as info:
        import_gate_phasespace([fin, cut], None)
    assert "\n" not in str(info.value) and "cut.root" in str(info.value)
    _refused([fin, cut], r"cut\.root.*(truncated|damaged)", capsys, tmp_path)
    b_in, b_out = gate10_protonct_trees(scan)
    b_out["Direction_Z"][3] = np.nan
    _refused(_files(tmp_path, b_in, b_out), r"PhaseSpaceOut: branch Direction_Z contains NaN or inf", capsys, tmp_path)


def test_bad_option_values(tmp_path: Path, scan, capsys) -> None:
    fin, fout = write_protonct(tmp_path, scan)
    for extra, msg in ((["--runs", "3:1"], "--runs 3:1: need 0 <= FIRST < STOP"),
                       (["--runs", "x"], "--runs must be FIRST:STOP"),
                       (["--run", "-1"], "--run must be >= 0"),
                       (["--angles", str(tmp_path / "none.txt")], "none.txt: no such file"),
                       (["--plane-spacing-mm", "0"], "plane_spacing_mm must be a number > 0")):
        assert main(["import-gate", "--root", str(fin), str(fout), *extra, "--out", str(tmp_path / "o.h5")]) == 2
        err = capsys.readouterr().err
        assert msg in err and err.count("\n") == 1, err


def test_two_jobs_told_by_energy(tmp_path: Path, capsys) -> None:
    """Pencil beams, no times: an exit plane whose protons are faster than at the entrance."""
    a = make_scan(runs=1, per_run=400, seed=1, fan=False, energy_MeV=120.0)
    b = make_scan(runs=1, per_run=400, seed=2, fan=False)
    b_in, b_out = gate10_protonct_trees(a, out_of=b)
    for d in (b_in, b_out):
        del d["LocalTime"]
    _refused(_files(tmp_path, b_in, b_out), r"\d+ % of the protons gain energy between plane 0 .* and plane 1", capsys,
             tmp_path)
