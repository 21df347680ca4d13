"""Every CLI command, given a bad path, prints one line naming it, exits 2 and touches nothing.

Each case runs ``ppnn.cli.main.main([...])`` in-process with one bad value in one
option (every other option good) inside a folder of known files, and checks: exit
status 2, nothing on stdout, exactly one line on stderr that starts with
``ppnn <command>: error:``, names the bad path and the problem, and the folder is
byte-for-byte what it was (an existing output file unchanged, no partial file).

"Unreadable" and "not writable" are real: the tests run as root, who reads a
``chmod 000`` file thanks to CAP_DAC_OVERRIDE, so those cases drop
CAP_DAC_OVERRIDE and CAP_DAC_READ_SEARCH from the calling thread's effective
capabilities (``capset``; they stay permitted and are raised again afterwards),
after which the kernel refuses the open exactly as it would for any user.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import hashlib
import json
import os
import shutil
import stat
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import h5py
import numpy as np
import pytest
import uproot

from ppnn.cli.main import COMMANDS, main
from ppnn.io.paths_file import create_paths_datasets
from ppnn.io.pct_pairs import write_pair_file
from ppnn.io.trackset import write_trackset
from ppnn.sim.synthetic import make_synthetic_trackset

ROOT = Path(__file__).resolve().parents[1]
SHIPPED_FULL = ROOT / "ppnn" / "models" / "ppnn-water200-full"

# ----------------------------------------------------------------------------- capabilities
_CAP_VERSION_3 = 0x20080522  # _LINUX_CAPABILITY_VERSION_3, linux/capability.h
_CAP_DAC_OVERRIDE = 1  # linux/capability.h
_CAP_DAC_READ_SEARCH = 2  # linux/capability.h


class _CapHeader(ctypes.Structure):
    _fields_ = [("version", ctypes.c_uint32), ("pid", ctypes.c_int)]


class _CapData(ctypes.Structure):
    _fields_ = [("effective", ctypes.c_uint32), ("permitted", ctypes.c_uint32),
                ("inheritable", ctypes.c_uint32)]


@contextlib.contextmanager
def _permissions_enforced(probe: Path) -> Iterator[None]:
    """File permissions apply to this thread inside the block (root: DAC capabilities dropped).

    Skips the test when they cannot be enforced (root on a system without ``capset``).
    ``probe`` is a ``chmod 000`` file that must then be unreadable.
    """
    if os.geteuid() != 0:
        yield
        return
    libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True) if sys.platform == "linux" else None
    if libc is None or not hasattr(libc, "capset"):
        pytest.skip("running as root without capset(2): a chmod 000 file stays readable")
    data = (_CapData * 2)()
    if libc.capget(ctypes.byref(_CapHeader(_CAP_VERSION_3, 0)), data) != 0:
        pytest.skip("capget(2) failed: cannot drop CAP_DAC_OVERRIDE")
    saved = data[0].effective
    data[0].effective &= ~((1 << _CAP_DAC_OVERRIDE) | (1 << _CAP_DAC_READ_SEARCH))
    if libc.capset(ctypes.byref(_CapHeader(_CAP_VERSION_3, 0)), data) != 0:
        pytest.skip("capset(2) failed: cannot drop CAP_DAC_OVERRIDE")
    try:
        try:
            probe.read_bytes()
        except PermissionError:
            pass
        else:
            pytest.skip("file permissions are not enforced for this process")
        yield
    finally:
        data[0].effective = saved
        assert libc.capset(ctypes.byref(_CapHeader(_CAP_VERSION_3, 0)), data) == 0


# ----------------------------------------------------------------------------- files
@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    """Good and bad files in one folder (module scope: built once, checked unchanged per case)."""
    d = tmp_path_factory.mktemp("cli_errors")
    ts = make_synthetic_trackset(200, n_planes=21, seed=5)
    f = {"dir": d}
    f["tracks"] = write_trackset(d / "tracks.h5", ts)
    with h5py.File(d / "paths.h5", "w") as h5:  # a ppnn-paths file: HDF5, the wrong kind for --tracks
        dx, dy = create_paths_datasets(h5, ts.z_mm, ts.n_tracks, np.float32, {"method": "slp"})
        dx[...] = ts.x_mm
        dy[...] = ts.y_mm
    f["paths"] = d / "paths.h5"
    raw = f["tracks"].read_bytes()
    f["truncated"] = d / "truncated.h5"
    f["truncated"].write_bytes(raw[: len(raw) // 2])
    f["notes"] = d / "notes.txt"
    f["notes"].write_text("this is not HDF5, JSON or ROOT\n")
    f["unreadable"] = d / "unreadable.h5"
    f["unreadable"].write_bytes(raw)
    f["unreadable"].chmod(0)
    f["adir"] = d / "adir"
    f["adir"].mkdir()
    f["afile"] = d / "afile"
    f["afile"].write_text("a plain file\n")
    f["ro"] = d / "ro"  # a folder nobody may write in
    f["ro"].mkdir()
    f["no_weights"] = d / "model_no_weights"
    f["no_weights"].mkdir()
    shutil.copy(SHIPPED_FULL / "meta.json", f["no_weights"] / "meta.json")
    f["coeffs"] = d / "coeffs.json"
    f["coeffs"].write_text(json.dumps({"a": [1.0, 2.0]}))
    f["pairs"] = d / "pairs0000.mhd"  # a real PCT pair file (two protons)
    pairs = np.zeros((2, 5, 3), np.float32)
    pairs[:, 0, 2], pairs[:, 1, 2], pairs[:, 2:4, 2], pairs[:, 4, :2] = -100.0, 100.0, 1.0, (200.0, 120.0)
    write_pair_file(f["pairs"], pairs)
    f["root"] = d / "run.root"
    with uproot.recreate(f["root"]) as rf:  # a real ROOT file (its content matters only past the checks)
        rf["PhaseSpace"] = {"KineticEnergy": np.linspace(1.0, 200.0, 2000)}
    raw_root = f["root"].read_bytes()
    (d / "truncated.root").write_bytes(raw_root[: len(raw_root) // 2])
    for ext in ("h5", "json", "md"):  # existing outputs that must stay byte-identical
        (d / f"previous.{ext}").write_bytes(f"previous output {ext}\n".encode())
    f["prev_dir"] = d / "previous_dir"
    f["prev_dir"].mkdir()
    (f["prev_dir"] / "keep.txt").write_text("kept\n")
    f["data_dir"] = d / "tracks_cache"
    f["data_dir"].mkdir()
    f["ro"].chmod(0o555)
    return f


def _snapshot(root: Path) -> dict[str, tuple]:
    """Every entry under ``root``: kind, mode and, for files, sha256 of the content."""
    out = {}
    for p in sorted(root.rglob("*")):
        st = p.lstat()
        digest = hashlib.sha256(p.read_bytes()).hexdigest() if stat.S_ISREG(st.st_mode) else None
        out[str(p.relative_to(root))] = (stat.S_IFMT(st.st_mode), stat.S_IMODE(st.st_mode), digest)
    return out


# ----------------------------------------------------------------------------- the cases
#: bad value name -> (path relative to the folder or an absolute marker, words the message must contain)
BAD: dict[str, tuple[str, tuple[str, ...]]] = {
    "missing": ("does_not_exist.h5", ("no such",)),
    "dir": ("adir", ("is a directory",)),
    "under_file": ("afile/inside.h5", ("afile is a file, not a directory",)),
    "unreadable": ("unreadable.h5", ("permission denied",)),
    "not_hdf5": ("notes.txt", ("not an HDF5 file",)),
    "truncated": ("truncated.h5", ("truncated",)),
    "paths_file": ("paths.h5", ("not a ppnn track-set file",)),
    "file": ("afile", ("is a file, expected a directory",)),
    "no_weights": ("model_no_weights", ("model.safetensors is missing",)),
    "not_json": ("notes.txt", ("not valid JSON",)),
    "not_root": ("tracks.h5", ("not a ROOT file",)),
    "truncated_root": ("truncated.root", ("truncated ROOT file",)),
    "missing_dir": ("no_such_dir", ("no such directory",)),
    "under_file_dir": ("afile/sub", ("afile is a file, not a directory",)),
    "out_under_file": ("afile/out.h5", ("afile is a file, not a directory",)),
    "out_not_writable": ("ro/out.h5", ("cannot write in", "permission denied")),
    "outdir_not_writable": ("ro/sub", ("cannot write in", "permission denied")),
}

#: kind of value an option takes -> the bad values tried for it
SLOT_BAD: dict[str, tuple[str, ...]] = {
    "tracks": ("missing", "dir", "under_file", "unreadable", "not_hdf5", "truncated", "paths_file"),
    "model": ("missing_dir", "file", "under_file_dir", "no_weights"),
    "json": ("missing", "dir", "unreadable", "not_json"),
    "root": ("missing", "dir", "unreadable", "not_root", "truncated_root"),
    "out_file": ("dir", "out_under_file", "out_not_writable"),
    "out_dir": ("file", "under_file_dir", "outdir_not_writable"),
    "in_dir": ("file", "under_file_dir"),  # report --model-dir: a missing folder only skips figures
    "pairs": ("missing", "dir", "unreadable"),
}

#: command -> (argv template with {slot} fields, {slot: kind}); good values are in GOOD
SPECS: dict[str, tuple[list[str], dict[str, str]]] = {
    "simulate": (["simulate", "--protons", "100", "--no-progress", "--out", "{out}"], {"out": "out_file"}),
    "validate-physics": (["validate-physics", "--protons", "1000", "--json", "{json}", "--write-docs", "{docs}"],
                         {"json": "out_file", "docs": "out_file"}),
    "import-gate": (["import-gate", "--root", "{root}", "--out", "{out}"], {"root": "root", "out": "out_file"}),
    "summary": (["summary", "{tracks}"], {"tracks": "tracks"}),
    "calibrate-mlp": (["calibrate-mlp", "--tracks", "{tracks}", "--out", "{out}"],
                      {"tracks": "tracks", "out": "out_file"}),
    "train": (["train", "--tracks", "{tracks}", "--out", "{outdir}", "--epochs", "1", "--quiet"],
              {"tracks": "tracks", "outdir": "out_dir"}),
    "train-segment": (["train-segment", "--out", "{outdir}", "--objects", "1", "--protons-per-object", "50",
                       "--epochs", "1", "--quiet"], {"outdir": "out_dir"}),
    "reconstruct": (["reconstruct", "--tracks", "{tracks}", "--method", "ppnn", "--model", "{model}",
                     "--mlp-coeffs", "{coeffs}", "--out", "{out}", "--no-progress"],
                    {"tracks": "tracks", "model": "model", "coeffs": "json", "out": "out_file"}),
    "evaluate": (["evaluate", "--tracks", "{tracks}", "--methods", "slp,ppnn", "--model", "{model}",
                  "--mlp-coeffs", "{coeffs}", "--json", "{out}", "--no-progress", "--n-boot", "2"],
                 {"tracks": "tracks", "model": "model", "coeffs": "json", "out": "out_file"}),
    "report": (["report", "--out", "{outdir}", "--data-dir", "{datadir}", "--model-dir", "{modeldir}",
                "--bench", "{coeffs}", "--quick", "--no-simulate", "--no-progress", "--formats", "none"],
               {"outdir": "out_dir", "datadir": "out_dir", "modeldir": "in_dir", "coeffs": "json"}),
    "bench": (["bench", "--json", "{out}", "--model", "{model}", "--tracks", "1000", "--repeats", "1",
               "--sim-protons", "0", "--methods", "slp"], {"out": "out_file", "model": "model"}),
    "scan": (["scan", "--tracks", "{tracks}", "--method", "ppnn", "--model", "{model}", "--mlp-coeffs", "{coeffs}",
              "--out", "{outdir}", "--workers", "1", "--no-progress"],
             {"tracks": "tracks", "model": "model", "coeffs": "json", "outdir": "out_dir"}),
    # imaging: the paths are checked before anything is simulated
    "radiograph": (["radiograph", "--tracks", "{tracks}", "--model", "{model}", "--mha", "{mha}", "--out", "{out}",
                    "--no-progress"], {"tracks": "tracks", "model": "model", "mha": "out_file", "out": "out_file"}),
    "ct": (["ct", "--protons", "100", "--angles", "2", "--model", "{model}", "--mha", "{mha}", "--out", "{out}",
            "--no-progress"], {"model": "model", "mha": "out_file", "out": "out_file"}),
    "dose": (["dose", "--protons", "100", "--angles", "2", "--out", "{outdir}", "--no-progress"],
             {"outdir": "out_dir"}),
    "export-pct": (["export-pct", "--tracks", "{tracks}", "--out", "{out}"], {"tracks": "tracks", "out": "out_file"}),
    "import-pct": (["import-pct", "{pairs}", "--out", "{out}"], {"pairs": "pairs", "out": "out_file"}),
    # a variant of a command: "COMMAND --option" (the command is the first word)
    "ct --tracks": (["ct", "--tracks", "{tracks}", "--mlp-coeffs", "{coeffs}", "--model", "{model}", "--mha", "{mha}",
                     "--out", "{out}", "--no-progress"],
                    {"tracks": "tracks", "coeffs": "json", "model": "model", "mha": "out_file", "out": "out_file"}),
}


def _good(files: dict[str, Path], field: str, kind: str) -> str:
    d = files["dir"]
    return str({
        "tracks": files["tracks"], "model": SHIPPED_FULL, "json": files["coeffs"], "root": files["root"],
        "pairs": files["pairs"],
        "out_file": d / ("previous.md" if field == "docs" else "previous.json" if field == "json"
                         else "previous.h5"),
        "out_dir": files["data_dir"] if field == "datadir" else files["prev_dir"],
        "in_dir": ROOT / "ppnn" / "models",
    }[kind])


CASES = [pytest.param(cmd, field, bad, id=f"{cmd}-{field}-{bad}")
         for cmd, (_argv, slots) in SPECS.items() for field, kind in slots.items() for bad in SLOT_BAD[kind]]


def test_every_command_is_covered() -> None:
    assert {c.split()[0] for c in SPECS} == set(COMMANDS)


@pytest.mark.parametrize("cmd, field, bad", CASES)
def test_bad_path_one_line_exit_2_nothing_touched(files, capsys, cmd: str, field: str, bad: str) -> None:
    template, slots = SPECS[cmd]
    rel, words = BAD[bad]
    bad_path = files["dir"] / rel
    values = {f: (str(bad_path) if f == field else _good(files, f, k)) for f, k in slots.items()}
    argv = [a.format(**values) for a in template]
    before = _snapshot(files["dir"])
    enforce = bad in ("unreadable", "out_not_writable", "outdir_not_writable")
    capsys.readouterr()
    with _permissions_enforced(files["unreadable"]) if enforce else contextlib.nullcontext():
        rc = main(argv)
    out, err = capsys.readouterr()
    assert rc == 2, (argv, out, err)
    assert out == "", out
    lines = err.splitlines()
    assert len(lines) == 1, err
    line = lines[0]
    assert line.startswith(f"ppnn {cmd.split()[0]}: error:"), line
    assert str(bad_path) in line or str(files["dir"] / rel.split("/")[0]) in line, line
    for w in words:
        assert w in line, (w, line)
    assert _snapshot(files["dir"]) == before


# ----------------------------------------------------------------------------- the known failures
def test_report_out_under_a_file_was_a_traceback(files, capsys) -> None:
    """Regression: ``report --out FILE/sub`` ended in a NotADirectoryError traceback."""
    rc = main(["report", "--out", str(files["afile"] / "sub"), "--quick", "--no-simulate", "--no-progress",
               "--data-dir", str(files["data_dir"])])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "afile is a file, not a directory" in err


def test_reconstruct_out_under_a_file_was_a_traceback(files, capsys) -> None:
    """Regression: ``reconstruct --out FILE/p.h5`` ended in a FileExistsError traceback."""
    rc = main(["reconstruct", "--tracks", str(files["tracks"]), "--method", "slp",
               "--out", str(files["afile"] / "p.h5"), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "afile is a file, not a directory" in err


def test_summary_of_a_directory_was_multi_line(files, capsys) -> None:
    """Regression: ``summary DIR`` printed h5py's multi-line message."""
    rc = main(["summary", str(files["adir"])])
    err = capsys.readouterr().err
    assert rc == 2 and err == f"ppnn summary: error: {files['adir']}: is a directory, expected a file\n"


