"""Figures of CT volumes as pure functions: three orthogonal slices through a cursor.

A volume is an array indexed (z, y, x) with voxel centres ``x_mm`` (nx,), ``y_mm`` (ny,),
``z_mm`` (nz,) in the object frame of :mod:`ppnn.imaging.volume` (y is the rotation axis,
z the beam depth).  The cursor is a voxel index ``(ix, iy, iz)``; the three views are

* ``axial`` - the plane across the rotation axis at ``y_mm[iy]``: ``volume[:, iy, :]``, x across, z up;
* ``coronal`` - the plane at depth ``z_mm[iz]``: ``volume[iz, :, :]``, x across, y up;
* ``sagittal`` - the plane at ``x_mm[ix]``: ``volume[:, :, ix]``, y across, z up.

Each view carries the cursor lines of the other two planes.

* :func:`cursor_index` - the voxel nearest a position, mm;
* :func:`orthogonal_planes` - the three planes of one volume at the cursor;
* :func:`volume_slices_table` - the planes shown, tidy (for CSV);
* :func:`volume_slices_figure` - one row of three views per volume, one colour scale per row
  (fixed from that whole volume, not from the planes shown), equal axis scales.

No Streamlit: the app page calls these.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pandas as pd
import plotly.graph_objects as go
from plotly.subplots import make_subplots

from ppnn.analysis.style import apply_layout, method_label
from ppnn.core.errors import PPNNError

__all__ = ["VIEWS", "CURSOR_COLOR", "cursor_index", "orthogonal_planes", "volume_slices_table",
           "volume_slices_figure"]

#: the three views, in the order of the figure's columns
VIEWS: tuple[str, ...] = ("axial", "coronal", "sagittal")
#: colour of the cursor lines on a grey scale (on a difference's red-blue scale: a green)
CURSOR_COLOR = "#e4572e"
_CURSOR_COLOR_DIFF = "#2ca02c"
#: per view: (axis across, axis up, axis of the plane's own position)
_VIEW_AXES = {"axial": ("x", "z", "y"), "coronal": ("x", "y", "z"), "sagittal": ("y", "z", "x")}


def cursor_index(centres_mm: np.ndarray, at_mm: float) -> int:
    """Index of the voxel centre in ``centres_mm`` (n,) nearest ``at_mm`` (mm)."""
    c = np.asarray(centres_mm, dtype=float)
    if c.ndim != 1 or c.size == 0:
        raise PPNNError(f"cursor_index: expected a 1-D array of voxel centres, got shape {c.shape}")
    return int(np.argmin(np.abs(c - float(at_mm))))


def _check(volume: np.ndarray, axes: Mapping[str, np.ndarray], cursor: tuple[int, int, int], name: str) -> None:
    shape = (axes["z"].size, axes["y"].size, axes["x"].size)
    if np.shape(volume) != shape:
        raise PPNNError(f"volume {name!r}: expected shape (nz, ny, nx) = {shape} from the voxel centres, "
                        f"got {np.shape(volume)}")
    for a, i in zip("xyz", cursor):
        if not 0 <= int(i) < axes[a].size:
            raise PPNNError(f"cursor: {a} index {i} outside 0..{axes[a].size - 1}")


def orthogonal_planes(volume: np.ndarray, cursor: tuple[int, int, int]) -> dict[str, np.ndarray]:
    """The three planes of ``volume`` (nz, ny, nx) through the voxel ``cursor = (ix, iy, iz)``:
    ``axial`` (nz, nx), ``coronal`` (ny, nx), ``sagittal`` (nz, ny) (module docstring)."""
    v = np.asarray(volume)
    ix, iy, iz = (int(i) for i in cursor)
    return {"axial": v[:, iy, :], "coronal": v[iz, :, :], "sagittal": v[:, :, ix]}


def _axes(x_mm: np.ndarray, y_mm: np.ndarray, z_mm: np.ndarray) -> dict[str, np.ndarray]:
    return {"x": np.asarray(x_mm, dtype=float), "y": np.asarray(y_mm, dtype=float),
            "z": np.asarray(z_mm, dtype=float)}


def volume_slices_table(volumes: Mapping[str, np.ndarray], x_mm: np.ndarray, y_mm: np.ndarray, z_mm: np.ndarray,
                        cursor: tuple[int, int, int]) -> pd.DataFrame:
    """Tidy values of the planes :func:`volume_slices_figure` shows: image, view, x_mm, y_mm, z_mm, value
    (one row per voxel of each plane; the plane's own coordinate is the cursor's)."""
    axes = _axes(x_mm, y_mm, z_mm)
    pos = {a: axes[a][int(i)] for a, i in zip("xyz", cursor)}
    parts = []
    for name, vol in volumes.items():
        _check(vol, axes, cursor, name)
        for view, plane in orthogonal_planes(vol, cursor).items():
            h, v, own = _VIEW_AXES[view]
            vv, hh = np.meshgrid(axes[v], axes[h], indexing="ij")
            parts.append(pd.DataFrame({"image": name, "view": view, f"{h}_mm": hh.ravel(), f"{v}_mm": vv.ravel(),
                                       f"{own}_mm": pos[own], "value": np.asarray(plane, dtype=float).ravel()}))
    cols = ["image", "view", "x_mm", "y_mm", "z_mm", "value"]
    return pd.concat(parts, ignore_index=True)[cols] if parts else pd.DataFrame(columns=cols)


def _range(vol: np.ndarray, symmetric: bool) -> tuple[float, float]:
    """(low, high) of the whole volume's finite values; ``symmetric``: (-a, a) with a = max |value|."""
    v = np.asarray(vol, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return (-1.0, 1.0) if symmetric else (0.0, 1.0)
    if symmetric:
        a = float(np.abs(v).max()) or 1.0
        return -a, a
    return float(v.min()), float(v.max())


def volume_slices_figure(volumes: Mapping[str, np.ndarray], x_mm: np.ndarray, y_mm: np.ndarray, z_mm: np.ndarray,
                         cursor: tuple[int, int, int], *, symmetric: bool = False, title: str = "",
                         colorbar_title: str = "RSP", voxel_mm: float | None = None) -> go.Figure:
    """One row per volume of ``volumes`` (name -> (nz, ny, nx)): its axial, coronal and sagittal planes
    through ``cursor = (ix, iy, iz)`` (module docstring), with the cursor lines of the other two planes.

    Each row has its own colour axis (``coloraxis``, ``coloraxis2``, ...) whose range is the whole
    volume's min and max (``symmetric``: +-max |value|, a difference's scale), so moving the cursor never
    changes a colour.  1 mm is drawn as long across as up in every view (``scaleanchor``); each view spans
    its voxels' edges (``voxel_mm``: the voxel edge, mm; default the spacing of the centres).  Shapes,
    sizes or a cursor outside the volume -> :class:`PPNNError` (one line).
    """
    axes = _axes(x_mm, y_mm, z_mm)
    if not volumes:
        raise PPNNError("volume_slices_figure: no volume given")
    for name, vol in volumes.items():
        _check(vol, axes, cursor, name)
    half = 0.5 * _voxel_mm(axes, voxel_mm)
    ext = {a: (float(c[0]) - half, float(c[-1]) + half) for a, c in axes.items()}
    pos = {a: float(axes[a][int(i)]) for a, i in zip("xyz", cursor)}
    widths = [ext[_VIEW_AXES[v][0]][1] - ext[_VIEW_AXES[v][0]][0] for v in VIEWS]
    n = len(volumes)
    titles = [f"{method_label(k) if k != 'truth' else 'truth'}: {v}, {_VIEW_AXES[v][2]} = {pos[_VIEW_AXES[v][2]]:.1f} mm"
              for k in volumes for v in VIEWS]
    fig = make_subplots(rows=n, cols=3, column_widths=[w / sum(widths) for w in widths], subplot_titles=titles,
                        horizontal_spacing=0.07, vertical_spacing=min(0.3 / max(n - 1, 1), 0.12))
    for r, (name, vol) in enumerate(volumes.items()):
        ca = "coloraxis" if r == 0 else f"coloraxis{r + 1}"
        lo, hi = _range(vol, symmetric)
        for c, (view, plane) in enumerate(orthogonal_planes(vol, cursor).items()):
            h, v, _own = _VIEW_AXES[view]
            k = r * 3 + c + 1
            fig.add_trace(go.Heatmap(z=plane, x=axes[h], y=axes[v], coloraxis=ca, name=f"{name} {view}",
                                     hovertemplate=f"{h} %{{x:.1f}} mm, {v} %{{y:.1f}} mm: %{{z:.4g}}<extra></extra>"),
                          row=r + 1, col=c + 1)
            sfx = "" if k == 1 else str(k)
            fig.update_xaxes(title_text=f"{h} (mm)", range=list(ext[h]), constrain="domain", row=r + 1, col=c + 1)
            fig.update_yaxes(title_text=f"{v} (mm)", range=list(ext[v]), scaleanchor=f"x{sfx}", scaleratio=1.0,
                             constrain="domain", row=r + 1, col=c + 1)
            for a, vertical in ((h, True), (v, False)):  # the other two planes' positions
                line = {"x0": pos[a], "x1": pos[a], "y0": ext[v][0], "y1": ext[v][1]} if vertical else \
                       {"x0": ext[h][0], "x1": ext[h][1], "y0": pos[a], "y1": pos[a]}
                fig.add_shape(type="line", xref=f"x{sfx}", yref=f"y{sfx}", name=f"cursor {a}", **line,
                              line={"color": _CURSOR_COLOR_DIFF if symmetric else CURSOR_COLOR, "width": 1,
                                    "dash": "dot"})
        dom = fig.layout[f"yaxis{'' if r == 0 else r * 3 + 1}"].domain
        fig.update_layout({ca: {"cmin": lo, "cmax": hi, "colorscale": "RdBu_r" if symmetric else "Gray",
                                "colorbar": {"title": {"text": colorbar_title, "side": "right"},
                                             "y": 0.5 * (dom[0] + dom[1]), "len": 0.95 * (dom[1] - dom[0]),
                                             "yanchor": "middle", "x": 1.02}}})
    apply_layout(fig, title=title, width=1000, height=140 + 300 * n)
    return fig


def _voxel_mm(axes: Mapping[str, np.ndarray], voxel_mm: float | None) -> float:
    """The voxel edge, mm: ``voxel_mm``, else the spacing of the first axis with two centres (1 mm if none)."""
    if voxel_mm is not None:
        if not np.isfinite(voxel_mm) or voxel_mm <= 0:
            raise PPNNError(f"voxel_mm: expected a positive size, got {voxel_mm!r}")
        return float(voxel_mm)
    for c in axes.values():
        if c.size > 1:
            return abs(float(c[1] - c[0]))
    return 1.0
