"""A DICOM CT series as a 3-D phantom (ppnn.sim.ct_phantom.read_ct_series, CTSeries, load_phantom("ct-series:..."))."""

from __future__ import annotations

import numpy as np
import pytest

from appenv import write_ct_dicom, write_ct_series
from ppnn.cli.main import main
from ppnn.core.errors import PhysicsConfigError
from ppnn.physics.materials import get_material
from ppnn.physics.schneider2000 import hu_to_density_g_cm3
from ppnn.sim.ct_phantom import read_ct_series
from ppnn.sim.voxel_phantom import load_phantom, rasterise

pytest.importorskip("pydicom")

#: five slices 2.5 mm apart (positions given out of order, files named in reverse), disc radii per slice
POSITIONS_MM = [12.5, 5.0, 10.0, 7.5, 15.0]
RADII_MM = [8.0, 4.0, 14.0, 10.0, 6.0]


def _expected_hu(radius_mm: float, n: int = 16, pixel_mm: float = 2.0) -> np.ndarray:
    c = (np.arange(n) - (n - 1) / 2) * pixel_mm
    zz, xx = np.meshgrid(c, c, indexing="ij")
    return np.where(np.hypot(xx, zz) <= radius_mm, 0.0, -1000.0)


@pytest.fixture()
def series(tmp_path):
    folder = tmp_path / "series"
    write_ct_series(folder, POSITIONS_MM, RADII_MM)
    (folder / "notes.txt").write_text("not DICOM")  # skipped
    return folder


def test_series_is_sorted_by_position_with_the_spacing_of_the_positions(series) -> None:
    ct = read_ct_series(series)
    order = np.argsort(POSITIONS_MM)
    np.testing.assert_allclose(ct.positions_mm, np.sort(POSITIONS_MM))
    assert ct.pixel_mm == pytest.approx((2.0, 2.5, 2.0))  # columns, slices (from the positions), rows
    assert ct.hu.shape == (16, 5, 16)  # (rows = z, slices = y, columns = x)
    for k, i in enumerate(order):
        np.testing.assert_array_equal(ct.hu[:, k, :], _expected_hu(RADII_MM[i]))
    assert [f.rsplit("/", 1)[1] for f in ct.files] == [f"s{5 - i:03d}.dcm" for i in order]
    assert ct.crop_note == "" and len(ct.sha256) == 64


def test_series_phantom_looks_materials_up_in_3d(series) -> None:
    ph = load_phantom(f"ct-series:{series}")
    assert ph.name == "ct-series:series" and ph.background == "G4_AIR"
    # x, z as a slice of the series' 32 mm image: planes 5 mm beyond the diagonal's disc
    assert ph.thickness_mm == 2 * np.ceil(0.5 * np.hypot(32.0, 32.0) + 5.0)
    assert ph.y_range_mm == (-12.0, 12.0)  # 5 x 2.5 mm + 5 mm of air each side, rounded out to 2 mm voxels
    g = rasterise(ph)
    cz = ph.rotation_center_mm[1]
    radii = np.array(RADII_MM)[np.argsort(POSITIONS_MM)]

    def material(x: float, y: float, z: float) -> str:
        return g.material_names[int(g.material_at(np.array([x]), np.array([y]), np.array([z]))[0])]

    water = material(0.0, 0.0, cz)
    assert water.startswith("SCHNEIDER2000_") and get_material(water).density_g_cm3 == pytest.approx(
        float(hu_to_density_g_cm3(np.array([0.0]))[0]), abs=0.0051)
    inside = 0
    for y in g.axis_centres_mm("y"):  # each layer the disc of the slice its centre lies in (slices from -6.25 mm)
        k = int(np.floor((y + 6.25) / 2.5))
        if 0 <= k < 5:
            inside += 1
            assert material(0.0, y, cz + radii[k] - 1.5) == water
            assert material(0.0, y, cz + radii[k] + 1.5) == "SCHNEIDER2000_AIR@0.0100"  # the image's air (-1000 HU)
        else:
            assert material(0.0, y, cz) == "G4_AIR"  # the phantom's background
    assert inside == 6  # layer centres -5, -3, -1, 1, 3, 5 mm
    assert material(0.0, 100.0, cz) == "G4_AIR"  # and beyond the grid (the edge layer extends)


