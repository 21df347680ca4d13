"""CT volumes through RTK (ppnn.imaging.volume): geometry against scikit-image, slices against the slice CT,
MetaImage and HDF5 read back, one-line errors."""

from __future__ import annotations

import dataclasses
import math

import h5py
import numpy as np
import pytest
from skimage.transform import iradon

from ppnn.cli.main import main
from ppnn.core.errors import PhysicsConfigError, PPNNError
from ppnn.imaging.ct import CTConfig, make_ct
from ppnn.imaging.distance_driven import bin_along_paths
from ppnn.imaging.rtk_volume import rtk_reconstructions
from ppnn.imaging.volume import (
    VolumeConfig, centred_rows_mm, make_volume, make_volume_multi, read_volume, write_volume, write_volume_mha,
)
from ppnn.sim.voxel_phantom import load_phantom

#: ctp404 (invariant in y) on 5 mm voxels: 33 x 8 x 33, 12 angles; 6000 protons per row
N_ROWS, N_PROTONS = 8, 48_000


def _config(n_protons: int) -> CTConfig:
    return CTConfig("ctp404", "mlp", n_protons=n_protons, n_angles=12, seed=2, physics="em", pixel_mm=5.0,
                    sart_iterations=2)


@pytest.fixture(scope="module")
def scan():
    """The volume and the slice CT with the protons of one row (the same seeds: its protons are the first
    of each projection of the volume, shifted in y)."""
    vol = make_volume(VolumeConfig(_config(N_PROTONS)))
    ct = make_ct(_config(N_PROTONS // N_ROWS))
    disc = np.hypot(*np.meshgrid(vol.z_centres_mm - 100.0, vol.x_centres_mm, indexing="ij")) < 70.0
    return vol, ct, disc


def test_rtk_fdk_of_the_slice_sinogram_is_skimage_fbp(scan) -> None:
    """RTK's parallel geometry (angles, origin, orientation) as ours: one row through RTK's FDK is
    scikit-image's iradon of the same sinogram to float32 rounding."""
    vol, ct, disc = scan
    cfg = _config(N_PROTONS)
    fdk, sart = rtk_reconstructions(ct.sinogram_central.T[:, None, :], cfg.angles_rad, 5.0, -2.5, "ramp", 1)
    ref = iradon(ct.sinogram_central / 5.0, theta=np.degrees(cfg.angles_rad), filter_name="ramp", circle=True)
    assert fdk.shape == sart.shape == (33, 1, 33)
    assert np.abs(fdk[:, 0] - ref)[disc].max() < 1e-5
    # shepp-logan: RTK's window on its padded frequency grid, scikit-image's on its own
    fdk_sl, _ = rtk_reconstructions(ct.sinogram_central.T[:, None, :], cfg.angles_rad, 5.0, -2.5, "shepp-logan", 1)
    ref_sl = ct.extra["rsp_fbp_central"] - ct.meta["background_rsp"]
    assert np.abs(fdk_sl[:, 0] - ref_sl)[disc].max() < 5e-3


def test_every_slice_of_a_y_invariant_volume_is_the_slice_ct_within_noise(scan) -> None:
    vol, ct, disc = scan
    assert vol.rsp.shape == vol.rsp_true.shape == vol.extra["rsp_sart"].shape == (33, N_ROWS, 33)
    assert vol.projections_mm.shape == (12, N_ROWS, 33)
    np.testing.assert_allclose(vol.y_centres_mm, -17.5 + 5.0 * np.arange(N_ROWS))
    np.testing.assert_allclose(vol.rsp_true, np.repeat(ct.rsp_true[:, None, :], N_ROWS, axis=1))
    ref = ct.extra["rsp_fbp_central"]  # scikit-image's FBP of the slice's central sinogram
    # noise of one slice: the spread of the volume's slices (independent protons, the same object)
    sigma = float(np.sqrt((vol.rsp.std(axis=1, ddof=1)[disc] ** 2).mean()))
    assert 0.005 < sigma < 0.06
    for k in range(N_ROWS):
        d = (vol.rsp[:, k] - ref)[disc]
        assert abs(float(d.mean())) < 0.005
        # two independent reconstructions of one object differ by sqrt(2) sigma (rms); 1.5x margin
        assert float(np.sqrt((d**2).mean())) < 1.5 * np.sqrt(2.0) * sigma
    water = np.repeat(disc[:, None, :], N_ROWS, axis=1) & (vol.rsp_true == 1.0)
    assert abs(float(np.median(vol.rsp[water])) - 1.0) < 0.02
    assert abs(float(np.median(vol.extra["rsp_sart"][water])) - 1.0) < 0.03
    assert vol.meta["protons_kept"] <= vol.meta["protons_exited"] <= N_PROTONS


def test_volume_binning_is_the_slice_binning_on_the_axis_plane() -> None:
    rng = np.random.default_rng(3)
    m, p, n_u = 4000, 9, 17
    xs = rng.normal(0.0, 20.0, (m, p))
    w = rng.normal(200.0, 3.0, m)
    cuts = [w, rng.normal(0.0, 0.01, m)]
    s_w, s_n = np.zeros((p, n_u)), np.zeros((p, n_u))
    kept = bin_along_paths(xs, w, cuts, 4, -42.5, 5.0, 3.0, s_w, s_n)
    v_w, v_n = np.zeros((1, 1, n_u)), np.zeros((1, 1, n_u))
    v = rng.uniform(0.0, 5.0, (m, 1))  # one row: every proton in it
    assert bin_along_paths(xs[:, 4:5], w, cuts, 0, -42.5, 5.0, 3.0, v_w, v_n, ys=v, v0_mm=0.0) == kept
    np.testing.assert_array_equal(v_w[0, 0], s_w[4])
    np.testing.assert_array_equal(v_n[0, 0], s_n[4])


def test_mha_and_hdf5_read_back_with_spacing_origin_direction(scan, tmp_path) -> None:
    import itk

    vol, _ct, _disc = scan
    img = itk.imread(str(write_volume_mha(tmp_path / "v.mha", vol)))
    assert tuple(img.GetSpacing()) == (5.0, 5.0, 5.0)
    assert tuple(img.GetOrigin()) == (-80.0, -17.5, 20.0)  # first voxel centre (x, y, z), object frame
    np.testing.assert_array_equal(itk.array_from_matrix(img.GetDirection()), np.eye(3))
    np.testing.assert_array_equal(itk.GetArrayFromImage(img), vol.rsp.astype(np.float32))
    assert [p.name for p in tmp_path.iterdir()] == ["v.mha"]
    back = read_volume(write_volume(tmp_path / "v.h5", vol))
    np.testing.assert_array_equal(back.rsp, vol.rsp)
    with h5py.File(tmp_path / "v.h5") as f:
        assert f["rsp"].shape == f["rsp_true"].shape == (33, N_ROWS, 33)
        np.testing.assert_allclose(f.attrs["spacing_mm"], [5.0, 5.0, 5.0])
        np.testing.assert_allclose(f.attrs["origin_mm"], [20.0, -17.5, -80.0])  # (z, y, x)


def test_ct_volume_command_writes_the_volume(scan, tmp_path, capsys) -> None:
    out, mha = tmp_path / "v.h5", tmp_path / "v.mha"
    assert main(["ct", "--volume", "--method", "slp", "--protons", "6000", "--angles", "6", "--pixel-mm", "10",
                 "--physics", "em", "--sart-iterations", "1", "--out", str(out), "--mha", str(mha),
                 "--no-progress"]) == 0
    assert "CT volume (RTK FDK, parallel beam)" in capsys.readouterr().out
    with h5py.File(out) as f:
        assert f["rsp"].shape == f["rsp_true"].shape == (17, 8, 17)
    import itk

    assert tuple(itk.imread(str(mha)).GetOrigin()) == (-80.0, -35.0, 20.0)


def test_bad_volume_input_is_one_line(tmp_path, capsys) -> None:
    out = tmp_path / "v.h5"
    assert main(["ct", "--volume", "--source-distance-mm", "120", "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.strip().endswith("source_distance_mm must exceed 123.844 mm for phantom 'ctp404' (its half-thickness "
                                "and the reconstructed square's half-diagonal + 10 mm), got 120")
    assert len(err.strip().splitlines()) == 1
    assert main(["ct", "--source-distance-mm", "1000", "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "--source-distance-mm: only with --volume" in err and len(err.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(PhysicsConfigError, match="whole number"):
        VolumeConfig(_config(1000), y_range_mm=(0.0, 7.0))
    with pytest.raises(PPNNError, match="source_distance_mm must exceed 126.673 mm"):  # 33 voxels of 5 mm
        VolumeConfig(_config(1000), source_distance_mm=126.0)
    assert VolumeConfig(_config(1000), source_distance_mm=127.0).source_distance_mm == 127.0


def test_one_scan_along_several_methods_is_each_methods_own_volume() -> None:
    """make_volume_multi bins one simulation along every method: each volume is the one make_volume makes
    of that method alone (the same protons, seeds and cuts), and the methods' volumes differ."""
    cfg = CTConfig("ctp404", "mlp", n_protons=4000, n_angles=4, seed=5, physics="em", pixel_mm=10.0,
                   sart_iterations=1)
    vcfg = VolumeConfig(cfg, y_range_mm=centred_rows_mm(cfg.phantom, 10.0, 2))
    multi = make_volume_multi(vcfg, ["slp", "mlp", "slp"])
    assert list(multi) == ["slp", "mlp"]
    alone = make_volume(vcfg)
    np.testing.assert_array_equal(multi["mlp"].rsp, alone.rsp)
    np.testing.assert_array_equal(multi["mlp"].extra["rsp_sart"], alone.extra["rsp_sart"])
    np.testing.assert_array_equal(multi["mlp"].projections_mm, alone.projections_mm)
    np.testing.assert_array_equal(multi["slp"].rsp_true, alone.rsp_true)
    assert multi["mlp"].meta["protons_kept"] == alone.meta["protons_kept"]
    assert multi["slp"].meta["config"]["ct"]["method"] == "slp"
    assert not np.array_equal(multi["slp"].projections_mm, multi["mlp"].projections_mm)
    with pytest.raises(PPNNError, match="no method"):
        make_volume_multi(vcfg, [])


def test_centred_rows() -> None:
    ph = load_phantom("ctp404")  # invariant in y: rows centred on y = 0
    assert centred_rows_mm(ph, 4.0, 3) == (-6.0, 6.0)
    assert VolumeConfig(_config(1000), y_range_mm=centred_rows_mm(ph, 5.0, 5)).n_v == 5
    shifted = dataclasses.replace(ph, y_range_mm=(10.0, 30.0))
    assert centred_rows_mm(shifted, 2.0, 4) == (16.0, 24.0)
    for bad in (0, 2.5, True):
        with pytest.raises(PhysicsConfigError, match="n_rows"):
            centred_rows_mm(ph, 1.0, bad)



#: cone beam: a water cylinder (invariant in y) and an off-plane bone sphere in air, 80 mm thick
CONE_D_MM = 300.0
SPHERE_XYZ_MM = (-16.0, 7.0, 24.0)


def _cone_phantom():
    from ppnn.sim.voxel_phantom import Cylinder, Sphere, VoxelPhantom

    return VoxelPhantom("cyl-sphere", 80.0, 1.0, "G4_AIR", (Cylinder("G4_WATER", (6.0, 0.0, 46.0), 14.0, "y", math.inf),
                        Sphere("G4_BONE_CORTICAL_ICRP", SPHERE_XYZ_MM, 4.0)),
                        x_range_mm=(-40, 40), y_range_mm=(-20, 20), z_range_mm=(0, 80), rotation_center_mm=(0.0, 40.0))


@pytest.fixture(scope="module")
def cone_scan():
    cfg = CTConfig(_cone_phantom(), "mlp", n_protons=60_000, n_angles=16, seed=3, physics="em", pixel_mm=2.0,
                   field_half_mm=30.0, sart_iterations=2, filter_name="ramp")
    vol = make_volume(VolumeConfig(cfg, y_range_mm=(-8.0, 16.0), source_distance_mm=CONE_D_MM))
    X, Z = np.meshgrid(vol.x_centres_mm, vol.z_centres_mm)
    return vol, X, Z


def test_cone_projections_magnify_an_off_plane_sphere_as_seen_from_the_source(cone_scan) -> None:
    """The sphere (y = 7 mm, 16 mm from the axis in depth) images at the axis plane at y D / (D - s): nearer
    the source at angle 0 (s = +16 mm), farther at 180 degrees; a parallel beam would put both at 7 mm."""
    vol, _X, _Z = cone_scan
    assert vol.meta["geometry"] == "cone" and vol.meta["source_beam_frame_mm"] == [0.0, 0.0, 40.0 - CONE_D_MM]
    p, y = vol.projections_mm, vol.y_centres_mm
    u = (np.arange(p.shape[2]) - (p.shape[2] - 1) / 2) * 2.0
    centroids = []
    for k, s_mm in ((0, 16.0), (8, -16.0)):  # the sphere at beam-frame x = -16 (angle 0), +16 (180 degrees)
        w = p[k][:, np.abs(u + np.sign(s_mm) * 16.0) < 6.0].sum(axis=1)
        w = np.where(w > 0.2 * w.max(), w, 0.0)
        centroids.append(float((w * y).sum() / w.sum()))
        assert centroids[-1] == pytest.approx(7.0 * CONE_D_MM / (CONE_D_MM - s_mm), abs=0.25)
    expected = 7.0 * CONE_D_MM * (1 / (CONE_D_MM - 16.0) - 1 / (CONE_D_MM + 16.0))  # 0.75 mm
    assert centroids[0] - centroids[1] == pytest.approx(expected, abs=0.2)


def test_cone_fdk_central_slice_has_no_cone_bias_and_the_sphere_sits_in_place(cone_scan) -> None:
    vol, X, Z = cone_scan
    y = vol.y_centres_mm
    disc = np.hypot(X - 6.0, Z - 46.0) < 9.0
    err = np.array([(vol.rsp[:, k] - vol.rsp_true[:, k])[disc].mean() for k in range(y.size)])
    sart = np.array([(vol.extra["rsp_sart"][:, k] - vol.rsp_true[:, k])[disc].mean() for k in range(y.size)])
    central = np.abs(y) < 2.0  # the rows either side of the source's plane y = 0
    noise = float(err[y < 0].std(ddof=1))  # rows of the same (y-invariant) cylinder
    assert noise < 0.02
    assert abs(float(err[central].mean())) < max(3 * noise, 0.01)
    assert abs(float(err[y < 0].mean())) < 0.02  # FDK is exact for an object invariant along the axis
    assert np.abs(sart[y < 0]).max() < 0.05
    # the sphere's FDK image: its y centroid and peak RSP at the truth's place
    ball = np.hypot(X - SPHERE_XYZ_MM[0], Z - SPHERE_XYZ_MM[2]) < 6.0
    w = np.array([vol.rsp[:, k][ball].sum() for k in range(y.size)])
    w = np.where(w > 0.2 * w.max(), w, 0.0)
    assert float((w * y).sum() / w.sum()) == pytest.approx(SPHERE_XYZ_MM[1], abs=0.3)


def test_ct_volume_command_with_a_source_distance_writes_a_cone_volume(tmp_path, capsys) -> None:
    out = tmp_path / "v.h5"
    assert main(["ct", "--volume", "--source-distance-mm", "400", "--method", "slp", "--protons", "6000", "--angles",
                 "6", "--pixel-mm", "10", "--physics", "em", "--sart-iterations", "1", "--out", str(out),
                 "--no-progress"]) == 0
    assert "CT volume (RTK FDK, cone beam, source at 400 mm)" in capsys.readouterr().out
    vol = read_volume(out)
    assert vol.rsp.shape == (17, 8, 17) and vol.meta["geometry"] == "cone"
    assert vol.meta["config"]["source_distance_mm"] == 400.0
    assert vol.meta["source_beam_frame_mm"] == [0.0, 0.0, -300.0]
