"""Materials and phantoms: compositions, derived constants vs published values, errors."""

from __future__ import annotations

import pytest

from ppnn.core.errors import PhysicsConfigError
from ppnn.physics.materials import MATERIALS, Material, get_material, tsai_X0_g_cm2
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
    assert set(MATERIALS) == {"G4_WATER", "Skull", "BONE_CORTICAL_ICRU49", "G4_BONE_CORTICAL_ICRP", "G4_Galactic",
                              # tissue substitutes and metals of the imaging phantoms
                              "G4_LUNG_ICRP", "LUNG_INFLATED", "G4_ADIPOSE_TISSUE_ICRP", "G4_POLYETHYLENE",
                              "G4_POLYSTYRENE", "G4_MUSCLE_SKELETAL_ICRP", "G4_PLEXIGLASS", "G4_POLYOXYMETHYLENE",
                              "G4_B-100_BONE", "G4_TEFLON", "G4_Al"}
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
