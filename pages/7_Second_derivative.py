"""Second derivative of the true tracks per delta-RMSE quartile (fig:second_der)."""

from __future__ import annotations

import streamlit as st

from ppnn.app import cached, panels, shell

#: tracks histogrammed by default (a seeded subsample; the toggle uses all)
D2_MAX_TRACKS = 10_000

ctx = shell.page_setup("d2", "Second derivative")
res = panels.evaluation_ui(ctx, require=("mlp", "ppnn"))
if res is None:
    st.stop()
st.caption("Three-point central second difference d2x/dz2 at the interior planes of the true tracks "
           "(1/mm), grouped by quartile of delta-RMSE < 0 among tracks kept by the sidebar cut; right: the depth "
           "where |d2x/dz2| is largest.")
all_tracks = st.toggle("Use every track (slower on large data sets)", key="d2_all_tracks",
                       help=f"Off: a seeded random {D2_MAX_TRACKS:,} of the grouped tracks")
with panels.user_errors("second derivative"):
    view = cached.second_derivative_fig(res.keys, res.ev, res.file, ctx.cut_k, None if all_tracks else D2_MAX_TRACKS)
    panels.show_view("fig-second-der", view, page="d2", title="Second derivative")
    with st.expander("Depth of the maximum |d2x/dz2| (table)"):
        st.dataframe(view.summary, hide_index=True)
