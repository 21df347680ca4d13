"""Volumes of objects in air with the known hull (``VolumeConfig(ct=CTConfig(hull="known"))``): the extruded hull of
a 3-D phantom's layers that the rows see, the paths on it in x and y, the projection binned along them, the
reconstruction of the 3-D module, and the CLI."""

from __future__ import annotations

import dataclasses

import h5py
import numpy as np
import pytest

from ppnn.cli.main import main
from ppnn.core.errors import PhysicsConfigError, PPNNError
from ppnn.imaging.binning import robust_keep
from ppnn.imaging.ct import CTConfig
from ppnn.imaging.fom import insert_rsp_table, mean_abs_rsp_error_percent
from ppnn.imaging.hull import Hull, HullPaths, phantom_hull
from ppnn.imaging.path_models import path_model
from ppnn.imaging.volume import (
    VolumeConfig, background_wepl_mm, centred_rows_mm, hull_y_range_mm, make_volume_multi, read_volume,
    volume_projection, volume_setup, volume_tables,
)  # fmt: skip
from ppnn.imaging.wepl import wepl_mm
from ppnn.reco.mlp_coefficients import box_coefficients, csda_inv_beta2p2_MeV2
from ppnn.sim.voxel_phantom import Box, VoxelPhantom, load_phantom
from ppnn.sim.voxel_transport import iterate_voxel

#: a 100 mm box in air, 3-D: an off-centre water block (x 0..24, z 30..60 mm) over y in [-8, 8] mm, and a wide
#: water slab (70 x 70 mm) higher up, at y in [22, 30] mm, that rows about y = 0 never see
TWO_BLOCKS = VoxelPhantom("two-blocks", 100.0, 1.0, "G4_AIR", (
    Box("G4_WATER", (12.0, 0.0, 45.0), (24.0, 16.0, 30.0)), Box("G4_WATER", (0.0, 26.0, 50.0), (70.0, 8.0, 70.0))),
    x_range_mm=(-40.0, 40.0), y_range_mm=(-8.0, 32.0))  # fmt: skip
#: the block's (x, z) footprint, counter-clockwise: the hull of the layers about y = 0, written down
BLOCK = Hull("polygon", vertices_mm=np.array([[0.0, 30.0], [24.0, 30.0], [24.0, 60.0], [0.0, 60.0]]))


def test_the_hull_of_a_3d_phantom_is_its_layers_in_the_rows_projected_along_y() -> None:
    near = phantom_hull(TWO_BLOCKS, y_range_mm=(-6.5, 6.5))
    np.testing.assert_allclose(np.sort(near.vertices_mm, axis=0), np.sort(BLOCK.vertices_mm, axis=0), atol=1e-9)
    every = phantom_hull(TWO_BLOCKS)  # every layer: the slab's 70 mm square holds the block
    assert np.ptp(every.vertices_mm[:, 0]) == pytest.approx(70.0) and np.ptp(every.vertices_mm[:, 1]) == pytest.approx(70.0)
    # ctp404-3d: the 75 mm body for any rows that meet the module (y-invariant), none in the air above it
    ctp = load_phantom("ctp404-3d")
    for rows in ((-1.5, 1.5), (-21.0, 21.0), (10.0, 14.0), (12.4, 19.0)):
        h = phantom_hull(ctp, y_range_mm=rows)
        assert (h.kind, h.center_mm, h.semi_axes_mm) == ("ellipse", (0.0, 100.0), (75.0, 75.0)), rows
    with pytest.raises(PPNNError, match="no voxel denser than air at y 13..19 mm: no hull"):
        phantom_hull(ctp, y_range_mm=(13.0, 19.0))
    # a cone's rays through rows [-6, 6] cross y up to 6 (D + L - c_z) / D at the exit face
    vc = VolumeConfig(CTConfig(TWO_BLOCKS, n_protons=100, n_angles=2, pixel_mm=3.0, field_half_mm=30.0),
                      (-6.0, 6.0), source_distance_mm=600.0)
    assert hull_y_range_mm(vc) == pytest.approx((-6.0 * 650 / 600, 6.0 * 650 / 600))
    assert hull_y_range_mm(dataclasses.replace(vc, source_distance_mm=None)) == (-6.0, 6.0)


