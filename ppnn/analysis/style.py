"""Shared figure style: one colour per method, one dash per cut, plain-text labels.

Labels avoid LaTeX so that static export needs no MathJax (kaleido runs offline).
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import plotly.graph_objects as go

from ppnn.core.errors import PPNNError

from ppnn.eval.cuts import cut_label  # re-exported: the figures' cut labels

__all__ = [
    "METHOD_COLORS",
    "METHOD_LABELS",
    "CUT_DASHES",
    "DATASET_COLORS",
    "method_color",
    "method_label",
    "cut_dash",
    "cut_label",
    "apply_layout",
    "rgba",
    "log_safe",
    "log_range",
    "require_columns",
]

METHOD_COLORS: dict[str, str] = {
    "mlp": "#1f77b4",
    "mlp-reference": "#17becf",
    "ppnn": "#d62728",
    "ppnn-plus": "#9467bd",
    "slp": "#7f7f7f",
    "csp": "#2ca02c",
    "true": "#000000",
}
METHOD_LABELS: dict[str, str] = {
    "mlp": "MLP",
    "mlp-reference": "MLP (reference)",
    "ppnn": "PPNN",
    "ppnn-plus": "PPNN+",
    "slp": "SLP",
    "csp": "CSP",
    "true": "true path",
}
#: dash per sigma cut (None = no cut); the study: solid = all, dotted/dashed = cuts
CUT_DASHES: dict[float | None, str] = {None: "solid", 1.0: "dot", 2.0: "dashdot", 3.0: "dash"}
DATASET_COLORS: list[str] = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b"]
_FALLBACK = ["#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#bcbd22"]


def method_color(method: str) -> str:
    """Colour of a method (stable fallback for unknown names)."""
    if method in METHOD_COLORS:
        return METHOD_COLORS[method]
    return _FALLBACK[sum(map(ord, method)) % len(_FALLBACK)]


def method_label(method: str) -> str:
    """Display label of a method."""
    return METHOD_LABELS.get(method, method)


def cut_dash(k: float | None) -> str:
    """Line dash for a sigma cut ``k`` (None = no cut)."""
    if k is None or k != k:  # None or NaN
        return "solid"
    return CUT_DASHES.get(float(k), "longdash")


def rgba(hex_color: str, alpha: float) -> str:
    """``#rrggbb`` -> ``rgba(r,g,b,alpha)`` (for error bands)."""
    h = hex_color.lstrip("#")
    r, g, b = (int(h[i : i + 2], 16) for i in (0, 2, 4))
    return f"rgba({r},{g},{b},{alpha})"


def log_safe(y) -> "np.ndarray":
    """Copy of ``y`` with non-positive / non-finite values as NaN (gaps on a log axis).

    Only for drawing: the tables keep the zeros.
    """
    a = np.asarray(y, dtype=np.float64).copy()
    a[~(np.isfinite(a) & (a > 0))] = np.nan
    return a


def log_range(*arrays, floor: float | None = None, pad_decades: float = 0.3) -> list[float] | None:
    """``[log10 lo, log10 hi]`` covering the positive finite values (plotly log-axis range)."""
    vals = [np.asarray(a, dtype=np.float64).ravel() for a in arrays]
    v = np.concatenate(vals) if vals else np.zeros(0)
    v = v[np.isfinite(v) & (v > 0)]
    if v.size == 0:
        return None
    lo = float(v.min()) if floor is None else max(float(v.min()), floor)
    return [np.log10(lo) - pad_decades, np.log10(float(v.max())) + pad_decades]


def apply_layout(fig: go.Figure, *, title: str | None = None, width: int = 900, height: int = 560) -> go.Figure:
    """Common layout: white template, legend, size for export."""
    fig.update_layout(
        template="plotly_white",
        title=title,
        width=width,
        height=height,
        legend=dict(font=dict(size=11)),
        margin=dict(l=70, r=70, t=60 if title else 30, b=60),
    )
    return fig


def require_columns(df: pd.DataFrame, columns: list[str], what: str) -> None:
    """Raise :class:`~ppnn.core.errors.PPNNError` ``"{what}: missing columns [...]"`` unless
    ``df`` has every one of ``columns``."""
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise PPNNError(f"{what}: missing columns {missing}")
