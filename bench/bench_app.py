"""Time the real app in Chromium: the first evaluation and each page's re-render after a cut change.

Run from the repository root: ``.venv/bin/python bench/bench_app.py [--json bench/results/app.json]``.
Starts the app as ``scripts/run_app.sh`` does (``python -m ppnn.app.launch``: the
server process is warmed up, then ``streamlit run app.py``; ``--no-warm-up``: plain
``streamlit run app.py``) on a free loopback port with the default settings
(the default data sets in ``data/tracks``, the shipped models in ``ppnn/models``),
drives it with headless Debian Chromium (Playwright, ``/usr/bin/chromium``), and
records, in seconds of wall time from the user's action until the app's script run
has finished (``data-test-script-state`` back to ``notRunning``):

* ``first_evaluation_s``: opening Home on a fresh server with a fresh browser (load
  of the default set and model, evaluation of the methods shown, the first figure):
  the median of ``--repeat`` such servers (``first_evaluation_samples``: each one);
* per figure page: ``open_s`` (navigation to the page until its first chart) and
  the re-render after each sidebar sigma-cut change (``3σ``, then ``none``);
* beside each: ``cpu_s``, the app server's CPU seconds over the same span (load-robust);
* ``server_start_s``: from the launch until the server answers its health check
  (includes the warm-up), and ``first_evaluation_chromium_cpu_s``: the browser's own
  CPU seconds during the first evaluation (both share the machine's cores).

The load average is recorded at the start and the end; the figures depend on it
(other processes share the cores). Nothing under ``data/`` is written: a stale or
missing default set stops the benchmark with one line (exit status 2) instead of
letting the app simulate it.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import subprocess
import sys
import time
from datetime import datetime, timezone
from pathlib import Path
from collections.abc import Iterator
from typing import Any

import numpy as np

from playwright.sync_api import sync_playwright

from ppnn.app.settings import AppSettings
from ppnn.io.atomic import write_json_atomic
from ppnn.sim.datasets import DEFAULT_DATASETS, dataset_config, dataset_is_current, dataset_path
from ppnn.app.serve import free_port, stop, wait_healthy

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync"]
CHART = "div.stPlotlyChart .js-plotly-plot .main-svg"
#: figure pages timed after a cut change (titles of ppnn.app.state.PAGE_TABLE)
PAGES = ("RMSE vs depth", "Deviation distributions", "Error vs deviation", "Track explorer",
         "Second derivative", "Slab phantom")
CUTS = ("3σ", "none")
_STATE_JS = ("() => { const a = document.querySelector('[data-testid=\"stApp\"]');"
             " return a === null ? null : a.getAttribute('data-test-script-state'); }")
_IDLE_JS = ("() => { const a = document.querySelector('[data-testid=\"stApp\"]');"
            " return a !== null && a.getAttribute('data-test-script-state') === 'notRunning'"
            " && a.getAttribute('data-test-connection-state') === 'CONNECTED'; }")
_RUNNING_JS = ("() => { const a = document.querySelector('[data-testid=\"stApp\"]');"
               " return a !== null && a.getAttribute('data-test-script-state') === 'running'; }")




def _server_cpu_s(pid: int) -> float:
    """CPU seconds (user + system, all threads) the app server has used so far (``/proc/PID/stat``)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


#: the app server's pid while the benchmark runs (its CPU time is recorded beside each wall time)
_SERVER: dict[str, int] = {}
#: CPU seconds of the server per timed action, in order (read by run())
_CPU: list[float] = []


def _timed_run(page: Any, action: Any, *, chart: bool = True, timeout_ms: int = 600_000) -> float:
    """Seconds from ``action()`` until the script run it started has finished (and a chart shows);
    the server's CPU seconds over the same span are appended to ``_CPU``."""
    c0 = _server_cpu_s(_SERVER["pid"]) if "pid" in _SERVER else float("nan")
    t0 = time.perf_counter()
    action()
    try:  # the run may start a little later than the click; a very fast one may be missed
        page.wait_for_function(_RUNNING_JS, timeout=3_000, polling=20)
    except Exception:  # noqa: BLE001  (Playwright TimeoutError: the run was over before we looked)
        pass
    page.wait_for_function(_IDLE_JS, timeout=timeout_ms, polling=20)
    if chart:
        page.wait_for_selector(CHART, state="visible", timeout=timeout_ms)
    dt = time.perf_counter() - t0
    _CPU.append(_server_cpu_s(_SERVER["pid"]) - c0 if "pid" in _SERVER else float("nan"))
    exc = page.locator("[data-testid='stException']")
    if exc.count():
        raise RuntimeError(f"exception on the page: {exc.first.inner_text()[:500]}")
    return dt


