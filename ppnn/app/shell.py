"""Page set-up shared by ``app.py`` and every page: navigation, session defaults and the global sidebar.

``app.py`` declares the navigation with :func:`navigation` and runs the picked page
inside :func:`serving_pages`. Streamlit itself runs the files of ``pages/`` directly
while no ``st.navigation`` call has been seen by the server process (a fresh
server's first request to a page URL such as ``/Track_explorer``; every
``AppTest`` run), with its folder navigation (an "app" entry, file names). Then
:func:`page_setup` declares app.py's navigation, runs the page through it and ends
the direct run, so the sidebar and the widgets are the same however a page is
reached.

Every page starts with ``ctx = page_setup("rmse", "RMSE vs depth")``. The sidebar
(one sigma-cut control, methods, data set and model pickers, the zip export of
all figures) is drawn by the same function on every page, so it looks and
behaves the same everywhere. Persistent values live under ``g_*`` keys; the
widgets use ``_w_g_*`` keys and copy their value back on change (Streamlit drops
the state of widgets that a page run does not draw).
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field

import streamlit as st

from ppnn.app import cached, discovery, panels, state
from ppnn.app.discovery import DatasetEntry, ModelEntry
from ppnn.app.settings import PROJECT_DIR, AppSettings
from ppnn.core.errors import ModelError, PPNNError
from ppnn.eval.cuts import DEFAULT_CUT, CutDefinition

__all__ = ["PageContext", "page_setup", "get_settings", "navigation", "serving_pages"]

#: per script-run thread: True while app.py runs the page picked by its navigation
_NAV = threading.local()


def navigation():
    """``st.navigation`` of :data:`ppnn.app.state.PAGE_TABLE` (sections Start, Figures, PPNN, Scale out).

    The same declaration for ``app.py`` and for a page that Streamlit runs directly.
    """
    sections: dict[str, list] = {}
    for file, title, icon, section in state.PAGE_TABLE:
        sections.setdefault(section, []).append(
            st.Page(str(PROJECT_DIR / "pages" / file), title=title, icon=icon, default=(file == state.PAGE_TABLE[0][0])))
    # expanded: from 13 pages on Streamlit folds the list after 10 links ("View 3 more") unless told not to
    return st.navigation(sections, expanded=True)


@contextlib.contextmanager
def serving_pages() -> Iterator[None]:
    """Mark the current script run as app.py running its navigation's page."""
    _NAV.active = True
    try:
        yield
    finally:
        _NAV.active = False


@dataclass(frozen=True)
class PageContext:
    """What a page needs from the global sidebar.

    Attributes
    ----------
    settings : AppSettings
    datasets, models : list
        Everything on disk (models with readable ``meta.json``).
    dataset : DatasetEntry or None
        The picked data set (may not be generated yet: see ``cached.ensure_dataset``).
    model : ModelEntry or None
        The picked PPNN model.
    methods : tuple of str
        Methods to show (``'mlp'``, ``'ppnn'``, ``'ppnn-plus'``, ``'slp'``, ``'csp'``).
    cut_k : float or None
        Sigma cut (None: no cut).
    cut_definition : CutDefinition
        How the cut's sigma is got (core fit or rms) and which variables it applies to.
    """

    settings: AppSettings
    datasets: list[DatasetEntry]
    models: list[ModelEntry]
    dataset: DatasetEntry | None
    model: ModelEntry | None
    methods: tuple[str, ...]
    cut_k: float | None
    page: str = ""
    notes: list[str] = field(default_factory=list)
    cut_definition: CutDefinition = DEFAULT_CUT

    @property
    def cut_label(self) -> str:
        label = state.cut_label(self.cut_k)
        if self.cut_k is None or self.cut_definition == DEFAULT_CUT:
            return label
        return f"{label} ({self.cut_definition.sigma}, {self.cut_definition.variables} variables)"


def get_settings() -> AppSettings:
    """Settings from the environment (read each run: cheap, and tests change them)."""
    return AppSettings.from_env()


def _sync(key: str) -> None:
    st.session_state[key] = st.session_state[state.widget_key(key)]


def _pick_model() -> None:
    _sync("g_model")
    st.session_state["g_model_user"] = True


def _default_model(settings: AppSettings, models: Sequence[ModelEntry], dataset: DatasetEntry) -> ModelEntry | None:
    """The shipped model for the data set (``discovery.preferred_model``), from the file's
    attributes or, before a default set is simulated, from its configuration."""
    dmeta = None
    if dataset.exists:
        try:
            dmeta = cached.dataset_meta(cached.stamp(dataset.path))
        except (PPNNError, OSError):  # unreadable file: the page says why
            return None
    else:
        dmeta = discovery.expected_meta(dataset, settings)
    if dmeta is None:
        return None
    try:
        return discovery.preferred_model(models, dmeta, settings.model_dirs)
    except ModelError:  # none fits: the pages say why (panels.resolve_model)
        return None


def _persistent(key: str, options: Sequence | None = None):
    """Copy persistent ``key`` into its widget key (fixing a value no longer offered)."""
    value = st.session_state.get(key)
    if options is not None:
        opts = list(options)
        if isinstance(value, list):
            value = [v for v in value if v in opts]
        elif value not in opts:
            value = opts[0] if opts else None
        st.session_state[key] = value
    st.session_state[state.widget_key(key)] = value
    return {"key": state.widget_key(key), "on_change": _sync, "args": (key,)}


