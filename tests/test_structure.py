"""The shape of the code: no import cycle between any two modules (lazy imports included), no private name imported across
modules, one meaning per module name, the length limits, no issue numbers in the product."""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "ppnn"


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def import_graph() -> dict[str, set[str]]:
    """module -> the ppnn modules it imports anywhere, lazy imports inside functions included (a
    ``from P import m`` of a submodule ``m`` is an edge to ``P.m``, of a name an edge to ``P``)."""
    modules = _modules()
    graph: dict[str, set[str]] = defaultdict(set)
    for name, path in modules.items():
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                targets = [f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in modules else node.module
                           for a in node.names]
            else:
                continue
            graph[name] |= {t for t in targets if t in modules and t != name}
    return graph


def strongly_connected(graph: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's strongly connected components with more than one member (the import circles)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    found: list[list[str]] = []
    sys.setrecursionlimit(10_000)

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_cycle_finder_finds_a_circle_of_three():
    assert strongly_connected({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert strongly_connected({"a": {"b"}, "b": set()}) == []


def test_no_import_cycle_between_modules():
    graph = import_graph()
    assert len(graph) > 100  # the graph covers the package
    assert strongly_connected(graph) == []


def test_no_private_name_imported_across_modules():
    offenders = []
    for folder in ("ppnn", "pages", "scripts", "bench"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("ppnn"):
                    offenders += [f"{path.relative_to(ROOT)}: {node.module}.{a.name}" for a in node.names
                                  if a.name.startswith("_") and not a.name.startswith("__")]
    assert offenders == []


def test_one_meaning_per_module_name():
    stems: dict[str, list[str]] = defaultdict(list)
    for path in sorted(PACKAGE.rglob("*.py")):
        stem = path.parent.name if path.name == "__init__.py" else path.stem
        if path.parent != PACKAGE or path.name != "__init__.py":
            stems[stem].append(path.relative_to(ROOT).as_posix())
    shared = {s: p for s, p in stems.items() if len(p) > 1 and s not in {"ppnn"}}
    assert shared == {}


def test_length_limits_hold():
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "code_limits.py"), "--top", "3"],
                          capture_output=True, text=True, timeout=120)
    assert "longest functions" in proc.stdout
    assert proc.returncode == 0, proc.stdout


ISSUE_REF = re.compile(r"\bissues? #?\d+|\(#\d+\)", re.IGNORECASE)


def test_no_issue_numbers_in_the_product():
    offenders = []
    files = [ROOT / "README.md", ROOT / "app.py"]
    for folder, pattern in (("ppnn", "*.py"), ("pages", "*.py"), ("scripts", "*"), ("bench", "*.py"),
                            ("docs", "*.md"), ("tests", "*.py")):
        files += sorted((ROOT / folder).rglob(pattern))
    for path in files:
        if not path.is_file() or path.suffix not in {".py", ".md", ".sh"}:
            continue
        for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            if ISSUE_REF.search(line) and "ISSUE_REF" not in line:
                offenders.append(f"{path.relative_to(ROOT)}:{i}")
    assert offenders == []


def test_every_name_in_all_exists():
    import importlib
    import importlib.util

    missing = []
    for name in sorted(_modules()):
        mod = importlib.import_module(name)
        for n in getattr(mod, "__all__", ()):
            if not hasattr(mod, n) and importlib.util.find_spec(f"{name}.{n}") is None:
                missing.append(f"{name}.{n}")
    assert missing == []
