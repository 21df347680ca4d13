"""Delta-RMSE distribution and the track explorer (fig:delta_RMSE, fig:examples)."""

from __future__ import annotations

import streamlit as st

from ppnn.app import cached, panels, shell

ctx = shell.page_setup("drmse", "Delta-RMSE and example tracks")
res = panels.evaluation_ui(ctx, require=("mlp", "ppnn"))
if res is None:
    st.stop()
k_angle = ctx.cut_k or 1.0


def _distribution() -> None:
    """Delta-RMSE distribution (fig:delta_RMSE)."""
    st.caption(f"RMSE(PPNN) − RMSE(MLP) per track (x projection) outside and inside the {k_angle:g}σ cut in "
               "dtheta (sidebar cut; 1σ when none).")
    with panels.user_errors("delta-RMSE"):
        view = cached.delta_rmse_fig(res.keys, res.ev, float(k_angle), "x", None)
        panels.show_view("fig-delta-rmse", view, page="drmse", title="Delta-RMSE", summary=True)
        st.dataframe(view.summary, hide_index=True)


def _by_quantile() -> None:
    """Example tracks by delta-RMSE quantile (fig:examples)."""
    c1, c2, c3 = st.columns([2, 1, 1])
    mode = c1.radio("Groups", ["deciles", "quartiles-split"], horizontal=True, key="drmse_mode",
                    format_func=lambda m: {"deciles": "10 quantiles",
                                           "quartiles-split": "quartiles, last split in two"}[m])
    seed = c2.number_input("Seed", min_value=0, max_value=2**31 - 1, step=1, key="drmse_seed")
    # a callback runs before the widgets of the next run exist, so it may set the seed widget's value
    c3.button("Re-draw", key="drmse_redraw", help="A new random track per quantile (seed + 1)",
              on_click=panels.increment_state, args=("drmse_seed", 2**31 - 1))
    st.caption("Among tracks where PPNN beats MLP (delta < 0) and kept by the sidebar cut, ranked by "
               "improvement; one random track per group.")
    with panels.user_errors("example tracks"):
        nq = 10 if mode == "deciles" else "quartiles-split"
        view = cached.examples_fig(res.keys, res.ev, res.file, res.model_dir, ctx.methods, nq, int(seed), ctx.cut_k)
        fig_id = f"fig-examples-{'a' if mode == 'deciles' else 'b'}"
        panels.show_view(fig_id, view, page="drmse", title="Example tracks")
        st.caption("Track indices: " + ", ".join(str(int(i)) for i in view.summary["indices"])
                   + " (open one under 'Any track').")


def _any_track() -> None:
    """Any track by index, every method (PPNN+ with its band)."""
    n = res.ev.n_tracks
    index = st.number_input(f"Track index (0 … {n - 1})", min_value=0, max_value=n - 1, step=1, key="drmse_index")
    with panels.user_errors("track"):
        view = cached.track_fig(res.keys, res.ev, res.file, res.model_dir,
                                ("mlp", "ppnn", "ppnn-plus", "slp", "csp"), int(index), res.plus_dir)
        panels.show_view(f"track-{int(index)}", view, page="drmse", title=f"Track {int(index)}")
        if "ppnn-plus" in res.missing:
            st.caption(f"PPNN+ not drawn: {res.missing['ppnn-plus']}")
        else:
            st.caption("PPNN+ is drawn with its ±1σ band (its predicted per-depth standard deviation).")
        st.markdown("**Per-track RMSE (interior planes)**")
        st.dataframe(view.summary, hide_index=True)


# lazy tabs: only the open tab runs and is sent, so a cut change re-draws one tab's figures, not three
tab_dist, tab_quant, tab_index = st.tabs(["Delta-RMSE distribution", "Tracks by quantile", "Any track"],
                                         key="drmse_tab", on_change="rerun")
for tab, draw in ((tab_dist, _distribution), (tab_quant, _by_quantile), (tab_index, _any_track)):
    if tab.open:
        with tab:
            draw()