def _cut(page: Any, label: str) -> None:
    page.locator(".st-key-_w_g_cut_choice").filter(visible=True).first.locator(
        "[data-testid='stRadioOption']").filter(has_text=re.compile(f"^{re.escape(label)}$")).click()


def _chromium_cpu_s() -> float:
    """CPU seconds (user + system) used so far by every running Chromium process."""
    total = 0.0
    for d in Path("/proc").iterdir():
        try:
            if d.name.isdigit() and "chrom" in (d / "comm").read_text():
                total += _server_cpu_s(int(d.name))
        except OSError:  # a process that ended meanwhile
            continue
    return total


def _nav(page: Any, title: str) -> None:
    page.locator("[data-testid='stSidebarNav'] [data-testid='stSidebarNavLink']").filter(
        has_text=re.compile(f"^{re.escape(title)}$")).click()


@contextlib.contextmanager
def _server(warm_up: bool) -> Iterator[tuple[str, float]]:
    """A fresh app server on a free port: ``(url, seconds from the launch until healthy)``."""
    port = free_port()
    log_path = Path(os.environ.get("TMPDIR", "/tmp")) / f"bench_app_streamlit_{port}.log"
    launch = ["-m", "ppnn.app.launch"] if warm_up else ["-m", "streamlit", "run", str(ROOT / "app.py")]
    with open(log_path, "wb") as log:
        t0 = time.perf_counter()
        proc = subprocess.Popen(
            [sys.executable, *launch, "--server.port", str(port),
             "--server.address", "127.0.0.1", "--server.headless", "true", "--browser.gatherUsageStats", "false"],
            cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
        url = f"http://127.0.0.1:{port}"
        _SERVER["pid"] = proc.pid
        try:
            wait_healthy(url, proc, timeout_s=120.0)
            yield url, time.perf_counter() - t0
        finally:
            stop(proc)


def _page_timings(page: Any, res: dict[str, Any]) -> None:
    """Home's re-render after each cut change, then each figure page: open and re-renders (into ``res``)."""
    res["home_cut_changes"] = [{"cut": c, "seconds": _timed_run(page, lambda c=c: _cut(page, c)),
                                "cpu_s": _CPU[-1]} for c in CUTS]
    pages = []
    for title in PAGES:
        entry = {"page": title, "open_s": _timed_run(page, lambda t=title: _nav(page, t))}
        entry["open_cpu_s"] = _CPU[-1]
        entry["cut_changes"] = [{"cut": c, "seconds": _timed_run(page, lambda c=c: _cut(page, c)),
                                 "cpu_s": _CPU[-1]} for c in CUTS]
        entry["rerender_s"] = max(x["seconds"] for x in entry["cut_changes"])
        pages.append(entry)
        print(f"{title}: open {entry['open_s']:.2f} s, after a cut change "
              + ", ".join(f"{x['cut']} {x['seconds']:.2f} s (cpu {x['cpu_s']:.2f} s)"
                          for x in entry["cut_changes"]), flush=True)
    res["pages"] = pages


def run(out: Path, *, warm_up: bool = True, repeat: int = 1) -> dict[str, Any]:
    """Run the benchmark and write ``out`` (JSON); return the result (``warm_up``: launch as
    ``scripts/run_app.sh`` does, else plain ``streamlit run app.py``; ``repeat``: first
    evaluations on that many fresh servers and browsers, the median reported)."""
    settings = AppSettings.from_env()
    res: dict[str, Any] = {
        "schema": "ppnn-bench-app/1", "started_utc": datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "load_average": list(os.getloadavg()), "cpu_count": os.cpu_count(),
        "datasets": {n: str(dataset_path(n, settings.data_dir)) for n in DEFAULT_DATASETS},
        "commit": subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True,
                                 text=True).stdout.strip() or None,
        "n_boot": settings.n_boot, "cuts": list(CUTS), "repeat": max(1, int(repeat)),
        "launch": "python -m ppnn.app.launch (warm-up, then streamlit run app.py)" if warm_up
                  else "streamlit run app.py (no warm-up)",
        "definition": "wall seconds from the action until the script run is over and a chart shows",
        "cpu_definition": "cpu_s: CPU seconds (user + system, all threads) of the app server over the same span",
    }
    # the note follows the measured load: above 1 per core other processes shared the machine
    busy = res["load_average"][0] > (os.cpu_count() or 1)
    res["note"] = ("other processes shared the cores (see load_average): an upper bound on a quiet machine"
                   if busy else "machine otherwise idle at the start (see load_average)")
    repeat = max(1, int(repeat))
    samples = []
    for rep in range(repeat):
        with _server(warm_up) as (url, start_s), sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_FLAGS, headless=True)
            page = browser.new_page(viewport={"width": 1400, "height": 1000})
            page.set_default_timeout(600_000)
            c0 = _chromium_cpu_s()
            sample = {"server_start_s": start_s, "seconds": _timed_run(page, lambda: page.goto(url)),
                      "cpu_s": _CPU[-1], "chromium_cpu_s": _chromium_cpu_s() - c0}
            samples.append(sample)
            print(f"first evaluation {rep + 1}/{repeat}: {sample['seconds']:.2f} s (server start "
                  f"{start_s:.2f} s, server cpu {sample['cpu_s']:.2f} s, chromium cpu "
                  f"{sample['chromium_cpu_s']:.2f} s)", flush=True)
            if rep == repeat - 1:  # the page timings on the last server
                _page_timings(page, res)
            browser.close()
    res["first_evaluation_samples"] = samples
    med = {k: float(np.median([x[k] for x in samples])) for k in samples[0]}
    res["first_evaluation_s"] = med["seconds"]  # the median over fresh servers (and fresh browsers)
    res["first_evaluation_range_s"] = [min(x["seconds"] for x in samples), max(x["seconds"] for x in samples)]
    res["first_evaluation_cpu_s"] = med["cpu_s"]
    res["first_evaluation_chromium_cpu_s"] = med["chromium_cpu_s"]
    res["server_start_s"] = med["server_start_s"]
    res["load_average_end"] = list(os.getloadavg())
    res["finished_utc"] = datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
    write_json_atomic(out, res)
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, default=ROOT / "bench" / "results" / "app.json", help="result file")
    ap.add_argument("--no-warm-up", action="store_true",
                    help="launch plain `streamlit run app.py` instead of the README's launcher (ppnn.app.launch)")
    ap.add_argument("--repeat", type=int, default=5,
                    help="first evaluations, each on a fresh server and browser (median reported; default 5)")
    args = ap.parse_args(argv)
    if not Path(CHROMIUM).exists():
        print(f"bench_app: needs Debian chromium at {CHROMIUM} (apt-get install -y chromium)", file=sys.stderr)
        return 2
    settings = AppSettings.from_env()
    stale = [n for n in DEFAULT_DATASETS
             if not dataset_is_current(dataset_path(n, settings.data_dir), dataset_config(n))]
    if stale:
        print(f"bench_app: default data sets not current in {settings.data_dir}: {', '.join(stale)} "
              "(open the app once to simulate them)", file=sys.stderr)
        return 2
    res = run(args.json, warm_up=not args.no_warm_up, repeat=args.repeat)
    print(f"server start {res['server_start_s']:.1f} s ({res['launch']}); "
          f"first evaluation median {res['first_evaluation_s']:.1f} s (range {res['first_evaluation_range_s'][0]:.1f}"
          f"-{res['first_evaluation_range_s'][1]:.1f} s; server cpu {res['first_evaluation_cpu_s']:.1f} s, "
          f"chromium cpu {res['first_evaluation_chromium_cpu_s']:.1f} s), "
          f"load average {res['load_average'][0]:.1f} -> {res['load_average_end'][0]:.1f}; wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
