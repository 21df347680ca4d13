"""Phantoms in air (ppnn.sim.voxel_phantom configs, ppnn.sim.ct_phantom): geometry, materials, RSP maps."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ppnn.imaging.wepl import rsp_of_grid
from ppnn.sim.voxel_phantom import Cylinder, load_phantom, rasterise


def _material_at(grid, x_mm: float, z_mm: float) -> str:
    return grid.material_names[int(grid.material_at(np.array([x_mm]), np.zeros(1), np.array([z_mm]))[0])]


def test_ctp404_air_inserts_as_built() -> None:
    ph = load_phantom("ctp404-air")
    assert ph.background == "G4_AIR" and ph.thickness_mm == 200.0
    cyl = [p for p in ph.primitives if isinstance(p, Cylinder) and p.label.startswith(("insert:", "insert-air:"))]
    assert len(cyl) == 8
    got = {}
    for p in cyl:
        assert p.radius_mm == pytest.approx(6.1)  # 12.2 mm diameter
        dx, dz = p.center_mm[0], p.center_mm[2] - 100.0
        assert math.hypot(dx, dz) == pytest.approx(58.5, abs=1e-3)
        got[round(math.degrees(math.atan2(dz, dx)) % 360)] = p.material
    # topas_pCT pCT/CTP404.topas: angle -> insert
    assert got == {0: "G4_AIR", 30: "G4_POLYSTYRENE", 90: "G4_POLYETHYLENE", 150: "PMP", 180: "G4_AIR",
                   210: "G4_TEFLON", 270: "G4_POLYOXYMETHYLENE", 330: "G4_PLEXIGLASS"}
    g = rasterise(ph)
    assert _material_at(g, 0.0, 100.0) == "CTP404_EPOXY"
    assert _material_at(g, 0.0, 24.0) == "G4_AIR"  # 1 mm outside the 150 mm body
    assert _material_at(g, 0.0, 26.0) == "CTP404_EPOXY"
    assert _material_at(g, 58.5 * math.cos(math.radians(210)), 100 + 58.5 * math.sin(math.radians(210))) == "G4_TEFLON"
    assert _material_at(g, 0.0, 158.5 + 5.9) == "G4_POLYETHYLENE"
    assert _material_at(g, 0.0, 158.5 + 6.4) == "CTP404_EPOXY"
    assert _material_at(g, 300.0, 100.0) == "G4_AIR"  # beyond the grid: the edge (air) extends
    # body area: pi 75^2 less the inserts, on 0.5 mm voxels
    counts = np.bincount(g.material_index.ravel(), minlength=len(g.material_names)) * 0.25
    assert counts[g.material_names.index("CTP404_EPOXY")] == pytest.approx(math.pi * (75**2 - 8 * 6.1**2), rel=0.005)
    assert counts[g.material_names.index("G4_TEFLON")] == pytest.approx(math.pi * 6.1**2, rel=0.03)


def test_ctp404_air_rsp_map_values() -> None:
    g = rasterise(load_phantom("ctp404-air"))
    rsp = rsp_of_grid(g, 200.0)[g.material_index[:, 0, :]]
    x, z = g.axis_centres_mm("x"), g.axis_centres_mm("z")

    def at(xm: float, zm: float) -> float:
        return float(rsp[np.searchsorted(z, zm), np.searchsorted(x, xm)])

    assert at(0.0, 100.0) == pytest.approx(1.144, abs=0.002)  # epoxy
    assert at(0.0, 21.0) == pytest.approx(0.00107, abs=5e-5)  # air
    assert at(0.0, 41.5) == pytest.approx(1.369, abs=0.002)  # Delrin at 270 deg
    assert at(-50.66, 129.25) == pytest.approx(0.887, abs=0.002)  # PMP at 150 deg


def test_spiral_rods_as_pct_protonct() -> None:
    ph = load_phantom("spiral-rods")
    assert ph.thickness_mm == 220.0 and ph.background == "G4_AIR"
    rods = ph.labelled("rod:")
    assert len(rods) == 25  # range(0, 100 - 4 // 2, 4)
    for i, p in enumerate(rods):
        r, a = 4.0 * i, math.radians(139.0 * i)
        assert p.material == "G4_Al" and p.radius_mm == 1.0
        # protonct's rotation (Euler yz 90, 90): (r cos a, r sin a) -> world (x, z) = (-r sin a, -r cos a)
        assert p.center_mm[0] == pytest.approx(-r * math.sin(a), abs=1e-4)
        assert p.center_mm[2] == pytest.approx(110.0 - r * math.cos(a), abs=1e-4)
    g = rasterise(ph)
    assert _material_at(g, 0.0, 110.0) == "G4_Al"  # rod 0 on the axis
    assert _material_at(g, 0.0, 111.5) == "G4_WATER"
    assert _material_at(g, 0.0, 9.5) == "G4_AIR" and _material_at(g, 0.0, 10.5) == "G4_WATER"
    last = rods[-1].center_mm
    assert _material_at(g, last[0], last[2]) == "G4_Al"
    counts = np.bincount(g.material_index.ravel(), minlength=len(g.material_names)) * 0.0625
    assert counts[g.material_names.index("G4_Al")] == pytest.approx(25 * math.pi, rel=0.03)
    rsp = rsp_of_grid(g, 200.0)
    assert rsp[g.material_names.index("G4_Al")] == pytest.approx(2.132, abs=0.002)  # Bethe, I = 166 eV, 200 MeV


def test_forbild_density_mapping() -> None:
    from ppnn.sim.forbild_head import FORBILD_DENSITIES, forbild_material

    assert forbild_material(0.0) == "G4_AIR"
    assert forbild_material(1.8) == "G4_BONE_CORTICAL_ICRP@1.8000"
    assert forbild_material(1.045) == "G4_BRAIN_ICRP@1.0450"  # CSF
    assert forbild_material(1.06) == "G4_BRAIN_ICRP@1.0600"  # eyes
    assert forbild_material(1.2) is None
    assert len({forbild_material(d) for d in FORBILD_DENSITIES}) == 8


def test_forbild_head_in_air_at_known_points() -> None:
    ph = load_phantom("forbild-head")
    g = rasterise(ph)
    # FORBILD (cm): skull = outer ellipse 9.6 x 12 less inner 9.0 x 11.4 on the x axis; ventricles on -y;
    # ODL x -> object x, ODL y -> object z - 128 mm
    assert _material_at(g, 0.0, 4.0) == "G4_AIR"  # behind the head (y = -124 mm)
    assert _material_at(g, -93.0, 128.0) == "G4_BONE_CORTICAL_ICRP@1.8000"  # skull, 90 < |x| < 96 mm
    assert _material_at(g, -97.0, 128.0) == "G4_AIR"
    assert _material_at(g, -85.0, 128.0) == "G4_BRAIN_ICRP@1.0500"  # brain
    assert _material_at(g, 0.0, 100.0) == "G4_BRAIN_ICRP@1.0450"  # CSF (a ventricle)
    assert _material_at(g, 56.0, 128.0) == "G4_AIR"  # the ear's air cells (+x)
    eyes = g.material_index[:, 0, :] == g.material_names.index("G4_BRAIN_ICRP@1.0600")
    x, z = g.axis_centres_mm("x"), g.axis_centres_mm("z")
    zz, xx = np.meshgrid(z, x, indexing="ij")
    assert eyes.sum() * 0.25 == pytest.approx(2 * math.pi * 18.0**2, rel=0.01)  # two eyes of 1.8 cm radius
    for side in (xx < 0, xx > 0):
        e = eyes & side
        assert abs(xx[e].mean()) == pytest.approx(47.0, abs=0.3)
        assert zz[e].mean() - 128.0 == pytest.approx(43.0, abs=0.3)
    rsp = rsp_of_grid(g, 230.0)
    brain = g.material_names.index("G4_BRAIN_ICRP@1.0500")
    from ppnn.imaging.wepl import rsp_of_material

    assert rsp[brain] == pytest.approx(rsp_of_material("G4_BRAIN_ICRP", 230.0) * 1.05 / 1.04, rel=1e-9)


@pytest.fixture(scope="module")
def ct_small() -> str:
    pytest.importorskip("pydicom")
    from pydicom.data import get_testdata_file

    return str(get_testdata_file("CT_small.dcm"))


def test_schneider_tables_rows_and_density_nodes() -> None:
    from ppnn.physics import schneider2000 as s

    for lo, name, w in s.HU_INTERVALS:
        assert sum(w) == pytest.approx(100.0, abs=0.05), name  # mass %, each row sums to 100
    assert [lo for lo, _, _ in s.HU_INTERVALS] == sorted(lo for lo, _, _ in s.HU_INTERVALS)
    np.testing.assert_allclose(s.hu_to_density_g_cm3(np.array([-1000.0, -98.0, 0.0, 100.0, 1600.0])),
                               [0.00121, 0.93, 1.03 - 14 * (1.03 - 0.930486) / 111, 1.1199, 1.9642], rtol=1e-9)
    # the bone line starts again at 101 HU, 1.0762 g/cm3 (the step down from soft tissue), to 1.9642 at 1600 HU
    assert s.hu_to_density_g_cm3(np.array([500.0]))[0] == pytest.approx(1.0762 + 399 * (1.9642 - 1.0762) / 1499)
    assert s.hu_to_density_g_cm3(np.array([3000.0]))[0] == pytest.approx(2.8)
    idx = s.hu_to_interval(np.array([-2000.0, -1000.0, -500.0, 0.0, 40.0, 100.0, 150.0, 1000.0, 3000.0]))
    assert [s.HU_INTERVALS[i][1] for i in idx] == ["AIR", "AIR", "LUNG", "AT_AG_SI4", "SOFT_TISSUE",
                                                   "CONNECTIVE_TISSUE", "MARROW_BONE01", "MARROW_BONE10",
                                                   "MARROW_BONE15"]


def test_ct_small_as_phantom_in_air(ct_small: str, tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    import shutil

    from ppnn.sim.ct_phantom import CTImage, read_ct_slice

    ct = read_ct_slice(ct_small)
    assert ct.hu.shape == (128, 128) and (ct.hu.min(), ct.hu.max()) == (-896.0, 1167.0)
    assert ct.pixel_mm == pytest.approx((0.661468, 0.661468))
    assert "tissue reaches the image border" in ct.crop_note
    copy = tmp_path / "slice.dcm"  # a path not read before in this process
    shutil.copy(ct_small, copy)
    load_phantom(str(copy))
    load_phantom(str(copy))
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("CT phantom slice.dcm: tissue reaches the image border")
    ph = load_phantom(ct_small)
    assert ph.background == "G4_AIR" and ph.thickness_mm == 130.0  # 2 x ceil(84.7 mm x sqrt(2) / 2 + 5)
    assert ph.rotation_center_mm == (0.0, 65.0)
    (prim,) = ph.primitives
    assert isinstance(prim, CTImage)
    g = rasterise(ph)
    families = {n.split("@")[0] for n in g.material_names}
    assert {"G4_AIR", "SCHNEIDER2000_LUNG", "SCHNEIDER2000_SOFT_TISSUE", "SCHNEIDER2000_MARROW_BONE05"} <= families
    assert max(int(n.split("_BONE")[1][:2]) for n in families if "_BONE" in n) == 11  # 1167 HU: 1100..1199
    # placement: the image's 84.7 mm square centred on the axis, air around it
    half = 64 * 0.661468
    assert _material_at(g, 0.0, 65.0 - half - 1.0) == "G4_AIR" and _material_at(g, -half - 1.0, 65.0) == "G4_AIR"
    x0, x1, z0, z1 = prim.image().extent_mm
    assert (x0, x1, z0, z1) == pytest.approx((-half, half, 65.0 - half, 65.0 + half))
    # a pixel's material and density follow its HU: row i, column j at (x0 + (j + .5) d, z0 + (i + .5) d)
    from ppnn.physics.materials import get_material
    from ppnn.physics.schneider2000 import hu_to_density_g_cm3

    d = 0.661468
    for i, j in ((64, 64), (10, 100), (100, 20)):
        name = _material_at(g, x0 + (j + 0.5) * d, z0 + (i + 0.5) * d)
        rho = float(hu_to_density_g_cm3(ct.hu[i, j]))
        assert get_material(name).density_g_cm3 == pytest.approx(rho, abs=0.0051)


def test_ct_phantom_bad_inputs(tmp_path, ct_small: str) -> None:
    from pydicom.data import get_testdata_file

    from ppnn.core.errors import PhysicsConfigError

    with pytest.raises(PhysicsConfigError, match=r"not a CT image \(Modality MR\)"):
        load_phantom(str(get_testdata_file("MR_small.dcm")))
    broken = tmp_path / "broken.dcm"
    broken.write_bytes(b"\x00" * 64 + b"not dicom at all")
    with pytest.raises(PhysicsConfigError, match="broken.dcm: (not a DICOM file|unreadable DICOM)"):
        load_phantom(str(broken))
    empty = tmp_path / "series"
    empty.mkdir()
    with pytest.raises(PhysicsConfigError, match="holds no DICOM CT slice"):
        load_phantom(str(empty))
    with pytest.raises(PhysicsConfigError, match="unknown voxel phantom 'ctp405'"):
        load_phantom("ctp405")


def test_ct_series_folder_takes_its_middle_ct_slice(tmp_path, ct_small: str) -> None:
    import shutil

    from pydicom.data import get_testdata_file

    shutil.copy(ct_small, tmp_path / "a.dcm")
    shutil.copy(get_testdata_file("MR_small.dcm"), tmp_path / "b.dcm")  # not a CT: skipped
    (tmp_path / "notes.txt").write_text("not DICOM")
    ph = load_phantom(str(tmp_path))
    assert ph.name == "ct:a.dcm" and ph.thickness_mm == 130.0


@pytest.mark.parametrize("command", ["ct", "radiograph"])
def test_cli_bad_phantoms_one_line_exit_2(command: str, tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("pydicom")
    from pydicom.data import get_testdata_file

    from ppnn.cli.main import main

    broken = tmp_path / "broken.dcm"
    broken.write_bytes(b"garbage")
    cases = [(str(get_testdata_file("MR_small.dcm")), "not a CT image (Modality MR)"),
             (str(broken), "broken.dcm"), ("ctp405", "unknown voxel phantom 'ctp405'")]
    binary = tmp_path / "tracks.json"  # a binary file where a phantom file is expected
    binary.write_bytes(b"\x89HDF\r\n\x1a\n\x00")
    cases.append((str(binary), "not a text file"))
    for phantom, message in cases:
        out = tmp_path / f"{command}.h5"
        assert main([command, "--phantom", phantom, "--protons", "1000", "--out", str(out), "--no-progress"]) == 2
        cap = capsys.readouterr()
        lines = cap.err.strip().splitlines()
        assert len(lines) == 1 and message in lines[0] and lines[0].startswith(f"ppnn {command}: error:")
        assert cap.out == "" and not out.exists()
