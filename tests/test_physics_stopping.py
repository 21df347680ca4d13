"""Stopping power, ranges, straggling and scattering power against published numbers."""

from __future__ import annotations

import numpy as np
import pytest

from ppnn.physics.materials import get_material
from ppnn.physics.scattering import inv_beta2p2_MeV2, momentum_MeV, pv_MeV, scattering_power_rad2_per_mm
from ppnn.physics.stopping import (
    bethe_mass_stopping_MeV_cm2_g,
    bohr_kappa_MeV2_per_mm,
    csda_energy_after_MeV,
    csda_range_mm,
    load_pstar_water,
    range_table,
)

WATER75 = get_material("G4_WATER").with_I(75.0)  # PSTAR's I-value


@pytest.mark.parametrize(("e_MeV", "range_g_cm2"), [(100.0, 7.718), (200.0, 25.96), (230.0, 32.95)])
def test_csda_range_matches_pstar(e_MeV: float, range_g_cm2: float) -> None:
    # NIST PSTAR liquid water (REFERENCE.md section 1); 230 MeV computed there
    assert csda_range_mm(e_MeV, WATER75) == pytest.approx(10 * range_g_cm2, rel=5e-3)


def test_bethe_stopping_matches_pstar_table() -> None:
    d = load_pstar_water()
    sel = (d[:, 0] >= 20) & (d[:, 0] <= 300)
    s = bethe_mass_stopping_MeV_cm2_g(d[sel, 0], WATER75)
    np.testing.assert_allclose(s, d[sel, 1], rtol=5e-3)


def test_I_78_lengthens_ranges_by_about_half_a_percent() -> None:
    r75 = csda_range_mm(np.array([100.0, 200.0]), WATER75)
    r78 = csda_range_mm(np.array([100.0, 200.0]), get_material("G4_WATER"))
    assert np.all((r78 / r75 - 1 > 0.003) & (r78 / r75 - 1 < 0.008))


def test_csda_exit_energy_after_200mm() -> None:
    # REFERENCE.md: 86.5 MeV (I = 75 eV), 87.3 MeV (I = 78 eV)
    assert float(csda_energy_after_MeV(200.0, 200.0, WATER75)) == pytest.approx(86.5, abs=0.2)
    assert float(csda_energy_after_MeV(200.0, 200.0, get_material("G4_WATER"))) == pytest.approx(87.3, abs=0.2)
    assert float(csda_energy_after_MeV(100.0, 100.0, WATER75)) == 0.0  # stops (range 77 mm)


def test_range_table_inverse_and_monotonic() -> None:
    tab = range_table(get_material("Skull"))
    assert np.all(np.diff(tab.range_mm) > 0)
    e = np.array([5.0, 50.0, 150.0, 230.0])
    np.testing.assert_allclose(tab.energy_at(tab.range_at(e)), e, rtol=1e-6)


def test_bohr_straggling_water() -> None:
    # REFERENCE.md: 0.0871 MeV^2 per g/cm2 for water (non-relativistic limit)
    k = float(bohr_kappa_MeV2_per_mm(1.0, get_material("G4_WATER"))) * 10.0
    assert k == pytest.approx(0.0871, rel=3e-3)


def test_kinematics_at_200_MeV() -> None:
    assert float(momentum_MeV(200.0)) == pytest.approx(644.4, abs=0.1)
    assert float(pv_MeV(200.0)) == pytest.approx(364.9, abs=0.1)
    assert float(inv_beta2p2_MeV2(200.0)) == pytest.approx(7.512e-6, rel=2e-4)


def test_differential_moliere_integrates_to_reference_widths() -> None:
    # Fermi-Eyges moments of T_dM along the CSDA path: REFERENCE.md section 3 gives
    # 38.3 mrad, 3.51 mm and x-theta correlation about 0.80 after 200 mm water at 200 MeV.
    w = get_material("G4_WATER")
    tab = range_table(w)
    z = np.linspace(0.0, 200.0, 4001)
    e = tab.energy_at(tab.range_at(200.0) - z)
    t = scattering_power_rad2_per_mm(e, 200.0, w)
    a0 = np.trapezoid(t, z)
    a1 = np.trapezoid(t * (200.0 - z), z)
    a2 = np.trapezoid(t * (200.0 - z) ** 2, z)
    assert np.sqrt(a0) * 1e3 == pytest.approx(38.3, rel=0.02)
    assert np.sqrt(a2) == pytest.approx(3.51, rel=0.02)
    assert a1 / np.sqrt(a0 * a2) == pytest.approx(0.80, abs=0.02)
