"""Second derivative of the true tracks per delta-RMSE quartile (fig:second_der)."""

from __future__ import annotations

import streamlit as st

from ppnn.app_support import cached, panels, shell

ctx = shell.page_setup("d2", "Second derivative")
res = panels.evaluation_ui(ctx, require=("mlp", "ppnn"))
if res is None:
    st.stop()
st.caption("Three-point central second difference d2x/dz2 at the interior planes of the true tracks "
           "(1/mm), grouped by quartile of delta-RMSE < 0 among tracks kept by the sidebar cut; right: the depth "
           "where |d2x/dz2| is largest.")
with panels.user_errors("second derivative"):
    d2, fig, zmax = cached.second_derivative_fig(res.keys, res.ev, res.file, ctx.cut_k)
    panels.show_figure("fig-second-der", fig, d2, page="d2", title="Second derivative")
    with st.expander("Depth of the maximum |d2x/dz2| (table)"):
        st.dataframe(zmax, hide_index=True)
