"""Figures and tables of the equal-dose study (:mod:`ppnn.analysis.dose_study`) as pure functions.

Input: the ``summary`` of a results file (``ppnn-dose/1``, :func:`ppnn.analysis.dose_study.read_dose_results`),
whose ``rows`` hold per method x policy the needed dose, its change against the reference and the
noise-vs-dose ``curve`` at matched resolution, each figure as ``{values, mean, ci95}`` over the seeds
(``ci95`` ``[None, None]`` or NaN with one seed; a non-finite mean, e.g. the infinite dose of an
unreachable resolution goal, is ``None`` in the file).

* :func:`dose_rows` - the rows of some methods and policies;
* :func:`dose_curve_table` / :func:`dose_curve_figure` - RSP noise at matched resolution against dose
  (log-log), the 95 % band over the seeds, the target noise and the needed dose of each row;
* :func:`dose_table` - the headline table: needed dose and its change against the reference with CIs,
  native MTF10, kept fraction, mean |RSP error|, flags;
* :func:`mtf10_figure` - native MTF10 per method x policy (bars) against the target MTF10.

No Streamlit: the Dose page (through :mod:`ppnn.app.dose_view`) and the figure views call these.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd
import plotly.graph_objects as go

from ppnn.analysis.style import apply_layout, method_color, method_label, rgba
from ppnn.core.errors import PPNNError

__all__ = ["POLICY_DASHES", "dose_rows", "ci_value", "dose_curve_table", "dose_curve_figure", "dose_table",
           "mtf10_figure"]

#: line dash per policy of the curves (others: ``longdash``)
POLICY_DASHES: dict[str, str] = {"sigma-3": "solid", "none": "dot", "inverse-variance": "dash", "oracle": "dashdot",
                                 "sigma-2": "longdashdot", "sigma-1": "longdash"}

_TABLE_COLUMNS = ["method", "policy", "dose_needed_mGy", "dose_needed_ci_low_mGy", "dose_needed_ci_high_mGy",
                  "dose_change_percent", "dose_change_ci_low_percent", "dose_change_ci_high_percent", "mtf10_lp_cm",
                  "smoothing_mm", "kept_fraction", "mean_abs_rsp_error_percent", "flags"]
_CURVE_COLUMNS = ["method", "policy", "protons", "dose_mGy", "noise_percent", "noise_ci_low_percent",
                  "noise_ci_high_percent", "noise_unsmoothed_percent"]


def _num(v: Any) -> float:
    """A number of the file as float (``None``: NaN)."""
    return math.nan if v is None else float(v)


def ci_value(entry: Mapping[str, Any]) -> tuple[float, float, float]:
    """(mean, low, high) of one ``{values, mean, ci95}`` entry; ``None`` (or a missing CI) as NaN."""
    ci = entry.get("ci95") or (None, None)
    return _num(entry.get("mean")), _num(ci[0]), _num(ci[1])


def dose_rows(summary: Mapping[str, Any], methods: Sequence[str] | None = None,
              policies: Sequence[str] | None = None) -> list[dict]:
    """The rows of ``summary`` whose method is in ``methods`` and policy in ``policies`` (None: every one),
    in the summary's order.  Raises :class:`PPNNError` when ``summary`` has no ``rows``."""
    rows = summary.get("rows") if isinstance(summary, Mapping) else None
    if not isinstance(rows, list):
        raise PPNNError("dose summary: no rows (not the summary of a ppnn-dose results file)")
    return [r for r in rows if (methods is None or r["method"] in methods)
            and (policies is None or r["policy"] in policies)]


def _in_range(x: np.ndarray, dose_range_mGy: tuple[float, float] | None) -> np.ndarray:
    if dose_range_mGy is None:
        return np.ones(x.shape, bool)
    lo, hi = dose_range_mGy
    return (x >= lo) & (x <= hi)


