"""RMSE vs depth per method, for the sidebar cut or for no/1/2/3 sigma cuts (the study's fig:rmse);
PPNN+'s predicted sigma beside its RMSE; efficiency curves (RMSE vs fraction of protons kept)."""

from __future__ import annotations

import streamlit as st

from ppnn.app import cached, panels, shell

ctx = shell.page_setup("rmse", "RMSE vs depth")
res = panels.evaluation_ui(ctx)
if res is None:
    st.stop()

c1, c2, c3, c4 = st.columns([1, 1, 1, 2])
compare = c1.toggle("All cuts (none, 1, 2, 3σ)", key="rmse_compare_cuts",
                    help="Off: the sidebar cut only; on: the four cuts of the study")
bands = c2.toggle("95 % bootstrap bands", key="rmse_show_bands")
has_sigma = any(m in getattr(res.ev, "sigma_sq_sum", {}) for m in ctx.methods)
show_sigma = c3.toggle("Predicted σ (PPNN+)", key="rmse_show_sigma", disabled=not has_sigma,
                       help="PPNN+'s root-mean-square predicted sigma per depth (dotted) beside its RMSE: "
                            "for a calibrated estimator the two agree" if has_sigma else
                            "Select PPNN+ in the sidebar's methods (needs a PPNN+ model for the data set)")
others = [d for d in ctx.datasets if d.exists and d.key != (ctx.dataset.key if ctx.dataset else None)]
extra_keys = c4.multiselect("Compare with data sets (one panel each, e.g. EM vs full)",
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
    if show_sigma and has_sigma:
        view, _, sig_summary = cached.rmse_sigma_fig(tuple(keys), tuple(evs), ks, ctx.methods, bands)
    else:
        view, sig_summary = cached.rmse_fig(tuple(keys), tuple(evs), ks, ctx.methods, bands), None
    panels.show_view("fig-rmse", view, page="rmse", title="RMSE vs depth", summary=True)
    st.markdown("**Mean RMSE over the interior planes**")
    st.dataframe(view.summary, hide_index=True)
    if sig_summary is not None:
        st.markdown("**PPNN+: observed RMSE and predicted sigma (means over the interior planes)**")
        st.dataframe(sig_summary, hide_index=True)
    st.caption(f"{res.ev.n_tracks:,} tracks in {res.dataset_label}; cut variables: exit energy, dtheta, dphi "
               f"(core Gaussian fits); bootstrap over tracks, {res.ev.n_boot} replicates, seed {res.ev.seed}.")

st.subheader("Efficiency: RMSE vs fraction of protons kept")
if st.toggle("Compute the efficiency curves", key="rmse_efficiency",
             help="MLP and PPNN with k-sigma cuts (core and rms sigma), PPNN+ with its learned filter (its own "
                  "predicted uncertainty); one more pass over the data set, cached"):
    with panels.user_errors("efficiency curves"):
        bar, cb = panels.progress_bar("Efficiency curves:")
        curves = cached.efficiency_curves(res.file, res.model_dir, res.plus_dir, tuple(ctx.methods),
                                          res.ev.n_boot, _progress=cb)
        bar.empty()
        if curves is None:
            st.info("Select MLP, PPNN or PPNN+ in the sidebar for the efficiency curves.")
        else:
            key = (res.file, res.model_dir, res.plus_dir, tuple(ctx.methods), res.ev.n_boot)
            eview = cached.efficiency_fig(key, curves, bands)
            panels.show_view("fig-efficiency", eview, page="rmse", title="RMSE vs fraction kept", summary=True)
            st.dataframe(eview.summary, hide_index=True)
            if "ppnn-plus" in ctx.methods and "ppnn-plus" in res.missing:
                st.caption(f"PPNN+ not shown: {res.missing['ppnn-plus']}")
