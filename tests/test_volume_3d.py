"""Distance-driven binning in 3-D (ppnn.imaging.distance_driven.bin_along_paths with the paths in y, the volume's
"depth" binning) and volumes of 3-D phantoms through the CLI."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from ppnn.cli.main import main
from ppnn.core.errors import PhysicsConfigError
from ppnn.imaging.binning import robust_keep
from ppnn.imaging.ct import CTConfig
from ppnn.imaging.distance_driven import bin_along_paths
from ppnn.imaging.volume import (
    VolumeConfig, background_wepl_mm, detector_positions_mm, read_volume, volume_projection, volume_setup,
)
from ppnn.imaging.wepl import wepl_mm
from ppnn.sim.voxel_transport import iterate_voxel, voxel_tables


def _paths(m: int = 2500, p: int = 7, seed: int = 11):
    """Random curved paths over a detector of 6 rows x 9 columns of 2 mm (u from -9, v from -4 mm)."""
    rng = np.random.default_rng(seed)
    x0, y0 = rng.uniform(-10.0, 10.0, m), rng.uniform(-6.0, 8.0, m)
    xs = x0[:, None] + np.cumsum(rng.normal(0.0, 0.6, (m, p)), axis=1)
    ys = y0[:, None] + np.cumsum(rng.normal(0.0, 0.6, (m, p)), axis=1)
    w = 100.0 + 3.0 * np.sin(x0) + rng.normal(0.0, 1.0, m) + np.where(rng.random(m) < 0.04, 25.0, 0.0)
    return xs, ys, w, [w, rng.normal(0.0, 0.01, m)]


def test_3d_binning_is_an_independent_numpy_binning() -> None:
    xs, ys, w, cuts = _paths()
    u0, v0, d, n_v, n_u, d_c = -9.0, -4.0, 2.0, 6, 9, 3
    s_w, s_n = np.zeros((7, n_v, n_u)), np.zeros((7, n_v, n_u))
    kept = bin_along_paths(xs, w, cuts, d_c, u0, d, 3.0, s_w, s_n, ys=ys, v0_mm=v0)
    # numpy: per row of the cut plane the 3-sigma cut in its clipped columns; rows outside: dropped
    col = np.clip(np.floor((xs[:, d_c] - u0) / d).astype(int), 0, n_u - 1)
    row = np.floor((ys[:, d_c] - v0) / d).astype(int)
    keep = np.zeros(w.size, bool)
    for r in range(n_v):
        sel = row == r
        keep[sel] = robust_keep(col[sel], [c[sel] for c in cuts], n_u, 3.0)
    assert kept == keep.sum() and 0.8 * (np.abs(row - 2.5) < 3).sum() < kept < (np.abs(row - 2.5) < 3).sum()
    e_w, e_n = np.zeros_like(s_w), np.zeros_like(s_n)
    for k in range(7):
        i = np.floor((xs[:, k] - u0) / d).astype(int)
        j = np.floor((ys[:, k] - v0) / d).astype(int)
        ok = keep & (i >= 0) & (i < n_u) & (j >= 0) & (j < n_v)
        np.add.at(e_w[k], (j[ok], i[ok]), w[ok])
        np.add.at(e_n[k], (j[ok], i[ok]), 1.0)
    np.testing.assert_array_equal(s_n, e_n)
    np.testing.assert_allclose(s_w, e_w, rtol=1e-13)
    # the 2-D binning is the 3-D one of a single row that holds every path
    f_w, f_n = np.zeros((7, n_u)), np.zeros((7, n_u))
    flat = np.zeros_like(ys)
    g_w, g_n = np.zeros((7, 1, n_u)), np.zeros((7, 1, n_u))
    assert (bin_along_paths(xs, w, cuts, d_c, u0, d, 3.0, f_w, f_n)
            == bin_along_paths(xs, w, cuts, d_c, u0, d, 3.0, g_w, g_n, ys=flat, v0_mm=-1.0))
    np.testing.assert_array_equal(f_w, g_w[:, 0])
    np.testing.assert_array_equal(f_n, g_n[:, 0])


def test_depth_average_of_paths_inside_one_pixel_is_the_axis_binning() -> None:
    """Paths that stay in their pixel over every plane: the mean over the planes is the axis plane's mean."""
    rng = np.random.default_rng(2)
    m, p = 3000, 11
    u = rng.integers(0, 5, m) * 2.0 + rng.uniform(0.4, 1.6, m)  # columns of 2 mm from 0
    v = rng.integers(0, 3, m) * 2.0 + rng.uniform(0.4, 1.6, m)
    wobble = rng.uniform(-0.3, 0.3, (m, p))
    xs, ys = u[:, None] + wobble, v[:, None] - wobble
    w = rng.normal(50.0, 2.0, m)
    deep = [np.zeros((p, 3, 5)), np.zeros((p, 3, 5))]
    axis = [np.zeros((1, 3, 5)), np.zeros((1, 3, 5))]
    bin_along_paths(xs, w, [w], 5, 0.0, 2.0, 3.0, *deep, ys=ys, v0_mm=0.0)
    bin_along_paths(xs[:, 5:6], w, [w], 0, 0.0, 2.0, 3.0, *axis, ys=ys[:, 5:6], v0_mm=0.0)
    np.testing.assert_allclose(deep[0].sum(0) / deep[1].sum(0), axis[0][0] / axis[1][0], rtol=1e-12)
    np.testing.assert_array_equal(deep[1].sum(0), p * axis[1][0])


