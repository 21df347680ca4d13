"""Shared pieces of the docs generator (``scripts/readme_tables.py``): reading result files, Markdown tables, number formats.

Every generated section reads its numbers through :func:`load_result`, which raises
:class:`Missing` when a result file is absent (the generator then writes one line
saying so instead of the section).
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path
from typing import Any

__all__ = ["Missing", "load_result", "md_table", "fmt_sig", "fmt_load_average", "fmt_int", "fmt_hhmm",
           "fmt_mean_ci"]


class Missing(Exception):
    """A result file a section needs is absent; ``args[0]`` is its path relative to the root."""


def load_result(root: Path, rel: str) -> Any:
    """The parsed JSON file ``root / rel``.

    Raises
    ------
    Missing
        When the file does not exist.
    """
    path = root / rel
    if not path.is_file():
        raise Missing(rel)
    return json.loads(path.read_text(encoding="utf-8"))


def md_table(header: Iterable[str], rows: Iterable[Iterable[Any]], align: str | None = None) -> str:
    """A GitHub Markdown table ending in a newline.

    ``align`` has one letter per column, ``l`` (left) or ``r`` (right); the default is
    the first column left, the others right.  A ``|`` inside a cell is escaped.
    """
    header = list(header)
    al = align or "l" + "r" * (len(header) - 1)
    sep = ["---" if a == "l" else "---:" for a in al]
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(sep) + "|"]
    lines += ["| " + " | ".join(str(c).replace("|", "\\|") for c in r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def fmt_sig(x: float, nd: int = 3) -> str:
    """``x`` to ``nd`` significant digits, without an exponent unless ``|x| < 1e-3``."""
    return f"{x:.{nd}g}" if abs(x) >= 1e-3 else f"{x:.1e}"


def fmt_load_average(la: Any) -> str:
    """A load average (one number or the 1/5/15-minute triple) as ``a / b / c`` with one decimal."""
    if isinstance(la, (list, tuple)):
        return " / ".join(f"{v:.1f}" for v in la)
    return f"{la:.1f}"


def fmt_int(n: int) -> str:
    """An integer with a thin space (here: a plain space) between thousands: ``1 600 000``."""
    return f"{n:,}".replace(",", " ")


def fmt_hhmm(utc: str) -> str:
    """``HH:MM`` of an ISO UTC time stamp (``-`` when absent)."""
    return utc[11:16] if len(utc) >= 16 else "-"


def fmt_mean_ci(d: dict, nd: int = 2) -> str:
    """``mean [low, high]`` of a ``{"mean", "ci95"}`` entry of a benchmark result."""
    lo, hi = d["ci95"]
    return f"{d['mean']:.{nd}f} [{lo:.{nd}f}, {hi:.{nd}f}]"
