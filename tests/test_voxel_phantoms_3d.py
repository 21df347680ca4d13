"""3-D phantoms (ctp404-3d, forbild-head-3d): central layers against the 2-D phantoms, materials off the plane, and
the transport's look-up in (x, y, z)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from ppnn.sim.forbild_head import FORBILD_DENSITIES, ForbildHead
from ppnn.sim.forbild_head3d import FORBILD_AIR_CELLS, ForbildHead3D, forbild3d_shapes, forbild3d_slice_labels
from ppnn.sim.voxel_phantom import VoxelPhantom, load_phantom, rasterise
from ppnn.sim.voxel_transport import VoxelSimulationConfig, run_voxel_chunk, voxel_tables


def _material(grid, x: float, y: float, z: float) -> str:
    return grid.material_names[int(grid.material_at(np.array([x]), np.array([y]), np.array([z]))[0])]


@pytest.fixture(scope="module")
def ctp_grids():
    return rasterise(load_phantom("ctp404-air")), rasterise(load_phantom("ctp404-3d"))


def test_ctp404_3d_is_the_2d_module_25_mm_high_in_air(ctp_grids) -> None:
    g2, g3 = ctp_grids
    assert g3.material_names == g2.material_names
    y = g3.axis_centres_mm("y")
    assert y.size == 80 and g3.shape[::2] == g2.shape[::2]
    air = g3.material_names.index("G4_AIR")
    for k, yk in enumerate(y):  # every layer of the module is the 2-D grid to the byte; the others are air
        if abs(yk) < 12.5:
            np.testing.assert_array_equal(g3.material_index[:, k], g2.material_index[:, 0])
        else:
            assert (g3.material_index[:, k] == air).all()
    assert _material(g3, 0.0, 12.4, 100.0) == "CTP404_EPOXY" and _material(g3, 0.0, 12.6, 100.0) == "G4_AIR"
    teflon = (-50.6625, 70.75)  # the insert at 210 degrees: through the whole module, not beyond
    assert _material(g3, teflon[0], -12.4, teflon[1]) == "G4_TEFLON"
    assert _material(g3, teflon[0], -12.6, teflon[1]) == "G4_AIR"
    assert _material(g3, 0.0, 300.0, 100.0) == "G4_AIR"  # beyond the grid in y: the edge layer (air) extends
    vol = (g3.material_index == g3.material_names.index("CTP404_EPOXY")).sum() * 0.125
    assert vol == pytest.approx(math.pi * (75**2 - 8 * 6.1**2) * 25.0, rel=0.005)


def test_forbild_3d_at_z0_is_the_2d_head() -> None:
    """The layer at FORBILD z = 0 is the 2-D phantom's grid to the byte; the 3-D shapes themselves give the 2-D
    definition there but for a few edge pixels (the 2-D definition rounds the cross-sections)."""
    head2 = load_phantom("forbild-head")
    thin = dataclasses.replace(load_phantom("forbild-head-3d"), voxel_mm=0.5, y_range_mm=(-0.25, 0.25),
                               primitives=(ForbildHead3D((0.0, 0.0, 128.0), 0.5),))
    g3, g2 = rasterise(thin), rasterise(head2)
    assert g3.shape == g2.shape == (512, 1, 512) and g3.material_names == g2.material_names
    np.testing.assert_array_equal(g3.material_index, g2.material_index)
    odl = ForbildHead((0.0, 128.0), 0.5).image().labels
    shapes = forbild3d_slice_labels(0.5)
    iy, ix = np.nonzero(shapes != odl)
    assert iy.size <= 8  # measured: 6 (4 at the bone cones 16, 17, 2 at the edges of the bones 8, 9)
    for i, j in zip(iy, ix):  # each on an edge of the 2-D definition: a neighbour there has the shapes' label
        assert shapes[i, j] in odl[i - 1:i + 2, j - 1:j + 2]
    assert np.array_equal(forbild3d_slice_labels(1.0), ForbildHead((0.0, 128.0), 1.0).image().labels)


def test_forbild_3d_off_the_plane() -> None:
    head = ForbildHead3D((0.0, 0.0, 128.0), 1.0)
    names = head.materials

    def at(x: float, y: float, z: float) -> str:
        lab = head.grid_labels(np.array([x]), np.array([y]), np.array([z]))
        return "absent" if lab[0, 0, 0] < 0 else names[lab[0, 0, 0]]

    bone, brain = "G4_BONE_CORTICAL_ICRP@1.8000", "G4_BRAIN_ICRP@1.0500"
    # along FORBILD z (object y) at the centre: brain to 119 mm, skull to 125 mm, air to the cube's face
    assert at(0.0, 100.0, 128.0) == brain and at(0.0, 122.0, 128.0) == bone
    assert at(0.0, 126.0, 128.0) == "G4_AIR" and at(0.0, 128.5, 128.0) == "absent"
    # the left eye: a sphere of 20 mm about FORBILD (-47, 43, 8.72) mm
    assert at(-47.0, 8.72 + 19.0, 171.0) == "G4_BRAIN_ICRP@1.0600"
    assert at(-47.0, 8.72 - 21.0, 171.0) == brain
    # the inner ear's air cells above the plane: (8.6, 0, SHA) cm is a cell, between two rows bone
    sha_mm = 2.0 * math.sqrt(3.0)
    assert at(86.0, sha_mm, 128.0) == "G4_AIR" and at(84.0, sha_mm, 128.0) == bone
    n_cells = sum(1 for s in forbild3d_shapes(True) if s.density == 0.0 and s.axes[0] == 0.15)
    assert n_cells == FORBILD_AIR_CELLS == 317
    assert len(forbild3d_shapes(False)) == 17 and set(FORBILD_DENSITIES) >= {s.density for s in forbild3d_shapes()}


def test_shipped_3d_head_layers() -> None:
    ph = load_phantom("forbild-head-3d")
    assert ph.shape == (256, 255, 256) and ph.y_range_mm == (-127.5, 127.5) and ph.voxel_mm == 1.0
    lab = ph.primitives[0].grid_labels(np.arange(-127.5, 128.0), np.array([0.0, 60.0]), np.arange(0.5, 256.0))
    assert np.array_equal(lab[:, 0], ForbildHead((0.0, 128.0), 1.0).image().labels)  # y = 0: the 2-D head
    skull = FORBILD_DENSITIES.index(1.8)
    # at y = 60 mm (FORBILD z = 6 cm) the skull's section: semi-axes 96 sqrt(1 - (6/12.5)^2) = 84.2 mm in x
    row = lab[128, 1]
    xs = np.arange(-127.5, 128.0)[row == skull]
    assert xs.max() == pytest.approx(96.0 * math.sqrt(1 - (6 / 12.5) ** 2), abs=1.0)


def _air_box(phantom: VoxelPhantom) -> VoxelPhantom:
    return dataclasses.replace(phantom, name="air", primitives=())


def test_transport_looks_materials_up_in_3d() -> None:
    """Protons that stay within the module's height see the 2-D module (the very tracks); protons above it see
    air only (the tracks of an empty box)."""
    ph3, ph2 = load_phantom("ctp404-3d"), load_phantom("ctp404-air")

    def run(ph: VoxelPhantom, y_mm: tuple[float, float]) -> dict:
        cfg = VoxelSimulationConfig(ph, 200.0, "em", 1500, 7, angle_rad=0.4, beam="field", field_x_mm=(-60.0, 60.0),
                                    field_y_mm=y_mm, plane_spacing_mm=10.0)
        return run_voxel_chunk(cfg, voxel_tables(cfg), 0, cfg.n_protons)  # every proton, in order

    a3, a2 = run(ph3, (-3.0, 3.0)), run(ph2, (-3.0, 3.0))
    stay = a3["alive"] & (np.abs(a3["y_mm"]).max(axis=1) < 9.0)  # far from the module's faces at +-12.5 mm
    assert stay.mean() > 0.9
    for k in ("x_mm", "y_mm", "energy_out_MeV", "alive"):
        np.testing.assert_array_equal(a3[k][stay], a2[k][stay])
    assert float(np.median(a3["energy_out_MeV"][stay])) < 150.0  # up to 150 mm of epoxy
    b3, b0 = run(ph3, (15.0, 19.0)), run(_air_box(ph3), (15.0, 19.0))
    for k in ("x_mm", "y_mm", "energy_out_MeV", "alive"):
        np.testing.assert_array_equal(b3[k], b0[k])
    assert b3["alive"].all() and float(b3["energy_out_MeV"].min()) > 199.0  # 200 mm of air
