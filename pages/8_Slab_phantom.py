"""Water vs slab phantom at 230 MeV: RMSE and the reduction by PPNN over MLP (fig:230mev)."""

from __future__ import annotations

import streamlit as st

from ppnn.app import cached, panels, shell

ctx = shell.page_setup("slab", "Slab phantom (230 MeV)", show=("cut",))
by_name = {d.default_name: d for d in ctx.datasets if d.default_name}
need = [n for n in ("water230_full", "slab230_full") if n in by_name]
if len(need) < 2:
    st.info("This page needs the default data sets water230_full and slab230_full.")
    st.stop()
st.caption("Both data sets are reconstructed with the 230 MeV water model (as in the study); the slab "
           "phantom differs from its training phantom, which is flagged, not refused.")
results = []
for n in need:
    r = panels.evaluation_ui(ctx, by_name[n], methods=("mlp", "ppnn"), require=("mlp", "ppnn"),
                             show_calibration=False)
    if r is None:
        st.stop()
    results.append(r)
for note in dict.fromkeys(r.mlp_note for r in results if r.mlp_note):  # one caption per calibration used
    st.caption(note)
with panels.user_errors("slab comparison"):
    view = cached.slab_fig(tuple(r.keys for r in results), tuple(r.ev for r in results), ctx.cut_k)
    reduction, summary = view.summary["reduction"], view.summary["summary"]
    panels.show_figure("fig-230mev", view.figure, reduction, page="slab", title="Water vs slab phantom",
                       summary=summary)
    st.markdown("**Reduction of the RMSE by PPNN over MLP (interior planes)**")
    st.dataframe(summary, hide_index=True)
