"""Voxel phantoms (ppnn.sim.voxel_phantom) and the voxel transport (ppnn.sim.voxel_transport)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from ppnn.core.errors import PhysicsConfigError
from ppnn.physics.materials import get_material
from ppnn.sim.phantom import Phantom, Slab, water_phantom
from ppnn.sim.transport import SimulationConfig, simulate
from ppnn.sim.voxel_phantom import (
    Bars, Box, Cylinder, Sphere, VoxelPhantom, beam_to_object, load_phantom, object_to_beam, rasterise,
    shipped_phantom_names,
)  # fmt: skip
from ppnn.sim.voxel_transport import VoxelSimulationConfig, simulate_voxel


def test_new_materials_radiation_lengths_match_pdg() -> None:
    # PDG atomic and nuclear properties: X0(Al) = 24.01 g/cm2 -> 88.97 mm; PMMA 40.55 g/cm2 -> 340.8 mm
    assert get_material("G4_Al").X0_mm == pytest.approx(88.97, rel=0.005)
    assert get_material("G4_PLEXIGLASS").X0_mm == pytest.approx(340.8, rel=0.005)


def test_shipped_phantoms_load_and_round_trip() -> None:
    names = shipped_phantom_names()
    assert {"ctp404", "resolution_d50", "resolution_d100", "resolution_d150"} <= set(names)
    for n in names:
        ph = load_phantom(n)
        assert VoxelPhantom.from_json_dict(json.loads(json.dumps(ph.to_json_dict()))) == ph
        assert 0.25 <= ph.voxel_mm <= 1.0


def test_ctp404_insert_areas_and_ring() -> None:
    ph = load_phantom("ctp404")
    g = rasterise(ph)
    inserts = ph.labelled("insert:")
    assert len(inserts) == 8
    counts = np.bincount(g.material_index.ravel(), minlength=len(g.material_names))
    for ins in inserts:
        area = counts[g.material_names.index(ins.material)] * ph.voxel_mm**2
        assert area == pytest.approx(math.pi * ins.radius_mm**2, rel=0.03)
        r = math.hypot(ins.center_mm[0], ins.center_mm[2] - 100.0)
        assert r == pytest.approx(58.5, abs=1e-3)


def test_bars_frequencies_and_duty_cycle() -> None:
    b = Bars("G4_Al", 10.0, 0.5, 4, 100.0, 10.0)
    assert b.line_pairs_per_cm == pytest.approx(10.0)
    x = np.arange(9.0, 15.0, 0.01) + 0.005
    inside = b.contains(x, np.zeros_like(x), np.full_like(x, 100.0))
    assert inside.sum() * 0.01 == pytest.approx(4 * 0.5, abs=0.02)  # 4 bars of 0.5 mm
    assert not b.contains(np.array([12.0]), np.zeros(1), np.array([106.0]))[0]  # outside in depth


def test_primitives_paint_in_order_and_sphere_volume() -> None:
    ph = VoxelPhantom("s", 40.0, 0.5, "G4_WATER",
                      (Box("G4_Al", (0, 0, 20), (10, 10, 10)), Sphere("G4_TEFLON", (0, 0, 20), 4.0)),
                      x_range_mm=(-10, 10), y_range_mm=(-10, 10))  # fmt: skip
    g = rasterise(ph)
    n_sph = int((g.material_index == g.material_names.index("G4_TEFLON")).sum())
    assert n_sph * 0.125 == pytest.approx(4 / 3 * math.pi * 64, rel=0.03)
    assert (g.material_index == g.material_names.index("G4_Al")).sum() * 0.125 == pytest.approx(1000 - n_sph * 0.125)
    # outside the grid: the edge voxels extend
    assert g.material_at(np.array([500.0]), np.array([0.0]), np.array([20.0]))[0] == 0


def test_frames_round_trip_and_quarter_turn() -> None:
    x, z = np.array([3.0, -7.0]), np.array([10.0, 140.0])
    bx, bz = object_to_beam(x, z, 0.7, (0.0, 100.0))
    ox, oz = beam_to_object(bx, bz, 0.7, (0.0, 100.0))
    np.testing.assert_allclose(ox, x, atol=1e-12)
    np.testing.assert_allclose(oz, z, atol=1e-12)
    # a quarter turn maps the object's +z direction (from the centre) onto beam -x
    bx, bz = object_to_beam(np.array([0.0]), np.array([150.0]), math.pi / 2, (0.0, 100.0))
    assert bx[0] == pytest.approx(-50.0) and bz[0] == pytest.approx(100.0)


@pytest.mark.parametrize("bad, match", [
    ({"background": "UNOBTAINIUM"}, "unknown material"),
    ({"voxel_mm": -1}, "voxel_mm"),
    ({"colour": "red"}, "unknown field"),
    ({"primitives": [{"kind": "cone"}]}, "kind"),
    ({"primitives": [{"kind": "box", "material": "G4_WATER", "center_mm": [0, 0], "size_mm": [1, 1, 1]}]}, "center_mm"),
])  # fmt: skip
def test_bad_phantom_descriptions_name_the_problem(bad: dict, match: str) -> None:
    d = {"name": "p", "thickness_mm": 100.0, "voxel_mm": 1.0, "background": "G4_WATER", **bad}
    with pytest.raises(PhysicsConfigError, match=match):
        VoxelPhantom.from_json_dict(d)


def _water_box(voxel: float = 1.0) -> VoxelPhantom:
    return VoxelPhantom("water_box", 200.0, voxel, "G4_WATER", (), x_range_mm=(-50, 50), y_range_mm=(-50, 50))


@pytest.mark.parametrize("physics", ["em", "full"])
def test_voxelised_water_box_reproduces_the_slab_simulator_exactly(physics: str) -> None:
    # same per-proton random streams and the same steps (no material change): the same tracks
    a = simulate(SimulationConfig(water_phantom(200.0), 200.0, physics, 3000, 11))
    b = simulate_voxel(VoxelSimulationConfig(_water_box(), 200.0, physics, 3000, 11))
    assert a.n_tracks == b.n_tracks
    np.testing.assert_array_equal(a.x_mm, b.x_mm)
    np.testing.assert_array_equal(a.energy_out_MeV, b.energy_out_MeV)
    np.testing.assert_array_equal(a.nuclear, b.nuclear)


def test_voxelised_stack_along_z_reproduces_the_slab_stack() -> None:
    slabs = Phantom((Slab("G4_WATER", 40.0), Slab("G4_BONE_CORTICAL_ICRP", 20.0), Slab("G4_WATER", 140.0)))
    vox = VoxelPhantom("stack", 200.0, 1.0, "G4_WATER", (Box("G4_BONE_CORTICAL_ICRP", (0, 0, 50), (math.inf, math.inf, 20)),),
                       x_range_mm=(-20, 20))  # fmt: skip
    a = simulate(SimulationConfig(slabs, 200.0, "em", 2000, 3))
    b = simulate_voxel(VoxelSimulationConfig(vox, 200.0, "em", 2000, 3))
    np.testing.assert_array_equal(a.energy_out_MeV, b.energy_out_MeV)
    np.testing.assert_array_equal(a.y_mm, b.y_mm)
    # a quarter turn puts the bone layer at beam x in [40, 60]: the pencil at x = 0 sees only water
    c = simulate_voxel(VoxelSimulationConfig(vox, 200.0, "em", 2000, 3, angle_rad=math.pi / 2))
    w = simulate(SimulationConfig(water_phantom(200.0), 200.0, "em", 2000, 3))
    np.testing.assert_array_equal(c.energy_out_MeV, w.energy_out_MeV)


def _stats(e: np.ndarray) -> tuple[float, float, float, float]:
    e = e.astype(np.float64)
    n = e.size
    return e.mean(), e.std() / math.sqrt(n), e.std(), e.std() / math.sqrt(2 * n)


@pytest.mark.slow
def test_half_water_half_bone_box_reproduces_each_half_away_from_the_interface() -> None:
    # 100 mm box: water for x < 0, cortical bone for x > 0; pencils 15 mm from the interface
    bone = "G4_BONE_CORTICAL_ICRP"
    half = VoxelPhantom("half", 100.0, 1.0, "G4_WATER", (Box(bone, (50, 0, 50), (100, math.inf, 100)),),
                        x_range_mm=(-100, 100))  # fmt: skip
    n = 6000
    for x_beam, mat in ((-15.0, "G4_WATER"), (15.0, bone)):
        v = simulate_voxel(VoxelSimulationConfig(half, 200.0, "em", n, 21, beam="field",
                                                 field_x_mm=(x_beam, x_beam), field_y_mm=(0.0, 0.0)))
        s = simulate(SimulationConfig(Phantom((Slab(mat, 100.0),)), 200.0, "em", n, 22))
        for q in ("energy_out_MeV", "theta_out_rad"):
            mv, smv, sv, ssv = _stats(getattr(v, q))
            ms, sms, ss, sss = _stats(getattr(s, q))
            assert abs(mv - ms) < 4 * math.hypot(smv, sms), (mat, q, mv, ms)
            assert abs(sv - ss) < 4 * math.hypot(ssv, sss), (mat, q, sv, ss)
        xv = v.x_mm[:, -1].astype(np.float64) - x_beam
        xs = s.x_mm[:, -1].astype(np.float64)
        assert abs(xv.std() - xs.std()) < 4 * xs.std() / math.sqrt(n)


def test_field_beam_is_uniform_and_bad_config_is_refused() -> None:
    ts = simulate_voxel(VoxelSimulationConfig(_water_box(), 200.0, "em", 4000, 2, beam="field",
                                              field_x_mm=(-10.0, 10.0), field_y_mm=(-1.0, 1.0), plane_spacing_mm=200.0))
    x_in = ts.x_mm[:, 0]
    assert x_in.min() >= -10.0 and x_in.max() <= 10.0
    assert abs(x_in.mean()) < 4 * 20 / math.sqrt(12 * 4000)
    assert ts.z_mm.tolist() == [0.0, 200.0]
    with pytest.raises(PhysicsConfigError, match="stepping"):
        VoxelSimulationConfig(_water_box(), stepping="woodcock")
    with pytest.raises(PhysicsConfigError, match="max_step_mm"):
        VoxelSimulationConfig(_water_box(), max_step_mm=0.0)


def test_cone_beam_entry_lines_point_back_to_the_source() -> None:
    """A cone's entrance points are the field's (the same draws); each entry line, extrapolated upstream to
    the source's depth, hits the source (float64 outputs: the kernel's own precision)."""
    from ppnn.sim.voxel_transport import run_voxel_chunk, voxel_tables

    ph = VoxelPhantom("box", 200.0, 2.0, "G4_WATER", (Sphere("G4_BONE_CORTICAL_ICRP", (10.0, 0.0, 90.0), 30.0),),
                      x_range_mm=(-80, 80), y_range_mm=(-40, 40), rotation_center_mm=(5.0, 100.0))
    kw = dict(angle_rad=0.7, field_x_mm=(-35.0, 55.0), field_y_mm=(-12.0, 20.0), plane_spacing_mm=200.0)
    cone = VoxelSimulationConfig(ph, 200.0, "em", 3000, 9, beam="cone", source_distance_mm=300.0, **kw)
    sx, sy, sz = cone.source_mm
    assert (sx, sy, sz) == (5.0, 0.0, -200.0)
    out = run_voxel_chunk(cone, voxel_tables(cone), 0, 3000, float64=True)
    x0, y0 = out["x_mm"][:, 0], out["y_mm"][:, 0]
    assert out["x_mm"].dtype == np.float64 and out["alive"].mean() > 0.9
    # tan(theta_in) = u / w: back along the line by -sz in depth lands on the source
    assert np.abs(x0 - np.tan(out["theta_in_rad"]) * (0.0 - sz) - sx).max() < 1e-9
    assert np.abs(y0 - np.tan(out["phi_in_rad"]) * (0.0 - sz) - sy).max() < 1e-9
    # strongly divergent: the entry angles span the field seen from the source
    assert np.tan(out["theta_in_rad"]).min() == pytest.approx((-35.0 - 5.0) / 200.0, abs=2e-3)
    assert np.tan(out["theta_in_rad"]).max() == pytest.approx((55.0 - 5.0) / 200.0, abs=2e-3)
    field = VoxelSimulationConfig(ph, 200.0, "em", 3000, 9, beam="field", **kw)
    f_out = run_voxel_chunk(field, voxel_tables(field), 0, 3000, float64=True)
    np.testing.assert_array_equal(f_out["x_mm"][:, 0], x0)  # the same entrance draws as the field
    np.testing.assert_array_equal(f_out["y_mm"][:, 0], y0)
    assert not np.array_equal(f_out["energy_out_MeV"], out["energy_out_MeV"])
    # the default float32 rows are the float64 ones rounded (the same arithmetic inside)
    ts = simulate_voxel(cone)
    alive = out["alive"]
    np.testing.assert_array_equal(ts.x_mm, out["x_mm"][alive].astype(np.float32))
    np.testing.assert_array_equal(ts.theta_in_rad, out["theta_in_rad"][alive].astype(np.float32))
    assert ts.meta.extra["simulation"]["source_distance_mm"] == 300.0
    assert "source_distance_mm" not in field.to_json_dict()


@pytest.mark.parametrize("kw, match", [
    (dict(beam="cone"), "needs source_distance_mm"),
    (dict(beam="cone", source_distance_mm=100.0), "exceed the rotation axis' depth 100 mm"),
    (dict(beam="cone", source_distance_mm=float("inf")), "exceed"),
    (dict(beam="cone", source_distance_mm=500.0, divergence_sigma_rad=0.001), "point source"),
    (dict(beam="field", source_distance_mm=500.0), "cone beam only"),
])  # fmt: skip
def test_bad_cone_config_is_one_line(kw: dict, match: str) -> None:
    with pytest.raises(PhysicsConfigError, match=match):
        VoxelSimulationConfig(_water_box(), **kw)


def test_cone_beam_refuses_a_scanner() -> None:
    from ppnn.sim.scanner import load_scanner

    with pytest.raises(PhysicsConfigError, match="a cone beam takes no scanner"):
        VoxelSimulationConfig(_water_box(), beam="cone", source_distance_mm=500.0, scanner=load_scanner("silicon-strip"))
    ok = VoxelSimulationConfig(_water_box(), beam="cone", source_distance_mm=500.0, scanner=load_scanner("ideal"))
    assert ok.source_mm == (0.0, 0.0, -400.0)


def test_cylinder_along_y_rasterises_in_a_3d_grid() -> None:
    # the open mesh of rasterise: the cylinder's mask must broadcast over y (finite and infinite lengths)
    for length, rows in ((math.inf, 20), (10.0, 10)):
        ph = VoxelPhantom("c", 40.0, 1.0, "G4_AIR", (Cylinder("G4_WATER", (0.0, 0.0, 20.0), 8.0, "y", length),),
                          x_range_mm=(-20, 20), y_range_mm=(-10, 10))
        g = rasterise(ph)
        per_row = (g.material_index == g.material_names.index("G4_WATER")).sum(axis=(0, 2))
        assert per_row.shape == (20,) and (per_row > 0).sum() == rows
        assert per_row.max() == pytest.approx(math.pi * 64.0, rel=0.05)
