"""Default simulated data sets of the study and their cache.

``DEFAULT_DATASETS`` maps a name to a :class:`ppnn.sim.transport.SimulationConfig`
with a fixed seed (evaluation family: seeds 1001-1004).  Sizes are chosen so
that about 300 000 tracks reach the exit.  Training sets use a separate seed
family (:func:`training_config`), so a model is never evaluated on the
protons it was trained on.

A cached file is reused only when it was simulated with the same configuration
*and* the same physics: :func:`physics_fingerprint` (a hash of the physics code,
the transport kernel and the tables) is recorded in the file's ``extra`` metadata,
so a physics fix regenerates the cached sets.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import os
from collections.abc import Mapping
from pathlib import Path
from types import MappingProxyType

from ppnn.core.errors import PhysicsConfigError, PPNNError
from ppnn.core.progress import Progress
from ppnn.io.trackset import open_trackset
from ppnn.sim.phantom import slab_phantom, water_phantom
from ppnn.sim.transport import SimulationConfig, simulate_to_file

__all__ = [
    "DEFAULT_DATASETS",
    "PHYSICS_SOURCES",
    "TRAINING_SEED_BASE",
    "dataset_config",
    "dataset_is_current",
    "dataset_path",
    "ensure_dataset",
    "physics_fingerprint",
    "training_config",
]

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


#: the package's root folder (``ppnn/``)
_PACKAGE = Path(__file__).resolve().parents[1]

#: what the physics of a simulated track set depends on, relative to ``ppnn/`` (globs):
#: the physics code (materials, stopping powers, scattering, nuclear model and its
#: parameters), the transport (kernel and driver) and the tables (PSTAR)
PHYSICS_SOURCES: tuple[str, ...] = ("physics/*.py", "physics/data/*", "sim/_kernel.py", "sim/kernel_random.py",
                                    "sim/kernel_step.py", "sim/scanner_kernel.py", "sim/transport*.py")


@functools.cache
def physics_fingerprint() -> str:
    """SHA-256 (first 16 hex digits) of the files of :data:`PHYSICS_SOURCES`.

    Names (relative to ``ppnn/``) and contents enter the hash, in sorted order, so
    any change of the physics code or its tables changes the fingerprint. Computed
    once per process (the code that runs is the code that was imported).
    """
    h = hashlib.sha256()
    files = sorted({f for pattern in PHYSICS_SOURCES for f in _PACKAGE.glob(pattern)
                    if f.is_file() and "__pycache__" not in f.parts})
    if not files:
        raise PPNNError(f"physics_fingerprint: no physics sources under {_PACKAGE}")
    for f in files:
        h.update(f.relative_to(_PACKAGE).as_posix().encode() + b"\0")
        h.update(f.read_bytes() + b"\0")
    return h.hexdigest()[:16]


def dataset_config(name: str, n_protons: int | None = None) -> SimulationConfig:
    """The configuration of default data set ``name`` (with ``n_protons`` primaries if given)."""
    config = _get(name)
    return config if n_protons is None else dataclasses.replace(config, n_protons=int(n_protons))


def dataset_path(name: str, data_dir: str | os.PathLike = "data/tracks", n_protons: int | None = None) -> Path:
    """Cache path of a default data set: ``data_dir/<name>.h5``, or ``<name>-n<N>.h5``
    for a smaller simulation of the same set-up with ``n_protons`` primaries."""
    _get(name)
    return Path(data_dir) / (f"{name}.h5" if n_protons is None else f"{name}-n{int(n_protons)}.h5")


def dataset_is_current(path: str | os.PathLike, config: SimulationConfig) -> bool:
    """Whether ``path`` holds a simulation of ``config`` made with today's physics.

    Compares the seed, primaries, physics list, energy and phantom recorded in the
    file's attributes with ``config``, and its recorded ``physics_fingerprint``
    with :func:`physics_fingerprint`. A missing or unreadable file is not current.
    """
    try:
        with open_trackset(path) as r:
            m = r.meta
    except (PPNNError, OSError):  # missing, truncated or not a track set: regenerated
        return False
    return (
        m.seed == config.seed
        and m.protons_simulated == config.n_protons
        and m.physics == config.physics
        and abs(m.energy_MeV - config.energy_MeV) < 1e-9
        and m.phantom == config.phantom.to_json_dict()
        and m.extra.get("physics_fingerprint") == physics_fingerprint()
    )


def ensure_dataset(
    name: str,
    data_dir: str | os.PathLike = "data/tracks",
    progress: Progress | None = None,
    *,
    n_protons: int | None = None,
) -> Path:
    """Path of the default data set ``name``, simulating it first if missing or stale (atomic write).

    Stale: another configuration, or another :func:`physics_fingerprint`. With
    ``n_protons`` the same set-up and seed is simulated with that many primaries into
    ``<name>-n<N>.h5`` (tests, quick reports).
    """
    config = dataset_config(name, n_protons)
    path = dataset_path(name, data_dir, n_protons)
    if dataset_is_current(path, config):
        return path
    return simulate_to_file(config, path, progress=bool(progress) if not callable(progress) else progress,
                            extra={"physics_fingerprint": physics_fingerprint()})