def _sidebar(settings: AppSettings, page: str, show: Sequence[str]) -> PageContext:
    datasets = discovery.list_datasets(settings)
    models = [m for m in discovery.list_models(settings.model_dirs) if m.error is None]
    by_key = {d.key: d for d in datasets}
    by_model = {m.name: m for m in models}
    sb = st.sidebar
    dataset = model = None
    if "dataset" in show and datasets:
        keys = list(by_key)
        sb.selectbox("Data set", keys, format_func=lambda k: by_key[k].label,
                     help="Track set to analyse (Data page: simulate or upload more)",
                     **_persistent("g_dataset", keys))
        dataset = by_key.get(st.session_state["g_dataset"])
    if "model" in show:
        if models:
            # the study's PPNN models; a PPNN+ model follows the data set (panels.resolve_plus_model)
            names = [n for n, m in by_model.items() if (m.meta or {}).get("architecture", {}).get("type") != "ppnn-plus"]
            if not st.session_state.get("g_model_user") and dataset is not None:
                best = _default_model(settings, models, dataset)  # follows the data set until the user picks
                if best is not None:
                    st.session_state["g_model"] = best.name
            kw = _persistent("g_model", names)
            kw["on_change"], kw["args"] = _pick_model, ()
            sb.selectbox("PPNN model", names, help="The shipped models and those of the model folder (Models page: upload). "
                         "Follows the data set until you pick one: the shipped model of its energy, "
                         "plane grid, phantom (else water) and physics. PPNN+ uses the shipped PPNN+ "
                         "model of the data set.", **kw)
            model = by_model.get(st.session_state["g_model"])
        else:
            sb.caption("No PPNN model found in " + str(settings.model_dir))
    methods: tuple[str, ...] = tuple(st.session_state.get("g_methods") or ())
    if "methods" in show:
        sb.multiselect("Methods", list(state.METHODS), format_func=lambda m: state.METHOD_LABELS[m],
                       help="Path estimators to show", **_persistent("g_methods", state.METHODS))
        methods = tuple(m for m in state.METHODS if m in st.session_state["g_methods"])
    cut_k = None
    if "cut" in show:
        sb.radio("Sigma cut", list(state.CUT_CHOICES), horizontal=True,
                 format_func=lambda c: {"none": "none", "free": "free k"}.get(c, f"{c}σ"),
                 help="Keep tracks within k sigma of the core Gaussian fits of energy_out, "
                      "dtheta and dphi (applies to every page)",
                 **_persistent("g_cut_choice", state.CUT_CHOICES))
        if st.session_state["g_cut_choice"] == "free":
            sb.number_input("k (sigmas)", min_value=0.1, max_value=10.0, step=0.1, **_persistent("g_cut_k"))
        cut_k = state.cut_k_from_choice(st.session_state["g_cut_choice"], st.session_state["g_cut_k"])
        sb.radio("Cut sigma", list(state.CUT_SIGMA_LABELS), horizontal=True,
                 format_func=state.CUT_SIGMA_LABELS.get,
                 help="core: sigma of a Gaussian fitted to the core of each distribution (tails excluded); "
                      "rms: standard deviation of the whole distribution (tails included). "
                      "Changing it re-evaluates the data set once.",
                 **_persistent("g_cut_sigma", state.CUT_SIGMA_LABELS))
        sb.radio("Cut variables", list(state.CUT_VARS_LABELS), horizontal=True,
                 format_func=state.CUT_VARS_LABELS.get,
                 help="E, dθ, dφ: a track is kept when its exit energy and both angle differences are within "
                      "k sigma; E + own angle (the study's): the x projection is cut on E and dθ, the y "
                      "projection on E and dφ.",
                 **_persistent("g_cut_vars", state.CUT_VARS_LABELS))
    cut_definition = state.cut_definition_from_state(st.session_state["g_cut_sigma"], st.session_state["g_cut_vars"])
    return PageContext(settings=settings, datasets=datasets, models=models, dataset=dataset, model=model,
                       methods=methods, cut_k=cut_k, page=page, cut_definition=cut_definition)


def page_setup(page: str, title: str, *, show: Sequence[str] = ("dataset", "model", "methods", "cut"),
               icon: str = "🔬") -> PageContext:
    """Configure the page, initialise session state, draw the global sidebar and the title.

    Parameters
    ----------
    page : str
        Page prefix without the underscore (``'rmse'``), used in widget keys.
    title : str
        Page title.
    show : sequence of str
        Which global controls this page uses.
    """
    if not getattr(_NAV, "active", False):
        # Run directly, not by app.py: Streamlit runs pages/ files itself when a fresh server's first
        # request is a page URL. Declare app.py's navigation and run the page through it, as app.py
        # would (same sections, same widget identities as every later run), then end this run.
        page = navigation()
        with serving_pages():
            page.run()
        st.stop()
    st.set_page_config(page_title=f"{title} · PPNN Studio", page_icon=icon, layout="wide")
    state.init_session_state(st.session_state)
    settings = get_settings()
    ctx = _sidebar(settings, page, show)
    panels.sidebar_export_all()
    st.title(title)
    return ctx
