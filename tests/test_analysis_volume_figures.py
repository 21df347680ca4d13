"""Three orthogonal slices of a CT volume (ppnn.analysis.volume_figures): the planes shown are the volume's
planes at the cursor, one colour range per volume from its whole array, cursor lines at the cursor's mm,
equal axis scales."""

from __future__ import annotations

import numpy as np
import pytest

from ppnn.analysis.volume_figures import (
    VIEWS, cursor_index, orthogonal_planes, volume_slices_figure, volume_slices_table,
)
from ppnn.core.errors import PPNNError

# an anisotropic grid (nz, ny, nx) = (7, 3, 5) of 2 mm voxels, off-centre origins
X = -4.0 + 2.0 * np.arange(5)
Y = 10.0 + 2.0 * np.arange(3)
Z = 100.0 + 2.0 * np.arange(7)
RNG = np.random.default_rng(4)
VOL = RNG.normal(1.0, 0.3, (7, 3, 5))
OTHER = RNG.normal(5.0, 2.0, (7, 3, 5))
CURSOR = (1, 2, 4)  # ix, iy, iz


def _heatmaps(fig):
    return {t.name: t for t in fig.data}


def test_the_planes_shown_are_the_volume_at_the_cursor() -> None:
    fig = volume_slices_figure({"truth": VOL, "mlp": OTHER}, X, Y, Z, CURSOR)
    maps = _heatmaps(fig)
    assert len(fig.data) == 6
    for name, vol in (("truth", VOL), ("mlp", OTHER)):
        np.testing.assert_array_equal(maps[f"{name} axial"].z, vol[:, 2, :])  # y = Y[2]: (nz, nx)
        np.testing.assert_array_equal(maps[f"{name} coronal"].z, vol[4, :, :])  # z = Z[4]: (ny, nx)
        np.testing.assert_array_equal(maps[f"{name} sagittal"].z, vol[:, :, 1])  # x = X[1]: (nz, ny)
        # axes in mm: x across / z up, x / y, y / z
        np.testing.assert_array_equal(maps[f"{name} axial"].x, X)
        np.testing.assert_array_equal(maps[f"{name} axial"].y, Z)
        np.testing.assert_array_equal(maps[f"{name} coronal"].y, Y)
        np.testing.assert_array_equal(maps[f"{name} sagittal"].x, Y)
        np.testing.assert_array_equal(maps[f"{name} sagittal"].y, Z)
    # moving the cursor moves the planes
    moved = _heatmaps(volume_slices_figure({"mlp": OTHER}, X, Y, Z, (4, 0, 6)))
    np.testing.assert_array_equal(moved["mlp axial"].z, OTHER[:, 0, :])
    np.testing.assert_array_equal(moved["mlp coronal"].z, OTHER[6])
    np.testing.assert_array_equal(moved["mlp sagittal"].z, OTHER[:, :, 4])


def test_one_colour_range_per_volume_from_the_whole_volume() -> None:
    for cursor in (CURSOR, (0, 0, 0)):
        fig = volume_slices_figure({"truth": VOL, "mlp": OTHER}, X, Y, Z, cursor)
        maps = _heatmaps(fig)
        for name, vol, ca in (("truth", VOL, "coloraxis"), ("mlp", OTHER, "coloraxis2")):
            assert {maps[f"{name} {v}"].coloraxis for v in VIEWS} == {ca}
            assert fig.layout[ca].cmin == pytest.approx(vol.min())
            assert fig.layout[ca].cmax == pytest.approx(vol.max())
            # the planes shown do not reach the extremes in general: the range is the volume's
            shown = np.concatenate([np.ravel(maps[f"{name} {v}"].z) for v in VIEWS])
            assert shown.min() >= vol.min() and shown.max() <= vol.max()
    diff = volume_slices_figure({"mlp": OTHER - VOL}, X, Y, Z, CURSOR, symmetric=True)
    a = np.abs(OTHER - VOL).max()
    assert (diff.layout.coloraxis.cmin, diff.layout.coloraxis.cmax) == pytest.approx((-a, a))
    # NaN voxels are left out of the range
    nan = VOL.copy()
    nan[0, 0, 0] = np.nan
    f = volume_slices_figure({"mlp": nan}, X, Y, Z, CURSOR)
    assert f.layout.coloraxis.cmax == pytest.approx(np.nanmax(nan))


def test_cursor_lines_at_the_cursor_positions_and_equal_axis_scales() -> None:
    fig = volume_slices_figure({"truth": VOL, "mlp": OTHER}, X, Y, Z, CURSOR)
    x, y, z = X[1], Y[2], Z[4]
    lines = {}
    for s in fig.layout.shapes:
        lines.setdefault((s.xref, s.yref), []).append(s)
    assert len(lines) == 6 and all(len(v) == 2 for v in lines.values())
    for row in range(2):
        for col, (h, v, hp, vp) in enumerate((("x", "z", x, z), ("x", "y", x, y), ("y", "z", y, z))):
            k = row * 3 + col + 1
            sfx = "" if k == 1 else str(k)
            got = {s.name: s for s in lines[(f"x{sfx}", f"y{sfx}")]}
            vert, horiz = got[f"cursor {h}"], got[f"cursor {v}"]
            assert vert.x0 == vert.x1 == pytest.approx(hp)  # a vertical line at the other plane's mm
            assert horiz.y0 == horiz.y1 == pytest.approx(vp)
            ya = fig.layout[f"yaxis{sfx}"]
            assert ya.scaleanchor == f"x{sfx}" and ya.scaleratio == 1.0
            # each view spans its voxels' edges (2 mm voxels)
            ext = {"x": (-5.0, 5.0), "y": (9.0, 15.0), "z": (99.0, 113.0)}
            assert tuple(fig.layout[f"xaxis{sfx}"].range) == pytest.approx(ext[h])
            assert tuple(ya.range) == pytest.approx(ext[v])
            assert (vert.y0, vert.y1) == pytest.approx(ext[v])


def test_table_and_helpers() -> None:
    df = volume_slices_table({"mlp": OTHER}, X, Y, Z, CURSOR)
    assert len(df) == 7 * 5 + 3 * 5 + 7 * 3
    ax = df[df["view"] == "axial"]
    assert set(ax["y_mm"]) == {Y[2]}
    # every value is the voxel at its (x, y, z)
    ix = np.searchsorted(X, df["x_mm"])
    iy = np.searchsorted(Y, df["y_mm"])
    iz = np.searchsorted(Z, df["z_mm"])
    np.testing.assert_array_equal(df["value"].to_numpy(), OTHER[iz, iy, ix])
    assert cursor_index(Z, 104.9) == 2 and cursor_index(Z, -50.0) == 0
    planes = orthogonal_planes(VOL, CURSOR)
    assert {k: p.shape for k, p in planes.items()} == {"axial": (7, 5), "coronal": (3, 5), "sagittal": (7, 3)}


def test_bad_input_is_one_line() -> None:
    with pytest.raises(PPNNError, match="outside"):
        volume_slices_figure({"mlp": VOL}, X, Y, Z, (5, 0, 0))
    with pytest.raises(PPNNError, match="expected shape"):
        volume_slices_figure({"mlp": VOL[:, :2]}, X, Y, Z, CURSOR)
    with pytest.raises(PPNNError, match="no volume"):
        volume_slices_figure({}, X, Y, Z, CURSOR)
    with pytest.raises(PPNNError, match="1-D"):
        cursor_index(np.zeros((0,)), 1.0)