def test_a_hull_projection_is_a_numpy_binning_of_the_hull_paths_at_its_angle() -> None:
    """One cone projection of the two blocks (mlp on the hull): per row of the axis plane the 3-sigma cuts and the
    pixel of the crossing, for paths in x and y on the block's own hull (written down, not the library's) at the
    projection's angle; the protons that miss it counted as the volume counts them."""
    cfg = CTConfig(TWO_BLOCKS, "mlp", n_protons=8000, n_angles=4, seed=3, physics="em", pixel_mm=3.0,
                   field_half_mm=30.0, hull="known")
    vc = VolumeConfig(cfg, (-6.0, 6.0), source_distance_mm=600.0)
    tables = volume_tables(vc)
    setup = volume_setup(vc, tables=tables)
    assert setup.hull_paths["mlp"].hull.to_json_dict()["vertices_mm"] == phantom_hull(
        TWO_BLOCKS, y_range_mm=hull_y_range_mm(vc)).to_json_dict()["vertices_mm"]
    k = 1  # 90 degrees: the block's footprint is not symmetric about the axis
    proj, book = volume_projection(setup, k, tables)
    proj = proj["mlp"]
    (rows, _n), = list(iterate_voxel(setup.simulation(k), tables=tables))  # one chunk: one block of cuts
    own = HullPaths(setup.paths["mlp"], BLOCK, (0.0, 50.0))
    xs, ys = own.positions(rows, float(cfg.angles_rad[k]), axes=("x", "y"))
    assert book["protons_missing_hull"]["mlp"] == own.protons_missing and 0 < own.protons_missing < own.protons_seen
    w = wepl_mm(rows["energy_in_MeV"], rows["energy_out_MeV"])
    cuts = [w, rows["theta_out_rad"] - rows["theta_in_rad"], rows["phi_out_rad"] - rows["phi_in_rad"]]
    d_c = setup.d_c["mlp"]
    i = np.floor((xs[:, d_c] + 31.5) / 3.0).astype(int)  # 21 columns from u = -31.5 mm
    row = np.floor((ys[:, d_c] + 6.0) / 3.0).astype(int)  # 4 rows from y = -6 mm
    keep = np.zeros(w.size, bool)
    for r in range(4):  # the cuts' statistics with the columns clipped into the edge ones
        keep[row == r] = robust_keep(np.clip(i, 0, 20)[row == r], [c[row == r] for c in cuts], 21, 3.0)
    ok = keep & (i >= 0) & (i < 21)
    s_w, s_n = np.zeros((4, 21)), np.zeros((4, 21))
    np.add.at(s_w, (row[ok], i[ok]), w[ok])
    np.add.at(s_n, (row[ok], i[ok]), 1.0)
    lit = s_n > 0
    expected = s_w / np.where(lit, s_n, 1.0) - background_wepl_mm(vc, setup.background_rsp)
    np.testing.assert_allclose(proj[lit], expected[lit], rtol=1e-12, atol=1e-9)
    assert book["protons_kept"]["mlp"] == keep.sum() and lit.sum() > 60
    assert proj[1:3, 8:13].min() > 20.0  # 24 mm of water across the rows' middle at 90 degrees


