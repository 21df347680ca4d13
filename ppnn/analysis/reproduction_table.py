"""The reproduction table as text and figure: the study's claims beside ours under four cut definitions.

Pure functions of the long table of :func:`ppnn.eval.reproduction.reproduction_table`:

* :func:`reproduction_wide_table` - one row per claim, the study's number and one
  column per cut definition (``"1.07 [0.99, 1.15]"``);
* :func:`reproduction_markdown` - that table as Markdown, with the sentence on the
  most likely definition (README, report index);
* :func:`reproduction_figure` - ours divided by the study's number per claim and
  definition, with the intervals (log axis; 1 = reproduced).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pandas as pd
import plotly.graph_objects as go

from ppnn.analysis import style
from ppnn.analysis.style import apply_layout
from ppnn.eval.cuts import ALL_CUT_DEFINITIONS, CutDefinition
from ppnn.eval.reproduction import CLAIMS, REPRODUCTION_COLUMNS

__all__ = ["format_estimate", "reproduction_wide_table", "reproduction_markdown", "reproduction_figure"]

#: colours of the four definitions (core: blues, rms: oranges; all: dark, study: light)
_COLORS = {"core/all": "#1f4e9c", "core/study": "#6fa8dc", "rms/all": "#b45309", "rms/study": "#f6b26b"}


def _check(table: pd.DataFrame) -> None:
    style.require_columns(table, REPRODUCTION_COLUMNS, "reproduction table")


def _digits(unit: str) -> int:
    return {"%": 1, "ratio": 3, "rad": 4, "x": 2}.get(unit, 3)


def format_estimate(value: float, lo: float, hi: float, unit: str) -> str:
    """``"1.1 % [1.0, 1.2]"`` (digits by unit; no interval when it is not finite)."""
    if value is None or not math.isfinite(value):
        return "n/a"
    d = _digits(unit)
    suffix = {"%": " %", "rad": " rad", "x": "x", "ratio": ""}.get(unit, "")
    text = f"{value:.{d}f}{suffix}"
    if lo is not None and hi is not None and math.isfinite(lo) and math.isfinite(hi):
        text += f" [{lo:.{d}f}, {hi:.{d}f}]"
    return text


def reproduction_wide_table(table: pd.DataFrame, definitions: Sequence[CutDefinition] = ALL_CUT_DEFINITIONS
                            ) -> pd.DataFrame:
    """One row per claim: ``claim, study, <definition key>..., datasets`` (text cells).

    Claims that do not depend on the cut carry the same text in every definition column.
    """
    _check(table)
    rows = []
    for cid, g in table.groupby("claim_id", sort=False):
        row = {"claim": g["claim"].iloc[0], "study": g["study"].iloc[0]}
        for d in definitions:
            r = g[g["definition"] == d.key]
            row[d.key] = ("n/a" if not len(r) else
                          format_estimate(float(r["value"].iloc[0]), float(r["ci_lo"].iloc[0]),
                                          float(r["ci_hi"].iloc[0]), str(r["unit"].iloc[0])))
        row["data"] = g["datasets"].iloc[0]
        rows.append(row)
    return pd.DataFrame(rows, columns=["claim", "study", *[d.key for d in definitions], "data"])


def reproduction_markdown(table: pd.DataFrame, sentence: str = "",
                          definitions: Sequence[CutDefinition] = ALL_CUT_DEFINITIONS) -> str:
    """The wide table as Markdown, then ``sentence`` (the most likely definition)."""
    wide = reproduction_wide_table(table, definitions)
    head = ["claim of the study", "study", *[f"ours, {d.key}" for d in definitions], "data"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in wide.itertuples(index=False):
        lines.append("| " + " | ".join(str(c).replace("|", "/") for c in row) + " |")
    out = "\n".join(lines) + "\n"
    if sentence:
        out += "\n" + sentence + "\n"
    return out


def reproduction_figure(table: pd.DataFrame, *, title: str | None = None,
                        definitions: Sequence[CutDefinition] = ALL_CUT_DEFINITIONS) -> go.Figure:
    """Ours / study per claim (rows) and cut definition (colours), intervals as error bars.

    Only claims with a positive study number are drawn; the x axis is logarithmic with
    a line at 1 (the study's number reproduced); the four definitions of a claim are
    drawn one above the other.
    """
    _check(table)
    t = table[pd.to_numeric(table["study_value"], errors="coerce") > 0]
    fig = go.Figure()
    claims = list(dict.fromkeys(t["claim_id"]))
    short = {c.id: c.short or c.claim[:50] for c in CLAIMS}
    names = [f"{short.get(cid, cid)} (study {t[t['claim_id'] == cid]['study'].iloc[0]})" for cid in claims]
    step = 0.6 / max(len(definitions), 1)
    for i, d in enumerate(definitions):
        g = t[t["definition"] == d.key].set_index("claim_id").reindex(claims)
        s = g["study_value"].to_numpy(float)
        v, lo, hi = (g[c].to_numpy(float) / s for c in ("value", "ci_lo", "ci_hi"))
        y = np.arange(len(claims)) + (i - (len(definitions) - 1) / 2) * step
        fig.add_trace(go.Scatter(
            x=v, y=y, mode="markers", name=d.key, marker=dict(color=_COLORS.get(d.key), size=8),
            error_x=dict(type="data", symmetric=False, array=np.where(np.isfinite(hi), hi - v, 0.0),
                         arrayminus=np.where(np.isfinite(lo), v - lo, 0.0)),
            customdata=np.c_[g["value"].to_numpy(float), s],
            text=names, hovertemplate="%{text}<br>ours %{customdata[0]:.4g} / study %{customdata[1]:.4g} = %{x:.3f}"
                                      f"<extra>{d.key}</extra>"))
    fig.add_vline(x=1.0, line=dict(color="black", dash="dot", width=1))
    fig.update_xaxes(type="log", title_text="ours / study (1: reproduced)")
    fig.update_yaxes(tickmode="array", tickvals=list(range(len(claims))), ticktext=names, autorange="reversed",
                     showgrid=False, zeroline=False)
    apply_layout(fig, title=title, height=max(420, 44 * len(claims) + 140), width=1100)
    fig.update_layout(margin=dict(l=330))
    return fig