def dose_curve_table(summary: Mapping[str, Any], methods: Sequence[str] | None = None,
                     policies: Sequence[str] | None = None,
                     dose_range_mGy: tuple[float, float] | None = None) -> pd.DataFrame:
    """Tidy noise-vs-dose curves of the selected rows: one line per method x policy x count.

    Columns: method, policy, protons, dose_mGy (mean over the seeds), noise_percent (RSP noise at
    matched resolution, mean), noise_ci_low/high_percent (its 95 % CI, NaN with one seed),
    noise_unsmoothed_percent (before the matching smoothing).  ``dose_range_mGy``: only the counts
    whose dose is within ``[low, high]``.
    """
    parts = []
    for r in dose_rows(summary, methods, policies):
        c = r["curve"]
        noise = np.array([ci_value(e) for e in c["noise_percent"]], float).reshape(-1, 3)
        raw = np.array([ci_value(e)[0] for e in c["noise_unsmoothed_percent"]], float)
        dose = np.array([_num(v) for v in c["dose_mGy"]], float)
        df = pd.DataFrame({"method": r["method"], "policy": r["policy"], "protons": np.asarray(c["protons"], np.int64),
                           "dose_mGy": dose, "noise_percent": noise[:, 0], "noise_ci_low_percent": noise[:, 1],
                           "noise_ci_high_percent": noise[:, 2], "noise_unsmoothed_percent": raw})
        parts.append(df[_in_range(dose, dose_range_mGy)])
    return pd.concat(parts, ignore_index=True) if parts else pd.DataFrame(columns=_CURVE_COLUMNS)


def _flags(row: Mapping[str, Any]) -> str:
    out = []
    if not row.get("reachable", True):
        out.append("not reachable")
    if row.get("extrapolated", False):
        out.append("extrapolated")
    if not row.get("realistic", True):
        out.append("not realistic")
    return ", ".join(out)


def dose_table(summary: Mapping[str, Any], methods: Sequence[str] | None = None,
               policies: Sequence[str] | None = None) -> pd.DataFrame:
    """The headline table: one line per selected method x policy (the summary's order).

    Columns (means over the seeds, 95 % CIs NaN with one seed): method, policy, dose_needed_mGy
    (for the target noise at the target MTF10; NaN where not reachable), dose_needed_ci_low/high_mGy,
    dose_change_percent (against the summary's reference, paired by seed) with its CI, mtf10_lp_cm
    (native, unsmoothed), smoothing_mm (the matching Gaussian sigma), kept_fraction,
    mean_abs_rsp_error_percent and flags ("not reachable", "extrapolated", "not realistic":
    the true path or the oracle policy).
    """
    lines = []
    for r in dose_rows(summary, methods, policies):
        d, c = ci_value(r["dose_needed_mGy"]), ci_value(r["dose_change_percent"])
        lines.append([r["method"], r["policy"], *d, *c, ci_value(r["mtf10_lp_cm"])[0],
                      ci_value(r["smoothing_mm"])[0], ci_value(r["kept_fraction"])[0],
                      ci_value(r["mean_abs_rsp_error_percent"])[0], _flags(r)])
    return pd.DataFrame(lines, columns=_TABLE_COLUMNS)


def _label(method: str, policy: str) -> str:
    return f"{method_label(method)} x {policy}"


def _add_curve(fig: go.Figure, g: pd.DataFrame, method: str, policy: str) -> None:
    """One row's band (where its CI is finite and positive), line and points."""
    color, label = method_color(method), _label(method, policy)
    band = g[np.isfinite(g["noise_ci_low_percent"]) & np.isfinite(g["noise_ci_high_percent"])
             & (g["noise_ci_low_percent"] > 0)]
    if len(band) >= 2:
        x = band["dose_mGy"].to_numpy()
        fig.add_trace(go.Scatter(x=np.concatenate([x, x[::-1]]),
                                 y=np.concatenate([band["noise_ci_high_percent"].to_numpy(),
                                                   band["noise_ci_low_percent"].to_numpy()[::-1]]),
                                 fill="toself", fillcolor=rgba(color, 0.15), line={"width": 0}, hoverinfo="skip",
                                 name=f"{label} 95 % CI", legendgroup=label, showlegend=False))
    fig.add_trace(go.Scatter(x=g["dose_mGy"], y=g["noise_percent"], mode="lines+markers", name=label,
                             legendgroup=label, line={"color": color, "dash": POLICY_DASHES.get(policy, "longdash")},
                             customdata=g["protons"],
                             hovertemplate="%{customdata:,} protons: %{x:.3g} mGy, %{y:.3g} %<extra>" + label
                             + "</extra>"))


