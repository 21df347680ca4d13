"""The one return type of every evaluation-to-figure function: :class:`FigureView`."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import pandas as pd

__all__ = ["FigureView"]


@dataclass(frozen=True)
class FigureView:
    """A figure and the data behind it.

    Attributes
    ----------
    figure : plotly.graph_objects.Figure
        The figure (None only where a page helper says why in ``note``: an MTF
        without an edge, an RSP table without inserts).
    table : pandas.DataFrame
        The tidy data the figure draws (its CSV; None with ``figure`` None).
    summary : pandas.DataFrame, mapping or None
        What goes beside the figure: a DataFrame is its summary table (exported
        as ``<figure id>-summary.csv``); a mapping holds named extras, tables or
        values (e.g. ``{"mu": ..., "sigma": ...}`` of a fit, ``{"indices": ...}``
        of the drawn tracks, ``{"reduction": ..., "summary": ...}`` tables); None:
        nothing.
    note : str or None
        A sentence shown under the figure (e.g. how many points are drawn), None
        without one.
    """

    figure: Any
    table: pd.DataFrame | None
    summary: pd.DataFrame | Mapping[str, Any] | None = None
    note: str | None = None
