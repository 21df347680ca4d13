"""Figures of single tracks and of the true paths, as :class:`FigureView`: ``fig-examples-a`` / ``-b``
(one track per delta-RMSE quantile), ``fig-second-der`` (second derivative of the true paths per
quartile) and the app's single-track figure.

The paths come from a *path source*: ``paths(indices) -> (true (n, P) mm, {method: (n, P) mm},
{column: (n,) per-track values})`` for sorted or unsorted projection indices, so the app
(tracks read from the file, x projection) and the report (x and y projections pooled)
draw with one rule.  :func:`row_paths` and :func:`projection_paths` build the two sources.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd

from ppnn.analysis.examples import (
    add_sigma_band,
    examples_figure,
    examples_table,
    group_fractions,
    pick_tracks_by_quantile,
    quantile_groups,
)
from ppnn.analysis.figure_views.evaluation_views import per_track_delta
from ppnn.analysis.figure_views.view import FigureView
from ppnn.analysis.sampling import subsample_indices
from ppnn.analysis.second_derivative import second_derivative_figure, second_derivative_tables
from ppnn.core.errors import PPNNError
from ppnn.reco.pipeline import predict_xy

__all__ = [
    "PathSource",
    "ProjectionRows",
    "row_paths",
    "projection_paths",
    "example_tracks_view",
    "single_track_view",
    "second_derivative_view",
]

#: ``indices -> (true paths (n, P) mm, {method: (n, P) mm}, {column: (n,)})`` of projections
PathSource = Callable[[np.ndarray], tuple[np.ndarray, dict[str, np.ndarray], dict[str, np.ndarray]]]


class ProjectionRows:
    """Row access to true paths of projections (x rows for direction 0, y for 1).

    ``rows[sel]`` returns a float32 ``(len(sel), P)`` array (mm); nothing is copied
    until asked, so callers can stream over many projections in chunks.
    """

    def __init__(self, ts: Any, index: np.ndarray, direction: np.ndarray) -> None:
        self.ts, self.index, self.direction = ts, np.asarray(index), np.asarray(direction)

    def __len__(self) -> int:
        return int(self.index.size)

    def __getitem__(self, sel) -> np.ndarray:
        tid = np.atleast_1d(self.index[sel])
        dirn = np.atleast_1d(self.direction[sel])
        out = np.empty((tid.size, np.asarray(self.ts.z_mm).size), dtype=np.float32)
        for d, arr in ((0, self.ts.x_mm), (1, self.ts.y_mm)):
            m = dirn == d
            if m.any():
                out[m] = np.asarray(arr[tid[m]], dtype=np.float32)
        return out


def _fields(rows: Any) -> dict:
    return rows.fields() if callable(getattr(rows, "fields", None)) else dict(rows)


def _predicted(rows: Any, estimators: Mapping[str, Any], methods: Sequence[str]) -> tuple[dict, dict]:
    """``({method: x paths}, {method: y paths})`` (mm) of the estimators among ``methods``."""
    fields = _fields(rows)
    px, py = {}, {}
    for m in methods:
        if m in estimators:
            px[m], py[m] = (np.asarray(a) for a in predict_xy(estimators[m], fields))
    return px, py


def row_paths(read_rows: Callable[[np.ndarray], Any], estimators: Mapping[str, Any],
              methods: Sequence[str]) -> PathSource:
    """Path source of x projections: ``read_rows(sorted track indices) -> TrackSet`` reads the tracks,
    each estimator of ``methods`` predicts their x paths."""

    def paths(idx: np.ndarray):
        order = np.argsort(idx)
        rows = read_rows(idx[order])
        inv = np.argsort(order)
        px, _ = _predicted(rows, estimators, methods)
        return np.asarray(rows.x_mm)[inv], {m: p[inv] for m, p in px.items()}, {}

    return paths


def projection_paths(ts: Any, projections: Mapping[str, Any], estimators: Mapping[str, Any],
                     methods: Sequence[str] = ("mlp", "ppnn")) -> PathSource:
    """Path source of the pooled projections of an evaluation (``Evaluation.projections``) of the
    track set ``ts``: the true x or y path, each estimator's prediction from the face values of
    that plane, and a ``direction`` column (``"x"`` / ``"y"``)."""
    rows = ProjectionRows(ts, projections["index"], projections["direction"])

    def paths(idx: np.ndarray):
        truth = rows[idx]
        tid, dirn = projections["index"][idx], projections["direction"][idx]
        th_in = np.where(dirn == 0, np.asarray(ts.theta_in_rad)[tid], np.asarray(ts.phi_in_rad)[tid])
        th_out = np.where(dirn == 0, np.asarray(ts.theta_out_rad)[tid], np.asarray(ts.phi_out_rad)[tid])
        pred = {m: np.asarray(estimators[m].predict(truth[:, 0], th_in, truth[:, -1], th_out), dtype=np.float64)
                for m in methods}
        return truth, pred, {"direction": np.where(dirn == 0, "x", "y")}

    return paths


def example_tracks_view(ev: Any, paths: PathSource, *, n_quantiles: int | str = 10, seed: int = 0,
                        k: float | None = None, direction: str = "x", group_labels: Sequence[str] | None = None,
                        title: str | None = "Example tracks where PPNN beats MLP", n_cols: int = 5) -> FigureView:
    """``fig-examples-a`` (10 quantiles) / ``-b`` (``"quartiles-split"``): one random projection per
    group of delta-RMSE < 0 (among those kept by the ``k``-sigma cut), true path and estimates.

    ``group_labels``: default ``"0-10 %"`` ...; table: the drawn paths (with the path
    source's per-track columns), summary: ``{"indices": (G,) projection indices}``.
    """
    delta = per_track_delta(ev, k, direction)
    idx = pick_tracks_by_quantile(delta, n_quantiles, seed=int(seed))
    truth, predicted, columns = paths(idx)
    if group_labels is None:
        edges = group_fractions(n_quantiles) * 100
        group_labels = [f"{edges[g]:g}-{edges[g + 1]:g} %" for g in range(edges.size - 1)]
    df = examples_table(ev.z_mm, idx, truth, predicted, delta_rmse=delta[idx], group_labels=group_labels)
    n_planes = int(np.asarray(ev.z_mm).size)
    for name, values in columns.items():  # rows: methods (true first) x groups x planes
        df[name] = np.tile(np.repeat(np.asarray(values), n_planes), len(df) // (len(idx) * n_planes))
    return FigureView(examples_figure(df, title=title, n_cols=n_cols), df, {"indices": idx})


def single_track_view(ev: Any, rows: Any, estimators: Mapping[str, Any], methods: Sequence[str],
                      index: int) -> FigureView:
    """One track (``rows`` holds just it): x-z and y-z with every method (an estimator that predicts
    its uncertainty with its +-1 sigma band); summary: its per-track RMSE (mm) per method."""
    ms = [m for m in methods if m in estimators]
    px, py = _predicted(rows, estimators, ms)
    frames = []
    for axis, true, predicted in (("x", np.asarray(rows.x_mm), px), ("y", np.asarray(rows.y_mm), py)):
        frames.append(examples_table(ev.z_mm, [int(index)], true, predicted, group_labels=[f"{axis} vs depth"]))
    df = pd.concat(frames, ignore_index=True)
    fig = examples_figure(df, title=f"Track {int(index)}", n_cols=2)
    for m in ms:
        if getattr(estimators[m], "predicts_sigma", False):
            _, _, sx, sy = estimators[m].predict_xy_sigma(_fields(rows))
            for col, (path, sig) in enumerate(((px[m], sx), (py[m], sy)), start=1):
                add_sigma_band(fig, ev.z_mm, path[0], sig[0], method=m, col=col, showlegend=col == 1)
    rmse = pd.DataFrame([{"method": m, "rmse_x_mm": float(ev.rmse_x[m][index]),
                          "rmse_y_mm": float(ev.rmse_y[m][index])} for m in ms if m in ev.rmse_x])
    return FigureView(fig, df, rmse)


def second_derivative_view(ev: Any, true_paths: Any, *, k: float | None = None, direction: str = "x",
                           max_tracks: int | None = None, seed: int = 0,
                           title: str | None = "Second derivative of the true tracks") -> FigureView:
    """``fig-second-der``: d2x/dz2 (1/mm) of the true paths per delta-RMSE quartile, and the depth of
    its maximum.

    ``true_paths``: (N, P) mm per projection of ``direction`` (array or
    :class:`ProjectionRows`, read in chunks).  The quartiles are formed on all projections
    kept by the cut; with ``max_tracks`` the histograms use a seeded uniform subsample of
    the grouped ones (the note says so).  Table: the d2x/dz2 histograms; summary: the
    depth-of-maximum histograms.
    """
    groups = quantile_groups(per_track_delta(ev, k, direction), 4)
    members = np.flatnonzero(groups >= 0)
    if not members.size:
        raise PPNNError("no track has delta-RMSE < 0")
    note = f"all {members.size:,} tracks with delta-RMSE < 0"
    rows, grouped = true_paths, groups
    if max_tracks is not None and members.size > max_tracks:
        members = members[subsample_indices(members.size, int(max_tracks), seed=seed)]
        note = (f"histograms of a random {members.size:,} of the {int((groups >= 0).sum()):,} tracks with "
                f"delta-RMSE < 0 (seed {seed}; quartiles from all of them)")
        rows, grouped = np.asarray(true_paths[members]), groups[members]
    d2, zmax = second_derivative_tables(ev.z_mm, rows, grouped)
    return FigureView(second_derivative_figure(d2, zmax, title=title), d2, zmax, note)
