"""The built wheel works on its own: installed outside the checkout, it finds its shipped models.

The wheel is built from a copy of the package's sources (``pip wheel --no-deps``, with this
interpreter's setuptools: nothing is downloaded) and installed with ``--no-deps --no-index``
into a fresh virtual environment without pip.  The dependencies (numpy, torch, h5py, ...)
come from this test's environment through a ``.pth`` line naming its site-packages; a plain
path line does not run the editable install's own ``.pth``, so the checkout's ``ppnn`` is not
importable there.  From a working directory outside the checkout, the installed
``python -m ppnn reconstruct --method ppnn`` picks a shipped model, and ``python -m ppnn report``
evaluates it and reads the models' training histories: every file comes from package data.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import h5py
import pytest

ROOT = Path(__file__).resolve().parents[1]
N_PROTONS = 2000  # primaries of the small simulated set (200 MeV, 200 mm water, 201 planes)
#: the files a wheel is built from (the app, tests, docs and data/ are not part of it)
SOURCES = ("pyproject.toml", "README.md", "requirements.txt", "requirements-test.txt", "ppnn")

pytestmark = pytest.mark.slow


def _run(cmd: list[str], cwd: Path, env: dict[str, str], timeout_s: float = 300.0) -> str:
    """Run ``cmd``; its stdout and stderr together, or a failure showing them."""
    p = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout_s)
    out = p.stdout + p.stderr
    assert p.returncode == 0, f"{' '.join(map(str, cmd))} failed ({p.returncode}):\n{out[-4000:]}"
    return out


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> tuple[Path, Path, dict[str, str]]:
    """(python of the fresh venv, a working directory outside the checkout, the environment).

    The fresh venv's python runs with ``-E`` (no ``PYTHON*`` variables): nothing but its own
    site-packages and the dependency line decide what it imports.
    """
    root = tmp_path_factory.mktemp("wheel")
    src = root / "src"
    src.mkdir()
    for name in SOURCES:
        p = ROOT / name
        if p.is_dir():
            shutil.copytree(p, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info"))
        elif p.is_file():
            shutil.copy2(p, src / name)
    env = {**os.environ, "NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "PIP_DISABLE_PIP_VERSION_CHECK": "1"}
    wheels = root / "wheels"
    _run([sys.executable, "-m", "pip", "wheel", str(src), "--no-deps", "--no-build-isolation", "--no-index",
          "-w", str(wheels)], root, env)
    (wheel,) = wheels.glob("ppnn-*.whl")
    venv = root / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", str(venv)], root, env)
    py = venv / "bin" / "python"
    site = Path(_run([str(py), "-E", "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], root, env)
                .strip().splitlines()[-1])
    (site / "_test_dependencies.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    _run([sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps", "--no-index", str(wheel)], root,
         env)
    cwd = root / "work"
    cwd.mkdir()
    return py, cwd, env


def test_the_installed_package_is_the_wheel_and_ships_its_data(installed) -> None:
    py, cwd, env = installed
    probe = ("import json, ppnn; from ppnn.nn.shipped import SHIPPED_MODELS_DIR, list_shipped_models; "
             "from ppnn.app.scanner_view import SWEEPS_CSV; "
             "print(json.dumps({'ppnn': ppnn.__file__, 'models': str(SHIPPED_MODELS_DIR), "
             "'names': [m['name'] for m in list_shipped_models()], 'sweeps': SWEEPS_CSV.is_file()}))")
    r = json.loads(_run([str(py), "-E", "-c", probe], cwd, env).strip().splitlines()[-1])
    venv = py.parents[1]
    assert Path(r["ppnn"]).is_relative_to(venv) and not Path(r["ppnn"]).is_relative_to(ROOT)
    assert Path(r["models"]) == Path(r["ppnn"]).parent / "models"
    assert len(r["names"]) == 11 and "ppnn-water200-full" in r["names"] and "ppnn-plus-water230-full" in r["names"]
    assert r["sweeps"] is True


def test_reconstruct_and_report_from_the_wheel_use_the_shipped_model(installed) -> None:
    py, cwd, env = installed
    data = cwd / "data"
    data.mkdir()
    tracks = data / f"water200_full-n{N_PROTONS}.h5"  # the report's cache name of a small water200_full set
    # simulated by this test's ppnn (its kernels are compiled already): the default set's seed and set-up
    _run([sys.executable, "-m", "ppnn", "simulate", "--protons", str(N_PROTONS), "--seed", "1002", "--out",
          str(tracks), "--no-progress"], cwd, env)
    with h5py.File(tracks, "r") as f:
        n_tracks = int(f["x_mm"].shape[0])
    assert 0.7 * N_PROTONS < n_tracks < N_PROTONS

    out = _run([str(py), "-E", "-m", "ppnn", "reconstruct", "--tracks", str(tracks), "--method", "ppnn",
                "--out", "paths.h5", "--no-progress"], cwd, env)
    assert "using shipped model ppnn-water200-full (200 MeV, full physics" in out, out
    with h5py.File(cwd / "paths.h5", "r") as f:
        assert f["x_pred_mm"].shape == f["y_pred_mm"].shape == (n_tracks, 201)
        assert f["z_mm"].shape == (201,) and float(f["z_mm"][-1]) == 200.0
        assert json.loads(f.attrs["metadata_json"])["method"] == "ppnn"

    _run([str(py), "-E", "-m", "ppnn", "report", "--out", "report", "--protons", str(N_PROTONS), "--datasets",
          "water200_full", "--methods", "ppnn", "--no-reproduction", "--formats", "none", "--n-boot", "4",
          "--data-dir", "data", "--no-simulate", "--no-progress"], cwd, env)
    key = json.loads((cwd / "report" / "key_numbers.json").read_text())
    rows = [r for r in key["rmse_summary"] if r["cut"] == "no cut"]
    assert [(r["dataset"], r["method"], r["n_kept"]) for r in rows] == [("water200_full", "ppnn", n_tracks)]
    assert 0.1 < rows[0]["mean_rmse_mm"] < 1.0  # mm: PPNN on 200 mm of water
    hist = (cwd / "report" / "fig-ppnn-hist.csv").read_text().splitlines()
    assert hist[0] == "model,epoch,split,loss,ratio_val_train"  # the shipped models' histories, from package data
    assert {line.split(",")[0] for line in hist[1:]} == {"ppnn-water200-full", "ppnn-water230-full"}