def _add_needed(fig: go.Figure, row: Mapping[str, Any], target: float,
                dose_range_mGy: tuple[float, float] | None) -> None:
    """The needed dose of one row at the target noise (open marker: extrapolated), with its CI."""
    m, lo, hi = ci_value(row["dose_needed_mGy"])
    if not (math.isfinite(m) and m > 0) or not _in_range(np.array([m]), dose_range_mGy)[0]:
        return
    err = {"type": "data", "symmetric": False, "array": [hi - m], "arrayminus": [m - lo]} \
        if math.isfinite(lo) and math.isfinite(hi) else None
    label = _label(row["method"], row["policy"])
    fig.add_trace(go.Scatter(x=[m], y=[target], mode="markers", name=f"{label}: needed dose", legendgroup=label,
                             showlegend=False, error_x=err,
                             marker={"color": method_color(row["method"]), "size": 11,
                                     "symbol": "diamond-open" if row.get("extrapolated") else "diamond"},
                             hovertemplate=f"{label}: needs %{{x:.3g}} mGy"
                             + (" (extrapolated)" if row.get("extrapolated") else "") + "<extra></extra>"))


def dose_curve_figure(summary: Mapping[str, Any], methods: Sequence[str] | None = None,
                      policies: Sequence[str] | None = None, dose_range_mGy: tuple[float, float] | None = None, *,
                      title: str | None = None) -> go.Figure:
    """RSP noise at matched resolution against dose (log-log), one line per selected method x policy.

    Per row: the mean over the seeds at each count (colour: method, dash: policy), the 95 % band where
    its CI is finite (none with one seed), and a diamond at the needed dose on the target noise
    (dotted line; an open diamond: extrapolated; error bar: the needed dose's CI; none where the
    resolution goal is not reachable).  ``dose_range_mGy``: the x range, points outside it left out.
    """
    target = float(summary["target_noise_percent"])
    table = dose_curve_table(summary, methods, policies, dose_range_mGy)
    fig = go.Figure()
    for r in dose_rows(summary, methods, policies):
        g = table[(table["method"] == r["method"]) & (table["policy"] == r["policy"])]
        if len(g):
            _add_curve(fig, g, r["method"], r["policy"])
        _add_needed(fig, r, target, dose_range_mGy)
    fig.add_hline(y=target, line_dash="dot", line_color="#555555",
                  annotation_text=f"target {target:g} %", annotation_position="bottom left")
    xr = None if dose_range_mGy is None else [math.log10(v) for v in dose_range_mGy]
    fig.update_xaxes(type="log", title_text="dose (mGy, slice mean)", range=xr)
    fig.update_yaxes(type="log", title_text="RSP noise at matched resolution (%)")
    if title is None:
        title = (f"RSP noise vs dose at MTF10 {float(summary['target_mtf10_lp_cm']):g} lp/cm "
                 f"({len(summary.get('seeds', []))} seed(s))")
    return apply_layout(fig, title=title)


def mtf10_figure(summary: Mapping[str, Any], methods: Sequence[str] | None = None,
                 policies: Sequence[str] | None = None, *, title: str | None = None) -> go.Figure:
    """Native (unsmoothed) MTF10 per selected method (bars grouped by policy), error bars the 95 % CI,
    the target MTF10 dashed: a method above it is smoothed down to it, below it the goal is out of reach."""
    fig = go.Figure()
    rows = dose_rows(summary, methods, policies)
    for p in dict.fromkeys(r["policy"] for r in rows):
        sel = [r for r in rows if r["policy"] == p]
        v = np.array([ci_value(r["mtf10_lp_cm"]) for r in sel], float).reshape(-1, 3)
        ok = np.isfinite(v[:, 1]) & np.isfinite(v[:, 2])
        fig.add_trace(go.Bar(x=[method_label(r["method"]) for r in sel], y=v[:, 0], name=p,
                             error_y={"type": "data", "symmetric": False, "array": np.where(ok, v[:, 2] - v[:, 0], 0),
                                      "arrayminus": np.where(ok, v[:, 0] - v[:, 1], 0), "visible": bool(ok.any())}))
    target = float(summary["target_mtf10_lp_cm"])
    fig.add_hline(y=target, line_dash="dash", line_color="#555555", annotation_text=f"target {target:g} lp/cm")
    fig.update_xaxes(title_text="method")
    fig.update_yaxes(title_text="MTF10 of the full-count image (lp/cm)")
    return apply_layout(fig.update_layout(barmode="group", legend_title_text="policy"),
                        title="Native resolution per method" if title is None else title)
