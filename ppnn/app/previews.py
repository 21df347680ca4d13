"""Small display-only plotly figures the analysis package does not provide (no physics)."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pandas as pd
import plotly.graph_objects as go

__all__ = ["track_preview", "summary_table"]


def track_preview(z_mm: np.ndarray, x_mm: np.ndarray, *,
                  title: str = "First tracks (x vs depth)") -> tuple[pd.DataFrame, go.Figure]:
    """Tidy table and figure of a few true paths: ``x_mm`` (n, P) against ``z_mm`` (P,)."""
    z = np.asarray(z_mm, dtype=float)
    x = np.asarray(x_mm, dtype=float)
    df = pd.DataFrame({
        "track": np.repeat(np.arange(x.shape[0]), z.size),
        "z_mm": np.tile(z, x.shape[0]),
        "x_mm": x.reshape(-1),
    })
    fig = go.Figure()
    for i in range(x.shape[0]):
        fig.add_trace(go.Scatter(x=z, y=x[i], mode="lines", name=f"track {i}"))
    fig.update_layout(title=title, xaxis_title="depth z (mm)", yaxis_title="x (mm)", template="plotly_white",
                      height=380, margin=dict(l=60, r=20, t=50, b=50))
    return df, fig


def summary_table(summary: Mapping) -> pd.DataFrame:
    """Flatten a ``summarize_trackset`` dict's statistics into rows (quantity, mean, std, min, max)."""
    rows = []
    for key in ("energy_in_MeV", "energy_out_MeV", "theta_out_rad", "phi_out_rad", "x_out_mm", "y_out_mm"):
        st_ = summary.get(key)
        if isinstance(st_, Mapping):
            rows.append({"quantity": key, **{k: st_.get(k) for k in ("mean", "std", "min", "max")}})
    return pd.DataFrame(rows, columns=["quantity", "mean", "std", "min", "max"])
