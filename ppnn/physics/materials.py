"""Materials of the phantoms: composition, density, mean excitation energy, X0.

Each :class:`Material` carries its elemental mass fractions, density (g/cm3),
mean excitation energy I (eV) and radiation length X0 (mm); derived
quantities (electrons per unit mass Z/A, Gottschalk's scattering length X_S,
per-element number densities) are properties computed from the composition.

Sources (see ``ppnn/physics/data/REFERENCE.md`` section 2):

* ``G4_WATER``: Geant4 ``G4NistMaterialBuilder.cc`` (I = 78 eV, ICRU 90);
* ``Skull``: OpenGATE ``GateMaterials.db`` (density 1.61 g/cm3, no I-value
  given: we use Bragg additivity of ln I as Geant4 does, see
  :func:`bragg_I_eV`, which gives 92.7 eV);
* ``BONE_CORTICAL_ICRU49``: NIST "Bone, Cortical (ICRP)" as used by PSTAR /
  ICRU 49 (1.85 g/cm3, I = 106.4 eV);
* ``G4_BONE_CORTICAL_ICRP``: Geant4 (ICRU 46 composition, 1.92 g/cm3, 110 eV);
* ``G4_Galactic``: Geant4's vacuum-like hydrogen gas (1e-25 g/cm3, 21.8 eV);
* the objects in air (``G4_AIR``, ``G4_BRAIN_ICRP``, ``G4_TISSUE_SOFT_ICRP``, ``PMP``,
  ``CTP404_EPOXY``): see the comments at their entries.

A name ``"BASE@DENSITY"`` (e.g. ``"G4_BRAIN_ICRP@1.0600"``) is the material ``BASE``
at another density in g/cm3 (:func:`material_at_density`): the voxel phantoms of CT
images and of the FORBILD head scale a tissue's density voxel by voxel that way.

X0 is computed with the Tsai formula (PDG, "Passage of particles through
matter", eq. 34.26 with Lrad, Lrad' and the Coulomb correction f(Z)); it
reproduces water's 36.08 cm.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import lru_cache
from types import MappingProxyType

from ppnn.core.constants import AVOGADRO_PER_MOL, CLASSICAL_ELECTRON_RADIUS_cm, FINE_STRUCTURE
from ppnn.core.errors import PhysicsConfigError
from ppnn.physics import schneider2000

__all__ = [
    "ELEMENTS",
    "Element",
    "Material",
    "MATERIALS",
    "get_material",
    "bragg_I_eV",
    "material_at_density",
    "density_material_name",
    "tsai_X0_g_cm2",
    "DENSITY_SEPARATOR",
    "AVOGADRO_PER_MOL",  # re-exported from ppnn.core.constants
]



@dataclass(frozen=True)
class Element:
    """A chemical element: symbol, Z, molar mass A (g/mol), I-value in compounds (eV)."""

    symbol: str
    Z: int
    A_g_mol: float
    I_eV: float


# Molar masses: IUPAC 2013 standard atomic weights (abridged).
# I-values: elemental values of ICRU Report 37 (1984) as tabulated by Geant4
# (G4NistMaterialBuilder: H 19.2, C 81, N 82, O 95, Na 149, Mg 156, P 173,
# S 180, Ca 191, Zn 330 eV).  Geant4 (hence GATE) computes the I-value of a
# material defined without one (GATE's Skull) by Bragg additivity of these.
ELEMENTS: Mapping[str, Element] = MappingProxyType(
    {
        "H": Element("H", 1, 1.008, 19.2),
        "C": Element("C", 6, 12.011, 81.0),
        "N": Element("N", 7, 14.007, 82.0),
        "O": Element("O", 8, 15.999, 95.0),
        "F": Element("F", 9, 18.998, 115.0),  # Teflon, B-100 (imaging inserts); Geant4 G4_F I = 115 eV
        "Na": Element("Na", 11, 22.990, 149.0),
        "Mg": Element("Mg", 12, 24.305, 156.0),
        "Al": Element("Al", 13, 26.982, 166.0),  # resolution phantom; Geant4 G4_Al I = 166 eV
        "Si": Element("Si", 14, 28.085, 173.0),  # tracker planes (ppnn.sim.scanner); Geant4 G4_Si I = 173 eV
        "P": Element("P", 15, 30.974, 173.0),
        "S": Element("S", 16, 32.06, 180.0),
        "Cl": Element("Cl", 17, 35.45, 174.0),  # ICRP tissues (imaging inserts); Geant4 G4_Cl I = 174 eV
        "K": Element("K", 19, 39.098, 190.0),  # ICRP tissues (imaging inserts); Geant4 G4_K I = 190 eV
        "Ca": Element("Ca", 20, 40.078, 191.0),
        "Ar": Element("Ar", 18, 39.948, 188.0),  # air of tracker gaps (ppnn.sim.scanner); ICRU 37 / Geant4
        "Zn": Element("Zn", 30, 65.38, 330.0),
    }
)


def _check_fractions(name: str, fractions: Mapping[str, float]) -> dict[str, float]:
    out: dict[str, float] = {}
    for sym, w in fractions.items():
        if sym not in ELEMENTS:
            raise PhysicsConfigError(f"Material {name!r}: unknown element {sym!r} in mass_fractions")
        w = float(w)
        if not (math.isfinite(w) and w > 0):
            raise PhysicsConfigError(f"Material {name!r}: mass fraction of {sym} must be > 0, got {w}")
        out[sym] = w
    total = sum(out.values())
    if not out or abs(total - 1.0) > 0.01:
        raise PhysicsConfigError(f"Material {name!r}: mass_fractions must sum to 1 (+-1 %), got {total:.4f}")
    return {k: v / total for k, v in out.items()}  # renormalised


def bragg_I_eV(mass_fractions: Mapping[str, float]) -> float:
    """Mean excitation energy of a compound by Bragg additivity of ln I (eV).

    ``ln I = sum_i w_i (Z_i/A_i) ln I_i / sum_i w_i (Z_i/A_i)`` (ICRU 37 eq. 2.1.5)
    with the elemental I-values of :data:`ELEMENTS` (as Geant4 does for a
    material without an explicit I-value; GATE's Skull gives 92.7 eV).
    """
    num = den = 0.0
    for sym, w in mass_fractions.items():
        el = ELEMENTS[sym]
        zw = w * el.Z / el.A_g_mol
        num += zw * math.log(el.I_eV)
        den += zw
    return math.exp(num / den)


def _tsai_inv_X0_element(el: Element) -> float:
    """1/X0 of one element, cm2/g (Tsai 1974, PDG eq. 34.26)."""
    z = el.Z
    # Lrad, Lrad' (PDG table 34.2 for Z <= 4, else the Thomas-Fermi forms)
    table = {1: (5.31, 6.144), 2: (4.79, 5.621), 3: (4.74, 5.805), 4: (4.71, 5.924)}
    if z in table:
        lrad, lrad_p = table[z]
    else:
        lrad, lrad_p = math.log(184.15 * z ** (-1 / 3)), math.log(1194.0 * z ** (-2 / 3))
    a2 = (FINE_STRUCTURE * z) ** 2
    f = a2 * (1 / (1 + a2) + 0.20206 - 0.0369 * a2 + 0.0083 * a2**2 - 0.002 * a2**3)
    # 4 alpha r_e^2 N_A = 1/(716.408 g cm^-2) (PDG)
    return (z * z * (lrad - f) + z * lrad_p) / (716.408 * el.A_g_mol)


def tsai_X0_g_cm2(mass_fractions: Mapping[str, float]) -> float:
    """Radiation length of a mixture, g/cm2: ``1/X0 = sum_i w_i / X0_i`` (Tsai)."""
    return 1.0 / sum(w * _tsai_inv_X0_element(ELEMENTS[s]) for s, w in mass_fractions.items())


def _inv_XS_element(el: Element) -> float:
    """1/X_S of one element, cm2/g: Gottschalk 2010 (arXiv:0908.1413) eq. for the
    scattering length, ``1/(rho X_S) = alpha N_A r_e^2 (Z^2/A) [2 ln(33219 (A Z)^(-1/3)) - 1]``."""
    z, a = el.Z, el.A_g_mol
    return FINE_STRUCTURE * AVOGADRO_PER_MOL * CLASSICAL_ELECTRON_RADIUS_cm**2 * z * z / a * (2 * math.log(33219.0 * (a * z) ** (-1 / 3)) - 1)


@dataclass(frozen=True)
class Material:
    """A homogeneous material.

    Parameters
    ----------
    name : str
        Geant4/GATE name (``G4_WATER``, ``Skull``, ...).
    density_g_cm3 : float > 0
        Mass density, g/cm3.
    I_eV : float > 0
        Mean excitation energy, eV (Bethe formula).
    mass_fractions : dict[str, float]
        Element symbol -> mass fraction (renormalised to sum 1).
    X0_mm : float > 0
        Radiation length, mm (Tsai formula unless a reference value is given).
    """

    name: str
    density_g_cm3: float
    I_eV: float
    mass_fractions: Mapping[str, float] = field(default_factory=dict)
    X0_mm: float = 0.0

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise PhysicsConfigError(f"Material.name must be a non-empty str, got {self.name!r}")
        for fname in ("density_g_cm3", "I_eV"):
            v = float(getattr(self, fname))
            if not (math.isfinite(v) and v > 0):
                raise PhysicsConfigError(f"Material {self.name!r}: {fname} must be > 0, got {v}")
            object.__setattr__(self, fname, v)
        fr = _check_fractions(self.name, self.mass_fractions)
        object.__setattr__(self, "mass_fractions", MappingProxyType(fr))
        x0 = float(self.X0_mm)
        if x0 == 0.0:
            x0 = 10.0 * tsai_X0_g_cm2(fr) / self.density_g_cm3
        if not (math.isfinite(x0) and x0 > 0):
            raise PhysicsConfigError(f"Material {self.name!r}: X0_mm must be > 0, got {x0}")
        object.__setattr__(self, "X0_mm", x0)

    def __hash__(self) -> int:
        return hash((self.name, self.density_g_cm3, self.I_eV, tuple(sorted(self.mass_fractions.items())), self.X0_mm))

    @property
    def Z_over_A(self) -> float:
        """Mean Z/A, mol/g (electrons per unit mass / N_A)."""
        return sum(w * ELEMENTS[s].Z / ELEMENTS[s].A_g_mol for s, w in self.mass_fractions.items())

    @property
    def electron_density_per_mm3(self) -> float:
        """Electrons per mm3."""
        return self.density_g_cm3 * self.Z_over_A * AVOGADRO_PER_MOL * 1e-3

    def atom_density_per_mm3(self) -> dict[str, float]:
        """Atoms per mm3 of each element."""
        return {
            s: self.density_g_cm3 * w / ELEMENTS[s].A_g_mol * AVOGADRO_PER_MOL * 1e-3
            for s, w in self.mass_fractions.items()
        }

    @property
    def scattering_length_mm(self) -> float:
        """Gottschalk's scattering length X_S, mm (46.88 g/cm2 for water)."""
        inv = sum(w * _inv_XS_element(ELEMENTS[s]) for s, w in self.mass_fractions.items())
        return 10.0 / (inv * self.density_g_cm3)

    def with_I(self, I_eV: float) -> Material:
        """Copy with another mean excitation energy (e.g. PSTAR's 75 eV water)."""
        return Material(self.name, self.density_g_cm3, I_eV, dict(self.mass_fractions), self.X0_mm)

    def to_json_dict(self) -> dict:
        """JSON-able description."""
        return {
            "name": self.name,
            "density_g_cm3": self.density_g_cm3,
            "I_eV": self.I_eV,
            "mass_fractions": dict(self.mass_fractions),
            "X0_mm": self.X0_mm,
        }


_SKULL_FRACTIONS = {
    # OpenGATE GateMaterials.db, "Skull"
    "H": 0.050, "C": 0.212, "N": 0.040, "O": 0.435, "Na": 0.001,
    "Mg": 0.002, "P": 0.081, "S": 0.003, "Ca": 0.176,
}  # fmt: skip

def _schneider_materials() -> dict[str, Material]:
    """One material per HU interval of Schneider et al. 2000: its composition, the density at the
    interval's mid HU (a voxel takes its own density: ``NAME@DENSITY``), I by Bragg additivity."""
    out = {}
    iv = schneider2000.HU_INTERVALS
    for k, (lo, _name, percent) in enumerate(iv):
        hi = iv[k + 1][0] if k + 1 < len(iv) else lo + 100
        fr = {el: w / 100.0 for el, w in zip(schneider2000.ELEMENT_ORDER, percent) if w > 0}
        rho = float(schneider2000.hu_to_density_g_cm3(max(0.5 * (lo + hi), -1000.0)))
        name = schneider2000.interval_material_name(k)
        out[name] = Material(name, round(rho, 4), bragg_I_eV(fr), fr)
    return out


# (CH2)n: H 2 x 1.008, C 12.011 per 14.027 g/mol (polymethylpentene, (C6H12)n)
_CH2_FRACTIONS = {"H": 2 * 1.008 / 14.027, "C": 12.011 / 14.027}
# topas_pCT pCT/Materials.topas, "epoxy" (the CTP404 body)
_EPOXY_FRACTIONS = {"C": 0.7109, "O": 0.1908, "H": 0.078, "N": 0.0203}

MATERIALS: Mapping[str, Material] = MappingProxyType(
    {
        # Geant4 G4NistMaterialBuilder; X0 = 36.08 cm (Geant4 / PDG)
        "G4_WATER": Material("G4_WATER", 1.0, 78.0, {"H": 0.111894, "O": 0.888106}, 360.8),
        # OpenGATE GateMaterials.db; I by Bragg additivity (92.7 eV); X0 18.00 cm (Tsai)
        "Skull": Material("Skull", 1.61, bragg_I_eV(_SKULL_FRACTIONS), _SKULL_FRACTIONS, 180.0),
        # NIST / ICRU 49 "Bone, Cortical (ICRP)"; X0 14.82 cm (Tsai)
        "BONE_CORTICAL_ICRU49": Material(
            "BONE_CORTICAL_ICRU49", 1.85, 106.4,
            {"H": 0.047234, "C": 0.144330, "N": 0.041990, "O": 0.446096, "Mg": 0.0022,
             "P": 0.104970, "S": 0.00315, "Ca": 0.209930, "Zn": 0.0001},
            148.2,
        ),  # fmt: skip
        # Geant4 G4_BONE_CORTICAL_ICRP (ICRU 46 composition); X0 14.06 cm (Tsai)
        "G4_BONE_CORTICAL_ICRP": Material(
            "G4_BONE_CORTICAL_ICRP", 1.92, 110.0,
            {"H": 0.034, "C": 0.155, "N": 0.042, "O": 0.435, "Na": 0.001, "Mg": 0.002,
             "P": 0.103, "S": 0.003, "Ca": 0.225},
            140.6,
        ),  # fmt: skip
        # Geant4 G4_Galactic: H gas, 1e-25 g/cm3, I = 21.8 eV (X0 from Tsai)
        "G4_Galactic": Material("G4_Galactic", 1e-25, 21.8, {"H": 1.0}),
        # --- tissue substitutes and metals of the imaging phantoms (ppnn.sim.voxel_phantom).
        # Compositions (mass fractions), densities and I-values of Geant4 G4NistMaterialBuilder.cc,
        # which takes them from the NIST ESTAR/PSTAR material tables (ICRU 37/49) and, for the
        # *_ICRP tissues, from ICRU 46 / ICRP 23; X0 from Tsai.
        "G4_LUNG_ICRP": Material(
            "G4_LUNG_ICRP", 1.04, 75.3,
            {"H": 0.105, "C": 0.083, "N": 0.023, "O": 0.779, "Na": 0.002, "P": 0.001, "S": 0.002,
             "Cl": 0.003, "K": 0.002},
        ),  # fmt: skip
        # inflated lung insert: G4_LUNG_ICRP composition at 0.30 g/cm3 (the density of Gammex LN-300
        # lung substitutes); the I-value does not depend on density in the Bethe formula used here
        "LUNG_INFLATED": Material(
            "LUNG_INFLATED", 0.30, 75.3,
            {"H": 0.105, "C": 0.083, "N": 0.023, "O": 0.779, "Na": 0.002, "P": 0.001, "S": 0.002,
             "Cl": 0.003, "K": 0.002},
        ),  # fmt: skip
        "G4_ADIPOSE_TISSUE_ICRP": Material(
            "G4_ADIPOSE_TISSUE_ICRP", 0.95, 63.2,
            {"H": 0.114, "C": 0.598, "N": 0.007, "O": 0.278, "Na": 0.001, "S": 0.001, "Cl": 0.001},
        ),  # fmt: skip
        "G4_POLYETHYLENE": Material("G4_POLYETHYLENE", 0.94, 57.4, {"H": 0.143711, "C": 0.856289}),
        "G4_POLYSTYRENE": Material("G4_POLYSTYRENE", 1.06, 68.7, {"H": 0.077418, "C": 0.922582}),
        "G4_MUSCLE_SKELETAL_ICRP": Material(
            "G4_MUSCLE_SKELETAL_ICRP", 1.05, 75.3,
            {"H": 0.102, "C": 0.143, "N": 0.034, "O": 0.710, "Na": 0.001, "P": 0.002, "S": 0.003,
             "Cl": 0.001, "K": 0.004},
        ),  # fmt: skip
        # acrylic (PMMA)
        "G4_PLEXIGLASS": Material("G4_PLEXIGLASS", 1.19, 74.0, {"H": 0.080538, "C": 0.599848, "O": 0.319614}),
        # Delrin
        "G4_POLYOXYMETHYLENE": Material(
            "G4_POLYOXYMETHYLENE", 1.425, 77.4, {"H": 0.067135, "C": 0.400017, "O": 0.532848}
        ),
        # Shonka B-100 bone-equivalent plastic
        "G4_B-100_BONE": Material(
            "G4_B-100_BONE", 1.45, 85.9,
            {"H": 0.065471, "C": 0.536945, "N": 0.0215, "O": 0.032085, "F": 0.167411, "Ca": 0.176589},
        ),  # fmt: skip
        "G4_TEFLON": Material("G4_TEFLON", 2.2, 99.1, {"C": 0.240183, "F": 0.759817}),
        "G4_Al": Material("G4_Al", 2.699, 166.0, {"Al": 1.0}),
        # --- objects in air.  G4_AIR, G4_BRAIN_ICRP, G4_TISSUE_SOFT_ICRP: Geant4 G4NistMaterialBuilder.cc
        # (NIST compositions; the ICRP tissues after ICRU 44/46); X0 of air from PDG (36.62 g/cm2), else Tsai.
        # G4_AIR: dry air near sea level (the same entry the scanner's air gaps use)
        "G4_AIR": Material(
            "G4_AIR", 1.20479e-3, 85.7, {"C": 0.000124, "N": 0.755268, "O": 0.231781, "Ar": 0.012827}, 303.9e3
        ),
        "G4_BRAIN_ICRP": Material(
            "G4_BRAIN_ICRP", 1.04, 73.3,
            {"H": 0.107, "C": 0.145, "N": 0.022, "O": 0.712, "Na": 0.002, "P": 0.004, "S": 0.002,
             "Cl": 0.003, "K": 0.003},
        ),  # fmt: skip
        # TISSUE_SOFT_MALE, ICRU 44/46 (1989)
        "G4_TISSUE_SOFT_ICRP": Material(
            "G4_TISSUE_SOFT_ICRP", 1.03, 72.3,
            {"H": 0.105, "C": 0.256, "N": 0.027, "O": 0.602, "Na": 0.001, "P": 0.002, "S": 0.003,
             "Cl": 0.002, "K": 0.002},
        ),  # fmt: skip
        # PMP (polymethylpentene, TPX), the CTP404 insert: (C6H12)n, 0.83 g/cm3 (Catphan 503 manual,
        # specific gravity 0.83).  No NIST/Geant4 entry: I by the ICRU 37 mixture rule (Bragg additivity
        # of ln I weighted by electrons, :func:`bragg_I_eV`) with the ICRU 37 values for H and C in
        # compounds (19.2 and 81 eV): 56.5 eV (the stoichiometry is polyethylene's, whose tabulated
        # ICRU 37 value is 57.4 eV).
        "PMP": Material("PMP", 0.83, bragg_I_eV(_CH2_FRACTIONS), _CH2_FRACTIONS),
        # the CTP404 module's cast body: epoxy at 1.16 g/cm3, mass fractions C .7109, O .1908, H .078,
        # N .0203 (topas_pCT pCT/Materials.topas "epoxy"); I by the ICRU 37 mixture rule (67.8 eV)
        "CTP404_EPOXY": Material("CTP404_EPOXY", 1.16, bragg_I_eV(_EPOXY_FRACTIONS), _EPOXY_FRACTIONS),
        # the 24 HU intervals of Schneider et al. 2000 (ppnn.physics.schneider2000), SCHNEIDER2000_<NAME>
        **_schneider_materials(),
    }
)


#: separator of a density-scaled material name, ``"BASE@DENSITY"``
DENSITY_SEPARATOR = "@"


def density_material_name(base: str, density_g_cm3: float) -> str:
    """The name of ``base`` at ``density_g_cm3`` (4 decimals: ``"G4_BRAIN_ICRP@1.0600"``)."""
    return f"{base}{DENSITY_SEPARATOR}{float(density_g_cm3):.4f}"


@lru_cache(maxsize=4096)
def material_at_density(base: str, density_g_cm3: float) -> Material:
    """Material ``base`` (a name of :data:`MATERIALS`) at another density, g/cm3.

    Composition and I-value are the base's (the Bethe I-value does not depend on
    density); X0 in mm scales as ``X0_base rho_base / rho`` (X0 in g/cm2 is a property of
    the composition).  The name is :func:`density_material_name`.  An unknown base or a
    density that is not > 0 -> :class:`PhysicsConfigError`.
    """
    m = get_material(base)
    rho = float(density_g_cm3)
    if not (math.isfinite(rho) and rho > 0):
        raise PhysicsConfigError(f"material {base!r}: density must be > 0 g/cm3, got {density_g_cm3!r}")
    rho = float(f"{rho:.4f}")  # the name's precision: one material per name
    if rho <= 0:
        raise PhysicsConfigError(f"material {base!r}: density must be >= 0.0001 g/cm3, got {density_g_cm3!r}")
    return Material(density_material_name(base, rho), rho, m.I_eV, dict(m.mass_fractions),
                    m.X0_mm * m.density_g_cm3 / rho)


def get_material(name: str) -> Material:
    """Material by name (or ``"BASE@DENSITY"``: :func:`material_at_density`); unknown name ->
    :class:`PhysicsConfigError` listing the known ones."""
    if isinstance(name, str) and DENSITY_SEPARATOR in name and name not in MATERIALS:
        base, _, rho = name.partition(DENSITY_SEPARATOR)
        try:
            density = float(rho)
        except ValueError:
            raise PhysicsConfigError(f"material {name!r}: the density after '@' must be a number (g/cm3)") from None
        if base in MATERIALS:
            return material_at_density(base, density)
    try:
        return MATERIALS[name]
    except (KeyError, TypeError):
        raise PhysicsConfigError(
            f"unknown material {name!r}; known materials: {', '.join(MATERIALS)}"
        ) from None
