"""Data sets simulated with a scanner: evaluation configs and training configs.

Kept apart from :data:`ppnn.sim.datasets.DEFAULT_DATASETS` (which the app simulates on
a fresh clone): these sets are made on demand by ``scripts/train_scanner_ppnn.py``.
Seeds: evaluation 1005 and 1006 (after the default sets' 1001-1004); training
``TRAINING_SEED_BASE + 100 + seed`` (disjoint from every evaluation seed and from the
default training seeds ``TRAINING_SEED_BASE + seed`` for small seeds).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from types import MappingProxyType

from ppnn.core.errors import PhysicsConfigError
from ppnn.sim.datasets import TRAINING_SEED_BASE
from ppnn.sim.phantom import water_phantom
from ppnn.sim.scanner import load_scanner
from ppnn.sim.transport import SimulationConfig

__all__ = ["SCANNER_DATASETS", "SCANNER_TRAINING_SEED_OFFSET", "scanner_training_config"]

#: evaluation sets: 200 MeV, 200 mm water, full physics, 360 000 primaries (as water200_full)
SCANNER_DATASETS: Mapping[str, SimulationConfig] = MappingProxyType(
    {
        "water200_full_silicon-strip": SimulationConfig(water_phantom(200.0), 200.0, "full", 360_000, 1005,
                                                        scanner=load_scanner("silicon-strip")),
        "water200_full_thick-tracker": SimulationConfig(water_phantom(200.0), 200.0, "full", 360_000, 1006,
                                                        scanner=load_scanner("thick-tracker")),
    }
)
#: training seeds are TRAINING_SEED_BASE + SCANNER_TRAINING_SEED_OFFSET + seed
SCANNER_TRAINING_SEED_OFFSET = 100


def scanner_training_config(name: str, n_protons: int, seed: int = 0) -> SimulationConfig:
    """The set-up of ``SCANNER_DATASETS[name]`` with ``n_protons`` primaries and a training seed."""
    if name not in SCANNER_DATASETS:
        raise PhysicsConfigError(f"unknown scanner data set {name!r}; known: {', '.join(SCANNER_DATASETS)}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise PhysicsConfigError(f"training seed must be an int >= 0, got {seed!r}")
    return dataclasses.replace(SCANNER_DATASETS[name], n_protons=int(n_protons),
                               seed=TRAINING_SEED_BASE + SCANNER_TRAINING_SEED_OFFSET + seed)
