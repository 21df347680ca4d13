"""Distribution of per-track RMSE(PPNN) - RMSE(MLP) (the study's ``fig:delta_RMSE``).

``delta_i = RMSE_i(PPNN) - RMSE_i(MLP)`` (mm) per track (projection), split into
tracks outside the ``k``-sigma cut in ``dtheta`` (``|dtheta - mu| > k sigma``) and
inside, each histogrammed with Poisson errors.  Negative values: PPNN better.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import plotly.graph_objects as go

from ppnn.analysis import style
from ppnn.eval.stats import histogram_with_errors
from ppnn.core.errors import PPNNError

__all__ = ["delta_rmse", "delta_rmse_tables", "delta_rmse_figure"]


def delta_rmse(rmse_a: np.ndarray, rmse_b: np.ndarray) -> np.ndarray:
    """``rmse_a - rmse_b`` per track (mm), shapes checked."""
    a = np.asarray(rmse_a, dtype=np.float64)
    b = np.asarray(rmse_b, dtype=np.float64)
    if a.shape != b.shape:
        raise PPNNError(f"delta_rmse: shapes {a.shape} and {b.shape} differ")
    return a - b


def delta_rmse_tables(
    delta_mm: np.ndarray,
    deviation: np.ndarray,
    *,
    mu: float,
    sigma: float,
    k: float = 1.0,
    bin_width_mm: float | None = None,
    value_range: tuple[float, float] | None = None,
    density: bool = False,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Histograms of ``delta_mm`` outside and inside the ``k``-sigma cut on ``deviation``.

    Parameters
    ----------
    delta_mm : (N,) RMSE(PPNN) - RMSE(MLP) per track, mm
    deviation : (N,) the cut variable (``dtheta`` in rad)
    mu, sigma : its fitted core (the cut is ``|deviation - mu| > k sigma``)
    k : cut in sigmas
    bin_width_mm : bin width (default: range / 100)
    value_range : histogram range (default: all finite values)
    density : divide counts and errors by ``n_group * bin width`` (shapes comparable)

    Returns
    -------
    hist : DataFrame
        ``group ("outside"|"inside"), bin_lo, bin_hi, bin_center, count, count_err``
        (``count`` is a density when ``density``).
    summary : DataFrame
        Per group: ``n, fraction_of_tracks, mean_mm, mean_err_mm, median_mm,
        frac_negative, frac_negative_err`` (binomial), ``n_underflow, n_overflow,
        n_nonfinite``.
    """
    d = np.asarray(delta_mm, dtype=np.float64).ravel()
    dev = np.asarray(deviation, dtype=np.float64).ravel()
    if d.shape != dev.shape:
        raise PPNNError(f"delta_rmse_tables: {d.size} deltas for {dev.size} deviations")
    if not (np.isfinite(sigma) and sigma > 0):
        raise PPNNError(f"delta_rmse_tables: sigma must be positive, got {sigma!r}")
    fin = d[np.isfinite(d)]
    if fin.size == 0:
        raise PPNNError("delta_rmse_tables: no finite delta values")
    if value_range is None:
        value_range = (float(fin.min()), float(fin.max()))
        if value_range[0] == value_range[1]:
            value_range = (value_range[0] - 0.5, value_range[1] + 0.5)
    if bin_width_mm is None:
        edges = np.linspace(value_range[0], value_range[1], 101)
    else:
        from ppnn.eval.stats import uniform_edges

        edges = uniform_edges(value_range[0], value_range[1], bin_width_mm)
    outside = np.abs(dev - mu) > k * sigma
    frames, rows = [], []
    for group, mask in (("outside", outside), ("inside", ~outside)):
        vals = d[mask]
        h = histogram_with_errors(vals, edges)
        nfin = int(np.isfinite(vals).sum())
        if density and nfin:
            scale = 1.0 / (nfin * (h["bin_hi"] - h["bin_lo"]).to_numpy())
            h["count"] = h["count"].to_numpy() * scale
            h["count_err"] = h["count_err"].to_numpy() * scale
        h.insert(0, "group", group)
        frames.append(h)
        v = vals[np.isfinite(vals)]
        n = v.size
        fneg = float(np.mean(v < 0)) if n else np.nan
        rows.append({
            "group": group, "k": float(k), "n": n, "fraction_of_tracks": n / max(d.size, 1),
            "mean_mm": float(v.mean()) if n else np.nan,
            "mean_err_mm": float(v.std(ddof=1) / np.sqrt(n)) if n > 1 else np.nan,
            "median_mm": float(np.median(v)) if n else np.nan,
            "frac_negative": fneg,
            "frac_negative_err": float(np.sqrt(fneg * (1 - fneg) / n)) if n else np.nan,
            "n_underflow": h.attrs["n_underflow"], "n_overflow": h.attrs["n_overflow"],
            "n_nonfinite": h.attrs["n_nonfinite"],
        })
    hist = pd.concat(frames, ignore_index=True)
    hist.attrs.update(k=float(k), mu=float(mu), sigma=float(sigma), density=bool(density))
    return hist, pd.DataFrame(rows)


def delta_rmse_figure(hist: pd.DataFrame, *, title: str | None = "RMSE(PPNN) - RMSE(MLP) per track",
                      log_y: bool = True) -> go.Figure:
    """Histogram lines with shaded Poisson error bands, one per group.

    Built as one figure from trace and layout dictionaries (validated once): redrawn by
    the track explorer on every cut change.
    """
    k = hist.attrs.get("k", 1.0)
    colors = {"outside": "#1f77b4", "inside": "#ff7f0e"}
    data = []
    for group, g in hist.groupby("group", sort=False):
        c = colors.get(group, "#7f7f7f")
        x = g["bin_center"].to_numpy()
        y = g["count"].to_numpy().astype(np.float64)
        e = g["count_err"].to_numpy()
        floor = float(np.min(y[y > 0])) / 2 if np.any(y > 0) else 0.5
        lo_band = np.clip(y - e, floor, None) if log_y else np.clip(y - e, 0, None)
        hi_band = np.where(y > 0, y + e, floor) if log_y else y + e
        data.append(dict(type="scatter", x=np.concatenate([x, x[::-1]]), y=np.concatenate([hi_band, lo_band[::-1]]),
                         fill="toself", fillcolor=style.rgba(c, 0.25), line=dict(width=0), hoverinfo="skip",
                         showlegend=False, name=f"{group} error"))
        data.append(dict(type="scatter", x=x, y=style.log_safe(y) if log_y else y, mode="lines",
                         line=dict(color=c, shape="hvh", width=2), name=f"{group} the {k:g} sigma cut in dtheta"))
    layout = dict(
        # the zero line (what add_vline draws)
        shapes=[dict(type="line", x0=0.0, x1=0.0, xref="x", y0=0, y1=1, yref="y domain",
                     line=dict(color="black", width=1, dash="dot"))],
        xaxis=dict(title=dict(text="RMSE(PPNN) - RMSE(MLP) per track (mm)")),
        yaxis=dict(title=dict(text="density (1/mm)" if hist.attrs.get("density") else "tracks per bin"),
                   type="log" if log_y else "linear"),
    )
    return style.apply_layout(go.Figure(data=data, layout=layout), title=title)
