"""Figures of results other than an evaluation, as :class:`FigureView`: training histories
(``fig-ppnn-hist``), benchmark timings (``sec-times``), the reproduction table
(``tab-reproduction``), efficiency curves (``fig-efficiency``), PPNN+'s reliability diagram
(``fig-reliability``), the scanner comparison (``fig-scanner``, ``fig-scanner-3sigma``) and the
equal-dose study's noise-vs-dose curves (``dose``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import pandas as pd

from ppnn.analysis import reproduction_table as rp
from ppnn.analysis.calibration_figures import reliability_figure
from ppnn.analysis.dose_figures import dose_curve_figure, dose_curve_table, dose_table
from ppnn.analysis.figure_views.view import FigureView
from ppnn.analysis.filter_figures import efficiency_figure, efficiency_summary
from ppnn.analysis.history import history_figure, models_history_figure
from ppnn.analysis.scanner_figures import degradation_figure
from ppnn.analysis.timing_figures import timing_figure, timing_table
from ppnn.core.errors import PPNNError

__all__ = ["history_view", "timing_view", "reproduction_view", "efficiency_view", "reliability_view",
           "scanner_view", "dose_view", "SCANNER_CUTS"]

#: figure id -> cut of the scanner comparison
SCANNER_CUTS: dict[str, str] = {"fig-scanner": "no cut", "fig-scanner-3sigma": "3 sigma"}


def history_view(history: pd.DataFrame | Mapping[str, pd.DataFrame], *, log_y: bool = True,
                 title: str | None = "PPNN training history") -> FigureView:
    """``fig-ppnn-hist``: loss per epoch.

    ``history``: one model's :func:`ppnn.analysis.history.history_table` (train and
    validation lines, ``log_y`` chooses the axis), or ``{model name: table}`` (one line
    per model and split, log axis; the table gets a ``model`` column).
    """
    if isinstance(history, pd.DataFrame):
        return FigureView(history_figure(history, title=title, log_y=log_y), history)
    if not history:
        raise PPNNError("no model with a training history was found")
    frames = []
    for name, h in history.items():
        h = h.copy()
        h.insert(0, "model", name)
        frames.append(h)
    df = pd.concat(frames, ignore_index=True)
    return FigureView(models_history_figure(df, title=title), df)


def timing_view(bench: Mapping | None, *, include_study: bool = True,
                title: str | None = "Execution time per million tracks") -> FigureView:
    """``sec-times``: execution time per method from a benchmark result (plus the study's numbers;
    always with them when there is no result)."""
    df = timing_table(bench, include_study=include_study or bench is None)
    return FigureView(timing_figure(df, title=title), df)


def reproduction_view(table: pd.DataFrame, *, title: str | None = None) -> FigureView:
    """``tab-reproduction``: the study's claims beside ours (:func:`ppnn.eval.reproduction.reproduction_table`);
    summary: the wide table (one column per cut definition)."""
    return FigureView(rp.reproduction_figure(table, title=title), table, rp.reproduction_wide_table(table))


def efficiency_view(curves: Any, *, bands: bool = True,
                    title: str | None = "RMSE vs fraction of protons kept") -> FigureView:
    """``fig-efficiency``: mean RMSE vs fraction of protons kept of
    :class:`ppnn.eval.efficiency.EfficiencyCurves`; summary: the RMSE at a few fractions kept."""
    table = curves.table
    return FigureView(efficiency_figure(table, bands=bands, title=title), table, efficiency_summary(table))


def reliability_view(calibrations: Mapping[str, Any], *,
                     title: str | None = "Reliability of the predicted uncertainty") -> FigureView:
    """``fig-reliability``: observed vs nominal coverage of ``{dataset: Calibration}``
    (:func:`ppnn.eval.calibration.calibration`), pooled over depth."""
    if not calibrations:
        raise PPNNError("PPNN+ was not evaluated (no PPNN+ model for the data sets)")
    rel = pd.concat([c.reliability() for c in calibrations.values()], ignore_index=True)
    return FigureView(reliability_figure(rel, title=title), rel)


def scanner_view(quality: Mapping[str, Any], cut: str, *, title: str | None = None) -> FigureView:
    """``fig-scanner`` (``cut="no cut"``) / ``fig-scanner-3sigma`` (``"3 sigma"``): the study's PPNN
    on a scanner's measured inputs beside the PPNN trained on the scanner, from the result of
    ``scripts/train_scanner_ppnn.py`` (``dataset``, ``table`` as columns).

    Summary: mean RMSE (mm) over 10-190 mm and the fraction kept per (method, cut).
    """
    table = pd.DataFrame(quality["table"])
    fig = degradation_figure(table, cut=cut, title=f"{quality.get('dataset', '')}: {cut}" if title is None else title)
    inner = table[(table["z_mm"] >= 10.0) & (table["z_mm"] <= 190.0)]
    summ = (inner.groupby(["method", "cut"], sort=False)
            .agg(mean_rmse_mm=("rmse_mm", "mean"), fraction_kept=("fraction_kept", "first")).reset_index())
    return FigureView(fig, table, summ)


def dose_view(results: Mapping[str, Any], methods: Sequence[str] | None = None, policies: Sequence[str] | None = None,
              dose_range_mGy: tuple[float, float] | None = None, *, title: str | None = None) -> FigureView:
    """``dose``: RSP noise at matched resolution against dose per method x policy of an equal-dose results
    file (:func:`ppnn.analysis.dose_study.read_dose_results`), filtered (None: every one).

    Table: :func:`~ppnn.analysis.dose_figures.dose_curve_table`; summary: the headline table
    (:func:`~ppnn.analysis.dose_figures.dose_table`); note: the results' answer sentence.
    """
    s = results["summary"]
    return FigureView(dose_curve_figure(s, methods, policies, dose_range_mGy, title=title),
                      dose_curve_table(s, methods, policies, dose_range_mGy), dose_table(s, methods, policies),
                      results.get("answer"))
