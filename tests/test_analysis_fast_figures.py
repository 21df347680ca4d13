"""The redrawn figures built in one constructor are the figures of the make_subplots construction."""

from __future__ import annotations

import json

import numpy as np
import plotly.graph_objects as go
from plotly.subplots import make_subplots

from ppnn.analysis import style
from ppnn.analysis.examples import examples_figure, examples_table
from ppnn.analysis.second_derivative import second_derivative_figure, second_derivative_tables


def _reference_examples(df, title, n_cols):
    """The former construction: make_subplots, add_trace per panel, axis updates."""
    groups = list(dict.fromkeys(df["group"]))
    n_rows = -(-len(groups) // n_cols)
    titles = []
    for grp in groups:
        r = df[df["group"] == grp].iloc[0]
        d = float(r["delta_rmse_mm"])
        titles.append(f"{grp}<br>track {int(r['track'])}" + (f", dRMSE {d:.3f} mm" if np.isfinite(d) else ""))
    fig = make_subplots(rows=n_rows, cols=n_cols, subplot_titles=titles, horizontal_spacing=0.04,
                        vertical_spacing=0.16)
    for i, grp in enumerate(groups):
        row, col = i // n_cols + 1, i % n_cols + 1
        for method, g in df[df["group"] == grp].groupby("method", sort=False):
            fig.add_trace(go.Scatter(x=g["z_mm"].to_numpy(), y=g["x_mm"].to_numpy(), mode="lines",
                                     line=dict(color=style.method_color(method), width=2 if method == "true" else 1.5,
                                               dash="solid" if method == "true" else "dash"),
                                     name=style.method_label(method), legendgroup=method, showlegend=(i == 0)),
                          row=row, col=col)
        fig.update_xaxes(title_text="z (mm)" if row == n_rows else None, row=row, col=col)
        fig.update_yaxes(title_text="x (mm)" if col == 1 else None, row=row, col=col)
    fig.update_annotations(font_size=10)
    fig = style.apply_layout(fig, title=title, width=300 * n_cols, height=320 * n_rows + 80)
    if title:
        fig.update_layout(margin_t=95)
    return fig


def test_examples_figure_is_the_subplot_construction():
    rng = np.random.default_rng(1)
    z = np.linspace(0.0, 200.0, 21)
    for g, n_cols, title in ((10, 5, "T"), (7, 3, None), (1, 5, "one")):
        delta = -rng.random(g)
        delta[0] = np.nan
        df = examples_table(z, np.arange(g) * 7, rng.normal(size=(g, z.size)),
                            {"mlp": rng.normal(size=(g, z.size)), "ppnn": rng.normal(size=(g, z.size))},
                            delta_rmse=delta, group_labels=[f"G{i}" for i in range(g)])
        fig = examples_figure(df, n_cols=n_cols, title=title)
        ref = _reference_examples(df, title, min(n_cols, g))
        assert json.loads(fig.to_json()) == json.loads(ref.to_json())
        # a subplot figure: traces can still be added by panel (the PPNN+ sigma band does)
        fig.add_trace(go.Scatter(x=z, y=z), row=1, col=1)
        assert fig.data[-1].xaxis == "x"


def test_second_derivative_figure_is_the_subplot_construction():
    rng = np.random.default_rng(2)
    z = np.linspace(0.0, 200.0, 41)
    x = np.cumsum(np.cumsum(rng.normal(0, 0.001, (500, z.size)), axis=1), axis=1)
    d2, zmax = second_derivative_tables(z, x, rng.integers(-1, 4, 500), value_range=(-1e-4, 1e-4))
    fig = second_derivative_figure(d2, zmax)
    ref = make_subplots(rows=1, cols=2, subplot_titles=["d2x/dz2 per delta-RMSE quartile", "depth of max |d2x/dz2|"])
    for i, (grp, g) in enumerate(d2.groupby("group", sort=False)):
        c = style.DATASET_COLORS[i % len(style.DATASET_COLORS)]
        ref.add_trace(go.Scatter(x=g["bin_center"].to_numpy(), y=style.log_safe(g["fraction"]), mode="lines",
                                 line=dict(color=c, shape="hvh"), name=str(grp), legendgroup=str(grp)), row=1, col=1)
        h = zmax[zmax["group"] == grp]
        ref.add_trace(go.Scatter(x=h["bin_center"].to_numpy(), y=h["fraction"].to_numpy(), mode="lines",
                                 line=dict(color=c, shape="hvh"), name=f"{grp} depth", legendgroup=str(grp),
                                 showlegend=False), row=1, col=2)
    assert d2.attrs["n_outside"] > 0
    ref.add_annotation(text=f"{d2.attrs['n_outside']} values outside the range", xref="x domain", yref="y domain",
                       x=0.98, y=0.98, showarrow=False, font=dict(size=10))
    ref.update_xaxes(title_text="d2x/dz2 (1/mm)", row=1, col=1)
    ref.update_xaxes(title_text="z of max |d2x/dz2| (mm)", row=1, col=2)
    ref.update_yaxes(title_text="fraction of values", type="log", row=1, col=1)
    ref.update_yaxes(title_text="fraction of tracks", row=1, col=2)
    ref = style.apply_layout(ref, title="Second derivative of the true tracks", width=1200)
    assert json.loads(fig.to_json()) == json.loads(ref.to_json())
    fig.add_trace(go.Scatter(x=z, y=z), row=1, col=2)
    assert fig.data[-1].xaxis == "x2"
