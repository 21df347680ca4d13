"""Training history of a PPNN model: train and validation loss per epoch (fig:PPNN-hist)."""

from __future__ import annotations

import streamlit as st

from ppnn.app import cached, panels, shell
from ppnn.app.settings import display_path

ctx = shell.page_setup("hist", "Training history", show=("model",))
if ctx.model is None:
    st.info(f"No model in {display_path(ctx.settings.model_dir)}: train one on the Train page.")
    st.stop()
m = ctx.model
with panels.user_errors(f"model {m.name}"):
    log_y = st.toggle("Log scale", value=True, key="hist_log_y")
    view = cached.history_fig(cached.model_stamp(m.path), log_y)
    panels.show_view(f"fig-ppnn-hist-{m.name}", view, page="hist", title="Training history")
    train = m.meta.get("training") or {}
    val = m.meta.get("validation") or {}
    c = st.columns(4)
    c[0].metric("Epochs run", train.get("epochs_run", "?"))
    c[1].metric("Best epoch", val.get("epoch", train.get("best_epoch", "?")))
    c[2].metric("Validation RMSE", f"{val['rmse_mm']:.3f} mm" if "rmse_mm" in val else "?")
    c[3].metric("Training time", f"{train['train_time_s']:.0f} s" if "train_time_s" in train else "?")
    st.caption(f"recipe {train.get('recipe', '?')}, trained on {m.meta.get('energy_MeV', '?')} MeV "
               f"{m.phantom_name or '?'} ({m.meta.get('physics', '?')})")
