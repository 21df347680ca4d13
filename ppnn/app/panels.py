"""Streamlit building blocks shared by the pages: a figure with its export buttons,
the zip export of every figure of the session, and user-facing error display.

Static images (PNG, SVG, PDF) are produced lazily: the download buttons get a
callable, so Kaleido runs only when a user clicks, and a re-render stays fast.
"""

from __future__ import annotations

import atexit
import contextlib
import logging
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import streamlit as st

from ppnn.analysis import export as ax
from ppnn.analysis.figure_views import FigureView
from ppnn.app import cached, discovery, figure_basket, state
from ppnn.core.errors import ModelError, PPNNError
from ppnn.app.settings import display_path

__all__ = [
    "EvalResult",
    "show_figure",
    "show_view",
    "sidebar_export_all",
    "user_errors",
    "figure_bytes",
    "zip_bytes",
    "progress_bar",
    "run_with_progress",
    "increment_state",
    "ensure_dataset_ui",
    "resolve_model",
    "evaluation_ui",
    "cite_paper",
]

_LOG = logging.getLogger("ppnn.app")

_MIME = {"png": "image/png", "svg": "image/svg+xml", "pdf": "application/pdf", "csv": "text/csv"}


#: kaleido's one server takes one request at a time (its reply queue is shared): exports are serialised
_EXPORT_LOCK = threading.Lock()


@st.cache_resource(show_spinner=False)
def _export_server() -> contextlib.ExitStack:
    """One kaleido server (a headless chromium) for the whole app process, started at the first
    export, so the browser start-up is paid once and not per image.  Closed at interpreter exit."""
    stack = contextlib.ExitStack()
    stack.enter_context(ax.export_server())
    atexit.register(stack.close)
    return stack


def figure_bytes(fig: Any, fmt: str) -> bytes:
    """The figure as ``fmt`` (``png``/``svg``/``pdf``) bytes, via the analysis export."""
    with _EXPORT_LOCK:
        _export_server()
        return ax.figure_bytes(fig, fmt)


def zip_bytes(records: list[figure_basket.FigureRecord]) -> bytes:
    """All registered figures (PNG, SVG, PDF, CSV each) in one zip, via the analysis export."""
    items = [ax.FigureExport(figure_id=rec.name, figure=rec.figure, tables={"": rec.table, **rec.extra_tables})
             for rec in records]
    with _EXPORT_LOCK:
        _export_server()
        return ax.zip_bytes(items)


def _registry() -> dict:
    reg = st.session_state.get("g_figures")
    if not isinstance(reg, dict):
        reg = st.session_state["g_figures"] = {}
    return reg


def _lazy(fn, *args):
    def call() -> bytes:
        try:
            return fn(*args)
        except Exception:  # a failed export must not kill the session; the log keeps the cause
            _LOG.exception("export failed")
            raise

    return call


def show_figure(name: str, fig: Any, table: Any, *, page: str, title: str | None = None,
                note: str | None = None, height: int | None = None, summary: Any = None) -> None:
    """Draw ``fig``, then PNG / SVG / PDF / CSV download buttons, and register it for the zip.

    Parameters
    ----------
    name : str
        Figure name (file names ``<name>.png`` ...; unique within the session).
    fig : plotly.graph_objects.Figure
    table : pandas.DataFrame
        The data behind the figure (the CSV).
    page : str
        Page prefix, for widget keys.
    note : str, optional
        Caption under the figure (e.g. "showing 20 000 of 400 000 points").
    summary : pandas.DataFrame, optional
        A summary table exported with the figure in the zip (``<name>-summary.csv``).
    """
    slug = figure_basket.figure_slug(name)
    if height:
        fig.update_layout(height=height)
    # theme=None: the figure's own layout (ppnn.analysis.style), as exported; Streamlit's theme wraps titles
    # in <b> again on every render (double bold) and re-styles log-axis ticks
    st.plotly_chart(fig, key=f"{page}_chart_{slug}", config={"displaylogo": False}, theme=None)
    if note:
        st.caption(note)
    cols = st.columns([1, 1, 1, 1, 6])
    for col, fmt in zip(cols[:3], ("png", "svg", "pdf")):
        col.download_button(
            f"⬇ {fmt.upper()}", data=_lazy(figure_bytes, fig, fmt), file_name=f"{slug}.{fmt}",
            mime=_MIME[fmt], key=f"{page}_dl_{slug}_{fmt}", on_click="ignore",
        )
    cols[3].download_button(
        "⬇ CSV", data=_lazy(lambda t: t.to_csv(index=False).encode(), table), file_name=f"{slug}.csv",
        mime=_MIME["csv"], key=f"{page}_dl_{slug}_csv", on_click="ignore",
    )
    figure_basket.register_figure(_registry(), name, title=title or name, figure=fig, table=table, page=page,
                             extra_tables={"summary": summary} if summary is not None else None)
    _draw_zip_button()