def test_good_paths_still_work(files, capsys, tmp_path) -> None:
    """The checks do not refuse good input: summary and reconstruct of the good file succeed."""
    assert main(["summary", str(files["tracks"])]) == 0
    assert "200 of" in capsys.readouterr().out
    out = tmp_path / "new" / "sub" / "p.h5"  # folders that do not exist yet are created
    assert main(["reconstruct", "--tracks", str(files["tracks"]), "--method", "slp", "--out", str(out),
                 "--no-progress"]) == 0
    with h5py.File(out, "r") as h5:
        assert h5.attrs["format"] == "ppnn-paths" and h5["x_pred_mm"].shape == (200, 21)


# ----------------------------------------------------------------------------- last resort
def test_main_flattens_an_unchecked_os_error(monkeypatch, capsys) -> None:
    """An OSError/h5py error no check caught is still one line (its newlines flattened), exit 2."""
    import ppnn.cli.summary_command as summary

    def boom(args):
        raise OSError("Unable to open file (file read failed: time = Mon\n, filename = 'x', errno = 21)")

    monkeypatch.setattr(summary, "run", boom)
    rc = main(["summary", "whatever.h5"])
    err = capsys.readouterr().err
    assert rc == 2
    assert err == "ppnn summary: error: Unable to open file (file read failed: time = Mon , filename = 'x', errno = 21)\n"


def test_main_names_the_file_of_an_os_error(monkeypatch, capsys) -> None:
    import ppnn.cli.summary_command as summary

    def boom(args):
        raise NotADirectoryError(20, "Not a directory", "f.txt/sub")

    monkeypatch.setattr(summary, "run", boom)
    assert main(["summary", "x.h5"]) == 2
    assert capsys.readouterr().err == "ppnn summary: error: f.txt/sub: Not a directory\n"


def test_console_entry_point_exit_status_and_one_line(files) -> None:
    """The real ``python -m ppnn`` process (one subprocess: the exit status must reach the shell)."""
    proc = subprocess.run([sys.executable, "-m", "ppnn", "summary", str(files["adir"])], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr == f"ppnn summary: error: {files['adir']}: is a directory, expected a file\n"


@pytest.mark.parametrize("command", COMMANDS)
def test_every_command_help_renders(command, capsys):
    """``ppnn COMMAND --help`` prints its usage and exits 0 (a literal '%' in a help text breaks argparse)."""
    with pytest.raises(SystemExit) as exc:
        main([command, "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: ") and f"ppnn {command} [-h]" in out and "--" in out
