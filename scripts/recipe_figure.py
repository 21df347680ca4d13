"""Loss curves of the fast and paper training recipes against wall time (README figure).

    .venv/bin/python scripts/recipe_figure.py --paper PAPER.json \
        --fast-model ppnn/models/ppnn-water200-full-study --out docs/figures/recipes

PAPER.json is the output of ``scripts/compare_recipes.py --recipes paper``; the fast
curve is the ``history.json`` of a model trained with ``--recipe fast`` on the same
track file.  Both are in the study's network form; losses are validation MSE in mm^2.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pandas as pd
import plotly.graph_objects as go

from ppnn.analysis import export, style
from ppnn.io.atomic import atomic_write, write_text_atomic
from ppnn.nn.modelio import read_history


def recipe_table(fast_history: list[dict], paper_history: list[dict]) -> pd.DataFrame:
    """Tidy table: recipe, epoch, wall time (s), train and validation MSE (mm^2)."""
    rows = []
    for name, hist in (("fast", fast_history), ("paper", paper_history)):
        for h in hist:
            rows.append({"recipe": name, "epoch": h["epoch"], "time_s": h["time_s"],
                         "train_mse_mm2": h["train_mse_mm2"], "val_mse_mm2": h["val_mse_mm2"]})
    return pd.DataFrame(rows)


def recipe_figure(df: pd.DataFrame) -> go.Figure:
    """Validation (solid) and training (dotted) MSE vs wall time, one colour per recipe."""
    fig = go.Figure()
    colors = {"fast": "#d62728", "paper": "#1f77b4"}
    for name, g in df.groupby("recipe", sort=False):
        fig.add_trace(go.Scatter(x=g["time_s"], y=g["val_mse_mm2"], mode="lines+markers", name=f"{name}: validation",
                                 line=dict(color=colors[name])))
        fig.add_trace(go.Scatter(x=g["time_s"], y=g["train_mse_mm2"], mode="lines", name=f"{name}: train",
                                 line=dict(color=colors[name], dash="dot")))
    fig.update_xaxes(title_text="training wall time (s), 1 CPU thread")
    fig.update_yaxes(title_text="MSE (mm^2)", type="log")
    return style.apply_layout(fig, title="Fast vs paper recipe, 200 MeV full-physics training set")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--paper", required=True)
    ap.add_argument("--fast-model", required=True)
    ap.add_argument("--out", required=True, help="path without extension")
    a = ap.parse_args()
    paper = json.loads(Path(a.paper).read_text())["runs"]["paper"]["history"]
    fast = read_history(a.fast_model)
    df = recipe_table(fast, paper)
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out.with_suffix(".csv"), df.to_csv(index=False))
    with atomic_write(out.with_suffix(".png"), "wb") as fh:
        fh.write(export.figure_bytes(recipe_figure(df), "png"))
    print(df.groupby("recipe").agg(epochs=("epoch", "max"), time_s=("time_s", "max"), best_val=("val_mse_mm2", "min")))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