def test_hull_paths_in_x_and_y_follow_the_monte_carlo_better_than_the_whole_box() -> None:
    """ctp404-3d, cone: the MLP on each proton's hull segment is as close to the Monte Carlo path in y as in x
    (rms over the interior planes), and closer in both than the MLP over the whole 200 mm box (the 25 mm of air
    either side taken as water) or than one on a hull shifted by 30 mm.  Measured (seeds 1, 2): hull 0.128, 0.125 mm
    in x and 0.131, 0.124 in y; the whole box 0.21-0.22; the shifted hull 0.21-0.24."""
    cfg = CTConfig("ctp404-3d", "mlp", n_protons=8000, n_angles=4, pixel_mm=3.0, hull="known", physics="em", seed=1)
    vc = VolumeConfig(cfg, centred_rows_mm(cfg.phantom, 3.0, 3), source_distance_mm=1000.0)
    tables = volume_tables(vc, ["true", "mlp"])
    setup = volume_setup(vc, ["true", "mlp"], tables=tables)
    box = volume_setup(dataclasses.replace(vc, ct=dataclasses.replace(cfg, hull="none")), ["mlp"], tables=tables)
    k = 1
    blocks = [r for r, _n in iterate_voxel(setup.simulation(k), tables=tables)]
    rows = {key: np.concatenate([b[key] for b in blocks]) for key in blocks[0]}
    angle = float(cfg.angles_rad[k])
    truth = [setup.paths["true"].positions(rows, a) for a in ("x", "y")]
    shifted = dataclasses.replace(setup.hull_paths["mlp"], hull=Hull("ellipse", (30.0, 100.0), (75.0, 75.0)))

    def rms(paths: list[np.ndarray]) -> list[float]:
        return [float(np.sqrt(np.mean((p - t)[:, 1:-1] ** 2))) for p, t in zip(paths, truth)]

    hull = rms(setup.hull_paths["mlp"].positions(rows, angle, axes=("x", "y")))
    whole = rms([box.paths["mlp"].positions(rows, a) for a in ("x", "y")])
    off = rms(shifted.positions(rows, angle, axes=("x", "y")))
    assert truth[0].shape == (2000, 201) and abs(hull[1] - hull[0]) < 0.15 * hull[0]
    assert max(hull) < 0.16 and all(h < 0.75 * min(whole[i], off[i]) for i, h in enumerate(hull)), (hull, whole, off)


def test_a_small_cone_volume_of_the_3d_module_with_the_hull_is_near_the_truth_in_every_row() -> None:
    """ctp404-3d, cone from 1000 mm, mlp on the known hull and the true path (the same protons), 5 rows of 3 mm
    inside the 25 mm module: the hull is its 75 mm body, the rows are alike (the module is invariant in y there),
    and the central slice's inserts are near the truth.  Bounds from measurements (this scan, seeds 1, 2, 3): the
    central slice's mean |error| 5.17, 5.13, 5.33 % (the noise of 1700 protons per projection and row; the true
    path's 5.46, 4.99, 5.36 %), the other rows 4.9-5.5 %; against the true path's image of the same protons 0.53,
    0.33, 0.42 %.  A y path from the wrong projection (x and y swapped) reads 175-180 % (2.7-8.5 % from the true
    path's, itself as wrong): so 7 % (9 % for any row) and 1.2 %."""
    cfg = CTConfig("ctp404-3d", "mlp", n_protons=200_000, n_angles=24, pixel_mm=3.0, hull="known", physics="em",
                   sart_iterations=1, seed=1)
    vc = VolumeConfig(cfg, centred_rows_mm(cfg.phantom, 3.0, 5), source_distance_mm=1000.0)
    vols = make_volume_multi(vc, ["true", "mlp"])
    vol, ref = vols["mlp"], vols["true"]
    assert vol.meta["hull"]["semi_axes_mm"] == [75.0, 75.0] and vol.meta["protons_missing_hull"] > 0
    assert vol.meta["estimator"]["mlp_coefficients"]["depth_range_mm"] == [0.0, 200.0]  # the built-in 200 MeV set
    np.testing.assert_array_equal(vol.rsp_true, np.repeat(vol.rsp_true[:, 2:3], 5, axis=1))  # y-invariant truth
    zz, xx = np.meshgrid(vol.z_centres_mm - 100.0, vol.x_centres_mm, indexing="ij")
    body = np.hypot(zz, xx) < 40.0  # epoxy inside the inserts' ring
    means = [float(vol.rsp[:, j][body].mean()) for j in range(5)]
    assert max(means) - min(means) < 0.01 and abs(np.mean(means) - 1.144) < 0.01, means
    errors = []
    for j in range(5):
        tab = insert_rsp_table(vol.rsp[:, j], vol.rsp_true[:, j], vol.x_centres_mm, vol.z_centres_mm, cfg.phantom)
        errors.append(mean_abs_rsp_error_percent(tab))
        if j == 2:  # the central slice, against the true path's image of the same protons
            own = insert_rsp_table(ref.rsp[:, j], ref.rsp_true[:, j], ref.x_centres_mm, ref.z_centres_mm, cfg.phantom)
            paired = np.mean([abs(a["rsp_mean"] - b["rsp_mean"]) / b["rsp_true"] for a, b in zip(tab, own)])
            assert 100 * paired < 1.2, 100 * paired
    assert errors[2] < 7.0 and max(errors) < 9.0, errors


