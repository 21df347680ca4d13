"""Home: what the app does, the data sets and models found, and a first figure."""

from __future__ import annotations

import streamlit as st

from ppnn.app import cached, panels, shell
from ppnn.app.settings import display_path

ctx = shell.page_setup("home", "PPNN Studio", icon="🧭")
st.markdown(
    "Proton path reconstruction for proton CT: a proton's path through a phantom estimated from its entry and "
    "exit measurements by the **Most Likely Path** (MLP, Schulte et al. 2008) and by a small neural network, "
    "the **PPNN** (Ackernley, Casse, Cristoforetti). Simulate or upload track sets, compare the methods with "
    "sigma cuts, explore single tracks, train a network and export every figure (PNG, SVG, PDF, CSV)."
)


def dataset_rows() -> list[dict]:
    """One row per data set, read from the disk now (the table is drawn again after a generation)."""
    rows = []
    for d in ctx.datasets:
        n = "outdated (simulated again when used)" if d.stale else "not generated yet"
        if d.exists:
            try:
                n = f'{cached.dataset_meta(cached.stamp(d.path))["n_tracks"]:,}'
            except (ValueError, OSError):
                n = "unreadable"
        rows.append({"data set": d.key if d.kind == "default" else d.label, "kind": d.kind, "tracks": n})
    return rows


left, right = st.columns(2)
with left:
    st.markdown("**Data sets**")
    table = st.empty()
    table.dataframe(dataset_rows(), hide_index=True)
with right:
    st.markdown("**PPNN models**")
    st.dataframe([{"model": m.name, "energy (MeV)": m.energy_MeV, "phantom": m.phantom_name,
                   "physics": m.meta.get("physics")} for m in ctx.models] or [{"model": "none found"}],
                 hide_index=True)
    size = f"{ctx.settings.protons:,} protons each (PPNN_APP_PROTONS)" if ctx.settings.protons else "library sizes"
    st.caption(f"Data: {display_path(ctx.settings.data_dir)} ({size}); "
               f"models: {display_path(ctx.settings.model_dir)}.")

st.subheader(f"RMSE vs depth: {ctx.dataset.label if ctx.dataset else '-'}, {ctx.cut_label}")
res = panels.evaluation_ui(ctx)
if res is not None:
    table.dataframe(dataset_rows(), hide_index=True)  # the set may have been simulated just now
    with panels.user_errors("RMSE vs depth"):
        view = cached.rmse_fig((res.keys,), (res.ev,), (ctx.cut_k,), ctx.methods, True)
        panels.show_view("fig-rmse-home", view, page="home", title="RMSE vs depth", summary=True)
        st.dataframe(view.summary, hide_index=True)
    st.caption("Change the cut or the methods in the sidebar; more figures on the pages listed above.")

# On a fresh clone: generate the remaining default data sets now (once; the figure above is already shown).
# Leaving the page interrupts this; a page that needs a missing set generates it itself.
missing = [d for d in ctx.datasets if d.kind == "default" and not d.exists]
if missing:
    st.caption(f"Preparing the other default data sets for the other pages ({len(missing)} to simulate, once).")
    done = 0
    for d in missing:
        if panels.ensure_dataset_ui(ctx, d) is None:
            break  # the reason is shown; no rerun loop
        done += 1
        table.dataframe(dataset_rows(), hide_index=True)
    if done == len(missing):
        st.rerun()  # the sidebar's data-set labels follow the files
