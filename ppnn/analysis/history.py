"""Training history: train and validation loss per epoch (the study's ``fig:PPNN-hist``)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import pandas as pd
import plotly.graph_objects as go

from ppnn.analysis import style
from ppnn.core.errors import ModelError, PPNNError
from ppnn.nn.modelio import read_history

__all__ = ["history_table", "history_from_meta", "history_from_records", "history_from_model_dir", "history_figure",
           "models_history_figure"]


def history_table(train_loss: np.ndarray, val_loss: np.ndarray | None = None,
                  epochs: np.ndarray | None = None) -> pd.DataFrame:
    """Tidy loss history.

    Parameters
    ----------
    train_loss : (E,) mean training loss per epoch (MSE, mm^2 in normalised or
        physical units as recorded by the trainer)
    val_loss : (E,) validation loss per epoch, optional
    epochs : (E,) epoch numbers (default 1..E)

    Returns
    -------
    DataFrame with columns ``epoch, split ("train"|"validation"), loss`` and a
    ``ratio_val_train`` column (validation/train at that epoch, NaN for train rows
    without a validation value).  Non-finite losses are kept (NaN), not dropped.
    """
    tr = np.asarray(train_loss, dtype=np.float64).ravel()
    ep = np.arange(1, tr.size + 1) if epochs is None else np.asarray(epochs).ravel()
    if ep.size != tr.size:
        raise PPNNError(f"history: {ep.size} epochs but {tr.size} train losses")
    frames = [pd.DataFrame({"epoch": ep, "split": "train", "loss": tr})]
    ratio = np.full(tr.size, np.nan)
    if val_loss is not None:
        va = np.asarray(val_loss, dtype=np.float64).ravel()
        if va.size != tr.size:
            raise PPNNError(f"history: {va.size} validation losses but {tr.size} train losses")
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = va / tr
        frames.append(pd.DataFrame({"epoch": ep, "split": "validation", "loss": va}))
    df = pd.concat(frames, ignore_index=True)
    df["ratio_val_train"] = np.concatenate([ratio] * len(frames))
    return df


def history_from_meta(meta: Mapping) -> pd.DataFrame:
    """History table from a model's ``meta.json`` content.

    Accepts ``meta["history"]`` as ``{"train_loss": [...], "val_loss": [...],
    "epoch": [...]}`` (keys ``train``/``val``/``validation_loss`` also accepted)
    or as a list of per-epoch dicts with those keys.

    Raises
    ------
    ModelError
        When the metadata has no usable history.
    """
    h = meta.get("history") if isinstance(meta, Mapping) else None
    if h is None:
        h = meta.get("training", {}).get("history") if isinstance(meta.get("training"), Mapping) else None
    if h is None:
        raise ModelError("model metadata has no 'history' (train/validation loss per epoch)")
    if isinstance(h, list):
        h = {k: [row.get(k) for row in h] for k in (h[0].keys() if h else [])}

    def pick(*names):
        for n in names:
            if n in h and h[n] is not None:
                return np.asarray([np.nan if v is None else v for v in h[n]], dtype=np.float64)
        return None

    tr = pick("train_loss", "train", "loss")
    if tr is None:
        raise ModelError(f"model history has no train loss (keys: {sorted(h)})")
    va = pick("val_loss", "validation_loss", "val", "validation")
    ep = pick("epoch", "epochs")
    return history_table(tr, va, None if ep is None else ep.astype(np.int64))


def history_from_records(records: Sequence[Mapping]) -> pd.DataFrame:
    """History table from per-epoch records (``history.json`` rows: ``train_loss``, optional
    ``val_loss`` and ``epoch``)."""
    h = pd.DataFrame(list(records))
    return history_table(h["train_loss"].to_numpy(), h["val_loss"].to_numpy() if "val_loss" in h else None,
                         h["epoch"].to_numpy() if "epoch" in h else None)


def history_from_model_dir(model_dir) -> pd.DataFrame:
    """History table of a model directory's ``history.json`` (:func:`ppnn.nn.modelio.read_history`).

    Raises
    ------
    ModelError
        When the model has no (valid) history.
    """
    return history_from_meta({"history": read_history(model_dir)})


def history_figure(df: pd.DataFrame, *, title: str | None = "PPNN training history", log_y: bool = True) -> go.Figure:
    """Loss per epoch, train and validation, log y axis."""
    fig = go.Figure()
    colors = {"train": "#1f77b4", "validation": "#ff7f0e"}
    for split, g in df.groupby("split", sort=False):
        fig.add_trace(go.Scatter(x=g["epoch"].to_numpy(), y=g["loss"].to_numpy(), mode="lines", name=split,
                                 line=dict(color=colors.get(split), width=2)))
    fig.update_xaxes(title_text="epoch")
    fig.update_yaxes(title_text="loss (MSE)", type="log" if log_y else "linear")
    return style.apply_layout(fig, title=title)


def models_history_figure(df: pd.DataFrame, *, title: str | None = "PPNN training history") -> go.Figure:
    """Loss per epoch of several models (``df``: :func:`history_table` rows with a ``model`` column),
    one line per (model, split): solid train, dashed validation; log y axis."""
    fig = go.Figure()
    for (model, split), g in df.groupby(["model", "split"], sort=False):
        fig.add_trace(go.Scatter(x=g["epoch"].to_numpy(), y=g["loss"].to_numpy(), mode="lines",
                                 name=f"{model} {split}", line=dict(dash="solid" if split == "train" else "dash")))
    fig.update_yaxes(type="log", title_text="loss (MSE)")
    fig.update_xaxes(title_text="epoch")
    return style.apply_layout(fig, title=title)