def test_the_mlp_on_a_hull_takes_coefficients_over_the_whole_box() -> None:
    """A segment may span an object in air's whole box: with a hull the MLP's coefficients cover it - the built-in
    200 MeV set for 200 mm, else a fit over the box to the CSDA 1/(beta^2 p^2) in water (the 256 mm head at 230 MeV,
    and 250 MeV, without a built-in set); without a hull the 256 mm box is refused as before."""
    assert "Schulte" in box_coefficients(200.0, np.linspace(0.0, 200.0, 201)).source
    z = np.linspace(0.0, 256.0, 257)
    for energy in (230.0, 250.0):
        c = box_coefficients(energy, z)
        assert c.depth_range_mm == (0.0, 256.0) and c.energy_MeV == energy and "over the box" in c.source
        fitted = np.polynomial.polynomial.polyval(z, c.a)
        np.testing.assert_allclose(fitted, csda_inv_beta2p2_MeV2(z, energy), rtol=0.02)
    pm = path_model("mlp", z, energy_MeV=230.0, thickness_mm=256.0, physics="full", in_air=True)
    assert pm.estimator.coefficients == box_coefficients(230.0, z)
    with pytest.raises(PhysicsConfigError, match="fitted over depths 0-200 mm but the geometry spans 256"):
        path_model("mlp", z, energy_MeV=230.0, thickness_mm=256.0, physics="full")


@pytest.mark.parametrize("extra, words", [
    (["--volume", "--hull", "carve"], "hull carve: not for a volume"),
    (["--volume", "--hull", "known", "--method", "ppnn"], "ppnn has no model for paths on a hull segment"),
    (["--volume", "--hull", "known", "--rows", "2", "--source-distance-mm", "100"], "source_distance_mm must exceed"),
    (["--hull", "known", "--dask-dir", "{tmp}/d"], "--hull with --dask-dir: not yet for a slice"),
])  # fmt: skip
def test_bad_volume_hull_combinations_are_one_line_exit_2(tmp_path, capsys, extra, words) -> None:
    out = tmp_path / "v.h5"
    assert main(["ct", "--phantom", "ctp404-3d", "--protons", "400", "--angles", "4",
                 *(e.replace("{tmp}", str(tmp_path)) for e in extra), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert words in err and len(err.splitlines()) == 1, err
    assert not out.exists() and not (tmp_path / "d").exists()


def test_ct_volume_command_takes_the_hull(tmp_path, capsys) -> None:
    out = tmp_path / "v.h5"
    assert main(["ct", "--volume", "--phantom", "ctp404-3d", "--hull", "known", "--method", "mlp", "--rows", "2",
                 "--source-distance-mm", "1000", "--protons", "6000", "--angles", "4", "--pixel-mm", "5",
                 "--physics", "em", "--sart-iterations", "1", "--out", str(out), "--no-progress"]) == 0
    said = capsys.readouterr().out
    vol = read_volume(out)
    n = vol.meta["protons_missing_hull"]
    assert f"cone beam, source at 1000 mm, hull known ({n} protons missed it)" in said
    # the field (+-82.5 mm) is wider than the 75 mm body: about (82.5 - 75) / 82.5 of the protons miss it
    assert 0.04 < n / vol.meta["protons_exited"] < 0.14
    assert vol.meta["config"]["ct"]["hull"] == "known" and vol.meta["hull"]["kind"] == "ellipse"
    with h5py.File(out) as f:
        assert f.attrs["hull"] == "known" and f["rsp"].shape == (33, 2, 33)
