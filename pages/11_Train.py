"""Train: train a PPNN on the selected data set with a live loss curve; saved as a model folder."""

from __future__ import annotations

import streamlit as st

from ppnn.app import cached, panels, shell, training_ui
from ppnn.app.uploads import safe_stem
from ppnn.app.settings import display_path

ctx = shell.page_setup("train", "Train a PPNN", show=("dataset",))

path = panels.ensure_dataset_ui(ctx)
if path is None:
    st.stop()

st.markdown(f"The model is saved under `{display_path(ctx.settings.model_dir)}/<name>` with "
            "`model.safetensors`, `meta.json` "
            "(provenance, recipe, validation loss) and `history.json`; an existing model is never replaced.")
fresh_possible = ctx.dataset.kind == "default"
if not fresh_possible:
    st.session_state["train_source"] = "picked"
with st.form("train_form"):
    source = st.radio(
        "Training data", ["fresh", "picked"] if fresh_possible else ["picked"], horizontal=True, key="train_source",
        format_func=lambda v: {"fresh": f"a fresh simulation like {ctx.dataset.default_name} (training seeds, "
                                        "never used for evaluation)",
                               "picked": f"the picked data set {ctx.dataset.label}"}[v],
        help="The default data sets are the evaluation sets: a model trained on one of them would be "
             "evaluated on its own training protons.")
    n_train = st.number_input("Protons of the fresh training simulation", min_value=1_000, max_value=5_000_000,
                              step=10_000, key="train_protons")
    c1, c2, c3, c4 = st.columns(4)
    recipe = c1.selectbox("Recipe", list(training_ui.RECIPE_HELP), key="train_recipe",
                          help="; ".join(f"{k}: {v}" for k, v in training_ui.RECIPE_HELP.items())
                          + ". The best validation epoch's weights are kept.")
    epochs = c2.number_input("Epochs (max)", min_value=1, max_value=1000, step=1, key="train_epochs")
    seed = c3.number_input("Seed", min_value=0, max_value=2**31 - 1, step=1, key="train_seed")
    max_tracks = c4.number_input("Max tracks (0 = all)", min_value=0, max_value=10_000_000, step=10_000,
                                 value=0, key="train_max_tracks")
    base = ctx.dataset.default_name if source == "fresh" else safe_stem(path.stem)
    default_name = f"ppnn-{base}-{recipe}-s{int(seed)}"
    name = st.text_input("Model name", placeholder=default_name, key="train_name")
    go_train = st.form_submit_button("Train")

if go_train:
    out_dir = ctx.settings.model_dir / safe_stem(name or default_name, default=default_name)
    if source == "fresh":
        sim_bar, sim_cb = panels.progress_bar("Simulating the training set:")
        path = None
        with panels.user_errors("training set"):
            path = cached.simulate_training_set(ctx.dataset.default_name, n_protons=int(n_train), seed=int(seed),
                                                settings=ctx.settings, progress=sim_cb)
        sim_bar.empty()
        if path is None:
            st.stop()
        st.caption(f"Training data: {path.name}")
    bar = st.progress(0.0, text="Preparing training data ...")
    chart = st.empty()
    live = training_ui.LiveHistory(total_epochs=int(epochs))

    def on_epoch(epoch: int, train_loss: float, val_loss: float) -> None:
        live.add(epoch, train_loss, val_loss)
        bar.progress(min(epoch / int(epochs), 1.0),
                     text=f"epoch {epoch} / {int(epochs)}: train {train_loss:.4g}, validation {val_loss:.4g}")
        fig = live.figure()
        if fig is not None:
            chart.plotly_chart(fig, key=f"train_chart_live_{epoch}", theme=None)

    with panels.user_errors("training"):
        saved, summary = training_ui.train_model(path, out_dir, recipe=recipe, epochs=int(epochs), seed=int(seed),
                                                 max_tracks=int(max_tracks) or None, on_epoch=on_epoch)
        bar.progress(1.0, text="done")
        st.success(f"Saved model **{saved.name}** (best epoch {summary['best_epoch']}, validation RMSE "
                   f"{summary['val_rmse_mm']:.3f} mm, {summary['train_time_s']:.1f} s). "
                   "Pick it in the sidebar; see its curve on the Training history page.")
