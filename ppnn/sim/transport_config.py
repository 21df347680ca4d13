"""What one simulation run is: :class:`SimulationConfig` (phantom, beam, physics, planes, seed) and the plane depths.

Lengths in mm, energies in MeV.  Invalid values raise :class:`ppnn.core.errors.PhysicsConfigError`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from ppnn.core.errors import PhysicsConfigError
from ppnn.sim.beam import Beam
from ppnn.sim.phantom import Phantom
from ppnn.sim.scanner import Scanner

__all__ = [
    "SimulationConfig",
    "plane_depths_mm",
]


@dataclass(frozen=True)
class SimulationConfig:
    """A simulation run.

    Parameters
    ----------
    phantom : Phantom
        Slabs along z.
    energy_MeV : float > 0
        Beam kinetic energy, MeV (at most 1000).
    physics : {"em", "full"}
        ``"em"``: electromagnetic only; ``"full"``: plus nuclear interactions.
    n_protons : int > 0
        Primaries to start.
    seed : int >= 0
        Seed of all random streams.
    plane_spacing_mm : float > 0
        Scoring-plane spacing, mm (planes at 0, d, 2d, ... and at the exit face).
    spot_sigma_mm, divergence_sigma_rad : float >= 0
        Beam spot and angular spread (Gaussian sigmas per projection).
    chunk_size : int > 0
        Protons per kernel call (bounds memory: about 2.4 kB per proton at 201 planes).
    scanner : Scanner or None
        Tracker planes, energy detector and beam shape (:mod:`ppnn.sim.scanner`); None or
        an ideal scanner: the study's set-up.  A scanner with a ``beam`` needs
        ``spot_sigma_mm = divergence_sigma_rad = 0`` here (the beam is given in one place).
    """

    phantom: Phantom
    energy_MeV: float
    physics: Literal["em", "full"] = "em"
    n_protons: int = 10_000
    seed: int = 1
    plane_spacing_mm: float = 1.0
    spot_sigma_mm: float = 0.0
    divergence_sigma_rad: float = 0.0
    chunk_size: int = 200_000
    scanner: Scanner | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.phantom, Phantom):
            raise PhysicsConfigError(f"SimulationConfig.phantom must be a Phantom, got {type(self.phantom).__name__}")
        beam = Beam(self.energy_MeV, self.spot_sigma_mm, self.divergence_sigma_rad)  # validates the beam fields
        if beam.energy_MeV > 1000.0:
            raise PhysicsConfigError(f"SimulationConfig.energy_MeV must be <= 1000 MeV, got {beam.energy_MeV}")
        object.__setattr__(self, "energy_MeV", beam.energy_MeV)
        object.__setattr__(self, "spot_sigma_mm", beam.spot_sigma_mm)
        object.__setattr__(self, "divergence_sigma_rad", beam.divergence_sigma_rad)
        if self.physics not in ("em", "full"):
            raise PhysicsConfigError(f"SimulationConfig.physics must be 'em' or 'full', got {self.physics!r}")
        for name in ("n_protons", "chunk_size"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v <= 0:
                raise PhysicsConfigError(f"SimulationConfig.{name} must be a positive int, got {v!r}")
            object.__setattr__(self, name, int(v))
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or not 0 <= self.seed < 2**63:
            raise PhysicsConfigError(f"SimulationConfig.seed must be an int in [0, 2^63), got {self.seed!r}")
        object.__setattr__(self, "seed", int(self.seed))
        try:
            d = float(self.plane_spacing_mm)
        except (TypeError, ValueError):
            raise PhysicsConfigError(f"SimulationConfig.plane_spacing_mm must be a number, got {self.plane_spacing_mm!r}") from None
        if not (math.isfinite(d) and d > 0):
            raise PhysicsConfigError(f"SimulationConfig.plane_spacing_mm must be > 0 mm, got {self.plane_spacing_mm!r}")
        object.__setattr__(self, "plane_spacing_mm", d)
        if self.phantom.thickness_mm / d > 100_000:
            raise PhysicsConfigError(f"SimulationConfig.plane_spacing_mm {d} gives more than 100000 planes")
        if self.scanner is not None:
            if not isinstance(self.scanner, Scanner):
                raise PhysicsConfigError(
                    f"SimulationConfig.scanner must be a Scanner or None, got {type(self.scanner).__name__}"
                )
            if self.scanner.beam is not None and (self.spot_sigma_mm > 0 or self.divergence_sigma_rad > 0):
                raise PhysicsConfigError(
                    f"SimulationConfig: scanner {self.scanner.name!r} defines the beam; "
                    "spot_sigma_mm and divergence_sigma_rad must be 0 (give the beam in one place)"
                )

    @property
    def scanner_active(self) -> bool:
        """True when a non-ideal scanner is simulated (measured fields are recorded)."""
        return self.scanner is not None and not self.scanner.is_ideal

    @property
    def beam(self) -> Beam:
        """The :class:`Beam` of this run."""
        return Beam(self.energy_MeV, self.spot_sigma_mm, self.divergence_sigma_rad)

    def to_json_dict(self) -> dict:
        """JSON-able description (stored in track-set metadata ``extra``)."""
        return {
            "phantom": self.phantom.to_json_dict(),
            "energy_MeV": self.energy_MeV,
            "physics": self.physics,
            "n_protons": self.n_protons,
            "seed": self.seed,
            "plane_spacing_mm": self.plane_spacing_mm,
            "spot_sigma_mm": self.spot_sigma_mm,
            "divergence_sigma_rad": self.divergence_sigma_rad,
            "chunk_size": self.chunk_size,
            **({} if self.scanner is None else {"scanner": self.scanner.to_json_dict()}),
        }


def plane_depths_mm(thickness_mm: float, spacing_mm: float) -> np.ndarray:
    """(P,) plane depths 0, d, 2d, ... with the exit face as the last plane, mm."""
    n = int(math.floor(thickness_mm / spacing_mm + 1e-9))
    z = np.arange(n + 1, dtype=np.float64) * spacing_mm
    if thickness_mm - z[-1] > 1e-9 * max(1.0, thickness_mm):
        z = np.append(z, thickness_mm)
    else:
        z[-1] = thickness_mm
    return z