#: per script-run thread: the sidebar slot of the zip button (refreshed when a figure registers)
_RUN = threading.local()


def _draw_zip_button() -> None:
    slot = getattr(_RUN, "zip_slot", None)
    if slot is None:
        return
    records = figure_basket.registered_figures(_registry())
    _RUN.zip_draws = getattr(_RUN, "zip_draws", 0) + 1
    if not records:
        slot.caption("Figures you open are collected here for a zip export.")
        return
    slot.download_button(
        f"⬇ All {len(records)} figures (zip)", data=_lazy(zip_bytes, records),
        file_name="ppnn-figures.zip", mime="application/zip", key=f"g_dl_zip_{_RUN.zip_draws}",
        on_click="ignore", help="PNG, SVG, PDF and CSV of every figure shown in this session",
    )


def show_view(name: str, view: FigureView, *, page: str, title: str | None = None, note: str | None = None,
              height: int | None = None, summary: bool = False) -> None:
    """:func:`show_figure` of a :class:`~ppnn.analysis.figure_views.FigureView`: its figure, table (the
    CSV) and note (``note`` replaces the view's); ``summary=True`` exports its summary (a DataFrame)
    in the zip too."""
    show_figure(name, view.figure, view.table, page=page, title=title, note=note or view.note, height=height,
                summary=view.summary if summary else None)


def sidebar_export_all() -> None:
    """Sidebar button: every figure of this session (PNG, SVG, PDF, CSV) as one zip.

    Drawn into a placeholder that :func:`show_figure` refreshes, so a figure shown
    for the first time is in the zip without another rerun.
    """
    st.sidebar.divider()
    _RUN.zip_slot = st.sidebar.empty()
    _RUN.zip_draws = 0
    _draw_zip_button()


@contextlib.contextmanager
def user_errors(what: str = "") -> Iterator[None]:
    """Show library errors as messages in the page, never as a traceback.

    ``PPNNError`` (and ``ValueError``/``OSError`` from file handling) become
    ``st.error``; the rest of the ``with`` block is skipped. Anything else (an
    ``ImportError`` of a broken install, a bug) propagates: Streamlit shows it with
    its traceback, loudly.
    """
    try:
        yield
    except PPNNError as exc:
        st.error(f"{what + ': ' if what else ''}{exc}")
    except (ValueError, OSError) as exc:
        _LOG.exception("user error")
        st.error(f"{what + ': ' if what else ''}{type(exc).__name__}: {exc}")


def increment_state(key: str, maximum: int) -> None:
    """Widget callback: ``st.session_state[key] += 1`` (wrapping to 0 past ``maximum``).

    Use it as ``on_click`` of a button that steps another widget (a seed): a callback
    runs before the next script run draws that widget, so the assignment is allowed.
    """
    value = int(st.session_state.get(key) or 0) + 1
    st.session_state[key] = value if value <= maximum else 0


def progress_bar(text: str):
    """A ``st.progress`` bar and a ``callback(done, total)`` that moves it."""
    bar = st.progress(0.0, text=text)

    def callback(done: int, total: int) -> None:
        frac = min(max(done / total, 0.0), 1.0) if total else 0.0
        bar.progress(frac, text=f"{text} {done:,} / {total:,}")

    return bar, callback


def run_with_progress(text: str, what: str, call):
    """``call(progress)`` under a progress bar of ``text`` that goes when it ends; a library error stays on the
    page as one message (:func:`user_errors` of ``what``, outside the bar's slot).  Returns its result, or None."""
    out = None
    slot = st.empty()
    with user_errors(what):
        with slot.container():
            _bar, cb = progress_bar(text)
            out = call(cb)
    slot.empty()
    return out


