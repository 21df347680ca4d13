"""Per-track RMSE binned by the angular or lateral deviation, with track counts (fig:delta_error)."""

from __future__ import annotations

import streamlit as st

from ppnn.app import cached, panels, shell

ctx = shell.page_setup("err", "Error vs deviation")
res = panels.evaluation_ui(ctx)
if res is None:
    st.stop()

c1, c2, c3, c4 = st.columns(4)
variable = c1.radio("Bin by", ["angle", "position"], horizontal=True, key="err_variable_kind",
                    format_func=lambda v: {"angle": "dtheta (angle)", "position": "dx (position)"}[v])
direction = c2.radio("Projection", ["x", "y", "both"], horizontal=True, key="err_direction")
if variable == "angle":
    width_mrad = c3.number_input("Bin width (mrad, 0 = automatic sigma/4)", min_value=0.0, max_value=100.0,
                                 step=0.5, key="err_bin_dtheta_mrad")
    bin_width = width_mrad * 1e-3 if width_mrad > 0 else None
else:
    bin_width = c3.number_input("Bin width (mm)", min_value=0.05, max_value=20.0, step=0.25, key="err_bin_dx_mm")
range_sigmas = c4.number_input("Range (± sigmas, 0 = all)", min_value=0.0, max_value=100.0, step=1.0,
                               key="err_range_sigmas")
ks = tuple(sorted({1.0, 3.0} | ({ctx.cut_k} if ctx.cut_k else set())))
with panels.user_errors("error vs deviation"):
    view = cached.error_vs_deviation_fig(res.keys, res.ev, variable, ctx.methods, bin_width, ks, direction,
                                         float(range_sigmas) or None)
    fig_id = f"fig-delta-error-{'a' if variable == 'angle' else 'b'}-{direction}"
    panels.show_view(fig_id, view, page="err", title="Error vs deviation")
    info = view.summary
    st.caption(f"{info['n']:,} projections ({info['n_underflow'] + info['n_overflow']:,} outside the range); "
               f"fitted mu = {info['mu']:.4g}, sigma = {info['sigma']:.4g}; vertical lines at mu ± k sigma. "
               "The sidebar cut is marked, not applied (the figure spans the deviations).")

if st.toggle("Per-track scatter", key="err_show_scatter",
             help="Every projection's RMSE against its deviation (subsampled for the browser)"):
    with panels.user_errors("per-track scatter"):
        sview = cached.rmse_scatter_fig(res.keys, res.ev, variable, ctx.methods, direction,
                                        ctx.settings.max_plot_points)
        panels.show_view(f"rmse-scatter-{variable}-{direction}", sview, page="err", title="Per-track RMSE vs deviation")
