"""Default simulated data sets of the study and their cache.

``DEFAULT_DATASETS`` maps a name to a :class:`ppnn.sim.transport.SimulationConfig`
with a fixed seed (evaluation family: seeds 1001-1004).  Sizes are chosen so
that about 300 000 tracks reach the exit.  Training sets use a separate seed
family (:func:`training_config`), so a model is never evaluated on the
protons it was trained on.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from types import MappingProxyType

from ppnn.core.errors import PhysicsConfigError
from ppnn.sim.phantom import slab_phantom, water_phantom
from ppnn.sim.transport import SimulationConfig, simulate_to_file

__all__ = ["DEFAULT_DATASETS", "TRAINING_SEED_BASE", "training_config", "dataset_path", "ensure_dataset"]

#: evaluation data sets (name -> config); kept fractions: EM 100 %, full water ~83 %, slab ~74 %
DEFAULT_DATASETS: Mapping[str, SimulationConfig] = MappingProxyType(
    {
        "water200_em": SimulationConfig(water_phantom(200.0), 200.0, "em", 300_000, 1001),
        "water200_full": SimulationConfig(water_phantom(200.0), 200.0, "full", 360_000, 1002),
        "water230_full": SimulationConfig(water_phantom(200.0), 230.0, "full", 360_000, 1003),
        "slab230_full": SimulationConfig(slab_phantom(), 230.0, "full", 400_000, 1004),
    }
)

#: training seeds are TRAINING_SEED_BASE + seed (disjoint from the evaluation seeds)
TRAINING_SEED_BASE = 1 << 40


def training_config(name: str, n_protons: int, seed: int = 0) -> SimulationConfig:
    """The set-up of ``DEFAULT_DATASETS[name]`` with ``n_protons`` primaries and a training seed.

    The seed used is ``TRAINING_SEED_BASE + seed`` (``seed`` >= 0), never one of the evaluation seeds.
    """
    base = _get(name)
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < TRAINING_SEED_BASE:
        raise PhysicsConfigError(f"training seed must be an int in [0, 2^40), got {seed!r}")
    return dataclasses.replace(base, n_protons=n_protons, seed=TRAINING_SEED_BASE + seed)


def _get(name: str) -> SimulationConfig:
    try:
        return DEFAULT_DATASETS[name]
    except KeyError:
        raise PhysicsConfigError(f"unknown data set {name!r}; known: {', '.join(DEFAULT_DATASETS)}") from None


def dataset_path(name: str, data_dir: str | os.PathLike = "data/tracks") -> Path:
    """Cache path ``data_dir/<name>.h5`` of a default data set."""
    _get(name)
    return Path(data_dir) / f"{name}.h5"


def _matches(path: Path, config: SimulationConfig) -> bool:
    from ppnn.io.trackset import open_trackset

    try:
        with open_trackset(path) as r:
            m = r.meta
            return (
                m.seed == config.seed
                and m.protons_simulated == config.n_protons
                and m.physics == config.physics
                and abs(m.energy_MeV - config.energy_MeV) < 1e-9
                and m.phantom == config.phantom.to_json_dict()
            )
    except Exception:  # noqa: BLE001 - an unreadable cache file is regenerated
        return False


def ensure_dataset(
    name: str,
    data_dir: str | os.PathLike = "data/tracks",
    progress: bool | Callable[[int, int], None] | None = None,
) -> Path:
    """Path of the default data set ``name``, simulating it first if missing or stale (atomic write)."""
    config = _get(name)
    path = dataset_path(name, data_dir)
    if path.exists() and _matches(path, config):
        return path
    return simulate_to_file(config, path, progress=bool(progress) if not callable(progress) else progress)
