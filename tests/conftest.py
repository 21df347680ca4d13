"""Shared pytest set-up: run from the repository root, headless, offline; report the browser tests."""

from __future__ import annotations

import os
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("NUMBA_CACHE_DIR", str(ROOT / ".numba_cache"))


def pytest_terminal_summary(terminalreporter, exitstatus, config) -> None:
    """One line saying how many browser tests (marker ``e2e``, real chromium) ran, so a
    machine without chromium cannot pass for one that ran them."""
    outcome: dict[str, str] = {}
    reasons: set[str] = set()
    for kind in ("passed", "failed", "error", "skipped"):
        for rep in terminalreporter.stats.get(kind, []):
            if "e2e" not in getattr(rep, "keywords", {}):
                continue
            nodeid = rep.nodeid
            if kind == "skipped":
                reasons.add(str(rep.longrepr[-1]) if isinstance(rep.longrepr, tuple) else str(rep.longrepr))
            # a failure or an error anywhere (setup, call, teardown) wins over a pass
            if outcome.get(nodeid) not in ("failed", "error"):
                outcome[nodeid] = kind
    n = {k: sum(1 for v in outcome.values() if v == k) for k in ("passed", "failed", "error", "skipped")}
    ran = n["passed"] + n["failed"] + n["error"]
    line = (f"browser tests (e2e, chromium): {ran} ran ({n['passed']} passed, {n['failed']} failed, "
            f"{n['error']} errors), {n['skipped']} skipped")
    if reasons:
        line += f" - {'; '.join(sorted(reasons))}"
    terminalreporter.write_sep("-", line, yellow=bool(n["skipped"]) or not ran, green=bool(ran) and not n["skipped"])
