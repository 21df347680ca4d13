"""Materials and phantoms: compositions, derived constants vs published values, errors."""

from __future__ import annotations

import pytest

from ppnn.core.errors import PhysicsConfigError
from ppnn.physics.materials import (
    MATERIALS, Material, bragg_I_eV, density_material_name, get_material, material_at_density, tsai_X0_g_cm2,
)  # fmt: skip
from ppnn.sim.phantom import Phantom, Slab, get_phantom, slab_phantom, water_phantom


@pytest.mark.parametrize(
    ("name", "x0_cm"),
    # REFERENCE.md section 2 (Geant4 / Tsai): X0 in cm
    [("G4_WATER", 36.08), ("Skull", 18.00), ("BONE_CORTICAL_ICRU49", 14.82), ("G4_BONE_CORTICAL_ICRP", 14.06)],
)
def test_tsai_radiation_length_matches_reference(name: str, x0_cm: float) -> None:
    m = get_material(name)
    computed_cm = tsai_X0_g_cm2(m.mass_fractions) / m.density_g_cm3
    assert computed_cm == pytest.approx(x0_cm, rel=2e-3)
    assert m.X0_mm == pytest.approx(10 * x0_cm, rel=2e-3)


def test_water_constants() -> None:
    w = get_material("G4_WATER")
    assert w.I_eV == 78.0  # Geant4 G4_WATER (ICRU 90)
    assert w.density_g_cm3 == 1.0
    assert w.Z_over_A == pytest.approx(0.5551, abs=2e-4)  # NIST: <Z/A> of water = 0.55509
    # Gottschalk 2010: X_S(water) = 46.88 g/cm2
    assert w.scattering_length_mm * w.density_g_cm3 / 10 == pytest.approx(46.88, rel=1e-3)
    # 3.343e22 electrons... molecules per cm3 -> 3.343e20 electrons per mm3 (10 per molecule)
    assert w.electron_density_per_mm3 == pytest.approx(3.343e20, rel=2e-3)


def test_skull_I_value_by_bragg_additivity() -> None:
    # REFERENCE.md: GATE gives no I for Skull; Bragg additivity gives about 92 eV
    assert get_material("Skull").I_eV == pytest.approx(92.0, rel=0.02)


def test_materials_listed_and_vacuum_like() -> None:
    from ppnn.physics.schneider2000 import HU_INTERVALS

    schneider = {f"SCHNEIDER2000_{name}" for _, name, _ in HU_INTERVALS}  # CT numbers -> materials
    assert set(MATERIALS) - schneider == {"G4_WATER", "Skull", "BONE_CORTICAL_ICRU49", "G4_BONE_CORTICAL_ICRP", "G4_Galactic",
                              # tissue substitutes and metals of the imaging phantoms
                              "G4_LUNG_ICRP", "LUNG_INFLATED", "G4_ADIPOSE_TISSUE_ICRP", "G4_POLYETHYLENE",
                              "G4_POLYSTYRENE", "G4_MUSCLE_SKELETAL_ICRP", "G4_PLEXIGLASS", "G4_POLYOXYMETHYLENE",
                              "G4_B-100_BONE", "G4_TEFLON", "G4_Al",
                              # objects in air
                              "G4_AIR", "G4_BRAIN_ICRP", "G4_TISSUE_SOFT_ICRP", "PMP", "CTP404_EPOXY"}
    assert get_material("G4_Galactic").density_g_cm3 < 1e-20
    assert get_material("BONE_CORTICAL_ICRU49").I_eV == 106.4


def test_unknown_material_and_bad_values() -> None:
    with pytest.raises(PhysicsConfigError, match="unknown material 'G4_LEAD'"):
        get_material("G4_LEAD")
    with pytest.raises(PhysicsConfigError, match="density_g_cm3 must be > 0"):
        Material("x", 0.0, 75.0, {"H": 1.0})
    with pytest.raises(PhysicsConfigError, match="sum to 1"):
        Material("x", 1.0, 75.0, {"H": 0.5})
    with pytest.raises(PhysicsConfigError, match="unknown element 'Xx'"):
        Material("x", 1.0, 75.0, {"Xx": 1.0})


def test_phantoms() -> None:
    s = slab_phantom()
    assert s.thickness_mm == 200.0
    assert [x.material for x in s.slabs] == ["G4_WATER", "Skull", "BONE_CORTICAL_ICRU49", "Skull", "G4_WATER"]
    assert list(s.boundaries_mm) == [0.0, 20.0, 90.0, 110.0, 180.0, 200.0]
    assert Phantom.from_json_dict(s.to_json_dict()) == s
    assert water_phantom(150.0).thickness_mm == 150.0
    assert get_phantom("water").thickness_mm == 200.0
    with pytest.raises(PhysicsConfigError, match="unknown phantom 'bone'"):
        get_phantom("bone")
    with pytest.raises(PhysicsConfigError, match="thickness_mm must be > 0"):
        Slab("G4_WATER", 0.0)
    with pytest.raises(PhysicsConfigError, match="thickness_mm must be > 0"):
        water_phantom(-5.0)
    with pytest.raises(PhysicsConfigError, match="unknown material"):
        Slab("Unobtainium", 10.0)
    with pytest.raises(PhysicsConfigError, match="at least one Slab"):
        Phantom((), "empty")


