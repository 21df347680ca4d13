"""Write every generated section of README.md and docs/*.md: the one docs generator.

Run from the repository root: ``.venv/bin/python scripts/readme_tables.py [--check] [FILE ...]``.
A generated section sits between one marker pair::

    <!-- BEGIN generated:NAME -->
    ...
    <!-- END generated:NAME -->

and NAME is a key of :data:`SECTIONS`.  The renderers live beside this script:
``readme_bench.py`` (benchmarks, from ``bench/results/*.json``), ``readme_results.py``
(accuracy, physics, imaging and scans, from ``docs/*.json`` and ``bench/results/*.json``)
and ``readme_contracts.py`` (the estimator registry and the shipped models, from the
code and ``ppnn/models/*/meta.json``).  A section whose result file is absent says so
in one line; a marker naming no known section is an error (exit status 2).
``--check`` writes nothing and exits 1 when a file is out of date.  Each file is
re-read right before it is written and written atomically.
"""

from __future__ import annotations

import argparse
import importlib.util
import re
import sys
from collections.abc import Callable
from pathlib import Path
from types import ModuleType

from ppnn.io.atomic import write_text_atomic

HERE = Path(__file__).resolve().parent


def load_sibling(name: str) -> ModuleType:
    """The module ``scripts/<name>.py``, loaded once from this folder and registered as ``name``.

    The section modules import each other by plain name (``from readme_format import ...``):
    that resolves through ``sys.modules`` once the module is registered here, whether this
    script is run (``python scripts/readme_tables.py``) or loaded by path (the tests,
    ``scripts/write_reproduction.py``).
    """
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, HERE / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


Missing = load_sibling("readme_format").Missing  # first: the other section modules import it
RESULT_SECTIONS = load_sibling("readme_results").RESULT_SECTIONS
BENCH_SECTIONS = load_sibling("readme_bench").BENCH_SECTIONS
CODE_SECTIONS = load_sibling("readme_contracts").CODE_SECTIONS

__all__ = ["ROOT", "TARGETS", "MARKER", "SECTIONS", "UnknownSection", "load_sibling", "render", "render_section",
           "main"]

ROOT = Path(__file__).resolve().parents[1]
#: files (relative to the root) whose generated sections this script writes
TARGETS: tuple[str, ...] = ("README.md", "docs/results.md", "docs/benchmarks.md", "docs/performance.md",
                           "docs/CONTRACTS.md", "docs/dose.md", "docs/imaging.md")
#: one generated section: group 1 the BEGIN line, ``name``, ``body``, group 4 the END marker
MARKER = re.compile(r"(<!-- BEGIN generated:(?P<name>[\w.-]+) -->\n)(?P<body>.*?)(<!-- END generated:(?P=name) -->)",
                    re.S)

#: generated section name -> renderer (the repository root -> Markdown body)
SECTIONS: dict[str, Callable[[Path], str]] = {**RESULT_SECTIONS, **BENCH_SECTIONS, **CODE_SECTIONS}


class UnknownSection(ValueError):
    """A marker names a section that no renderer writes."""


def render_section(name: str, root: Path) -> str:
    """The body of section ``name`` (one line saying so when its result file is absent).

    Raises
    ------
    UnknownSection
        When ``name`` is not a key of :data:`SECTIONS`.
    """
    if name not in SECTIONS:
        raise UnknownSection(f"unknown generated section {name!r} (known: {', '.join(sorted(SECTIONS))})")
    try:
        return SECTIONS[name](root)
    except Missing as exc:
        return f"_(`{exc.args[0]}` is absent: section `{name}` not generated.)_\n"


def render(text: str, root: Path) -> str:
    """``text`` with every generated section rewritten from the files under ``root``."""
    return MARKER.sub(lambda m: m.group(1) + render_section(m.group("name"), root) + m.group(4), text)


def main(argv: list[str] | None = None) -> int:
    """Command line; returns 0 (done or up to date), 1 (``--check``: out of date) or 2 (a bad file)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", type=Path, default=ROOT, help="repository root (bench/results, docs/*.json, ppnn/models)")
    ap.add_argument("--check", action="store_true", help="write nothing; exit 1 if a file is out of date")
    ap.add_argument("files", nargs="*", type=Path, help=f"markdown files (default: {', '.join(TARGETS)})")
    args = ap.parse_args(argv)
    files = args.files or [args.root / t for t in TARGETS]
    stale = []
    for f in files:
        if not f.is_file():
            print(f"{f}: no such file", file=sys.stderr)
            return 2
        text = f.read_text(encoding="utf-8")  # re-read right before writing: others edit the prose
        try:
            new = render(text, args.root)
        except UnknownSection as exc:
            print(f"{f}: {exc}", file=sys.stderr)
            return 2
        if new != text:
            stale.append(f)
            if not args.check:
                write_text_atomic(f, new)
    for f in stale:
        print(f"{'out of date' if args.check else 'rewrote'}: {f}")
    return 1 if (args.check and stale) else 0


if __name__ == "__main__":
    raise SystemExit(main())
