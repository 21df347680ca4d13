"""Bounded caches of the Imaging page (radiographs, CT slices, CT volumes): the page reaches the
library only through here, as the other pages through :mod:`ppnn.app.cached`.

Results live in one process-wide :class:`~ppnn.app.store.BoundedStore` keyed on the widget values (a
progress bar drawn outside the function cannot be replayed by ``st.cache_data``); figures, profiles
and exports in ``st.cache_data`` keyed on the result's key.  :mod:`ppnn.app.imaging_view` and
:mod:`ppnn.app.volume_view` are imported on first use: they import scipy.stats (through
``ppnn.imaging.fom``), slow to import and needed by this page only.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import streamlit as st

from ppnn.app.store import BoundedStore

__all__ = [
    "imaging_run",
    "imaging_figures",
    "imaging_profile_fig",
    "imaging_export",
    "volume_run",
    "volume_figures",
    "volume_export",
]


def _imaging_view():
    """:mod:`ppnn.app.imaging_view`, imported on first use (the start-up cost above)."""
    from ppnn.app import imaging_view  # function-level import: the start-up cost above

    return imaging_view


@st.cache_resource(show_spinner=False)
def _imaging_store():
    """The process-wide store of imaging results (4 entries; a 10^6-proton radiograph or CT is a few MB)."""

    return BoundedStore(max_items=4)


def imaging_run(mode: str, phantom: str, methods: tuple, protons: int, depth_mm: float, angles: int, seed: int,
                hull: str = "none", _progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """``imaging_view.run_imaging`` keyed on the page's widget values, the hull mode included (shared,
    never mutated).

    A bounded store rather than ``st.cache_data``: the progress bar the callback moves is drawn
    outside the function, which ``st.cache_data`` cannot replay.
    """
    key = (mode, phantom, tuple(methods), int(protons), float(depth_mm), int(angles), int(seed), str(hull))
    return _imaging_store().get_or_create(key, lambda: _imaging_view().run_imaging(
        mode, phantom, list(methods), int(protons), float(depth_mm), int(angles), int(seed), progress=_progress,
        hull=str(hull)))


@st.cache_data(max_entries=8, show_spinner=False)
def imaging_figures(key: tuple, _result: dict[str, Any]) -> dict[str, Any]:
    """Images (with the hull's outline), differences, MTF and RSP views
    (:class:`~ppnn.analysis.figure_views.FigureView`) and the image axes of one :func:`imaging_run`
    result (``key``: its arguments)."""
    imaging_view = _imaging_view()
    return {"images": imaging_view.images_view(_result), "difference": imaging_view.images_view(_result, difference=True),
            "mtf": imaging_view.mtf_view(_result), "rsp": imaging_view.rsp_view(_result),
            "axes": imaging_view.image_axes(_result)}


@st.cache_data(max_entries=32, show_spinner=False)
def imaging_profile_fig(key: tuple, _result: dict[str, Any], at_mm: float):
    """``imaging_view.profile_view`` of one result at row ``at_mm``."""
    return _imaging_view().profile_view(_result, float(at_mm))


@st.cache_data(max_entries=8, show_spinner=False)
def imaging_export(key: tuple, _result: dict[str, Any], method: str, fmt: str) -> bytes:
    """``imaging_view.export_bytes``: one method's image as HDF5 or MetaImage bytes."""
    return _imaging_view().export_bytes(_result, method, fmt)


def volume_run(phantom: str, methods: tuple, protons: int, angles: int, slices: int, seed: int,
               beam: str = "parallel", binning: str = "axis", hull: str = "none",
               _progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """``volume_view.run_volume`` keyed on the page's widget values, in the imaging store (shared, never mutated)."""
    from ppnn.app import volume_view  # function-level import: it imports the imaging view (see above)

    key = ("volume", phantom, tuple(methods), int(protons), int(angles), int(slices), int(seed), beam, binning, hull)
    return _imaging_store().get_or_create(key, lambda: volume_view.run_volume(
        phantom, list(methods), int(protons), int(angles), int(slices), int(seed), progress=_progress,
        beam=beam, binning=binning, hull=hull))


@st.cache_data(max_entries=16, show_spinner=False)
def volume_figures(key: tuple, _result: dict[str, Any], cursor: tuple[int, int, int]) -> dict[str, Any]:
    """``volume_view.slices_views`` (slices and error) of one :func:`volume_run` result at ``cursor``."""
    from ppnn.app import volume_view

    return volume_view.slices_views(_result, tuple(int(i) for i in cursor))


@st.cache_data(max_entries=8, show_spinner=False)
def volume_export(key: tuple, _result: dict[str, Any], image: str) -> bytes:
    """``volume_view.mha_bytes``: one volume as MetaImage bytes."""
    from ppnn.app import volume_view

    return volume_view.mha_bytes(_result, image)
