"""scripts/readme_tables.py: the numbers of docs/performance.md's prose come from the result files."""

from __future__ import annotations

import importlib.util
import json
import shutil
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("readme_tables", ROOT / "scripts" / "readme_tables.py")
readme_tables = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(readme_tables)
readme_bench = readme_tables.load_sibling("readme_bench")  # scripts/readme_bench.py: the benchmark sections


def test_performance_sections_follow_the_files(tmp_path: Path) -> None:
    (tmp_path / "bench").mkdir()
    shutil.copytree(ROOT / "bench" / "results", tmp_path / "bench" / "results")
    (tmp_path / "docs").mkdir()
    shutil.copy(ROOT / "docs" / "performance.md", tmp_path / "docs" / "performance.md")
    text = (tmp_path / "docs" / "performance.md").read_text(encoding="utf-8")
    for name in ("bench-latest-head", "bench-latest-pwl", "bench-quiet"):
        assert f"<!-- BEGIN generated:{name} -->" in text
    quiet = tmp_path / readme_bench.QUIET_FILE
    d = json.loads(quiet.read_text(encoding="utf-8"))
    d["ppnn-pwl"].update(median_s=0.5, ratio_memset=5.55, ratio_regular=2.22)
    quiet.write_text(json.dumps(d), encoding="utf-8")
    latest = tmp_path / readme_bench.SPEED_FILE
    d = json.loads(latest.read_text(encoding="utf-8"))
    pwl = next(k for k in ("ppnn-pwl", "ppnn") if "n_regions" in d["methods"].get(k, {}))  # the renamed row
    d["methods"][pwl].update(n_regions=4321, build_s=12.34, table_bytes=77e6)
    latest.write_text(json.dumps(d), encoding="utf-8")
    assert readme_tables.main(["--root", str(tmp_path), str(tmp_path / "docs" / "performance.md")]) == 0
    after = (tmp_path / "docs" / "performance.md").read_text(encoding="utf-8")
    numba = json.loads(quiet.read_text(encoding="utf-8"))["numba-fill"]["median_s"]
    assert f"| `ppnn-pwl` | 0.500 | 5.55 | {0.5 / numba:.2f} | 2.22 |" in after
    assert f"`{pwl}` (piecewise-affine) on this model: 4321 linear regions" in after and "build 12.3 s, 77 MB of tables" in after
