"""Per-track RMSE binned by deviation (the study's ``fig:delta_error``).

For each track (projection) the RMSE in one transverse direction is
``sqrt(mean_p (u_pred - u_true)^2)`` over the interior planes (see
:mod:`ppnn.eval.evaluation`).  Tracks are binned by ``dtheta`` (rad) or by
``dx`` (mm); in each bin the plotted value is the mean per-track RMSE with its
standard error ``std / sqrt(n)``; the track count per bin has a Poisson error
``sqrt(n)``.  Empty bins are kept (n = 0, RMSE NaN); tracks outside the range
are counted in ``attrs`` (``n_underflow``, ``n_overflow``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import pandas as pd
import plotly.graph_objects as go
from plotly.subplots import make_subplots

from ppnn.analysis import style
from ppnn.analysis.deviations import VARIABLE_LABELS
from ppnn.eval.stats import binned_stats, uniform_edges
from ppnn.core.errors import PPNNError

__all__ = ["default_bin_width", "error_vs_deviation_table", "error_vs_deviation_figure"]


def default_bin_width(variable: str, values: np.ndarray, sigma: float | None = None) -> float:
    """Default bin width: 1 mm for ``*_mm`` variables, else ``sigma / 4``.

    ``sigma`` is the fitted core sigma when known, else the MAD-based estimate of
    ``values``.
    """
    if variable.endswith("_mm"):
        return 1.0
    if sigma is None or not np.isfinite(sigma) or sigma <= 0:
        v = np.asarray(values, dtype=np.float64)
        v = v[np.isfinite(v)]
        sigma = float(np.median(np.abs(v - np.median(v)))) * 1.482602218505602 if v.size else 1.0
        if sigma <= 0:
            sigma = float(np.std(v)) or 1.0
    return sigma / 4.0


def error_vs_deviation_table(
    deviation: np.ndarray,
    rmse_by_method: Mapping[str, np.ndarray],
    *,
    variable: str = "dtheta_rad",
    bin_width: float | None = None,
    value_range: tuple[float, float] | None = None,
    mu: float = 0.0,
    sigma: float | None = None,
    ks: Sequence[float] = (1.0, 3.0),
) -> pd.DataFrame:
    """Mean per-track RMSE and track counts in bins of a deviation.

    Parameters
    ----------
    deviation : (N,) the binning variable (``dtheta`` in rad or ``dx`` in mm)
    rmse_by_method : ``{method: (N,) per-track RMSE in mm}`` in the same direction
    variable : name of the deviation (units in the name)
    bin_width : bin width (default :func:`default_bin_width`)
    value_range : (lo, hi) of the binned range (default: all finite values)
    mu, sigma : the fitted core of ``deviation``, for the cut lines (``attrs``)
    ks : sigma cuts to draw

    Returns
    -------
    DataFrame with columns ``variable, method, bin_lo, bin_hi, bin_center, n,
    n_err, rmse_mean_mm, rmse_std_mm, rmse_sem_mm``; one row per bin per method.
    ``attrs``: ``mu, sigma, ks, bin_width, n_underflow, n_overflow, n_nonfinite``.
    """
    dev = np.asarray(deviation, dtype=np.float64).ravel()
    if not rmse_by_method:
        raise PPNNError("error_vs_deviation_table: no method given")
    width = default_bin_width(variable, dev, sigma) if bin_width is None else float(bin_width)
    if value_range is None:
        fin = dev[np.isfinite(dev)]
        if fin.size == 0:
            raise PPNNError(f"error_vs_deviation_table: no finite {variable} values")
        value_range = (float(fin.min()), float(fin.max()))
    edges = uniform_edges(value_range[0], value_range[1], width)
    frames = []
    attrs = {}
    for method, r in rmse_by_method.items():
        r = np.asarray(r, dtype=np.float64).ravel()
        if r.shape != dev.shape:
            raise PPNNError(f"method {method!r}: {r.size} per-track RMSE values for {dev.size} deviations")
        b = binned_stats(dev, r, edges)
        attrs = dict(b.attrs)
        b = b.rename(columns={"mean": "rmse_mean_mm", "std": "rmse_std_mm", "sem": "rmse_sem_mm"})
        b.insert(0, "method", method)
        b.insert(0, "variable", variable)
        frames.append(b)
    df = pd.concat(frames, ignore_index=True)
    df.attrs.update(attrs)
    df.attrs.update(mu=float(mu), sigma=None if sigma is None else float(sigma), ks=list(ks), bin_width=width)
    return df


def error_vs_deviation_figure(
    df: pd.DataFrame,
    *,
    mu: float | None = None,
    sigma: float | None = None,
    ks: Sequence[float] | None = None,
    title: str | None = None,
) -> go.Figure:
    """Counts per bin (left log axis, black, Poisson band) and mean per-track RMSE
    per method (right log axis, coloured, +-sem error bars); vertical cut lines at
    ``mu +- k sigma``."""
    mu = df.attrs.get("mu", 0.0) if mu is None else mu
    sigma = df.attrs.get("sigma") if sigma is None else sigma
    ks = df.attrs.get("ks", (1.0, 3.0)) if ks is None else ks
    variable = str(df["variable"].iloc[0]) if len(df) else ""
    fig = make_subplots(specs=[[{"secondary_y": True}]])
    first = df[df["method"] == df["method"].iloc[0]]
    x = first["bin_center"].to_numpy()
    n = first["n"].to_numpy().astype(np.float64)
    ne = first["n_err"].to_numpy()
    # Poisson band of the counts (n > 0 bins; floor 0.5 on the log axis)
    fig.add_trace(go.Scatter(x=np.concatenate([x, x[::-1]]),
                             y=np.concatenate([np.where(n > 0, n + ne, 0.5), np.clip(n - ne, 0.5, None)[::-1]]),
                             fill="toself", fillcolor="rgba(0,0,0,0.2)", line=dict(width=0), hoverinfo="skip",
                             showlegend=False, name="tracks per bin +- sqrt(n)"), secondary_y=False)
    fig.add_trace(go.Scatter(x=x, y=style.log_safe(n), mode="lines", line=dict(color="black", shape="hvh", width=1.5),
                             name="tracks per bin"), secondary_y=False)
    for method, g in df.groupby("method", sort=False):
        c = style.method_color(method)
        xm = g["bin_center"].to_numpy()
        m = g["rmse_mean_mm"].to_numpy()
        e = np.nan_to_num(g["rmse_sem_mm"].to_numpy(), nan=0.0)
        # +-sem as error bars: empty bins (NaN) leave gaps instead of a broken band
        fig.add_trace(go.Scatter(x=xm, y=m, mode="lines+markers", marker=dict(size=4), line=dict(color=c, width=2),
                                 error_y=dict(type="data", array=e, color=style.rgba(c, 0.6), thickness=1, width=0),
                                 name=f"{style.method_label(method)} RMSE"), secondary_y=True)
    if sigma is not None and np.isfinite(sigma):
        for k in ks:
            for sign in (-1, 1):
                fig.add_vline(x=float(mu + sign * k * sigma), line=dict(color="#444444", width=1,
                              dash="dot" if k == 1 else "dash"))
    fig.update_xaxes(title_text=VARIABLE_LABELS.get(variable, variable))
    fig.update_yaxes(title_text="tracks per bin", type="log", secondary_y=False,
                     range=style.log_range(n, floor=0.5, pad_decades=0.2))
    # tickmode "auto": plotly.js puts an overlaying axis on the primary axis's grid ("sync"), which
    # labels a log axis with long decimals (1.078686); its own decades and digits are readable
    fig.update_yaxes(title_text="per-track RMSE (mm)", type="log", secondary_y=True, tickmode="auto",
                     showgrid=False)
    return style.apply_layout(fig, title=title or f"RMSE vs {variable}")
