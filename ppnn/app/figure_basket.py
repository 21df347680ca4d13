"""The figures shown in a session, kept for the one-click zip export.

The registry is a plain dict stored in session state (key ``g_figures``):
figure name -> :class:`FigureRecord`. A page re-registering a name replaces its
record, so the registry holds at most one record per figure name, and at most
``max_items`` records (oldest dropped first).
"""

from __future__ import annotations

import re
from collections.abc import MutableMapping
from dataclasses import dataclass, field
from typing import Any

__all__ = ["FigureRecord", "figure_slug", "register_figure", "registered_figures"]


@dataclass(frozen=True)
class FigureRecord:
    """A figure and the table behind it, as shown on ``page``."""

    name: str
    title: str
    figure: Any  # plotly.graph_objects.Figure
    table: Any  # pandas.DataFrame
    page: str
    extra_tables: dict = field(default_factory=dict)  # suffix -> DataFrame (e.g. "summary")


def figure_slug(text: str) -> str:
    """A file-name-safe slug: ``'RMSE vs depth (2σ)'`` -> ``'rmse-vs-depth-2'``."""
    slug = re.sub(r"[^a-z0-9]+", "-", str(text).lower()).strip("-")
    return slug or "figure"


def register_figure(
    registry: MutableMapping[str, FigureRecord],
    name: str,
    *,
    title: str,
    figure: Any,
    table: Any,
    page: str,
    max_items: int = 40,
    extra_tables: dict | None = None,
) -> FigureRecord:
    """Store (or replace) figure ``name``; drop the oldest records beyond ``max_items``."""
    rec = FigureRecord(name=figure_slug(name), title=title, figure=figure, table=table, page=page,
                       extra_tables=dict(extra_tables or {}))
    registry.pop(rec.name, None)
    registry[rec.name] = rec
    while len(registry) > max_items:
        registry.pop(next(iter(registry)))
    return rec


def registered_figures(registry: MutableMapping[str, FigureRecord]) -> list[FigureRecord]:
    """Records in registration order."""
    return list(registry.values())