def test_cone_points_on_a_ray_from_the_source_fall_on_one_detector_pixel() -> None:
    """detector_positions_mm: the image from the source (c_x, 0, c_z - D) on the axis plane; every point of a
    straight ray from the source maps to the ray's crossing of that plane; a parallel beam keeps the points."""
    cx, cz, dist = 3.0, 80.0, 400.0
    z = np.linspace(0.0, 160.0, 9)
    hit = np.array([[25.0, -12.0], [-40.0, 30.0]])  # (u, v) at the axis plane
    t = (z - (cz - dist)) / dist  # the ray's parameter: 0 at the source, 1 at the axis plane
    xs = cx + (hit[:, :1] - cx) * t
    ys = hit[:, 1:] * t
    u, v = detector_positions_mm(xs, ys, z, (cx, cz), dist)
    np.testing.assert_allclose(u, np.repeat(hit[:, :1], 9, axis=1), atol=1e-12)
    np.testing.assert_allclose(v, np.repeat(hit[:, 1:], 9, axis=1), atol=1e-12)
    same = detector_positions_mm(xs, ys, z, (cx, cz), None)
    assert same[0] is xs and same[1] is ys


@pytest.mark.parametrize("source_distance_mm", [None, 600.0])
def test_depth_projection_of_a_tiny_volume_is_a_numpy_binning(source_distance_mm) -> None:
    """One projection of a tiny volume of the 3-D module (3 rows x 7 columns of 10 mm, the Monte Carlo's own
    paths on 11 planes) against numpy: per row of the axis plane the 3-sigma cuts, then each plane's
    (cone: magnified) crossing pixel, the mean over planes and protons, less the background along the pixel's ray."""
    cfg = CTConfig("ctp404-3d", "true", n_protons=6000, n_angles=2, seed=4, physics="em", pixel_mm=10.0,
                   field_half_mm=30.0, plane_mm=20.0)
    vc = VolumeConfig(cfg, y_range_mm=(-15.0, 15.0), binning="depth", source_distance_mm=source_distance_mm)
    setup = volume_setup(vc)
    tables = voxel_tables(setup.simulation(1))
    proj = volume_projection(setup, 1, tables)[0]["true"]
    (rows, _n), = list(iterate_voxel(setup.simulation(1), tables=tables))  # one chunk: one block of cuts
    w = wepl_mm(rows["energy_in_MeV"], rows["energy_out_MeV"])
    cuts = [w, rows["theta_out_rad"] - rows["theta_in_rad"], rows["phi_out_rad"] - rows["phi_in_rad"]]
    z = np.linspace(0.0, 200.0, 11)
    cx, cz = 0.0, 100.0
    xs, ys = rows["x_mm"].astype(np.float64), rows["y_mm"].astype(np.float64)
    if source_distance_mm is not None:  # the ray from the source (cx, 0, cz - D) through each point, at z = cz
        scale = source_distance_mm / (z - (cz - source_distance_mm))
        xs, ys = cx + (xs - cx) * scale, ys * scale
    u0, v0 = -35.0, -15.0
    col = np.clip(np.floor((xs[:, 5] - u0) / 10.0).astype(int), 0, 6)
    row = np.floor((ys[:, 5] - v0) / 10.0).astype(int)
    keep = np.zeros(w.size, bool)
    for r in range(3):
        keep[row == r] = robust_keep(col[row == r], [c[row == r] for c in cuts], 7, 3.0)
    s_w, s_n = np.zeros((3, 7)), np.zeros((3, 7))
    for k in range(11):
        i, j = np.floor((xs[:, k] - u0) / 10.0).astype(int), np.floor((ys[:, k] - v0) / 10.0).astype(int)
        ok = keep & (i >= 0) & (i < 7) & (j >= 0) & (j < 3)
        np.add.at(s_w, (j[ok], i[ok]), w[ok])
        np.add.at(s_n, (j[ok], i[ok]), 1.0)
    assert (s_n > 0).all()
    expected = s_w / s_n - background_wepl_mm(vc, setup.background_rsp)
    np.testing.assert_allclose(proj, expected, rtol=1e-12, atol=1e-9)
    assert proj[1, 3] > 150.0 and abs(proj[0, 3] - proj[2, 3]) < 0.2 * proj[1, 3]  # the module in the middle row


