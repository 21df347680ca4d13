"""The learned path for any object against the MLP on the same segments, per normalised depth (a figure).

Input: the pooled cases of a held-out segment benchmark (``bench/results/segment_path.json``'s
``cases``, written by :mod:`ppnn.analysis.segment_study`'s case functions): per case its ``depth``
(water: the 1 mm planes 1 .. T-1 of T mm of water; objects in air: the centres of the normalised-depth
bins) and ``rmse_mm`` of ``mlp``, ``learned``, ``mlp_cut`` and ``learned_cut`` per depth.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import plotly.graph_objects as go
from plotly.colors import qualitative
from plotly.subplots import make_subplots

from ppnn.analysis.style import apply_layout
from ppnn.core.errors import PPNNError

__all__ = ["normalised_depth", "segment_ratios", "segment_ratio_figure"]

#: the held-out goals drawn as lines: learned / MLP at most 1 without cuts, at most 1.01 with 3-sigma cuts
_GOALS = {"": 1.0, "_cut": 1.01}


def normalised_depth(case: Mapping) -> np.ndarray:
    """Depth over the segment's length, (n,) in (0, 1): a water case's 1 mm planes 1 .. T-1 over
    T = n + 1 mm; an object's bin centres as they are (``kind`` other than ``"water"``)."""
    d = np.asarray(case["depth"], dtype=np.float64)
    return d / (d.size + 1.0) if case.get("kind") == "water" else d


def segment_ratios(case: Mapping, cut: bool = False) -> np.ndarray:
    """(n,) learned / MLP RMSE per depth of one case, without (``cut`` False) or with 3-sigma cuts.
    A case without the four RMSE curves, or curves of unequal lengths -> :class:`PPNNError`."""
    rm = case.get("rmse_mm", {})
    key = "_cut" if cut else ""
    try:
        learned, mlp = np.asarray(rm["learned" + key], float), np.asarray(rm["mlp" + key], float)
    except KeyError as exc:
        raise PPNNError(f"segment case {case.get('case', '?')!r}: no rmse_mm[{exc.args[0]!r}]") from None
    if learned.shape != mlp.shape or learned.size != len(case["depth"]):
        raise PPNNError(f"segment case {case.get('case', '?')!r}: RMSE curves and depths differ in length")
    with np.errstate(divide="ignore", invalid="ignore"):
        return learned / mlp


def segment_ratio_figure(cases: Sequence[Mapping], *, title: str = "") -> go.Figure:
    """Two panels (no cut, 3-sigma cuts): learned / MLP RMSE against the normalised depth, one line per
    case, the goal as a dashed line (1 and 1.01).  No case -> :class:`PPNNError`."""
    if not cases:
        raise PPNNError("segment ratio figure: no case")
    fig = make_subplots(rows=1, cols=2, shared_yaxes=True, horizontal_spacing=0.06,
                        subplot_titles=("no cut (goal: at most 1)", "3-sigma cuts (goal: at most 1.01)"))
    for col, key in enumerate(_GOALS, start=1):
        for i, case in enumerate(cases):
            fig.add_trace(go.Scatter(x=normalised_depth(case), y=segment_ratios(case, cut=bool(key)),
                                     mode="lines+markers", name=str(case["case"]), legendgroup=str(case["case"]),
                                     showlegend=col == 1, marker=dict(size=4),
                                     line=dict(color=qualitative.D3[i % len(qualitative.D3)])), row=1, col=col)
        fig.add_hline(y=_GOALS[key], line=dict(color="black", dash="dash", width=1), row=1, col=col)
        fig.update_xaxes(title_text="depth / segment length", range=[0, 1], row=1, col=col)
    fig.update_yaxes(title_text="RMSE learned / MLP", row=1, col=1)
    return apply_layout(fig, title=title or "Learned path / MLP on held-out segments", width=1100, height=460)
