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
``timing_figures``        sec:times              timing_table, timing_figure
``filter_figures``        (PPNN+)                efficiency_figure, efficiency_summary
``calibration_figures``   (PPNN+)                coverage_figure, reliability_figure, sigma traces
``entry_angle_figures``   (divergent beams)      entry_angle_figure
``scanner_figures``       (a real scanner)       comparison_table, degradation_figure, ...
``reproduction_table``    tab:reproduction       reproduction_figure, reproduction_wide_table
``imaging_figures``       (radiographs, CT)      images_figure, profile_table, mtf_table, ...
``dose_study``            (equal dose)           run_dose_series, dose_study_summary, dose_results, ...
``dose_figures``          (equal dose)           dose_curve_figure, dose_table, mtf10_figure, ...
========================  =====================  =========================================

``figure_views`` turns evaluations and results into these figures, one function per
figure id returning a ``FigureView(figure, table, summary, note)``: the app and the
report draw each figure id with it.

The numbers behind the figures come from :mod:`ppnn.eval` (the evaluation, the cuts,
the RMSE tables, the statistics); ``export`` holds the PNG/SVG/PDF/CSV export,
``report`` the headless report, ``style`` colours and labels, ``sampling`` the seeded
subsampling of what is drawn.
Modules are imported on use (``from ppnn.analysis import rmse``).
"""

__all__ = [
    "calibration_figures",
    "delta_rmse",
    "deviations",
    "dose_figures",
    "dose_study",
    "entry_angle_figures",
    "error_vs_deviation",
    "examples",
    "export",
    "figure_views",
    "filter_figures",
    "history",
    "imaging_figures",
    "report",
    "reproduction_table",
    "rmse",
    "sampling",
    "scanner_figures",
    "second_derivative",
    "slab",
    "style",
    "timing_figures",
]
