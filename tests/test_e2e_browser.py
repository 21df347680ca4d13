"""End-to-end: ``streamlit run app.py`` on a free loopback port, driven by headless Debian chromium.

Every page is opened, and every control on it is used at least once: each button
(download buttons included, their files checked) is clicked, each widget changed,
each tab and expander opened, each navigation link followed. After every action
the test waits for the script run to finish and fails on an exception box or an
error message that the action did not ask for. A per-page coverage check lists
every keyed control the page shows and fails if one was never touched, so a new
widget without a test fails the suite.

One server per test session (small data via ``PPNN_APP_PROTONS``, temporary data
and model folders, ``tests/appenv.py``); the navigation test starts its own fresh
server, because Streamlit behaves differently while a server has not yet run
``app.py``. Every request and websocket of every page is recorded by a Playwright
route handler; anything not addressed to 127.0.0.1/localhost is aborted and fails
the test. Needs ``/usr/bin/chromium`` (``apt-get install -y chromium``); never
``playwright install``.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import zipfile
from collections.abc import Iterator
from pathlib import Path
from urllib.parse import urlparse

import pytest
from playwright.sync_api import TimeoutError as PlaywrightTimeoutError
from appenv import prepare_app_env, write_ct_dicom

from ppnn.app import discovery
from ppnn.app.settings import AppSettings
from ppnn.app.serve import free_port, stop, wait_healthy

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_FLAGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
]
LOOPBACK = {"127.0.0.1", "localhost", "::1"}
CHART = "div.stPlotlyChart .js-plotly-plot .main-svg"
PROTONS = 4000
#: file signatures of the downloads (PNG spec; PDF 1.x header; SVG root element; CSV header row)
SIGNATURES = {"png": b"\x89PNG\r\n\x1a\n", "pdf": b"%PDF-"}
#: the app's navigation (ppnn.app.state.PAGE_TABLE): section -> page titles
SECTIONS = {"Start": ["Home", "Data", "Models"],
            "Figures": ["RMSE vs depth", "Deviation distributions", "Error vs deviation", "Track explorer",
                        "Second derivative", "Slab phantom", "Execution time", "Imaging", "Scanner", "Dose"],
            "PPNN": ["Training history", "Train"], "Scale out": ["Cluster run"]}

pytestmark = [
    pytest.mark.e2e,
    pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="needs Debian chromium at /usr/bin/chromium"),
]


# ------------------------------------------------------------------------------------------ the server


def _serve(root: Path, env: dict[str, str]) -> Iterator[str]:
    """Run ``streamlit run app.py`` on a free port until the generator is closed."""
    port = free_port()
    log = open(root / f"streamlit-{port}.log", "wb")
    proc = subprocess.Popen(
        [sys.executable, "-m", "streamlit", "run", str(ROOT / "app.py"), "--server.port", str(port),
         "--server.address", "127.0.0.1", "--server.headless", "true", "--browser.gatherUsageStats", "false"],
        cwd=ROOT, env=dict(os.environ) | env, stdout=log, stderr=subprocess.STDOUT,
    )
    url = f"http://127.0.0.1:{port}"
    try:
        wait_healthy(url, proc)
        yield url
    finally:
        stop(proc)
        log.close()


@pytest.fixture(scope="session")
def app_root(tmp_path_factory) -> Path:
    # PPNN_APP_TEST_ROOT: reuse a prepared folder between runs (development aid); default a fresh one
    return Path(os.environ.get("PPNN_APP_TEST_ROOT") or tmp_path_factory.mktemp("ppnn_e2e"))


@pytest.fixture(scope="session")
def app_env(app_root) -> dict[str, str]:
    env = prepare_app_env(app_root, protons=PROTONS, n_boot=8)
    # a second benchmark result, so the Execution time page's picker has a choice
    second = {"n_tracks": 50_000, "repeats": 2, "note": "second illustrative result",
              "methods": {"mlp": {"min_s": 0.1, "median_s": 0.11, "max_s": 0.12},
                          "ppnn": {"min_s": 0.15, "median_s": 0.16, "max_s": 0.2}}}
    (app_root / "bench" / "older.json").write_text(json.dumps(second))
    # the server's temporary folder (uploaded DICOM phantoms are kept there): inside the test's folder
    (app_root / "tmp").mkdir(exist_ok=True)
    return env | {"TMPDIR": str(app_root / "tmp")}


@pytest.fixture(scope="session")
def app_url(app_root, app_env) -> Iterator[str]:
    """Base URL of a ``streamlit run app.py`` subprocess on a free loopback port (stopped at the end)."""
    yield from _serve(app_root, app_env)


@pytest.fixture(scope="session")
def browser_type_launch_args(browser_type_launch_args):
    """pytest-playwright launch options: the system chromium, offline flags."""
    return {**browser_type_launch_args, "executable_path": CHROMIUM, "args": CHROMIUM_FLAGS, "headless": True}


@pytest.fixture(scope="session")
def browser_context_args(browser_context_args):
    return {**browser_context_args, "accept_downloads": True, "viewport": {"width": 1400, "height": 1000}}


@pytest.fixture(scope="session")
def session_touched() -> set[str]:
    """Controls of the shared sidebar and navigation links touched on any page of the session."""
    return set()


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


@pytest.fixture
def ui(app, app_url, session_touched, tmp_path):
    return UI(app, app_url, session_touched, tmp_path)


# ------------------------------------------------------------------------------------------ the driver
#: JSON of the names and y data of every trace of the charts (plotly 7 sends arrays as
#: {"dtype", "bdata"} specs, which stringify as they are)
_TRACES_JS = ("() => JSON.stringify(Array.from(document.querySelectorAll('div.stPlotlyChart .js-plotly-plot'))"
              ".map(g => (g.data || []).map(t => [t.name, t.y])))")
#: every keyed control the page shows (keys of charts are not controls): [key, visible]
_CONTROLS_JS = """() => Array.from(document.querySelectorAll('[class*="st-key-"]')).map(e => {
    const k = Array.from(e.classList).find(c => c.startsWith('st-key-')).slice(7);
    return [k, e.offsetParent !== null];
}).filter(([k]) => !k.includes('_chart_'))"""
_IDLE_JS = ("() => { const a = document.querySelector('[data-testid=\"stApp\"]');"
            " return a !== null && a.getAttribute('data-test-script-state') === 'notRunning'"
            " && a.getAttribute('data-test-connection-state') === 'CONNECTED'; }")


def _norm(key: str) -> str:
    """A control's identity: the zip button's key counts its redraws (``g_dl_zip_3``)."""
    return re.sub(r"^g_dl_zip_\d+$", "g_dl_zip", key)


def _shared(key: str) -> bool:
    """Controls of the global sidebar (the same on every page)."""
    return key.startswith(("_w_g_", "g_dl_zip"))


class UI:
    """Acts on the app as a user does, waits for each script run and records what it touched."""

    def __init__(self, page, base: str, session_touched: set[str], tmp_path: Path) -> None:
        self.page, self.base, self.session_touched, self.tmp = page, base, session_touched, tmp_path
        self.touched: set[str] = set()
        self.tabs: set[str] = set()
        self.expanders: set[str] = set()

    # ---------------------------------------------------------------- waiting and checks
    def settle(self, *, errors_ok: bool = False) -> None:
        """Wait until the script run the last action started has finished; fail on an exception box."""
        self.page.wait_for_timeout(300)  # let the rerun request reach the server
        self.page.wait_for_function(_IDLE_JS, timeout=240_000)
        self.page.wait_for_timeout(100)
        self.page.wait_for_function(_IDLE_JS, timeout=240_000)
        self.assert_clean(errors_ok=errors_ok)

    def assert_clean(self, *, errors_ok: bool = False) -> None:
        exc = self.page.locator("[data-testid='stException']")
        assert exc.count() == 0, f"exception on the page: {exc.first.inner_text()[:2000]}"
        if not errors_ok:
            err = self.page.locator("[data-testid='stAlertContentError']")
            assert err.count() == 0, f"error on the page: {err.first.inner_text()[:500]}"

    def goto(self, path: str = "", *, chart: bool = True) -> None:
        self.page.goto(self.base + ("/" + path if path else ""))
        self.settle()
        if chart:
            self.page.wait_for_selector(CHART, state="visible")

    def nav(self, title: str, *, chart: bool = True) -> None:
        """Follow the sidebar navigation link ``title``."""
        self.page.locator("[data-testid='stSidebarNav'] [data-testid='stSidebarNavLink']").filter(
            has_text=re.compile(f"^{re.escape(title)}$")).click()
        self.session_touched.add(f"nav:{title}")
        self.settle()
        if chart:
            self.page.wait_for_selector(CHART, state="visible")

    def value(self, key: str) -> str:
        """The shown value of a selectbox (its combobox input)."""
        return self.box(key).get_by_role("combobox").input_value()

    def traces(self) -> str:
        return self.page.evaluate(_TRACES_JS)

    def traces_changed(self, before: str, timeout_s: float = 30.0) -> bool:
        """Whether the figures differ from ``before``, polling: on a loaded machine a slider's
        debounced rerun can start after :meth:`settle` found the page idle."""
        for _ in range(int(timeout_s / 0.5)):
            if self.traces() != before:
                return True
            self.page.wait_for_timeout(500)
            self.settle()
        return False

    def box(self, key: str):
        """The shown element of the control ``key`` (a hidden tab's or a replaced one's do not count)."""
        return self.page.locator(f".st-key-{key}").filter(visible=True).first

    def _done(self, key: str) -> None:
        self.touched.add(_norm(key))
        if _shared(key):
            self.session_touched.add(_norm(key))

    # ---------------------------------------------------------------- controls
    def radio(self, key: str, label: str, **kw) -> None:
        self.box(key).locator("[data-testid='stRadioOption']").filter(
            has_text=re.compile(f"^{re.escape(label)}$")).click()
        self._done(key)
        self.settle(**kw)

    def toggle(self, key: str, **kw) -> None:
        self.box(key).locator("label:has([role='switch'])").click()
        self._done(key)
        self.settle(**kw)

    def select(self, key: str, option: str, **kw) -> None:
        """Pick ``option`` (the start of its shown text) in a selectbox, or add it to a multiselect."""
        # a chart still resizing scrolls the page, which can close the list before the option is
        # clicked (seen under load): scroll first, and open the list again if the option went away
        self.box(key).scroll_into_view_if_needed()
        opt = self.page.get_by_role("option").filter(has_text=re.compile(f"^{re.escape(option)}")).first
        for attempt in range(4):
            if not opt.is_visible():
                self.box(key).get_by_role("combobox").click()
            try:
                opt.click(timeout=15_000)
                break
            except PlaywrightTimeoutError:
                if attempt == 3:
                    raise
                self.page.keyboard.press("Escape")
                self.page.wait_for_timeout(1000)
        if self.box(key).locator("[data-testid='stMultiSelect']").count():
            self.page.keyboard.press("Escape")  # the list stays open for more picks
        self._done(key)
        self.settle(**kw)

    def unselect(self, key: str, option: str, **kw) -> None:
        """Remove ``option`` from a multiselect (its tag's remove button)."""
        self.box(key).get_by_role("button", name=f"Remove {option}").click()
        self._done(key)
        self.settle(**kw)

    def number(self, key: str, value: float | int, *, submit: bool = True, **kw) -> None:
        """Type a number; ``submit=False`` inside a form (Tab commits it, the form's button sends it)."""
        box = self.box(key).get_by_role("spinbutton")
        box.fill(str(value))
        box.press("Enter" if submit else "Tab")
        self._done(key)
        self.settle(**kw)

    def text(self, key: str, value: str, *, submit: bool = True) -> None:
        box = self.box(key).get_by_role("textbox")
        box.fill(value)
        box.press("Enter" if submit else "Tab")
        self._done(key)
        self.settle()

    def slider(self, key: str, steps: int) -> None:
        handle = self.box(key).get_by_role("slider")
        handle.focus()
        for _ in range(abs(steps)):
            handle.press("ArrowRight" if steps > 0 else "ArrowLeft")
        self._done(key)
        self.settle()

    def _button(self, key: str):
        # a button with help is drawn twice by Streamlit, once hidden
        return self.box(key).locator("button[data-testid^='stBaseButton']").filter(visible=True).first

    def click(self, key: str, **kw) -> None:
        self._button(key).click()
        self._done(key)
        self.settle(**kw)

    def submit(self, form: str, label: str, **kw) -> None:
        key = f"FormSubmitter-{form}-{label}"
        self._button(key).click()
        self._done(key)
        self.settle(**kw)

    def upload(self, key: str, *files: Path, **kw) -> None:
        self.box(key).locator("input[type='file']").set_input_files([str(f) for f in files])
        self._done(key)
        self.settle(**kw)

    def remove_uploads(self, key: str, **kw) -> None:
        """Remove the files of an uploader (each file's delete button)."""
        buttons = self.box(key).locator("[data-testid='stFileChipDeleteBtn']")
        while buttons.count():
            buttons.first.click()
            self.settle(**kw)

    def tab(self, name: str, key: str | None = None) -> None:
        """Open tab ``name``; ``key``: the keyed (lazy) tab bar's key, whose open tab alone runs."""
        self.page.get_by_role("tab", name=name).click()
        self.tabs.add(name)
        if key is not None:
            self._done(key)
        self.settle()  # a lazy tab bar reruns the page; a plain one returns at once

    def expander(self, label: str) -> None:
        self.page.locator("[data-testid='stExpander'] summary").filter(has_text=label).click()
        self.expanders.add(label)
        self.page.wait_for_timeout(200)

    def download(self, key: str) -> bytes:
        """Click a download button; returns the file (checked against its format's signature)."""
        with self.page.expect_download(timeout=180_000) as dl:
            self._button(key).click()
        data = Path(dl.value.path()).read_bytes()
        self._done(key)
        fmt = key.rsplit("_", 1)[-1]
        assert data, f"{key}: empty download"
        if fmt in SIGNATURES:
            assert data.startswith(SIGNATURES[fmt]), f"{key}: not a {fmt} file: {data[:16]!r}"
        elif fmt == "svg":
            assert b"<svg" in data[:2000], f"{key}: not an SVG"
        elif fmt == "csv":
            assert b"," in data.splitlines()[0], f"{key}: no CSV header"
        self.assert_clean()
        return data

    def download_all(self) -> None:
        """Every figure download button the page shows now (visible ones; tabs are opened by the caller)."""
        for key, visible in self.page.evaluate(_CONTROLS_JS):
            if visible and re.search(r"_dl_.*_(png|svg|pdf|csv)$", key):
                self.download(key)

    # ---------------------------------------------------------------- coverage
    def assert_all_touched(self) -> None:
        """Every keyed control, tab and expander the page shows was used (the sidebar's on some page)."""
        shown = {_norm(k) for k, _ in self.page.evaluate(_CONTROLS_JS)}
        missing = sorted(k for k in shown if not _shared(k) and k not in self.touched)
        assert not missing, f"controls never used on this page: {missing}"
        self.session_touched.update(f"seen:{k}" for k in shown if _shared(k))
        tabs = set(self.page.get_by_role("tab").all_inner_texts())
        assert tabs <= self.tabs, f"tabs never opened: {sorted(tabs - self.tabs)}"
        exps = {t.strip() for t in self.page.locator("[data-testid='stExpander'] summary").all_inner_texts()}
        assert all(any(x in e for x in self.expanders) for e in exps), f"expanders never opened: {exps}"

    # ---------------------------------------------------------------- the shared sidebar
    def cut(self, choice: str) -> None:
        """Sigma cut in the sidebar: 'none', '1σ', '2σ', '3σ' or 'free k'."""
        self.radio("_w_g_cut_choice", choice)


def _caption(page, prefix: str) -> str:
    texts = page.locator("[data-testid='stCaptionContainer']").all_inner_texts()
    return next((t for t in texts if t.startswith(prefix)), "")


# ------------------------------------------------------------------------------------------ pages
def test_home_and_the_sidebar(ui, app_env):
    """Home: its figure and downloads, and every control of the sidebar (data set, model, methods,
    sigma cut with a free k, the zip of all figures)."""
    ui.goto()
    assert "PPNN Studio" in ui.page.title()
    table = ui.page.locator("[data-testid='stDataFrame']").first.inner_text()
    assert "not generated yet" not in table  # Home simulated the missing default sets and redrew the table
    # the default model follows the data set: the shipped full-physics model for water200_full
    assert ui.value("_w_g_model") == "ppnn-water200-full"
    before = ui.traces()
    ui.cut("1σ")
    after = ui.traces()
    assert after != before and "1 sigma" in after
    ui.cut("free k")
    ui.number("_w_g_cut_k", 1.5)
    assert "1.5 sigma" in ui.traces()
    ui.cut("none")
    ui.select("_w_g_methods", "SLP")
    assert "SLP" in ui.traces()
    ui.unselect("_w_g_methods", "SLP")
    assert "SLP" not in ui.traces()
    ui.select("_w_g_dataset", "water200_em")
    assert ui.value("_w_g_model") == "ppnn-water200-em"  # follows: EM set, EM model
    ui.select("_w_g_model", "ppnn-water200-em-study")  # a pick of the user is kept
    assert ui.value("_w_g_model") == "ppnn-water200-em-study"
    ui.download_all()
    zipped = ui.download(next(k for k, shown in ui.page.evaluate(_CONTROLS_JS) if k.startswith("g_dl_zip") and shown))
    path = ui.tmp / "figures.zip"
    path.write_bytes(zipped)
    with zipfile.ZipFile(path) as zf:
        names = set(zf.namelist())
        assert {"fig-rmse-home.png", "fig-rmse-home.svg", "fig-rmse-home.pdf", "fig-rmse-home.csv"} <= names
        assert zf.read("fig-rmse-home.png")[:8] == SIGNATURES["png"]
        header = zf.read("fig-rmse-home.csv").decode().splitlines()[0]
        assert "rmse_mm" in header and "z_mm" in header
    ui.assert_all_touched()


def test_navigation_is_the_same_from_a_page_url(app_env, app_root, browser, session_touched, tmp_path):
    """A fresh server whose first request is a page URL shows the app's sections (no 'app' entry);
    widgets keep their values from the first rerun on; every link keeps the same navigation."""
    server = _serve(app_root, app_env)
    url = next(server)
    context = browser.new_context(viewport={"width": 1400, "height": 1000})
    try:
        page = context.new_page()
        page.set_default_timeout(180_000)
        ui = UI(page, url, session_touched, tmp_path)
        ui.goto("Deviation_distributions")

        def sections() -> dict[str, list[str]]:
            out: dict[str, list[str]] = {}
            current = "(none)"
            for el in page.locator("[data-testid='stSidebarNav'] [data-testid='stNavSectionHeader'],"
                                   " [data-testid='stSidebarNav'] [data-testid='stSidebarNavLink']").all():
                text = el.inner_text().strip()
                if el.get_attribute("data-testid") == "stNavSectionHeader":
                    current = text
                    out[current] = []
                else:
                    out.setdefault(current, []).append(text)
            return out

        def picked(key: str) -> str:
            return ui.box(key).locator("[data-testid='stRadioOption'][data-selected='true']").inner_text().strip()

        assert sections() == SECTIONS
        before = ui.traces()
        ui.radio("dev_direction", "y (dphi, dy)")  # the first rerun of a page opened directly
        assert ui.traces_changed(before) and picked("dev_direction") == "y (dphi, dy)"
        ui.cut("2σ")  # the value of the first rerun is kept
        assert picked("dev_direction") == "y (dphi, dy)" and picked("_w_g_cut_choice") == "2σ"
        for title in [t for titles in SECTIONS.values() for t in titles]:
            ui.nav(title, chart=False)
            assert sections() == SECTIONS, title
            if any(k == "_w_g_cut_choice" for k, _ in page.evaluate(_CONTROLS_JS)):
                assert picked("_w_g_cut_choice") == "2σ", title  # the sidebar cut is shared by every page
    finally:
        context.close()
        server.close()


def test_data_page(ui, app_env, tmp_path):
    """Data: summary (slider, downloads, generate a missing default set), simulate (every field, any
    energy: the MLP is then calibrated from the set's own record), upload (broken and valid files)."""
    settings_dir = Path(app_env["PPNN_APP_DATA_DIR"])
    missing = discovery.default_dataset_path("slab230_full", AppSettings.from_env(app_env))
    missing.unlink(missing_ok=True)
    ui.goto("Data", chart=False)
    ui.select("_w_g_dataset", "slab230_full")
    ui.tab("Summary")
    ui.click("data_generate")
    assert missing.is_file()
    ui.page.wait_for_selector(CHART, state="visible")
    before = ui.traces()
    ui.slider("data_n_tracks_shown", 3)
    assert ui.traces_changed(before)
    ui.download_all()

    ui.tab("Simulate")
    ui.select("data_sim_phantom", "slab")
    ui.select("data_sim_phantom", "water")
    ui.select("data_sim_physics", "em")
    ui.number("data_sim_energy_MeV", 250, submit=False)
    ui.number("data_sim_protons", 600, submit=False)
    ui.number("data_sim_seed", 5, submit=False)
    ui.submit("data_sim_form", "Simulate")
    name = "sim-water250MeV-em-n600-s5.h5"
    assert (settings_dir / name).is_file()
    assert name in ui.page.locator("[data-testid='stAlertContentSuccess']").first.inner_text()
    ui.number("data_sim_thickness_mm", 100, submit=False)  # water of another thickness
    ui.submit("data_sim_form", "Simulate")
    thin = "sim-water100mm-250MeV-em-n600-s5.h5"
    assert thin in ui.page.locator("[data-testid='stAlertContentSuccess']").first.inner_text()
    ui.tab("Summary")
    assert "100 mm" in ui.page.locator("[data-testid='stMetric']").filter(has_text="Thickness").inner_text()
    ui.tab("Simulate")

    ui.tab("Upload")
    ui.number("data_upload_gate_energy", 230)
    broken = tmp_path / "broken.h5"
    broken.write_bytes(b"this is not an HDF5 file")
    before = sorted(p.name for p in settings_dir.iterdir())
    ui.upload("data_upload_file", broken, errors_ok=True)
    err = ui.page.locator("[data-testid='stAlertContentError']").filter(has_text="Upload refused")
    assert "expected an HDF5" in err.inner_text()
    assert sorted(p.name for p in settings_dir.iterdir()) == before  # nothing written
    good = tmp_path / "mine.h5"
    shutil.copyfile(settings_dir / name, good)
    ui.upload("data_upload_file", good)
    assert "Saved as mine" in ui.page.locator("[data-testid='stAlertContentSuccess']").first.inner_text()
    ui.tab("Summary")  # now of the uploaded set, with its own figure
    assert "mine" in ui.page.locator("[data-testid='stHeading']").filter(has_text="mine").first.inner_text()
    ui.download_all()
    ui.assert_all_touched()

    # the simulated 250 MeV set is usable on a figure page: the MLP calibrated from its record
    ui.select("_w_g_dataset", name)
    ui.nav("RMSE vs depth")
    assert "MLP" in ui.traces()
    assert "fitted from this water track set" in _caption(ui.page, "MLP calibration:")


def test_models_page(ui, app_env, tmp_path):
    """Models: the table, a refused upload, an accepted upload (one atomic folder)."""
    model_dir = Path(app_env["PPNN_APP_MODEL_DIR"])
    ui.goto("Models", chart=False)
    src = model_dir / "ppnn-water230-full"
    w, m = tmp_path / "weights.safetensors", tmp_path / "meta.json"
    w.write_bytes(b"\x80\x04junk-pickle")
    m.write_text('{"energy_MeV": 200}')
    ui.upload("models_upload_files", w, m, errors_ok=True)
    assert "safetensors" in ui.page.locator("[data-testid='stAlertContentError']").first.inner_text()
    ui.remove_uploads("models_upload_files", errors_ok=True)
    before = {p.name for p in model_dir.iterdir()}
    (tmp_path / "good").mkdir()
    w, m = tmp_path / "good" / "model.safetensors", tmp_path / "good" / "meta.json"  # new files for the input
    shutil.copyfile(src / "model.safetensors", w)
    shutil.copyfile(src / "meta.json", m)
    ui.upload("models_upload_files", w, m)
    new = {p.name for p in model_dir.iterdir()} - before
    assert len(new) == 1 and not next(iter(new)).startswith(".")
    assert "does not fit" in ui.page.locator("[data-testid='stAlertContentWarning']").first.inner_text()
    ui.assert_all_touched()
    shutil.rmtree(model_dir / new.pop())


def test_rmse_page(ui):
    ui.goto("RMSE_vs_depth")
    # PPNN+: its predicted sigma beside its RMSE, then the efficiency curves
    ui.select("_w_g_methods", "PPNN+")
    assert "PPNN+" in ui.traces() and "predicted sigma" in ui.traces()
    ui.toggle("rmse_show_sigma")
    assert "predicted sigma" not in ui.traces()
    ui.toggle("rmse_efficiency")
    ui.page.wait_for_selector(f"{CHART} >> nth=1", state="visible")
    assert "own predicted uncertainty" in ui.traces() and "k-sigma cut (rms sigma)" in ui.traces()
    ui.toggle("rmse_efficiency")  # off again: the rest of the test times the RMSE figure alone
    ui.unselect("_w_g_methods", "PPNN+")
    n_before = len(json.loads(ui.traces())[0])
    ui.toggle("rmse_compare_cuts")
    assert len(json.loads(ui.traces())[0]) > n_before
    ui.toggle("rmse_show_bands")
    ui.select("rmse_extra", "water230_full")
    ui.cut("3σ")
    before = ui.traces()
    ui.radio("_w_g_cut_sigma", "rms")  # the cut's sigma: the whole distribution's standard deviation
    assert ui.traces_changed(before)
    before = ui.traces()
    ui.radio("_w_g_cut_vars", "E + own angle")  # the study's cut variables
    assert ui.traces_changed(before)
    ui.download_all()
    ui.assert_all_touched()


def test_deviation_page(ui):
    ui.goto("Deviation_distributions")
    before = ui.traces()
    ui.radio("dev_direction", "y (dphi, dy)")
    assert ui.traces_changed(before)
    ui.select("dev_extra", "water230_full")
    ui.cut("1σ")
    ui.download_all()
    ui.assert_all_touched()


def test_error_vs_deviation_page(ui):
    ui.goto("Error_vs_deviation")
    before = ui.traces()
    ui.radio("err_variable_kind", "dx (position)")
    assert ui.traces_changed(before)
    ui.number("err_bin_dx_mm", 0.5)
    ui.radio("err_variable_kind", "dtheta (angle)")
    ui.number("err_bin_dtheta_mrad", 5)
    ui.number("err_range_sigmas", 4)
    ui.radio("err_direction", "both")
    ui.radio("err_direction", "y")
    ui.cut("2σ")
    ui.toggle("err_show_scatter")
    assert ui.page.locator("div.stPlotlyChart").count() == 2
    ui.download_all()
    # the log axes carry short labels (plotly's own log ticks, not the primary grid's long decimals)
    ticks = ui.page.evaluate("() => Array.from(document.querySelectorAll('.y2tick text')).map(e => e.textContent)")
    assert ticks and all(len(t) <= 5 for t in ticks), ticks
    ui.assert_all_touched()


def test_track_explorer_page(ui):
    """Delta-RMSE, tracks by quantile (groups, seed, Re-draw: once a crash) and any track by index."""
    ui.goto("Track_explorer")
    ui.tab("Delta-RMSE distribution", "drmse_tab")
    ui.download_all()
    ui.tab("Tracks by quantile", "drmse_tab")
    picked = _caption(ui.page, "Track indices")
    ui.click("drmse_redraw")  # seed 0 -> 1, no StreamlitWidgetAlreadyInstantiatedError
    assert ui.box("drmse_seed").locator("input").input_value() == "1"
    assert _caption(ui.page, "Track indices") not in ("", picked)
    ui.number("drmse_seed", 7)
    ui.click("drmse_redraw")
    assert ui.box("drmse_seed").locator("input").input_value() == "8"
    ui.radio("drmse_mode", "quartiles, last split in two")
    titles = ui.page.evaluate(
        "() => Array.from(document.querySelectorAll('.js-plotly-plot'))"
        ".map(g => g.layout.title && g.layout.title.text)")
    assert not any("<b>" in str(t) for t in titles), titles  # one weight: the figure's own title
    ui.download_all()
    ui.tab("Any track", "drmse_tab")
    ui.number("drmse_index", 3)
    ui.page.wait_for_function(
        "() => Array.from(document.querySelectorAll('div.stPlotlyChart .js-plotly-plot')).some(g =>"
        " g.layout && g.layout.title && /Track 3/.test(String(g.layout.title.text || '')))")
    ui.download_all()
    ui.cut("1σ")
    ui.assert_all_touched()


def test_second_derivative_page(ui):
    ui.goto("Second_derivative")
    ui.toggle("d2_all_tracks")
    assert _caption(ui.page, "all ")
    ui.expander("Depth of the maximum")
    ui.cut("2σ")
    ui.download_all()
    ui.assert_all_touched()


def test_slab_page(ui):
    ui.goto("Slab_phantom")
    before = ui.traces()
    ui.cut("3σ")
    assert ui.traces_changed(before)
    ui.download_all()
    ui.assert_all_touched()


def test_execution_time_page(ui):
    ui.goto("Execution_time")
    before = ui.traces()
    ui.toggle("time_include_study")
    assert ui.traces_changed(before)
    current = ui.value("time_file")
    ui.select("time_file", "timing.json" if "older" in current else "older.json")
    ui.download_all()
    ui.assert_all_touched()


def test_imaging_page(ui, tmp_path):
    """Imaging: a radiograph at the small default (PPNN_APP_IMAGING_PROTONS), the profile line,
    every figure download, HDF5 and MetaImage; then a tiny CT slice of the CTP404 with its RSP table;
    a DICOM CT slice uploaded and imaged with its known hull (the outline drawn); a CT volume."""
    ui.goto("Imaging")
    before = ui.traces()
    ui.slider("imaging_profile_mm", 3)
    assert ui.traces_changed(before)
    ui.download_all()
    assert ui.download("imaging_dl_h5").startswith(b"\x89HDF\r\n\x1a\n")
    ui.select("imaging_export_method", "MLP")
    assert ui.download("imaging_dl_mha").startswith(b"ObjectType = Image")
    ui.radio("imaging_mode", "CT slice")
    ui.select("imaging_phantom", "ctp404")
    ui.select("imaging_methods", "CSP")
    ui.number("imaging_protons", 2000, submit=False)
    ui.number("imaging_angles", 4, submit=False)
    ui.number("imaging_depth_mm", 50, submit=False)
    ui.number("imaging_seed", 2, submit=False)
    ui.submit("imaging_form", "Compute")
    # a cold numba cache compiles the CT kernels on this first CT run: wait for the RSP table itself
    ui.page.wait_for_selector("[data-testid='stDataFrame']", state="visible", timeout=240_000)
    ui.settle()
    assert ui.page.locator("[data-testid='stDataFrame']").count() == 1  # the RSP table
    names = [str(t[0]) for fig in json.loads(ui.traces()) for t in fig]
    assert "csp" in names and "true" not in names, names
    ui.download_all()
    assert ui.download("imaging_dl_h5").startswith(b"\x89HDF\r\n\x1a\n")
    # a DICOM CT slice as a phantom: uploaded, picked, its CT with the known hull (PPNN left out in one line)
    ui.expander("Upload a DICOM CT slice")
    ui.upload("imaging_upload", write_ct_dicom(tmp_path / "disc.dcm"))
    ok = ui.page.locator("[data-testid='stAlertContentSuccess']").filter(has_text="Offered as phantom")
    assert "uploaded: disc.dcm" in ok.inner_text()
    assert ui.value("imaging_phantom") == "uploaded: disc.dcm"
    ui.radio("imaging_hull", "known")
    ui.submit("imaging_form", "Compute")
    ui.page.wait_for_function("JSON.stringify(Array.from(document.querySelectorAll('div.stPlotlyChart "
                              ".js-plotly-plot')).map(g => (g.data || []).map(t => t.name))).includes('hull (known)')",
                              timeout=240_000)
    ui.settle()
    assert "PPNN: no path model on a hull segment" in ui.page.locator(
        "[data-testid='stAlertContentInfo']").first.inner_text()
    ui.download_all()  # the figures with the hull's outline export too
    ui.assert_all_touched()
    # a tiny CT volume: nothing is computed until Compute; then each cursor slider moves its plane
    ui.radio("imaging_mode", "CT volume")
    assert ui.page.get_by_text("Press Compute to make the volume.").is_visible()
    ui.slider("imaging_vol_protons", -1)  # one step (1000) below the small default
    ui.slider("imaging_vol_angles", -32)  # 36 -> 4
    ui.slider("imaging_vol_slices", -6)  # 8 -> 2
    ui.radio("imaging_vol_beam", "cone")  # the 3-D CTP404 (the mode's first phantom) in a cone beam
    ui.radio("imaging_vol_binning", "depth")
    ui.radio("imaging_hull", "known")  # the module's cylinder, extruded along y
    ui.submit("imaging_form", "Compute")
    # RTK and the volume's kernels load on this first volume: wait for its two figures
    ui.page.wait_for_function("document.querySelectorAll('div.stPlotlyChart .js-plotly-plot').length == 2",
                              timeout=240_000)
    ui.settle()
    cap = _caption(ui.page, "41 x ")
    assert "x 2 x" in cap and "cone beam (source 1000 mm" in cap and "binning depth" in cap, cap  # 41 x 2 x 41
    assert "hull known (" in cap, cap
    # a cursor slider changes a plane's values and the cursor lines, not the traces' axes: poll the lines
    lines_js = ("() => JSON.stringify(Array.from(document.querySelectorAll('div.stPlotlyChart .js-plotly-plot'))"
                ".map(g => ((g.layout || {}).shapes || []).map(s => [s.name, s.x0, s.y0])))")
    for key, steps in (("imaging_vol_x_mm", 3), ("imaging_vol_y_mm", -1), ("imaging_vol_z_mm", -4)):
        before = ui.page.evaluate(lines_js)
        ui.slider(key, steps)
        for _ in range(60):
            if ui.page.evaluate(lines_js) != before:
                break
            ui.page.wait_for_timeout(500)
            ui.settle()
        assert ui.page.evaluate(lines_js) != before, f"{key}: the cursor lines did not move"
    ui.download_all()
    ui.select("imaging_vol_export", "truth")
    mha = ui.download("imaging_vol_dl_mha")
    assert mha.startswith(b"ObjectType = Image") and b"DimSize = 41 2 41" in mha[:1000]
    ui.assert_all_touched()


def test_scanner_page(ui):
    """Scanner: the shipped silicon-strip scanner at the small default, every figure download, the
    methods, cuts and sweeps; another shipped scanner; every edit field, an invalid cone beam (one
    error line), then a valid edited scanner with EM physics."""

    def select(key: str, option: str) -> None:
        # scroll first and let the four charts settle: a chart still resizing scrolls the page,
        # which closes a selectbox's list before the option is clicked (seen on the loaded machine)
        ui.box(key).scroll_into_view_if_needed()
        ui.page.wait_for_timeout(1500)
        ui.select(key, option)

    ui.goto("Scanner")
    # the four charts are drawn one after another once the run is over: wait for the fourth
    ui.page.wait_for_function("document.querySelectorAll('div.stPlotlyChart .js-plotly-plot').length >= 4",
                              timeout=120_000)
    assert len(json.loads(ui.traces())) == 4  # RMSE vs depth, degradation, tracker sweep, divergence
    ui.download_all()
    before = ui.traces()
    ui.radio("scanner_cut", "3 sigma")
    assert ui.traces_changed(before) and "3 sigma" in ui.traces()
    select("scanner_methods", "energy-adaptive MLP")
    assert "energy-adaptive MLP" in ui.traces()
    ui.unselect("scanner_methods", "energy-adaptive MLP")
    select("scanner_sweep_parameter", "material x/X0")
    select("scanner_sweep_metric", "at the entrance face")
    ui.radio("scanner_sweep_cut", "no cut")
    select("scanner_base", "thick-tracker")
    ui.toggle("scanner_edit")
    assert ui.box("scanner_sigma_p_mm").get_by_role("spinbutton").input_value() == "0.1500"  # the base's value
    for key, value in (("scanner_sigma_p_mm", 0.1), ("scanner_x_over_X0_percent", 1.0),
                       ("scanner_inner_distance_mm", 40), ("scanner_pair_spacing_mm", 60),
                       ("scanner_energy_resolution_percent", 2), ("scanner_divergence_mrad", 2),
                       ("scanner_spot_sigma_mm", 1), ("scanner_field_mm", 80), ("scanner_spot_spacing_mm", 10),
                       ("scanner_source_distance_mm", 0), ("scanner_protons", 3000), ("scanner_seed", 2)):
        ui.number(key, value, submit=False)
    select("scanner_beam_kind", "cone")
    ui.radio("scanner_physics", "em")
    ui.submit("scanner_form", "Simulate", errors_ok=True)
    err = ui.page.locator("[data-testid='stAlertContentError']")
    assert err.count() == 1 and "source_distance_mm" in err.first.inner_text(), err.all_inner_texts()
    ui.number("scanner_source_distance_mm", 2000, submit=False, errors_ok=True)  # the line stays until sent
    ui.submit("scanner_form", "Simulate")
    ui.page.wait_for_selector(CHART, state="visible")
    assert "thick-tracker (edited)" in _caption(ui.page, "thick-tracker (edited)")
    ui.download_all()
    ui.assert_all_touched()


def test_dose_page(ui, app_env):
    """Dose: without a results file one line and the new-run form; every field of the form and a tiny
    two-seed run (20 000 protons, 8 angles, 2 mm pixels: CI bands), shown at once; the filters, the dose
    range, every download; then a results file (synthetic, tests/dosefix.py) shown as the benchmark's."""
    from dosefix import results

    from ppnn.analysis.dose_study import write_dose_results

    path = Path(app_env["PPNN_APP_DOSE_RESULTS"])
    path.unlink(missing_ok=True)
    ui.goto("Dose", chart=False)
    info = " | ".join(ui.page.locator("[data-testid='stAlertContentInfo']").all_inner_texts())
    assert "No benchmark results at" in info, info
    ui.expander("New run")
    ui.select("dose_phantom", "ctp404")
    ui.unselect("dose_run_methods", "PPNN")
    ui.select("dose_run_methods", "CSP")
    ui.unselect("dose_run_policies", "none")
    ui.select("dose_run_policies", "oracle")
    for key, value in (("dose_protons", 20_000), ("dose_seeds", 2), ("dose_pixel_mm", 2), ("dose_angles", 8)):
        ui.number(key, value, submit=False)
    ui.submit("dose_form", "Run")
    ui.page.wait_for_selector(CHART, state="visible")
    assert "2 seed(s) (1, 2) of ctp404: 20,000 protons, 8 angles, 2.0 mm pixels" in _caption(ui.page, "2 seed(s)")
    names = [str(t[0]) for t in json.loads(ui.traces())[0]]
    assert "CSP x oracle" in names and "CSP x oracle 95 % CI" in names and "PPNN x none" not in names, names
    before = ui.traces()
    ui.unselect("dose_methods", "CSP")
    assert ui.traces_changed(before) and "CSP x oracle" not in ui.traces()
    ui.select("dose_methods", "CSP")
    ui.unselect("dose_policies", "oracle")
    assert "x oracle" not in ui.traces()
    ui.select("dose_policies", "oracle")
    before = ui.traces()
    handle = ui.box("dose_range").get_by_role("slider").first  # two handles: the lower one
    handle.focus()
    handle.press("ArrowRight")
    ui._done("dose_range")
    ui.settle()
    assert ui.traces_changed(before)
    ui.download_all()
    assert ui.download("dose_dl_table_csv").startswith(b"method,policy,dose_needed_mGy")

    res = results()
    write_dose_results(path, res)
    ui.radio("dose_source", "benchmark results")
    ui.page.wait_for_selector(CHART, state="visible")
    info = " | ".join(ui.page.locator("[data-testid='stAlertContentInfo']").all_inner_texts())
    assert res["answer"] in info, info
    assert "3 seed(s) (1, 2, 3) of ctp404" in _caption(ui.page, "3 seed(s)")
    names = [str(t[0]) for t in json.loads(ui.traces())[0]]
    assert "PPNN x sigma-3 95 % CI" in names and "PPNN x sigma-3: needed dose" in names, names
    ui.download_all()
    ui.assert_all_touched()
    path.unlink()


def test_training_history_page(ui):
    ui.goto("Training_history")
    y_type = "() => document.querySelector('div.stPlotlyChart .js-plotly-plot')._fullLayout.yaxis.type"
    assert ui.page.evaluate(y_type) == "log"
    ui.toggle("hist_log_y")
    assert ui.page.evaluate(y_type) == "linear"
    ui.download_all()
    ui.assert_all_touched()


def test_train_page(ui, app_env):
    """Train: every field of the form, a one-epoch training with a live curve, the model saved."""
    model_dir, data_dir = Path(app_env["PPNN_APP_MODEL_DIR"]), Path(app_env["PPNN_APP_DATA_DIR"])
    shutil.rmtree(model_dir / "ppnn-e2e", ignore_errors=True)  # left by an interrupted run in a reused root
    ui.goto("Train", chart=False)
    ui.radio("train_source", "the picked data set water200_full")
    ui.radio("train_source", "a fresh simulation like water200_full (training seeds, never used for evaluation)")
    ui.number("train_protons", 1500, submit=False)
    ui.select("train_recipe", "paper")
    ui.select("train_recipe", "fast")
    ui.number("train_epochs", 1, submit=False)
    ui.number("train_seed", 3, submit=False)
    ui.number("train_max_tracks", 2000, submit=False)
    ui.text("train_name", "ppnn-e2e", submit=False)
    ui.submit("train_form", "Train")
    assert (model_dir / "ppnn-e2e" / "meta.json").is_file()
    assert "Saved model" in ui.page.locator("[data-testid='stAlertContentSuccess']").first.inner_text()
    ui.page.wait_for_selector(CHART, state="visible")  # the live loss curve
    ui.assert_all_touched()
    shutil.rmtree(model_dir / "ppnn-e2e")
    (data_dir / "train-water200_full-n1500-s3.h5").unlink()  # the other pages list it otherwise


def test_scan_page(ui):
    """Scan: a small Dask job on a LocalCluster of one worker process with every control (stored stages,
    a kept output folder); one progress bar per stage and the loopback dashboard link while it runs; the
    result figure and its files; then a bad scheduler address is one message."""
    ui.goto("Cluster_run", chart=False)
    ui.number("scan_protons", 3000, submit=False)
    ui.radio("scan_physics", "em")
    ui.select("scan_method", "slp")
    ui.select("scan_method", "mlp-numba")
    ui.number("scan_seed", 4, submit=False)
    ui.number("scan_protons_per_task", 1000, submit=False)
    ui.toggle("scan_fused")  # off: a simulate stage writes a track store, then reconstruct+bin
    ui.number("scan_workers", 1, submit=False)
    out = ui.tmp / "scan-out"
    ui.text("scan_out", str(out), submit=False)
    key = "FormSubmitter-scan_form-Run"
    ui._button(key).click()
    ui._done(key)
    link = ui.page.locator("[data-testid='stMarkdownContainer'] a").filter(has_text="/status")
    link.first.wait_for(timeout=240_000)  # shown while the job runs
    assert urlparse(link.first.get_attribute("href")).hostname == "127.0.0.1"
    ui.settle()
    ui.page.wait_for_selector(CHART, state="visible")
    bars = " | ".join(ui.page.locator("[data-testid='stProgress']").all_inner_texts())
    for text in ("Simulate: 3 / 3 chunks", "Reconstruct and bin: 3 / 3 chunks", "Reduce (tree sum): 2 / 2 additions"):
        assert text in bars, bars
    assert any("cluster was closed" in t for t in ui.page.locator("[data-testid='stCaptionContainer']").all_inner_texts())
    assert "tracks binned" in ui.page.locator("[data-testid='stAlertContentSuccess']").first.inner_text()
    ui.download_all()
    assert ui.download("scan_dl_result_safetensors") == (out / "result.safetensors").read_bytes()
    assert json.loads(ui.download("scan_dl_result_json"))["meta"]["source"]["seed"] == 4
    run = json.loads(ui.download("scan_dl_run_json"))
    assert run["protons_per_task"] == 1000 and run["cluster"]["workers"] == 1
    ui.expander("run.json")
    ui.radio("scan_cluster", "a running scheduler")
    ui.text("scan_scheduler", "localhost:1", submit=False)
    ui.submit("scan_form", "Run", errors_ok=True)
    err = ui.page.locator("[data-testid='stAlertContentError']")
    assert err.count() == 1 and "tcp://HOST:PORT" in err.first.inner_text()
    ui.assert_all_touched()


def test_every_shared_control_and_link_was_used(session_touched):
    """The sidebar's controls (seen on the pages above) were each used, and every navigation link followed.

    Runs last (file order); alone it has nothing to check."""
    seen = {k[5:] for k in session_touched if k.startswith("seen:")}
    if not seen:
        pytest.skip("run with the page tests above")
    assert seen <= session_touched, f"sidebar controls never used: {sorted(seen - session_touched)}"
    links = {f"nav:{t}" for titles in SECTIONS.values() for t in titles}
    assert links <= session_touched, f"navigation links never followed: {sorted(links - session_touched)}"
