"""The launcher's app file: ``--app PATH``, else ``app.py`` of the working directory."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from ppnn.app.launch import app_path

ROOT = Path(__file__).resolve().parents[1]


def test_app_path_defaults_to_the_working_directory_and_takes_app(tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(ROOT)
    args = ["--server.port", "8599"]
    assert app_path(args) == ROOT / "app.py" and args == ["--server.port", "8599"]
    monkeypatch.chdir(tmp_path)
    args = ["--app", str(ROOT / "app.py"), "--server.headless", "true"]
    assert app_path(args) == ROOT / "app.py" and args == ["--server.headless", "true"]  # --app is consumed
    with pytest.raises(SystemExit, match=re.escape(f"no app at {tmp_path / 'app.py'}: run from the project folder")):
        app_path([])
    with pytest.raises(SystemExit, match="--app needs a path"):
        app_path(["--app"])