@pytest.mark.parametrize(
    ("name", "density", "I_eV"),
    # Geant4 G4NistMaterialBuilder (NIST): density g/cm3, I eV
    [("G4_AIR", 1.20479e-3, 85.7), ("G4_BRAIN_ICRP", 1.04, 73.3), ("G4_TISSUE_SOFT_ICRP", 1.03, 72.3),
     ("G4_LUNG_ICRP", 1.04, 75.3), ("G4_POLYSTYRENE", 1.06, 68.7), ("G4_PLEXIGLASS", 1.19, 74.0),
     ("G4_TEFLON", 2.2, 99.1), ("G4_Al", 2.699, 166.0)],
)
def test_objects_in_air_materials_as_geant4(name: str, density: float, I_eV: float) -> None:
    m = get_material(name)
    assert (m.density_g_cm3, m.I_eV) == (density, I_eV)


def test_air_x0_and_scanner_share_one_entry() -> None:
    from ppnn.sim.scanner_parts import TRACKER_MATERIALS

    assert TRACKER_MATERIALS["G4_AIR"] is get_material("G4_AIR")
    # PDG: X0(air) = 36.62 g/cm2 -> 303.9 m at 1.20479e-3 g/cm3
    assert get_material("G4_AIR").X0_mm == pytest.approx(36.62 * 10 / 1.20479e-3, rel=1e-3)


def test_pmp_and_epoxy_by_the_mixture_rule() -> None:
    pmp = get_material("PMP")
    assert pmp.density_g_cm3 == 0.83  # Catphan 503 manual, specific gravity
    assert pmp.mass_fractions["H"] == pytest.approx(0.1437, abs=1e-4)  # (C6H12)n = (CH2)n
    # ICRU 37 mixture rule with H 19.2, C 81 eV: 56.5 eV (polyethylene, same stoichiometry: 57.4 tabulated)
    assert pmp.I_eV == pytest.approx(56.5, abs=0.1)
    assert pmp.I_eV == pytest.approx(bragg_I_eV(get_material("G4_POLYETHYLENE").mass_fractions), abs=0.05)
    ep = get_material("CTP404_EPOXY")
    assert ep.density_g_cm3 == 1.16  # topas_pCT pCT/Materials.topas
    assert ep.I_eV == pytest.approx(67.8, abs=0.1)
    # Catphan 503 manual: relative electron density of PMP 0.853
    rho_e = pmp.electron_density_per_mm3 / get_material("G4_WATER").electron_density_per_mm3
    assert rho_e == pytest.approx(0.853, abs=0.005)


@pytest.mark.parametrize(
    ("name", "density", "rsp"),
    # RSP at 150 MeV, values quoted for pCT test objects: PMMA 1.16 and Teflon 1.79 (the CTP404
    # inserts, Teflon at its 2.16 g/cm3), aluminium 2.12 (Bethe by hand at 150 MeV: electron density ratio 2.343 x stopping numbers 7.405/8.199 with I = 166 eV and 75 eV)
    [("G4_PLEXIGLASS", None, 1.16), ("G4_TEFLON", 2.16, 1.79), ("G4_Al", None, 2.12)],
)
def test_rsp_at_150_MeV_against_published_values(name: str, density: float | None, rsp: float) -> None:
    from ppnn.imaging.wepl import rsp_of_material

    n = name if density is None else density_material_name(name, density)
    assert rsp_of_material(n, 150.0) == pytest.approx(rsp, rel=0.015)


def test_density_scaled_material_names() -> None:
    m = get_material("G4_BRAIN_ICRP@1.0600")
    assert m is material_at_density("G4_BRAIN_ICRP", 1.06)
    assert m.name == "G4_BRAIN_ICRP@1.0600" and m.density_g_cm3 == 1.06 and m.I_eV == 73.3
    base = get_material("G4_BRAIN_ICRP")
    assert m.X0_mm == pytest.approx(base.X0_mm * 1.04 / 1.06)
    assert dict(m.mass_fractions) == dict(base.mass_fractions)
    with pytest.raises(PhysicsConfigError, match="after '@' must be a number"):
        get_material("G4_BRAIN_ICRP@dense")
    with pytest.raises(PhysicsConfigError, match="unknown material 'NOPE@1.0'"):
        get_material("NOPE@1.0")
    with pytest.raises(PhysicsConfigError, match="density must be > 0"):
        material_at_density("G4_WATER", -1.0)


@pytest.mark.parametrize("base, specific_gravity, rel_electron_density", [
    # Catphan 503 manual (The Phantom Laboratory), CTP404 inserts: specific gravity / relative electron density
    ("PMP", 0.83, 0.853), ("G4_POLYETHYLENE", 0.92, 0.945), ("G4_POLYSTYRENE", 1.03, 0.998),
    ("G4_PLEXIGLASS", 1.18, 1.147), ("G4_POLYOXYMETHYLENE", 1.42, 1.363), ("G4_TEFLON", 2.16, 1.868),
])
def test_ctp404_insert_electron_densities_match_the_vendor(base, specific_gravity, rel_electron_density):
    m = material_at_density(base, specific_gravity)
    water = get_material("G4_WATER")
    assert m.electron_density_per_mm3 / water.electron_density_per_mm3 == pytest.approx(rel_electron_density,
                                                                                          rel=0.01)
