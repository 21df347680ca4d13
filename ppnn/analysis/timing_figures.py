"""Execution time per method (the study's section ``sec:times``).

Input: the benchmark result (``ppnn.bench.harness``), a dict shaped like
``{"n_tracks": N, "repeats": R, "memory_bound": {...}, "methods": {name:
{"min_s", "median_s", "max_s", "ratio_to_memory_bound", ["n_tracks"]}}}``.  The
table adds the study's numbers for comparison: PPNN 0.47 +- 0.01 s and the
optimised MLP (McAllister et al. 2009) 7.11 +- 0.08 s on 1.6 M tracks, 10
repeats, CPU of an Azure NC6 machine (Ackernley et al., section "Execution time
comparison").  Times are also given per million tracks so the two are comparable.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pandas as pd
import plotly.graph_objects as go

from ppnn.analysis import style
from ppnn.core import study
from ppnn.core.errors import PPNNError

__all__ = ["STUDY_TIMES", "timing_table", "timing_figure"]

#: the study's numbers (Ackernley, Casse, Cristoforetti, sec:times): mean +- spread over 10 repeats
STUDY_TIMES: dict[str, dict] = {
    "ppnn": {"mean_s": study.PPNN_TIME_s, "err_s": study.PPNN_TIME_ERR_s, "n_tracks": study.TIMING_N_TRACKS,
             "repeats": study.TIMING_REPEATS},
    "mlp": {"mean_s": study.MLP_OPTIMISED_TIME_s, "err_s": study.MLP_OPTIMISED_TIME_ERR_s,
            "n_tracks": study.TIMING_N_TRACKS, "repeats": study.TIMING_REPEATS},
}
COLUMNS = ["source", "method", "n_tracks", "repeats", "median_s", "min_s", "max_s", "seconds_per_million_tracks",
           "err_lo_per_million_s", "err_hi_per_million_s", "ratio_to_memory_bound", "speedup_vs_mlp"]


def timing_table(bench: Mapping | None, *, n_tracks: int | None = None, include_study: bool = True) -> pd.DataFrame:
    """Tidy timing table from a benchmark result (plus the study's rows).

    Parameters
    ----------
    bench : benchmark dict (see module docstring) or None (study rows only)
    n_tracks : tracks per timed call when the dict does not say
    include_study : add the study's PPNN and MLP rows (``source = "study"``)

    Returns
    -------
    DataFrame with columns ``source, method, n_tracks, repeats, median_s, min_s,
    max_s, seconds_per_million_tracks, err_lo_per_million_s,
    err_hi_per_million_s, ratio_to_memory_bound, speedup_vs_mlp``; for the study
    ``median_s`` is the quoted mean and min/max are mean -+ the quoted error.
    """
    rows = []
    if bench is not None:
        methods = bench.get("methods")
        if not isinstance(methods, Mapping) or not methods:
            raise PPNNError("timing_table: the benchmark result has no 'methods' mapping")
        n_default = bench.get("n_tracks", n_tracks)
        for name, m in methods.items():
            for key in ("min_s", "median_s", "max_s"):
                if key not in m:
                    raise PPNNError(f"timing_table: method {name!r} lacks {key!r}")
            n = m.get("n_tracks", n_default)
            rows.append({"source": "this machine", "method": name, "n_tracks": n, "repeats": m.get("repeats",
                         bench.get("repeats")), "median_s": float(m["median_s"]), "min_s": float(m["min_s"]),
                         "max_s": float(m["max_s"]), "ratio_to_memory_bound": m.get("ratio_to_memory_bound", np.nan)})
    if include_study:
        for name, s in STUDY_TIMES.items():
            rows.append({"source": "study", "method": name, "n_tracks": s["n_tracks"], "repeats": s["repeats"],
                         "median_s": s["mean_s"], "min_s": s["mean_s"] - s["err_s"], "max_s": s["mean_s"] + s["err_s"],
                         "ratio_to_memory_bound": np.nan})
    df = pd.DataFrame(rows)
    if df.empty:
        return pd.DataFrame(columns=COLUMNS)
    n = pd.to_numeric(df["n_tracks"], errors="coerce").to_numpy(dtype=np.float64)
    per = 1e6 / n
    df["seconds_per_million_tracks"] = df["median_s"] * per
    df["err_lo_per_million_s"] = (df["median_s"] - df["min_s"]) * per
    df["err_hi_per_million_s"] = (df["max_s"] - df["median_s"]) * per
    speed = []
    for src, g in df.groupby("source", sort=False):
        mlp = g[g["method"] == "mlp"]["seconds_per_million_tracks"]
        ref = float(mlp.iloc[0]) if len(mlp) else np.nan
        speed.append(ref / g["seconds_per_million_tracks"])
    df["speedup_vs_mlp"] = pd.concat(speed)
    return df[COLUMNS]


def timing_figure(df: pd.DataFrame, *, title: str | None = "Execution time per million tracks") -> go.Figure:
    """Bars of seconds per million tracks (median, min-max error bars), per source; log y."""
    fig = go.Figure()
    for src, g in df.groupby("source", sort=False):
        fig.add_trace(go.Bar(
            x=[style.method_label(m) for m in g["method"]], y=g["seconds_per_million_tracks"].to_numpy(),
            error_y=dict(type="data", symmetric=False, array=g["err_hi_per_million_s"].to_numpy(),
                         arrayminus=g["err_lo_per_million_s"].to_numpy()),
            name=src, marker_color="#7f7f7f" if src == "study" else "#1f77b4"))
    fig.update_layout(barmode="group")
    fig.update_yaxes(title_text="seconds per million tracks (median, min-max)", type="log")
    return style.apply_layout(fig, title=title)