def test_middle_layer_is_the_2d_phantom_of_the_middle_slice(series) -> None:
    g3 = rasterise(load_phantom(f"ct-series:{series}"))
    g2 = rasterise(load_phantom(str(series)))  # a folder alone: its middle slice in 2-D
    names3, names2 = np.array(g3.material_names), np.array(g2.material_names)
    y = g3.axis_centres_mm("y")
    k = int(np.argmin(np.abs(y - 0.0)))  # the layer of the middle slice (y in [-1.25, 1.25))
    assert abs(y[k]) < 1.25
    np.testing.assert_array_equal(names3[g3.material_index[:, k]], names2[g2.material_index[:, 0]])


@pytest.mark.parametrize("positions, radii, needle", [
    ([0.0, 2.5, 5.0, 8.0], [5.0] * 4, "inconsistent slice spacing (gaps 2.5 to 3 mm"),
    ([0.0, 2.5, 2.5, 5.0], [5.0] * 4, "inconsistent slice spacing (gaps 0 to 2.5 mm"),
    ([4.0], [5.0], "1 CT slice(s); a 3-D phantom needs a series of at least 2"),
])
def test_bad_series_is_one_line_exit_2(tmp_path, capsys, positions, radii, needle) -> None:
    folder = tmp_path / "bad"
    write_ct_series(folder, positions, radii)
    with pytest.raises(PhysicsConfigError, match="CT series .*bad: "):
        load_phantom(f"ct-series:{folder}")
    out = tmp_path / "v.h5"
    assert main(["ct", "--volume", "--phantom", f"ct-series:{folder}", "--protons", "100", "--out", str(out),
                 "--no-progress"]) == 2
    cap = capsys.readouterr()
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and lines[0].startswith("ppnn ct: error:")
    assert cap.out == "" and not out.exists()


def test_series_refuses_slices_without_position_or_of_another_size(tmp_path) -> None:
    folder = tmp_path / "nopos"
    write_ct_series(folder, [0.0, 2.5], [5.0, 5.0])
    write_ct_dicom(folder / "extra.dcm", n=16)  # no ImagePositionPatient
    with pytest.raises(PhysicsConfigError, match="extra.dcm: no ImagePositionPatient"):
        read_ct_series(folder)
    folder = tmp_path / "sizes"
    write_ct_series(folder, [0.0, 2.5], [5.0, 5.0])
    write_ct_dicom(folder / "big.dcm", n=20, position_mm=(0.0, 0.0, 5.0))
    with pytest.raises(PhysicsConfigError, match="slice big.dcm is 20 x 20 pixels of 2 x 2 mm, the first 16 x 16"):
        read_ct_series(folder)
    with pytest.raises(PhysicsConfigError, match="not a folder"):
        read_ct_series(folder / "big.dcm")


def test_ct_volume_command_takes_a_series(series, tmp_path, capsys) -> None:
    from ppnn.imaging.volume import read_volume

    out = tmp_path / "v.h5"
    assert main(["ct", "--volume", "--phantom", f"ct-series:{series}", "--method", "slp", "--protons", "3000",
                 "--angles", "4", "--pixel-mm", "5", "--field-half-mm", "25", "--physics", "em",
                 "--sart-iterations", "1", "--out", str(out), "--no-progress"]) == 0
    assert "of ct-series:series" in capsys.readouterr().out
    vol = read_volume(out)
    # the phantom's 24 mm in y do not hold whole 5 mm rows: the 5 rows that cover them, centred on y = 0
    assert vol.rsp.shape == (11, 5, 11)
    np.testing.assert_allclose(vol.y_centres_mm, -10.0 + 5.0 * np.arange(5))
    axis = vol.rsp_true[5, :, 5]  # the rotation axis, per row: water inside the series (|y| < 6.25 mm), air beyond
    assert (axis[1:4] > 1.0).all() and (axis[[0, 4]] < 0.01).all()
    assert float(vol.rsp[5, 2, 5]) > 0.5  # the reconstruction sees the water there
