"""The package's layering (pyproject.toml [tool.importlinter]) holds, and the package installs."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_import_contracts_are_kept():
    exe = shutil.which("lint-imports", path=str(Path(sys.executable).parent))
    assert exe, "lint-imports (import-linter) is not installed in this environment"
    proc = subprocess.run([exe], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-2000:]
    assert "0 broken" in proc.stdout


def test_console_script_and_module_entry_point():
    exe = shutil.which("ppnn", path=str(Path(sys.executable).parent))
    assert exe, "the `ppnn` console script is not installed (pip install -e .)"
    for cmd in ([exe, "--help"], [sys.executable, "-m", "ppnn", "--help"]):
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd="/")
        assert proc.returncode == 0, proc.stderr
        assert "reconstruct" in proc.stdout and "import-gate" in proc.stdout


def test_no_sys_path_edits_anywhere():
    offenders = []
    for p in ROOT.rglob("*.py"):
        if ".venv" in p.parts or p.name == "test_layers.py":
            continue
        text = p.read_text(encoding="utf-8", errors="replace")
        if "sys.path.insert" in text or "sys.path.append" in text or '"PYTHONPATH"' in text:
            offenders.append(str(p.relative_to(ROOT)))
    assert not offenders, offenders
