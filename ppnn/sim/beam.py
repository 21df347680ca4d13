"""The beam: a mono-energetic proton pencil beam along +z from the centre of the entrance face."""

from __future__ import annotations

import math
from dataclasses import dataclass

from ppnn.core.errors import PhysicsConfigError

__all__ = ["Beam"]


@dataclass(frozen=True)
class Beam:
    """Mono-energetic proton pencil beam.

    Parameters
    ----------
    energy_MeV : float > 0
        Kinetic energy, MeV.
    spot_sigma_mm : float >= 0
        Gaussian sigma of x and y at the entrance face, mm (0: a point).
    divergence_sigma_rad : float >= 0
        Gaussian sigma of the projected angles atan(dx/dz), atan(dy/dz), rad.
    """

    energy_MeV: float
    spot_sigma_mm: float = 0.0
    divergence_sigma_rad: float = 0.0

    def __post_init__(self) -> None:
        for name, positive in (("energy_MeV", True), ("spot_sigma_mm", False), ("divergence_sigma_rad", False)):
            try:
                v = float(getattr(self, name))
            except (TypeError, ValueError):
                raise PhysicsConfigError(f"Beam.{name} must be a number, got {getattr(self, name)!r}") from None
            ok = math.isfinite(v) and (v > 0 if positive else v >= 0)
            if not ok:
                raise PhysicsConfigError(f"Beam.{name} must be {'> 0' if positive else '>= 0'}, got {v}")
            object.__setattr__(self, name, v)
        if self.divergence_sigma_rad > 0.5:
            raise PhysicsConfigError(f"Beam.divergence_sigma_rad must be <= 0.5 rad, got {self.divergence_sigma_rad}")

    def to_json_dict(self) -> dict:
        """JSON-able description."""
        return {
            "energy_MeV": self.energy_MeV,
            "spot_sigma_mm": self.spot_sigma_mm,
            "divergence_sigma_rad": self.divergence_sigma_rad,
        }
