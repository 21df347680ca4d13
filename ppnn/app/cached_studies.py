"""Cached library calls of the Scanner and Dose pages (the rest: :mod:`ppnn.app.cached`): bounded stores for
runs with a progress bar, ``st.cache_data`` for figures and files."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import streamlit as st

from ppnn.app import dose_view, scanner_view
from ppnn.app.cached import Stamp
from ppnn.app.store import BoundedStore

__all__ = ["scanner_run", "scanner_rmse", "scanner_planes", "scanner_sweeps", "scanner_sweep_fig", "dose_file", "dose_run",
           "dose_views"]


# ---------------------------------------------------------------- scanner (ppnn.app.scanner_view)
@st.cache_resource(show_spinner=False)
def _scanner_store():
    """The process-wide store of the Scanner page's simulations (4 entries of a few 10^4 tracks)."""

    return BoundedStore(max_items=4)


def scanner_run(base: str, edit: tuple | None, protons: int, seed: int, physics: str,
                _progress: Callable[[int, int], None] | None = None) -> tuple[Any, Any]:
    """(scanner, track set) of ``scanner_view.build_scanner`` / ``simulate_scanner`` keyed on the widget
    values (``edit``: the :class:`~ppnn.app.scanner_view.ScannerEdit` fields as a tuple, None: as shipped).

    A bounded store, not ``st.cache_data``: the progress bar is drawn outside the function.  An invalid
    scanner raises its one-line :class:`~ppnn.core.errors.PPNNError` (nothing is stored).
    """
    key = (base, edit, int(protons), int(seed), str(physics))

    def make():
        sc = scanner_view.build_scanner(base, None if edit is None else scanner_view.ScannerEdit(*edit))
        return sc, scanner_view.simulate_scanner(sc, int(protons), int(seed), str(physics), progress=_progress)

    return _scanner_store().get_or_create(key, make)


@st.cache_data(max_entries=16, show_spinner=False)
def scanner_rmse(key: tuple, _ts, methods: tuple, cut: str, model_dir: str, n_boot: int):
    """(view, models, degradation) of ``scanner_view.rmse_view`` for one :func:`scanner_run`
    (``key``: its arguments); ``models``: method -> model folder name of the PPNN curves;
    ``degradation``: ``scanner_view.degradation_view`` of the table (None without the study's PPNN)."""
    models = scanner_view.page_models(key[0], key[4], Path(model_dir), _ts.z_mm)
    view = scanner_view.rmse_view(_ts, methods, cut, models, n_boot=int(n_boot))
    return view, {m: p.name for m, (p, _) in models.items()}, scanner_view.degradation_view(view.table, cut)


@st.cache_data(max_entries=8, show_spinner=False)
def scanner_planes(key: tuple, _sc):
    """``scanner_view.scanner_table`` of the scanner of one :func:`scanner_run` (``key``: (base, edit))."""
    return scanner_view.scanner_table(_sc)


@st.cache_data(max_entries=2, show_spinner=False)
def scanner_sweeps():
    """``scanner_view.sweep_table``: the sweep table (``scanner_view.SWEEPS_CSV``, or a small recomputation) and its note."""
    return scanner_view.sweep_table()


@st.cache_data(max_entries=32, show_spinner=False)
def scanner_sweep_fig(parameter: str, metric: str, cut: str):
    """``scanner_view.sweep_view`` of :func:`scanner_sweeps`."""
    df, _ = scanner_sweeps()
    return scanner_view.sweep_view(df, parameter, metric, cut)


# ---------------------------------------------------------------- equal-dose study (ppnn.app.dose_view)
@st.cache_data(max_entries=4, show_spinner=False)
def dose_file(file: Stamp) -> dict[str, Any]:
    """``dose_view.load_results`` of a results file (``file``: its stamp)."""
    return dose_view.load_results(Path(file[0]))


@st.cache_resource(show_spinner=False)
def _dose_store():
    """The process-wide store of the Dose page's new runs (4 entries of a few hundred kB)."""
    return BoundedStore(max_items=4)


def dose_run(request: dose_view.DoseRequest, _progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """``dose_view.run_study`` of a form's request (shared, never mutated; a bounded store: the progress
    bar is drawn outside the function)."""
    return _dose_store().get_or_create(request, lambda: dose_view.run_study(request, progress=_progress))


@st.cache_data(max_entries=16, show_spinner=False)
def dose_views(key: tuple, _results: dict[str, Any], methods: tuple, policies: tuple, dose_range: tuple | None):
    """``dose_view.views`` of one results dict (``key``: its file stamp or new-run request)."""
    return dose_view.views(_results, methods, policies, dose_range)