def ensure_dataset_ui(ctx, entry=None):
    """The picked (or given) data set's path; a missing default set is simulated with a progress bar.

    Returns None (after showing why) when there is no usable data set.
    """

    entry = entry or ctx.dataset
    if entry is None:
        st.warning("No data set: simulate or upload one on the Data page.")
        return None
    if entry.exists:
        return entry.path
    n = f"{ctx.settings.protons:,} protons" if ctx.settings.protons else "default size"
    again = " again (its file was made by other physics)" if entry.stale else ""
    bar, cb = progress_bar(f"Simulating data set {entry.default_name}{again} ({n}, cached under "
                           f"{display_path(ctx.settings.data_dir)}):")
    path = None
    with user_errors(f"simulating {entry.default_name}"):
        path = cached.ensure_dataset(entry, ctx.settings, progress=cb)
    bar.empty()
    return path


# ---------------------------------------------------------------- evaluation of the picked data set

@dataclass(frozen=True)
class EvalResult:
    """The evaluation a figure page works on, and where it came from."""

    ev: Any
    keys: tuple          # hashable identity for st.cache_data (file, model, methods, n_boot, cut definition)
    file: tuple          # track-set stamp
    model_dir: tuple | None
    model_name: str | None
    dataset_label: str
    meta: dict
    missing: dict = field(default_factory=dict)
    plus_dir: tuple | None = None  # PPNN+ model stamp (the data set's shipped PPNN+), None without one
    mlp_note: str | None = None  # which MLP calibration the evaluation uses (shown under it), None without MLP


#: a citation of the repository's physics reference file -> the paper that section summarises
_PAPER_CITATIONS = {" (REFERENCE.md section 4)": " for the most likely path of Schulte et al. 2008, Med. Phys. 35, 4849"}


def cite_paper(text: str) -> str:
    """``text`` with citations of the physics reference file (which a user of the app does not have)
    replaced by the paper they stand for (the MLP coefficients: Schulte et al. 2008)."""
    for ref, paper in _PAPER_CITATIONS.items():
        text = text.replace(ref, paper)
    return text


def resolve_model(ctx, dmeta: dict, *, quiet: bool = False):
    """The PPNN model for a data set and, when there is none, why: ``(entry or None, reason or None)``.

    Until the user picks a model in the sidebar it is the data set's default
    (``discovery.preferred_model``, the rule of the CLI). A picked model for another
    energy or plane grid is refused (with a warning naming both) in favour of the
    default; one trained on another phantom is used but flagged.
    """
    try:
        default, why = discovery.preferred_model(ctx.models, dmeta, ctx.settings.model_dirs), None
    except ModelError as exc:
        default, why = None, str(exc)
    chosen = ctx.model if st.session_state.get("g_model_user") else None
    if chosen is None:
        return default, why
    ok, notes = discovery.model_compatibility(chosen, energy_MeV=dmeta["energy_MeV"], z_mm=dmeta["z_mm"],
                                              phantom_name=dmeta["phantom_name"])
    if ok:
        if notes and not quiet:
            st.caption(f"⚠ PPNN model {chosen.name}: " + "; ".join(notes))
        return chosen, None
    if not quiet:
        st.warning(f"PPNN model **{chosen.name}** refused for this data set: " + "; ".join(notes)
                   + (f". Using **{default.name}** instead." if default else f". PPNN not shown: {why}"))
    return default, why


def resolve_plus_model(ctx, dmeta: dict):
    """The data set's PPNN+ model and, when none fits, why: ``(entry or None, reason or None)``.

    The rule of ``reconstruct --method ppnn-plus``: ``select_shipped_model(arch="ppnn-plus")``
    over the model folders (energy, planes, phantom with the water fallback, EM vs full).
    """
    try:
        return discovery.preferred_model(ctx.models, dmeta, ctx.settings.model_dirs, arch="ppnn-plus"), None
    except ModelError as exc:
        return None, str(exc).replace("PPNN model", "PPNN+ model")


