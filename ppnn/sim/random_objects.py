"""A seeded family of random objects for training a path that works in any object.

Each object is a stack of slabs (:class:`ppnn.sim.phantom.Phantom`) standing where a hull would
cut it: it starts and ends with matter, and holds 1 to ``max_layers`` layers of tissues and
phantom materials from inflated lung (0.30 g/cm3) to Teflon (2.2 g/cm3) and aluminium, with
air gaps inside.  The water-equivalent length (WEL, mm) of an object is drawn uniformly from
``wel_range_mm`` up to ``max_wel_fraction`` of the beam's CSDA range in water, its geometric
length capped at ``max_length_fraction`` of that range (the depth a segment model covers).
Beam energies: ``study_fraction`` of the objects at the study's 200 or 230 MeV, the rest
uniform in ``energy_range_MeV``.  Everything is drawn from ``numpy.random.default_rng(seed)``
in one fixed order, so a family is the same for the same config.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ppnn.core.errors import PhysicsConfigError
from ppnn.physics.materials import get_material
from ppnn.physics.stopping import csda_range_mm
from ppnn.sim.phantom import Phantom, Slab

__all__ = ["FAMILY_MATERIALS", "ObjectFamily", "RandomObject", "random_objects"]

#: (material, weight): what the layers are drawn from
FAMILY_MATERIALS: tuple[tuple[str, float], ...] = (
    ("G4_WATER", 3.0), ("G4_TISSUE_SOFT_ICRP", 2.0), ("G4_BRAIN_ICRP", 1.0), ("G4_MUSCLE_SKELETAL_ICRP", 1.0),
    ("G4_ADIPOSE_TISSUE_ICRP", 1.0), ("LUNG_INFLATED", 1.5), ("G4_LUNG_ICRP", 0.5), ("PMP", 0.5),
    ("G4_POLYETHYLENE", 0.5), ("G4_PLEXIGLASS", 0.5), ("G4_POLYOXYMETHYLENE", 0.5), ("G4_B-100_BONE", 1.0),
    ("Skull", 1.0), ("BONE_CORTICAL_ICRU49", 1.0), ("G4_BONE_CORTICAL_ICRP", 1.0), ("G4_TEFLON", 0.5),
    ("G4_Al", 0.3),
)  # fmt: skip
_STUDY_ENERGIES_MeV = (200.0, 230.0)


@dataclass(frozen=True)
class ObjectFamily:
    """Settings of a random object family (validated on construction)."""

    n_objects: int = 400
    protons_per_object: int = 5000
    seed: int = 0
    energy_range_MeV: tuple[float, float] = (150.0, 250.0)
    study_fraction: float = 0.5
    wel_range_mm: tuple[float, float] = (20.0, 300.0)
    max_wel_fraction: float = 0.93
    max_length_fraction: float = 0.93
    max_layers: int = 6
    air_gap_probability: float = 0.3
    physics: str = "full"

    def __post_init__(self) -> None:
        for name in ("n_objects", "protons_per_object", "max_layers"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise PhysicsConfigError(f"ObjectFamily.{name} must be a positive int, got {v!r}")
        lo, hi = (float(v) for v in self.energy_range_MeV)
        if not 10.0 <= lo <= hi <= 1000.0:
            raise PhysicsConfigError(f"ObjectFamily.energy_range_MeV must be increasing in [10, 1000], got {(lo, hi)}")
        w0, w1 = (float(v) for v in self.wel_range_mm)
        if not 0.0 < w0 < w1:
            raise PhysicsConfigError(f"ObjectFamily.wel_range_mm must be increasing and > 0, got {(w0, w1)}")
        for name in ("study_fraction", "air_gap_probability"):
            if not 0.0 <= float(getattr(self, name)) <= 1.0:
                raise PhysicsConfigError(f"ObjectFamily.{name} must be in [0, 1]")
        for name in ("max_wel_fraction", "max_length_fraction"):
            if not 0.0 < float(getattr(self, name)) < 1.0:
                raise PhysicsConfigError(f"ObjectFamily.{name} must be in (0, 1)")
        if self.physics not in ("em", "full"):
            raise PhysicsConfigError(f"ObjectFamily.physics must be 'em' or 'full', got {self.physics!r}")
        object.__setattr__(self, "energy_range_MeV", (lo, hi))
        object.__setattr__(self, "wel_range_mm", (w0, w1))

    def to_json_dict(self) -> dict:
        """JSON-able settings (recorded with a trained model)."""
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}


@dataclass(frozen=True)
class RandomObject:
    """One object: its slabs, beam energy (MeV), transport seed and nominal WEL (mm, CSDA)."""

    phantom: Phantom
    energy_MeV: float
    seed: int
    wel_mm: float


def _energy(rng: np.random.Generator, family: ObjectFamily) -> float:
    if rng.random() < family.study_fraction:
        return float(_STUDY_ENERGIES_MeV[int(rng.integers(len(_STUDY_ENERGIES_MeV)))])
    return float(rng.uniform(*family.energy_range_MeV))


def _one(rng: np.random.Generator, family: ObjectFamily, index: int) -> RandomObject:
    names = [m for m, _ in FAMILY_MATERIALS]
    p = np.array([w for _, w in FAMILY_MATERIALS])
    energy = _energy(rng, family)
    r_water = float(csda_range_mm(np.array([energy]), get_material("G4_WATER"))[0])
    wel = float(rng.uniform(family.wel_range_mm[0], min(family.wel_range_mm[1], family.max_wel_fraction * r_water)))
    n = int(rng.integers(1, family.max_layers + 1))
    mats = [names[i] for i in rng.choice(len(names), size=n, p=p / p.sum())]
    frac = rng.dirichlet(np.ones(n))
    # water-equivalent thickness of each layer, then its geometric thickness by the range ratio at the beam energy
    rsp = np.array([r_water / float(csda_range_mm(np.array([energy]), get_material(m))[0]) for m in mats])
    thick = wel * frac / rsp
    slabs = [Slab(m, float(t)) for m, t in zip(mats, np.maximum(thick, 0.2))]
    if n > 1 and rng.random() < family.air_gap_probability:  # an air gap between two layers
        gap = Slab("G4_AIR", float(rng.uniform(2.0, 40.0)))
        slabs.insert(int(rng.integers(1, n)), gap)
    total = sum(s.thickness_mm for s in slabs)
    cap = family.max_length_fraction * r_water
    if total > cap:  # too long for a segment: shrink every layer (the WEL with it)
        slabs = [Slab(s.material, s.thickness_mm * cap / total) for s in slabs]
        wel *= cap / total
    return RandomObject(Phantom(tuple(slabs), f"random-{index}"), energy, int(rng.integers(0, 2**62)), wel)


def random_objects(family: ObjectFamily) -> list[RandomObject]:
    """The ``family.n_objects`` objects of the family, in order."""
    rng = np.random.default_rng(family.seed)
    return [_one(rng, family, i) for i in range(family.n_objects)]
