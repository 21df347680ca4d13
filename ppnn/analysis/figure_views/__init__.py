"""From evaluations and results to figures: one function per figure id, each returning a :class:`FigureView`.

The app's pages (through :mod:`ppnn.app.cached`) and the headless report
(:func:`ppnn.analysis.report.build_report`) draw every figure id with the function
:data:`FIGURE_VIEWS` names for it, so one figure id is drawn by one rule:

==========================================  ===============================================
figure id                                   function
==========================================  ===============================================
``fig-rmse``                                :func:`rmse_view`
``fig-ppnn-hist``                           :func:`history_view`
``fig-delta``                               :func:`deviation_view`
``fig-delta-error-a`` / ``-b``              :func:`error_vs_deviation_view`
``fig-delta-rmse``                          :func:`delta_rmse_view`
``fig-examples-a`` / ``-b``                 :func:`example_tracks_view`
``fig-second-der``                          :func:`second_derivative_view`
``fig-230mev``                              :func:`slab_view`
``sec-times``                               :func:`timing_view`
``tab-reproduction``                        :func:`reproduction_view`
``fig-efficiency``                          :func:`efficiency_view`
``fig-reliability``                         :func:`reliability_view`
``fig-scanner`` / ``fig-scanner-3sigma``    :func:`scanner_view`
``track`` (the app's single track)          :func:`single_track_view`
``rmse-scatter`` (the app's scatter)        :func:`rmse_scatter_view`
``dose`` (the equal-dose study)             :func:`dose_view`
==========================================  ===============================================

Modules: :mod:`~ppnn.analysis.figure_views.view` (the return type),
:mod:`~ppnn.analysis.figure_views.evaluation_views` (figures of evaluations),
:mod:`~ppnn.analysis.figure_views.track_views` (figures of tracks and true paths),
:mod:`~ppnn.analysis.figure_views.result_views` (histories, timings, curves, tables).
"""

from __future__ import annotations

from collections.abc import Callable

from ppnn.analysis.figure_views.evaluation_views import (
    PROJECTION_VARIABLES,
    delta_rmse_view,
    deviation_view,
    error_vs_deviation_view,
    per_track_delta,
    projection_fit,
    rmse_scatter_view,
    rmse_view,
    slab_view,
)
from ppnn.analysis.figure_views.result_views import (
    SCANNER_CUTS,
    dose_view,
    efficiency_view,
    history_view,
    reliability_view,
    reproduction_view,
    scanner_view,
    timing_view,
)
from ppnn.analysis.figure_views.track_views import (
    PathSource,
    ProjectionRows,
    example_tracks_view,
    projection_paths,
    row_paths,
    second_derivative_view,
    single_track_view,
)
from ppnn.analysis.figure_views.view import FigureView

__all__ = [
    "FigureView",
    "FIGURE_VIEWS",
    "PROJECTION_VARIABLES",
    "SCANNER_CUTS",
    "PathSource",
    "ProjectionRows",
    "projection_fit",
    "per_track_delta",
    "row_paths",
    "projection_paths",
    "rmse_view",
    "history_view",
    "deviation_view",
    "error_vs_deviation_view",
    "delta_rmse_view",
    "example_tracks_view",
    "single_track_view",
    "second_derivative_view",
    "slab_view",
    "timing_view",
    "reproduction_view",
    "efficiency_view",
    "reliability_view",
    "scanner_view",
    "rmse_scatter_view",
    "dose_view",
]

#: figure id -> the function that draws it (every function returns a :class:`FigureView`)
FIGURE_VIEWS: dict[str, Callable[..., FigureView]] = {
    "fig-rmse": rmse_view,
    "fig-ppnn-hist": history_view,
    "fig-delta": deviation_view,
    "fig-delta-error-a": error_vs_deviation_view,
    "fig-delta-error-b": error_vs_deviation_view,
    "fig-delta-rmse": delta_rmse_view,
    "fig-examples-a": example_tracks_view,
    "fig-examples-b": example_tracks_view,
    "fig-second-der": second_derivative_view,
    "fig-230mev": slab_view,
    "sec-times": timing_view,
    "tab-reproduction": reproduction_view,
    "fig-efficiency": efficiency_view,
    "fig-reliability": reliability_view,
    "fig-scanner": scanner_view,
    "fig-scanner-3sigma": scanner_view,
    "track": single_track_view,
    "rmse-scatter": rmse_scatter_view,
    "dose": dose_view,
}
