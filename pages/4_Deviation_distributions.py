"""Deviation distributions: dtheta and dx with their Gaussian fits and the cut positions (fig:delta)."""

from __future__ import annotations

import streamlit as st

from ppnn.app import cached, panels, shell

ctx = shell.page_setup("dev", "Deviation distributions")
res = panels.evaluation_ui(ctx, methods=("mlp",))
if res is None:
    st.stop()

c1, c2 = st.columns([1, 3])
direction = c1.radio("Projection", ["x", "y"], horizontal=True, key="dev_direction",
                     format_func=lambda d: {"x": "x (dtheta, dx)", "y": "y (dphi, dy)"}[d])
others = [d for d in ctx.datasets if d.exists and d.key != (ctx.dataset.key if ctx.dataset else None)]
extra_keys = c2.multiselect("Compare with data sets (e.g. EM vs full physics)", [d.key for d in others],
                            format_func=lambda k: next(d.label for d in others if d.key == k), key="dev_extra")
evs, keys = [res.ev], [res.keys]
for d in others:
    if d.key in extra_keys:
        r2 = panels.evaluation_ui(ctx, d, methods=("mlp",))
        if r2 is not None:
            evs.append(r2.ev)
            keys.append(r2.keys)
ks = tuple(sorted({1.0, 3.0} | ({ctx.cut_k} if ctx.cut_k else set())))
with panels.user_errors("deviation distributions"):
    view = cached.deviation_fig(tuple(keys), tuple(evs), ks, direction)
    panels.show_view(f"fig-delta-{direction}", view, page="dev", title="Deviation distributions", summary=True)
    st.markdown("**Gaussian fits and fractions outside the cuts**")
    st.dataframe(view.summary, hide_index=True)
