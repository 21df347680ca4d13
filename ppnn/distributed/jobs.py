"""What a distributed job runs: validated, picklable specifications and their fingerprints.

* :class:`RecoSpec` - the estimator (method, model, MLP calibration, device) and
  the rows per estimator call;
* :class:`BinSpec` - the RMSE-per-depth accumulators: bootstrap groups, replicates,
  seed and interval;
* :class:`RecoJob` - a resolved reconstruct+bin job as a task receives it (the
  source header, the backend chosen for every worker, the fingerprint);
* :class:`SimJob` - a simulation cut into tasks of ``protons_per_task`` primaries
  (task ``i``: primaries ``i * protons_per_task`` onwards, each with its own random
  stream, so a task is reproducible alone).

Fingerprints (SHA-256 of canonical JSON) name the chunk files a job writes; a resumed
job reuses only files with its own fingerprint.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ppnn import __version__
from ppnn.core.errors import PPNNError
from ppnn.distributed.exact import INV_BITS, MAX_ROWS_PER_TASK, SQ_BITS
from ppnn.distributed.sources import SourceHeader, canonical_sha256
from ppnn.reco.registry import ESTIMATORS
from ppnn.sim.transport import SimulationConfig

__all__ = ["DEVICES", "RecoSpec", "BinSpec", "RecoJob", "SimJob", "KERNEL_PROTONS"]

#: ``--device`` values: ``auto`` uses CUDA when every worker's torch sees it
DEVICES: tuple[str, ...] = ("auto", "cpu", "cuda")
#: primaries per transport-kernel call inside a task (bounds a worker's memory: about
#: 2.4 kB per proton at 201 planes, so 120 MB, whatever the task size)
KERNEL_PROTONS = 50_000


def _int(name: str, v: Any, lo: int, hi: int | None = None) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo or (hi is not None and v > hi):
        rng = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
        raise PPNNError(f"{name}: expected an int {rng}, got {v!r}")
    return int(v)


@dataclass(frozen=True)
class RecoSpec:
    """The estimator step.

    Parameters
    ----------
    method : str
        A method of :data:`ppnn.reco.registry.ESTIMATORS` (default ``mlp-numba``).
    model : str or None
        PPNN model folder (``ppnn*`` methods); every worker must see this path.
    mlp_coeffs : str or None
        MLP coefficients JSON (else the registry's calibration policy).
    log_factor : bool
        MLP with Schulte's logarithmic factor.
    device : {"auto", "cpu", "cuda"}
        ``auto``: CUDA when every worker's torch sees a device and the method has a
        torch form (``slp``, ``mlp``, ``mlp-numba``, ``ppnn``), else the CPU.
    block_rows : int
        Tracks per estimator call inside a task (memory about ``block_rows * P * 16`` bytes).
    """

    method: str = "mlp-numba"
    model: str | None = None
    mlp_coeffs: str | None = None
    log_factor: bool = True
    device: str = "auto"
    block_rows: int = 32_768

    def __post_init__(self) -> None:
        if self.method not in ESTIMATORS:
            raise PPNNError(f"method: expected one of {', '.join(ESTIMATORS)}, got {self.method!r}")
        if self.device not in DEVICES:
            raise PPNNError(f"device: expected one of {', '.join(DEVICES)}, got {self.device!r}")
        object.__setattr__(self, "block_rows", _int("block_rows", self.block_rows, 1, MAX_ROWS_PER_TASK))
        for name in ("model", "mlp_coeffs"):
            v = getattr(self, name)
            if v is not None:
                object.__setattr__(self, name, str(v))


@dataclass(frozen=True)
class BinSpec:
    """RMSE-per-depth accumulators with a Poisson bootstrap over interleaved track groups.

    Parameters
    ----------
    n_groups : int >= 1
        Bootstrap groups G: a track with key k (its row or primary index) is in group
        ``k % G``; the weights are drawn per group (exactly the per-track Poisson
        bootstrap when N <= G).
    n_boot : int >= 0
        Replicates B (0: no interval).
    seed : int
        Seed of the weights (counter-based, recorded in the result).
    ci : float in (0, 1)
        Level of the percentile interval.
    """

    n_groups: int = 256
    n_boot: int = 64
    seed: int = 1
    ci: float = 0.95

    def __post_init__(self) -> None:
        object.__setattr__(self, "n_groups", _int("n_groups", self.n_groups, 1, 1 << 20))
        object.__setattr__(self, "n_boot", _int("n_boot", self.n_boot, 0, 100_000))
        object.__setattr__(self, "seed", _int("bootstrap seed", self.seed, 0, 2**63 - 1))
        ci = float(self.ci)
        if not 0.0 < ci < 1.0:
            raise PPNNError(f"ci: expected a level in (0, 1), got {self.ci!r}")
        object.__setattr__(self, "ci", ci)

    def to_json_dict(self) -> dict[str, Any]:
        """JSON-able description."""
        return {"n_groups": self.n_groups, "n_boot": self.n_boot, "seed": self.seed, "ci": self.ci,
                "weights": "Poisson(1) per (seed, group, replicate), SplitMix64 counter stream, capped at 12",
                "groups": "track with key k in group k % n_groups (key: row index, or primary index for simulated scans)"}


@dataclass(frozen=True, eq=False)
class RecoJob:
    """A resolved reconstruct+bin job (what each task gets).

    Attributes
    ----------
    reco : RecoSpec
    n_groups : int
    header : SourceHeader
        Planes, metadata and 1/(beta^2 p^2) of the tracks (the estimator is built from it
        on each worker, once per process).
    backend : str
        ``"cpu"`` or ``"cuda"`` (one backend for all workers).
    fingerprint : str
        SHA-256 naming the job's chunk files.
    """

    reco: RecoSpec
    n_groups: int
    header: SourceHeader
    backend: str
    fingerprint: str

    @staticmethod
    def make(reco: RecoSpec, n_groups: int, header: SourceHeader, backend: str, identity: dict[str, Any],
             estimator_meta: Any, rows_per_task: int) -> RecoJob:
        """Build the job and its fingerprint (input identity, estimator, grouping, plan, backend)."""
        fp = canonical_sha256({"stage": "reconstruct+bin", "source": identity, "reco": reco.__dict__,
                               "estimator": estimator_meta, "n_groups": n_groups, "backend": backend,
                               "rows_per_task": rows_per_task, "sq_bits": SQ_BITS, "version": __version__})
        return RecoJob(reco, n_groups, header, backend, fp)


@dataclass(frozen=True, eq=False)
class SimJob:
    """A simulation cut into tasks.

    Attributes
    ----------
    config : SimulationConfig
    protons_per_task : int
        Primaries per task (task ``i`` simulates ``i * protons_per_task`` onwards).
    store : str or None
        Folder of the chunk files (None: tracks are not kept, the fused scan).
    fingerprint : str
    """

    config: SimulationConfig
    protons_per_task: int
    store: str | None
    fingerprint: str

    @staticmethod
    def make(config: SimulationConfig, protons_per_task: int, store: str | None) -> SimJob:
        """Validate and fingerprint (the configuration and the cut)."""
        if not isinstance(config, SimulationConfig):
            raise PPNNError(f"simulation: expected a SimulationConfig, got {type(config).__name__}")
        ppt = _int("protons per task", protons_per_task, 1, MAX_ROWS_PER_TASK)
        fp = canonical_sha256({"stage": "simulate", "config": config.to_json_dict(), "protons_per_task": ppt,
                               "inv_bits": INV_BITS, "version": __version__})
        return SimJob(config, ppt, store, fp)

    @property
    def n_tasks(self) -> int:
        """Tasks of the job."""
        return -(-self.config.n_protons // self.protons_per_task)

    def task_range(self, index: int) -> tuple[int, int]:
        """Primaries ``(first, count)`` of task ``index``."""
        lo = index * self.protons_per_task
        return lo, min(self.protons_per_task, self.config.n_protons - lo)
