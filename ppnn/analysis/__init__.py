"""Analysis layer: every figure of the study as a pure function.

One module per figure family; each takes arrays and returns a tidy
``pandas.DataFrame`` of what is plotted, plus a pure ``..._figure(df) ->
plotly.graph_objects.Figure`` builder (no Streamlit):

========================  =====================  =========================================
module                    study label            functions
========================  =====================  =========================================
``rmse``                  fig:rmse               Evaluation.rmse_vs_depth, rmse_vs_depth_figure
``history``               fig:PPNN-hist          history_table, history_figure
``deviations``            fig:delta              deviation_tables, deviation_figure
``error_vs_deviation``    fig:delta_error        error_vs_deviation_table, ..._figure
``delta_rmse``            fig:delta_RMSE         delta_rmse_tables, delta_rmse_figure
``examples``              fig:examples           pick_tracks_by_quantile, examples_table, ..._figure
``second_derivative``     fig:second_der         second_derivative_tables, ..._figure
``slab``                  fig:230mev             slab_reduction_table, slab_figure
``timing``                sec:times              timing_table, timing_figure
========================  =====================  =========================================

The numbers behind the figures come from :mod:`ppnn.eval` (the evaluation, the cuts,
the RMSE tables, the statistics); ``export`` holds the PNG/SVG/PDF/CSV export,
``report`` the headless report, ``style`` colours and labels.
Modules are imported on use (``from ppnn.analysis import rmse``).
"""

__all__ = [
    "delta_rmse",
    "deviations",
    "error_vs_deviation",
    "examples",
    "export",
    "history",
    "report",
    "rmse",
    "second_derivative",
    "slab",
    "style",
    "timing",
]