def evaluation_ui(ctx, entry=None, *, methods=None, require=(), model=None, show_calibration=True):
    """Generate (if needed) and evaluate a data set; returns an :class:`EvalResult` or None.

    Each method is evaluated once per (data set, model) with a progress bar and
    cached (``cached.method_evaluation``); later cut or method changes reuse it.
    ``require`` lists methods the page cannot do without (their absence is shown).
    ``show_calibration=False``: the MLP calibration note is not shown (it is in
    :attr:`EvalResult.mlp_note`, for a page that evaluates several data sets).

    Everything it shows (progress bars, notes, warnings) goes into one container, so
    the elements that follow on the page keep their place from run to run: an open
    tab stays open when a progress bar of the first run is gone.
    """
    with st.container():
        return _evaluation_ui(ctx, entry, methods=methods, require=require, model=model,
                              show_calibration=show_calibration)


def _evaluation_ui(ctx, entry, *, methods, require, model, show_calibration):
    entry = entry or ctx.dataset
    path = ensure_dataset_ui(ctx, entry)
    if path is None:
        return None
    file = cached.stamp(path)
    try:
        dmeta = cached.dataset_meta(file)
    except (PPNNError, OSError) as exc:
        st.error(f"data set {path.name}: {exc}")
        return None
    m_entry, why = (model, None) if model is not None else resolve_model(ctx, dmeta)
    model_dir = cached.model_stamp(m_entry.path) if m_entry is not None else None
    p_entry, p_why = resolve_plus_model(ctx, dmeta)
    plus_dir = cached.model_stamp(p_entry.path) if p_entry is not None else None
    wanted = list(dict.fromkeys([*(methods if methods is not None else ctx.methods), *require]))
    wanted = [m for m in state.METHODS if m in wanted]
    ests = None
    with user_errors("building estimators"):
        ests = cached.estimators(file, model_dir, plus_dir, tuple(wanted))
    if ests is None:
        return None
    missing = dict(ests.missing)
    if m_entry is None and why:
        missing["ppnn"] = why
    if p_entry is None and p_why:
        missing["ppnn-plus"] = p_why
    n_boot = ctx.settings.n_boot
    cut = ctx.cut_definition  # the evaluation is cached per cut definition (sigma, variables)
    done = []
    # the methods not evaluated yet go through the file together (one read, one set of fits and weights)
    pending = [m for m in wanted if m not in missing
               and not cached.has_evaluation(file, model_dir, m, n_boot, cut, plus_dir)]
    for m in wanted:
        if m in missing:
            continue
        if cached.has_evaluation(file, model_dir, m, n_boot, cut, plus_dir):
            done.append(m)
            continue
        slot = st.empty()
        names = ", ".join(state.METHOD_LABELS[x] for x in pending if x not in done)

        def cb(d, n, slot=slot, names=names):
            slot.progress(min(d / n, 1.0) if n else 0.0,
                          text=f"Evaluating {names} on {entry.label}: {d:,} / {n:,} tracks "
                               "(once; cached for every cut and page)")

        try:
            cached.method_evaluation(file, model_dir, m, n_boot, progress=cb, cut=cut,
                                     together=tuple(x for x in pending if x != m), plus_dir=plus_dir)
            done.append(m)
        except PPNNError as exc:
            missing[m] = str(exc)
        slot.empty()
    for m in wanted:
        if m in missing:
            (st.warning if m in require else st.caption)(f"{state.METHOD_LABELS[m]} not shown: {missing[m]}")
    mlp_note = cite_paper(ests.notes["mlp"]) if "mlp" in done else None
    if mlp_note and show_calibration:
        st.caption(mlp_note)
    if not done:
        st.warning("None of the selected methods can be evaluated on this data set.")
        return None
    if any(m not in done for m in require):
        return None
    ev = cached.merged_evaluation(file, model_dir, tuple(done), n_boot, cut, plus_dir)
    return EvalResult(ev=ev, keys=(file, model_dir, tuple(done), n_boot, cut.key, plus_dir), file=file,
                      model_dir=model_dir, model_name=m_entry.name if m_entry else None, dataset_label=entry.label,
                      meta=dmeta, missing=missing, plus_dir=plus_dir, mlp_note=mlp_note)
