"""Screenshots of the main app pages into docs/screenshots/ (headless Debian chromium).

    .venv/bin/python -m scripts.screenshots [--protons 20000] [--root /tmp/ppnn-shots] [--real-data]

Starts ``streamlit run app.py`` on a free loopback port against a small prepared
environment (``tests.appenv.prepare_app_env``; ``--real-data`` uses
the repository's ``data/`` instead), opens each page, waits for its figures and
saves ``docs/screenshots/<page>.png``. Every request outside loopback is aborted.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path
from urllib.parse import urlparse

from playwright.sync_api import sync_playwright

from ppnn.app.serve import free_port, stop, wait_healthy
from tests.appenv import prepare_app_env

ROOT = Path(__file__).resolve().parents[1]

PAGES = [  # (url path, file name, extra action)
    ("", "home", None),  # the default page (pages/0_Home.py)
    ("Data", "data", None),
    ("RMSE_vs_depth", "rmse-vs-depth", None),
    ("Deviation_distributions", "deviation-distributions", None),
    ("Error_vs_deviation", "error-vs-deviation", None),
    ("Track_explorer", "track-explorer", "Tracks by quantile"),
    ("Second_derivative", "second-derivative", None),
    ("Slab_phantom", "slab-phantom", None),
    ("Imaging", "imaging", None),
    ("Scanner", "scanner", None),
    ("Execution_time", "execution-time", None),
    ("Training_history", "training-history", None),
    ("Train", "train", None),
]
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--protons", type=int, default=20_000, help="primaries per default data set")
    ap.add_argument("--root", default="/tmp/ppnn-screenshots", help="folder for the prepared environment")
    ap.add_argument("--real-data", action="store_true", help="use data/ of the repository")
    ap.add_argument("--out", default=str(ROOT / "docs" / "screenshots"))
    ap.add_argument("--train-epochs", type=int, default=20,
                    help="epochs of stand-in models where no model is shipped in ppnn/models")
    args = ap.parse_args(argv)

    env = dict(os.environ)
    if not args.real_data:
        env |= prepare_app_env(Path(args.root), protons=args.protons, n_boot=16, train_epochs=args.train_epochs,
                               datasets=("water200_full", "water200_em", "water230_full", "slab230_full"))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "streamlit", "run", str(ROOT / "app.py"), "--server.port",
                             str(port), "--server.address", "127.0.0.1", "--server.headless", "true",
                             "--browser.gatherUsageStats", "false"], cwd=ROOT, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    url = f"http://127.0.0.1:{port}"
    try:
        wait_healthy(url, proc)
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path="/usr/bin/chromium", args=FLAGS)
            page = browser.new_page(viewport={"width": 1500, "height": 1100})
            page.route("**/*", lambda r: r.continue_() if urlparse(r.request.url).hostname in
                       ("127.0.0.1", "localhost") else r.abort())
            page.set_default_timeout(600_000)
            for path, name, tab in PAGES:
                page.goto(f"{url}/{path}")
                page.wait_for_selector("[data-testid='stApp']")
                if name == "train":
                    page.get_by_role("button", name="Train", exact=True).wait_for(state="visible")
                else:
                    page.wait_for_selector("div.stPlotlyChart .js-plotly-plot .main-svg")
                if tab:  # a lazy tab bar reruns the page: wait for the run to end and the new figure
                    page.get_by_role("tab", name=tab).click()
                    page.wait_for_timeout(500)
                    page.wait_for_function("() => document.querySelector(\"[data-testid='stApp']\")"
                                           ".getAttribute('data-test-script-state') === 'notRunning'")
                    page.wait_for_selector("div.stPlotlyChart .js-plotly-plot .main-svg")
                time.sleep(2.0)  # let plotly finish its transitions
                page.screenshot(path=str(out / f"{name}.png"), full_page=False)
                print("saved", out / f"{name}.png")
            browser.close()
    finally:
        stop(proc)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
