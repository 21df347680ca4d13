"""Physical constants used by the simulator, the physics models and the estimators.

Each constant is defined here once, in the style of ``hepunits``: the name carries
its unit (``_MeV`` for MeV or MeV/c^2, ``_per_mol`` for 1/mol, ``_cm`` for cm) and a
comment names its source.  Modules import these names instead of repeating the
numbers; numba kernels read them as module-level globals (frozen at compile time).
"""

from __future__ import annotations

__all__ = [
    "PROTON_MASS_MeV",
    "ELECTRON_MASS_MeV",
    "ATOMIC_MASS_UNIT_MeV",
    "OXYGEN16_ATOMIC_MASS_u",
    "OXYGEN16_NUCLEUS_MASS_MeV",
    "AVOGADRO_PER_MOL",
    "FINE_STRUCTURE",
    "INVERSE_FINE_STRUCTURE",
    "HBARC_MeV_fm",
    "HBARC_MeV_mm",
    "CLASSICAL_ELECTRON_RADIUS_cm",
    "BETHE_K_MeV_cm2_mol",
    "HIGHLAND_E0_MeV",
    "HIGHLAND_LOG",
    "MB_TO_CM2",
    "JOULE_PER_MeV",
]

#: proton mass, MeV/c^2 (CODATA 2018)
PROTON_MASS_MeV: float = 938.27208816
#: electron mass, MeV/c^2 (CODATA 2018)
ELECTRON_MASS_MeV: float = 0.51099895
#: atomic mass unit u, MeV/c^2 (CODATA 2018)
ATOMIC_MASS_UNIT_MeV: float = 931.49410242
#: atomic mass of 16O, u (AME2020)
OXYGEN16_ATOMIC_MASS_u: float = 15.99491461957
#: 16O nucleus mass (atomic mass less eight electrons; binding of the electrons neglected), MeV/c^2
OXYGEN16_NUCLEUS_MASS_MeV: float = OXYGEN16_ATOMIC_MASS_u * ATOMIC_MASS_UNIT_MeV - 8 * ELECTRON_MASS_MeV
#: Avogadro constant, 1/mol (exact, SI 2019)
AVOGADRO_PER_MOL: float = 6.02214076e23
#: fine-structure constant alpha, dimensionless (CODATA 2018)
FINE_STRUCTURE: float = 7.2973525693e-3
#: 1 / alpha, dimensionless (CODATA 2018; the value CODATA publishes, not 1 / FINE_STRUCTURE rounded)
INVERSE_FINE_STRUCTURE: float = 137.035999084
#: hbar c, MeV fm (CODATA 2018)
HBARC_MeV_fm: float = 197.3269804
#: hbar c, MeV mm (CODATA 2018, the same value in mm)
HBARC_MeV_mm: float = 197.3269804e-12
#: classical electron radius r_e, cm (CODATA 2018)
CLASSICAL_ELECTRON_RADIUS_cm: float = 2.8179403262e-13
#: K = 4 pi N_A r_e^2 m_e c^2 of the Bethe formula, MeV cm^2/mol (PDG 2022 table 34.1)
BETHE_K_MeV_cm2_mol: float = 0.307075
#: Highland's constant, MeV (PDG 2022, "Passage of particles through matter", eq. 34.15)
HIGHLAND_E0_MeV: float = 13.6
#: coefficient of the log term of Highland's formula, dimensionless (PDG 2022 eq. 34.15)
HIGHLAND_LOG: float = 0.038
#: one millibarn, cm^2 (definition: 1 b = 1e-24 cm^2)
MB_TO_CM2: float = 1e-27
#: one MeV in joules, J/MeV (the elementary charge 1.602176634e-19 C times 1e6 V: exact, SI 2019 / CODATA 2018)
JOULE_PER_MeV: float = 1.602176634e-13
