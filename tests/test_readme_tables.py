"""scripts/readme_tables.py: the generated README/docs sections match the result files."""

from __future__ import annotations

import importlib.util
import json
import shutil
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("readme_tables", ROOT / "scripts" / "readme_tables.py")
readme_tables = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(readme_tables)


def _result_copy(tmp_path: Path) -> Path:
    """A root holding copies of the result files and of the target markdown files."""
    shutil.copytree(ROOT / "bench" / "results", tmp_path / "bench" / "results")
    (tmp_path / "docs").mkdir()
    shutil.copy(ROOT / "docs" / "quality.json", tmp_path / "docs" / "quality.json")
    shutil.copy(ROOT / "docs" / "validation.json", tmp_path / "docs" / "validation.json")
    for t in readme_tables.TARGETS:
        shutil.copy(ROOT / t, tmp_path / t)
    return tmp_path


@pytest.mark.parametrize("target", readme_tables.TARGETS)
def test_files_are_up_to_date(tmp_path: Path, target: str) -> None:
    root = _result_copy(tmp_path)
    before = (root / target).read_text(encoding="utf-8")
    assert readme_tables.main(["--root", str(root), str(root / target)]) == 0
    assert (root / target).read_text(encoding="utf-8") == before, (
        f"{target} is out of date with the result files: run scripts/readme_tables.py")


def test_readme_has_the_sections() -> None:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    found = {m.group("name") for m in readme_tables.MARKER.finditer(text)}
    assert {"speed", "quality", "peak-rss", "dist", "scanner", "gate-import"} <= found


def test_changed_number_changes_readme(tmp_path: Path) -> None:
    root = _result_copy(tmp_path)
    f = root / "bench" / "results" / "latest.json"
    d = json.loads(f.read_text(encoding="utf-8"))
    d["methods"]["mlp"]["median_s"] = 0.4321
    d["methods"]["mlp"]["ratio_to_memory_bound"] = 5.678
    f.write_text(json.dumps(d), encoding="utf-8")
    q = root / "docs" / "quality.json"
    rows = json.loads(q.read_text(encoding="utf-8"))
    rows[0]["mlp_mean_rmse_mm"] = 9.87654
    q.write_text(json.dumps(rows), encoding="utf-8")
    before = (root / "README.md").read_text(encoding="utf-8")
    assert readme_tables.main(["--root", str(root), "--check", str(root / "README.md")]) == 1
    assert (root / "README.md").read_text(encoding="utf-8") == before  # --check writes nothing
    assert readme_tables.main(["--root", str(root), str(root / "README.md")]) == 0
    after = (root / "README.md").read_text(encoding="utf-8")
    desc = d["methods"]["mlp"]["description"].split(" (owner")[0]
    assert f"| `mlp` | {desc} | 0.432 | 5.68 |" in after
    assert "| 9.8765 |" in after and "| 9.8765 |" not in before
    # the prose outside the markers and the other agent's section are untouched
    strip = readme_tables.MARKER.sub("", before)
    assert readme_tables.MARKER.sub("", after) == strip


def test_absent_file_gives_one_line(tmp_path: Path) -> None:
    root = _result_copy(tmp_path)
    (root / "bench" / "results" / "scanner.json").unlink()
    text = "a\n<!-- BEGIN generated:scanner -->\nold\n<!-- END generated:scanner -->\nb\n"
    out = readme_tables.render(text, root)
    body = out.split("-->\n", 1)[1].split("<!-- END", 1)[0]
    assert body.count("\n") == 1 and "scanner.json" in body and "absent" in body


def test_unknown_sections_left_alone(tmp_path: Path) -> None:
    text = "<!-- BEGIN generated:reproduction -->\nkeep 1.23\n<!-- END generated:reproduction -->\n"
    assert readme_tables.render(text, _result_copy(tmp_path)) == text


def test_peak_rss_not_from_a_pasted_block(tmp_path: Path) -> None:
    """A file with a peak_rss_note (a block pasted from another run) is never the peak-RSS source."""
    root = _result_copy(tmp_path)
    line = readme_tables.render_section("peak-rss", root)
    rel = line.split("(`", 1)[1].split("`", 1)[0]
    d = json.loads((root / rel).read_text(encoding="utf-8"))
    assert "peak_rss_note" not in d and "peak_rss" in d
    assert f"{d['peak_rss']['floor']['peak_rss_MB']:.0f} MB" in line
    latest = json.loads((ROOT / "bench" / "results" / "latest.json").read_text(encoding="utf-8"))
    assert "peak_rss_note" not in latest