def test_volume_config_takes_the_binning_and_covers_a_3d_phantom() -> None:
    cfg = CTConfig("ctp404-3d", "mlp", n_protons=1000, n_angles=4, pixel_mm=3.0)
    vc = VolumeConfig(cfg, binning="depth")
    assert vc.y_range_mm == (-21.0, 21.0) and vc.n_v == 14  # 40 mm in rows of 3 mm: 14 rows, centred
    assert vc.to_json_dict()["binning"] == "depth"
    assert "binning" not in VolumeConfig(cfg).to_json_dict()  # the default: the config as before
    assert VolumeConfig(CTConfig("ctp404-3d", n_protons=1000, n_angles=4, pixel_mm=4.0)).y_range_mm == (-20.0, 20.0)
    with pytest.raises(PhysicsConfigError, match="binning must be one of axis, depth, got 'pixel'"):
        VolumeConfig(cfg, binning="pixel")


def test_ct_volume_command_takes_the_3d_module_and_the_depth_binning(tmp_path, capsys) -> None:
    out = tmp_path / "v.h5"
    assert main(["ct", "--volume", "--phantom", "ctp404-3d", "--binning", "depth", "--method", "mlp", "--protons",
                 "8000", "--angles", "6", "--pixel-mm", "5", "--physics", "em", "--sart-iterations", "1",
                 "--out", str(out), "--no-progress"]) == 0
    assert "CT volume (RTK FDK, parallel beam, depth binning) of ctp404-3d" in capsys.readouterr().out
    vol = read_volume(out)
    assert vol.rsp.shape == (33, 8, 33) and vol.meta["config"]["binning"] == "depth"
    np.testing.assert_allclose(vol.y_centres_mm, -17.5 + 5.0 * np.arange(8))
    zz, xx = np.meshgrid(vol.z_centres_mm - 100.0, vol.x_centres_mm, indexing="ij")
    body = np.hypot(zz, xx) < 40.0  # epoxy, inside the inserts' ring
    truth = [float(vol.rsp_true[:, k][body].mean()) for k in range(8)]
    assert truth[2:6] == pytest.approx([1.144] * 4, abs=0.002)  # |y| < 10 mm: the module
    assert max(truth[0], truth[7]) < 0.01  # |y| > 15 mm: air
    fdk = [float(np.median(vol.rsp[:, k][body])) for k in range(8)]
    assert min(fdk[3], fdk[4]) > 0.9 and max(fdk[0], fdk[7]) < 0.3


@pytest.mark.parametrize("extra, needle", [
    (["--binning", "depth"], "--binning: only with --volume"),
    (["--rows", "3"], "--rows: only with --volume"),
    (["--volume", "--rows", "0"], "n_rows must be a whole number >= 1, got 0"),
])
def test_bad_volume_options_are_one_line_exit_2(tmp_path, capsys, extra, needle) -> None:
    out = tmp_path / "v.h5"
    assert main(["ct", "--phantom", "ctp404-3d", "--protons", "100", "--angles", "2", *extra, "--out", str(out),
                 "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0]
    assert not out.exists()


def test_ct_volume_command_takes_the_3d_head_in_a_few_rows(tmp_path, capsys) -> None:
    out = tmp_path / "h.h5"
    assert main(["ct", "--volume", "--phantom", "forbild-head-3d", "--rows", "3", "--energy-MeV", "230", "--method",
                 "slp", "--protons", "3000", "--angles", "4", "--pixel-mm", "16", "--field-half-mm", "112",
                 "--physics", "em", "--sart-iterations", "1", "--out", str(out), "--no-progress"]) == 0
    with h5py.File(out) as f:
        assert f["rsp"].shape == (15, 3, 15)
        np.testing.assert_allclose(f["y_centres_mm"][()], [-16.0, 0.0, 16.0])
        truth = f["rsp_true"][()]
    assert 1.0 < truth[7, 1, 7] < 1.1 and truth[7, 1, 0] < 0.01  # brain at the centre, air at the edge
