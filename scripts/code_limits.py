"""Print the longest functions and modules of the product code and check the house limits.

Limits: no function over ``MAX_FUNCTION_LINES`` lines (numba kernels excepted: a
function decorated with ``njit``/``jit``/``vectorize``/``guvectorize``/``stencil``),
no module over ``MAX_MODULE_LINES`` lines (generated data excepted, listed in
``GENERATED``). Lines are physical lines, docstrings and comments included.

Usage: ``python scripts/code_limits.py [--top N]``; exit status 1 when a limit is
broken (the offenders are printed first), 0 otherwise.
"""

from __future__ import annotations

import argparse
import ast
import sys
from dataclasses import dataclass
from pathlib import Path

__all__ = ["GENERATED", "MAX_FUNCTION_LINES", "MAX_MODULE_LINES", "Span", "function_spans", "module_spans",
           "product_files", "main"]

ROOT = Path(__file__).resolve().parents[1]
MAX_FUNCTION_LINES = 120
MAX_MODULE_LINES = 600
#: generated data modules (written by a script, not by hand), exempt from the module limit
GENERATED = frozenset({"ppnn/physics/nuclear_params.py"})
_NUMBA_DECORATORS = frozenset({"njit", "jit", "vectorize", "guvectorize", "stencil", "cfunc"})


@dataclass(frozen=True)
class Span:
    """A function or module: where it is and how many lines it spans."""

    where: str
    lines: int


def product_files(root: Path = ROOT) -> list[Path]:
    """The product's Python files: the package, the pages, ``app.py``, the scripts and benchmarks."""
    files = [root / "app.py"]
    for folder in ("ppnn", "pages", "scripts", "bench"):
        files += sorted((root / folder).rglob("*.py"))
    return [f for f in files if f.is_file()]


def _decorator_name(node: ast.expr) -> str:
    if isinstance(node, ast.Call):
        node = node.func
    if isinstance(node, ast.Attribute):
        return node.attr
    return node.id if isinstance(node, ast.Name) else ""


def function_spans(path: Path, root: Path = ROOT) -> list[Span]:
    """Every function and method of ``path`` (numba kernels left out), with its line count."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    rel = path.relative_to(root).as_posix()
    spans = []
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            if any(_decorator_name(d) in _NUMBA_DECORATORS for d in node.decorator_list):
                continue
            start = min([node.lineno] + [d.lineno for d in node.decorator_list])
            spans.append(Span(f"{rel}:{node.lineno} {node.name}", node.end_lineno - start + 1))
    return spans


def module_spans(files: list[Path], root: Path = ROOT) -> list[Span]:
    """Every module of ``files`` with its physical line count (generated data left out)."""
    spans = []
    for f in files:
        rel = f.relative_to(root).as_posix()
        if rel not in GENERATED:
            spans.append(Span(rel, len(f.read_text(encoding="utf-8").splitlines())))
    return spans


def main(argv: list[str] | None = None) -> int:
    """Print the ``--top`` longest functions and modules; 1 when a limit is broken."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--top", type=int, default=5, help="how many of each to print (default 5)")
    args = parser.parse_args(argv)
    files = product_files()
    funcs = sorted((s for f in files for s in function_spans(f)), key=lambda s: -s.lines)
    mods = sorted(module_spans(files), key=lambda s: -s.lines)
    bad = [s for s in funcs if s.lines > MAX_FUNCTION_LINES] + [s for s in mods if s.lines > MAX_MODULE_LINES]
    for s in bad:
        print(f"over the limit: {s.where} ({s.lines} lines)")
    print(f"longest functions (limit {MAX_FUNCTION_LINES} lines, numba kernels excepted):")
    for s in funcs[:args.top]:
        print(f"  {s.lines:5d}  {s.where}")
    print(f"longest modules (limit {MAX_MODULE_LINES} lines, generated data excepted):")
    for s in mods[:args.top]:
        print(f"  {s.lines:5d}  {s.where}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
