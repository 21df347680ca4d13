"""RMSE vs depth per method, for the sidebar cut or for no/1/2/3 sigma cuts (the study's fig:rmse)."""

from __future__ import annotations

import streamlit as st

from ppnn.app import cached, panels, shell

ctx = shell.page_setup("rmse", "RMSE vs depth")
res = panels.evaluation_ui(ctx)
if res is None:
    st.stop()

c1, c2, c3 = st.columns([1, 1, 2])
compare = c1.toggle("All cuts (none, 1, 2, 3σ)", key="rmse_compare_cuts",
                    help="Off: the sidebar cut only; on: the four cuts of the study")
bands = c2.toggle("95 % bootstrap bands", key="rmse_show_bands")
others = [d for d in ctx.datasets if d.exists and d.key != (ctx.dataset.key if ctx.dataset else None)]
extra_keys = c3.multiselect("Compare with data sets (one panel each, e.g. EM vs full)",
                            [d.key for d in others], format_func=lambda k: next(d.label for d in others if d.key == k),
                            key="rmse_extra")
evs, keys = [res.ev], [res.keys]
for d in others:
    if d.key in extra_keys:
        r2 = panels.evaluation_ui(ctx, d, methods=res.ev.methods)
        if r2 is not None:
            evs.append(r2.ev)
            keys.append(r2.keys)

ks = (None, 1.0, 2.0, 3.0) if compare else (ctx.cut_k,)
with panels.user_errors("RMSE vs depth"):
    df, fig, summary = cached.rmse_fig(tuple(keys), tuple(evs), ks, ctx.methods, bands)
    panels.show_figure("fig-rmse", fig, df, page="rmse", title="RMSE vs depth", summary=summary)
    st.markdown("**Mean RMSE over the interior planes**")
    st.dataframe(summary, hide_index=True)
    st.caption(f"{res.ev.n_tracks:,} tracks in {res.dataset_label}; cut variables: exit energy, dtheta, dphi "
               f"(core Gaussian fits); bootstrap over tracks, {res.ev.n_boot} replicates, seed {res.ev.seed}.")
