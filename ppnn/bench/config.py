"""What a benchmark run times: the method names, the study's figures, :class:`BenchConfig`, :class:`BenchMethod`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ppnn.bench.plus_timing import PLUS_METHODS
from ppnn.core import study
from ppnn.core.errors import PPNNError
from ppnn.reco.registry import ESTIMATORS

__all__ = [
    "STUDY_TIMES",
    "BENCH_ONLY",
    "ALL_METHODS",
    "DEFAULT_METHODS",
    "REFERENCE_METHOD",
    "BenchConfig",
    "BenchMethod",
]


#: The study's execution-time comparison (section "Execution time comparison"):
#: 1.6 M tracks, 10 repeats, CPU of an Azure Standard NC6 machine.
STUDY_TIMES: dict[str, Any] = {
    "n_tracks": study.TIMING_N_TRACKS,
    "ppnn_s": study.PPNN_TIME_s, "ppnn_err_s": study.PPNN_TIME_ERR_s,
    "mlp_optimised_s": study.MLP_OPTIMISED_TIME_s, "mlp_optimised_err_s": study.MLP_OPTIMISED_TIME_ERR_s,
    "machine": study.TIMING_MACHINE,
    "note": "MLP after McAllister et al. 2009 ported to numpy; PPNN in PyTorch",
}

#: bench-only wrappers around registry estimators (precision studies; never used for paths)
BENCH_ONLY: dict[str, str] = {
    "ppnn-bf16": "the registry's ppnn-torch run under torch.autocast(bfloat16): precision study only",
}

#: every method the harness times: the registry's one-projection estimators (ppnn.reco.registry),
#: the bench-only wrappers, and PPNN+ (both projections in; one projection's path and sigma
#: timed, ppnn.bench.plus_timing) in its fused default form and the torch reference
ALL_METHODS: dict[str, str] = {**{name: e.description for name, e in ESTIMATORS.items() if not e.both_projections},
                               **BENCH_ONLY, **PLUS_METHODS}

DEFAULT_METHODS: tuple[str, ...] = (
    "mlp", "mlp-reference", "slp", "csp", "ppnn", "ppnn-torch", "mlp-numba", "ppnn-pwl", "ppnn-bf16",
)

#: reference each method's paths are compared against (max |difference| in mm): the method a
#: fast variant reproduces (registry) and the network a precision study perturbs
REFERENCE_METHOD: dict[str, str] = {
    **{name: e.fast_variant_of for name, e in ESTIMATORS.items() if e.fast_variant_of},
    "ppnn-bf16": "ppnn-torch",
    "ppnn-plus": "ppnn-plus-torch",
}


@dataclass(frozen=True)
class BenchConfig:
    """What one benchmark run measures.

    Parameters
    ----------
    n_tracks : int
        Tracks N (one projection each).
    repeats : int
        Timed repeats per method (after one untimed warm-up call).
    methods : tuple of str
        Names from :data:`ALL_METHODS`.
    threads : int or None
        Threads for numba, torch and BLAS; None keeps the libraries' defaults.
    seed : int
        Seed of the synthetic measurements.
    energy_MeV, thickness_mm, plane_spacing_mm : float
        Geometry: planes ``z = 0, spacing, ..., thickness`` (mm) and beam energy (MeV).
    model_dir : str or None
        PPNN model; None: the shipped ``ppnn-water200-full`` (``ppnn/models``) if present, else a
        randomly initialised PPNN of the study's architecture (timing only: the cost
        of dense inference does not depend on the weights; ``ppnn-pwl`` does, see docs).
    simulator_protons : int
        Primaries for the simulator timing (0 skips it).
    simulator_physics : str
        ``"em"`` or ``"full"``.
    check_tracks : int
        Tracks on which each method's paths are compared with its reference.
    first_touch : bool
        Also time each fast method once into a fresh allocation (page faults).
    budget_s : float
        Time budget per method: a method whose warm-up call takes w seconds gets
        ``max(1, budget_s // w)`` repeats at most (the count is recorded).
    pwl_grid, pwl_subgrid : int
        Grid of ``ppnn-pwl`` (:class:`ppnn.reco.ppnn_pwl.PiecewiseLinearPPNN`).
    plus_model_dir : str or None
        PPNN+ model of the ``ppnn-plus*`` rows; None: the shipped PPNN+ for the energy and
        planes (``select_shipped_model(arch="ppnn-plus")``, full physics).
    compute_bound : bool
        With a ``ppnn-plus*`` row: measure the network's compute bound on these threads
        (:func:`ppnn.bench.plus_timing.compute_bound`).
    segments : bool
        Also time the segment estimators (:mod:`ppnn.bench.segment_timing`): every track on its own
        seeded random segment inside the planes.
    segment_min_mm : float
        Shortest segment (mm); the longest is the whole thickness.
    """

    n_tracks: int = 1_600_000
    repeats: int = 5
    methods: tuple[str, ...] = DEFAULT_METHODS
    threads: int | None = None
    seed: int = 20240601
    energy_MeV: float = 200.0
    thickness_mm: float = 200.0
    plane_spacing_mm: float = 1.0
    model_dir: str | None = None
    simulator_protons: int = 20_000
    simulator_physics: str = "full"
    check_tracks: int = 20_000
    first_touch: bool = True
    budget_s: float = 60.0
    pwl_grid: int = 256
    pwl_subgrid: int = 8
    plus_model_dir: str | None = None
    compute_bound: bool = True
    segments: bool = False
    segment_min_mm: float = 20.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "methods", tuple(self.methods))
        if int(self.n_tracks) < 1:
            raise PPNNError(f"BenchConfig.n_tracks: must be >= 1, got {self.n_tracks}")
        if int(self.repeats) < 1:
            raise PPNNError(f"BenchConfig.repeats: must be >= 1, got {self.repeats}")
        if self.threads is not None and int(self.threads) < 1:
            raise PPNNError(f"BenchConfig.threads: must be >= 1 or None, got {self.threads}")
        unknown = [m for m in self.methods if m not in ALL_METHODS]
        if unknown:
            raise PPNNError(f"BenchConfig.methods: unknown {unknown}; expected some of {list(ALL_METHODS)}")
        if not (self.thickness_mm > 0 and self.plane_spacing_mm > 0 and self.energy_MeV > 0):
            raise PPNNError("BenchConfig.thickness_mm, plane_spacing_mm, energy_MeV: must be > 0")
        if self.simulator_physics not in ("em", "full"):
            raise PPNNError(f"BenchConfig.simulator_physics: expected 'em' or 'full', got {self.simulator_physics!r}")
        if not 0 < self.segment_min_mm <= self.thickness_mm:
            raise PPNNError(f"BenchConfig.segment_min_mm: expected 0 < min <= thickness {self.thickness_mm:g} mm, "
                            f"got {self.segment_min_mm}")
        if int(self.simulator_protons) < 0 or int(self.check_tracks) < 1:
            raise PPNNError("BenchConfig.simulator_protons must be >= 0 and check_tracks >= 1")

    @property
    def z_mm(self) -> np.ndarray:
        """Plane depths (P,) in mm, entrance and exit included."""
        n = int(round(self.thickness_mm / self.plane_spacing_mm))
        return np.linspace(0.0, self.thickness_mm, n + 1)


@dataclass
class BenchMethod:
    """A timed callable ``predict(x_in, theta_in, x_out, theta_out, out=...)`` and its notes."""

    name: str
    predict: Callable[..., np.ndarray]
    info: dict[str, Any] = field(default_factory=dict)
    after: Callable[[], dict[str, Any]] | None = None  # extra figures after a call
