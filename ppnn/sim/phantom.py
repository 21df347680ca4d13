"""Slab phantoms: layers of materials along z, infinite laterally.

The beam enters at z = 0 (the entrance face); slab ``i`` spans
``[sum(thickness[:i]), sum(thickness[:i+1])]`` mm.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from ppnn.core.errors import PhysicsConfigError
from ppnn.physics.materials import get_material

__all__ = ["Slab", "Phantom", "water_phantom", "slab_phantom", "get_phantom", "PHANTOM_NAMES"]

PHANTOM_NAMES = ("water", "slab")


@dataclass(frozen=True)
class Slab:
    """One layer: a material name (see :data:`ppnn.physics.materials.MATERIALS`) and a thickness in mm (> 0)."""

    material: str
    thickness_mm: float

    def __post_init__(self) -> None:
        get_material(self.material)  # raises PhysicsConfigError for an unknown name
        try:
            t = float(self.thickness_mm)
        except (TypeError, ValueError):
            raise PhysicsConfigError(f"Slab.thickness_mm must be a number, got {self.thickness_mm!r}") from None
        if not (math.isfinite(t) and t > 0):
            raise PhysicsConfigError(
                f"Slab.thickness_mm must be > 0 mm, got {self.thickness_mm!r} (material {self.material})"
            )
        object.__setattr__(self, "thickness_mm", t)


@dataclass(frozen=True)
class Phantom:
    """A stack of slabs along +z.

    Parameters
    ----------
    slabs : tuple of Slab
        At least one; in beam order.
    name : str
        Label stored in track-set metadata.
    """

    slabs: tuple[Slab, ...]
    name: str = "custom"

    def __post_init__(self) -> None:
        slabs = tuple(self.slabs)
        if not slabs:
            raise PhysicsConfigError("Phantom.slabs must hold at least one Slab")
        for s in slabs:
            if not isinstance(s, Slab):
                raise PhysicsConfigError(f"Phantom.slabs must hold Slab objects, got {type(s).__name__}")
        object.__setattr__(self, "slabs", slabs)
        if not isinstance(self.name, str):
            raise PhysicsConfigError(f"Phantom.name must be a str, got {self.name!r}")

    @property
    def thickness_mm(self) -> float:
        """Total thickness, mm."""
        return float(sum(s.thickness_mm for s in self.slabs))

    @property
    def boundaries_mm(self) -> np.ndarray:
        """(n_slabs + 1,) slab faces, mm, from 0 to :attr:`thickness_mm`."""
        return np.concatenate([[0.0], np.cumsum([s.thickness_mm for s in self.slabs])])

    @property
    def material_names(self) -> tuple[str, ...]:
        """Distinct material names in order of first appearance."""
        return tuple(dict.fromkeys(s.material for s in self.slabs))

    def to_json_dict(self) -> dict:
        """``{"name": ..., "slabs": [{"material": ..., "thickness_mm": ...}, ...]}``."""
        return {
            "name": self.name,
            "slabs": [{"material": s.material, "thickness_mm": s.thickness_mm} for s in self.slabs],
        }

    @classmethod
    def from_json_dict(cls, d: Mapping) -> Phantom:
        """Inverse of :meth:`to_json_dict`; malformed input -> :class:`PhysicsConfigError`."""
        try:
            slabs = tuple(Slab(str(s["material"]), s["thickness_mm"]) for s in d["slabs"])
        except (KeyError, TypeError) as exc:
            raise PhysicsConfigError(f"phantom JSON must have 'slabs' with 'material' and 'thickness_mm': {exc}") from None
        return cls(slabs, str(d.get("name", "custom")))


def water_phantom(thickness_mm: float = 200.0) -> Phantom:
    """Homogeneous G4_WATER slab (the study's 200 mm water phantom by default)."""
    return Phantom((Slab("G4_WATER", thickness_mm),), "water")


def slab_phantom() -> Phantom:
    """The study's slab phantom: 2 cm water, 7 cm Skull, 2 cm cortical bone (ICRU 49), 7 cm Skull, 2 cm water."""
    return Phantom(
        (
            Slab("G4_WATER", 20.0),
            Slab("Skull", 70.0),
            Slab("BONE_CORTICAL_ICRU49", 20.0),
            Slab("Skull", 70.0),
            Slab("G4_WATER", 20.0),
        ),
        "slab",
    )


def get_phantom(name: str, *, thickness_mm: float | None = None) -> Phantom:
    """Preset by name: ``"water"`` (``thickness_mm``, default 200) or ``"slab"``."""
    if name == "water":
        return water_phantom(200.0 if thickness_mm is None else thickness_mm)
    if name == "slab":
        if thickness_mm is not None:
            raise PhysicsConfigError("thickness_mm applies only to the 'water' phantom, not 'slab'")
        return slab_phantom()
    raise PhysicsConfigError(f"unknown phantom {name!r}; known phantoms: {', '.join(PHANTOM_NAMES)}")
