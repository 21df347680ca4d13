"""End-to-end: ``streamlit run app.py`` on a free loopback port, driven by headless Debian chromium.

One server per test session (small data via ``PPNN_APP_PROTONS``, temporary data
and model folders). Every request and websocket of every page is recorded by a
Playwright route handler; anything not addressed to 127.0.0.1/localhost is
aborted and fails the test. Needs ``/usr/bin/chromium`` (``apt-get install -y
chromium``); never ``playwright install``.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path
from urllib.parse import urlparse

import pytest

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_FLAGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
]
LOOPBACK = {"127.0.0.1", "localhost", "::1"}
CHART = "div.stPlotlyChart .js-plotly-plot .main-svg"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"

pytestmark = [
    pytest.mark.e2e,
    pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="needs Debian chromium at /usr/bin/chromium"),
]


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_healthy(url: str, proc: subprocess.Popen, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"streamlit exited with status {proc.returncode}")
        try:
            with urllib.request.urlopen(url + "/_stcore/health", timeout=2) as r:
                if r.read().strip() == b"ok":
                    return
        except OSError:
            time.sleep(0.3)
    raise RuntimeError(f"streamlit did not answer {url}/_stcore/health within {timeout_s} s")


@pytest.fixture(scope="session")
def app_url(tmp_path_factory):
    """Base URL of a ``streamlit run app.py`` subprocess on a free loopback port (stopped at the end)."""
    from appenv import prepare_app_env

    # PPNN_APP_TEST_ROOT: reuse a prepared folder between runs (development aid); default a fresh one
    root = Path(os.environ.get("PPNN_APP_TEST_ROOT") or tmp_path_factory.mktemp("ppnn_e2e"))
    env = dict(os.environ) | prepare_app_env(root, protons=4000, n_boot=8)
    port = _free_port()
    log = open(root / "streamlit.log", "wb")
    proc = subprocess.Popen(
        [sys.executable, "-m", "streamlit", "run", str(ROOT / "app.py"), "--server.port", str(port),
         "--server.address", "127.0.0.1", "--server.headless", "true", "--browser.gatherUsageStats", "false"],
        cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT,
    )
    url = f"http://127.0.0.1:{port}"
    try:
        _wait_healthy(url, proc)
        yield url
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)
        log.close()


@pytest.fixture(scope="session")
def browser_type_launch_args(browser_type_launch_args):
    """pytest-playwright launch options: the system chromium, offline flags."""
    return {**browser_type_launch_args, "executable_path": CHROMIUM, "args": CHROMIUM_FLAGS, "headless": True}


@pytest.fixture(scope="session")
def browser_context_args(browser_context_args):
    return {**browser_context_args, "accept_downloads": True, "viewport": {"width": 1400, "height": 1000}}


@pytest.fixture
def app(page, app_url):
    """The page, with every request and websocket recorded; non-loopback requests are aborted."""
    hosts: list[str] = []

    def route(r):
        host = urlparse(r.request.url).hostname or ""
        hosts.append(host)
        if host in LOOPBACK:
            r.continue_()
        else:
            r.abort()

    page.context.route("**/*", route)
    page.on("websocket", lambda ws: hosts.append(urlparse(ws.url).hostname or ""))
    page.set_default_timeout(180_000)
    yield page
    outside = sorted({h for h in hosts if h not in LOOPBACK})
    assert hosts, "no request was recorded"
    assert not outside, f"requests left loopback: {outside}"


def _goto(page, url: str) -> None:
    page.goto(url)
    page.wait_for_selector(CHART, state="visible")


#: JSON of the names and y data of every trace of the first plotly chart (plotly 7 sends arrays
#: as {"dtype", "bdata"} specs, which stringify as they are)
_TRACES_JS = ("JSON.stringify(Array.from((document.querySelector('div.stPlotlyChart .js-plotly-plot') || {}).data"
              " || []).map(t => [t.name, t.y]))")


def _trace_y(page) -> str:
    return page.evaluate("() => " + _TRACES_JS)


def test_home_renders_plotly_chart(app, app_url):
    _goto(app, app_url)
    assert app.locator(CHART).count() >= 1
    assert "PPNN Studio" in app.title()


def test_cut_changes_rmse_figure(app, app_url):
    _goto(app, app_url + "/RMSE_vs_depth")
    before = _trace_y(app)
    app.locator("section[data-testid='stSidebar']").get_by_text("1σ", exact=True).click()
    app.wait_for_function("(before) => " + _TRACES_JS + " !== before && " + _TRACES_JS + " !== '[]'", arg=before)
    after = _trace_y(app)
    assert after != before and "1 sigma" in after


def test_track_explorer_draws_a_track(app, app_url):
    _goto(app, app_url + "/Track_explorer")
    app.get_by_role("tab", name="Any track").click()
    app.wait_for_function(
        "() => Array.from(document.querySelectorAll('div.stPlotlyChart .js-plotly-plot')).some(g =>"
        " g.layout && g.layout.title && /Track [0-9]+/.test(String(g.layout.title.text || ''))"
        " && g.data.some(t => String(t.name || '').toLowerCase().includes('true')))"
    )


def test_export_downloads_valid_png(app, app_url, tmp_path):
    _goto(app, app_url)
    with app.expect_download() as dl:
        app.get_by_role("button", name="⬇ PNG").first.click()
    path = tmp_path / "figure.png"
    dl.value.save_as(path)
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE
    assert len(data) > 5_000


def test_broken_upload_shows_error_and_app_keeps_working(app, app_url, tmp_path):
    _goto(app, app_url + "/Data")
    app.get_by_role("tab", name="Upload").click()
    broken = tmp_path / "broken.h5"
    broken.write_bytes(b"this is not an HDF5 file")
    app.locator("[data-testid='stFileUploader'] input[type='file']").first.set_input_files(str(broken))
    err = app.locator("[data-testid='stAlertContentError']").filter(has_text="Upload refused")
    err.wait_for(state="visible")
    assert "expected an HDF5" in err.inner_text()
    assert app.locator("[data-testid='stException']").count() == 0
    # the app still works: another page renders its figure
    _goto(app, app_url + "/RMSE_vs_depth")
    assert app.locator(CHART).count() >= 1


def test_zip_exports_every_figure_of_the_session(app, app_url, tmp_path):
    import zipfile

    _goto(app, app_url)
    zip_button = app.locator("section[data-testid='stSidebar']").get_by_role("button", name="figures (zip)")
    zip_button.wait_for(state="visible")
    with app.expect_download() as dl:
        zip_button.click()
    path = tmp_path / "figures.zip"
    dl.value.save_as(path)
    with zipfile.ZipFile(path) as zf:
        names = set(zf.namelist())
        assert {"fig-rmse-home.png", "fig-rmse-home.svg", "fig-rmse-home.pdf", "fig-rmse-home.csv"} <= names
        assert zf.read("fig-rmse-home.png")[:8] == PNG_SIGNATURE
        assert zf.read("fig-rmse-home.pdf")[:5] == b"%PDF-"
        assert b"<svg" in zf.read("fig-rmse-home.svg")[:2000]
        header = zf.read("fig-rmse-home.csv").decode().splitlines()[0]
        assert "rmse_mm" in header and "z_mm" in header
