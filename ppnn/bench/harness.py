"""Benchmarks of every path estimator side by side against the memory bound.

One run times, on the same seeded synthetic entry/exit measurements of N tracks
(P = 201 planes: entrance, 199 interior points, exit), each estimator's
``predict(x_in, theta_in, x_out, theta_out, out=buffer)`` into the same
preallocated float32 (N, P) buffer, and the *memory bound*: the fastest way of
filling that buffer (numpy fill, ``np.copyto`` of a scalar, a numba parallel
fill).  Every estimator must write its output at least once, so
``ratio_to_memory_bound = median(method) / median(memory bound)`` is >= ~1.

Timings are of one projection (x with theta); a full track set is twice that
(x and y).  First touch (a fresh ``np.empty`` whose pages fault in while being
written) is timed separately from warm buffers.

Functions here are importable (the app's execution-time page and the report use
them); ``python -m ppnn bench`` is the command line (:mod:`ppnn.cli.bench_command`).

JSON schema written by :func:`run_benchmark` / :func:`write_json`::

    {"schema": "ppnn-bench/1", "n_tracks", "n_planes", "repeats", "threads",
     "cpu_model", "numpy_version", "torch_version", "numba_version", "blas": {...},
     "env": {"OPENBLAS_CORETYPE": ..., ...}, "seed", "input": {...spreads...},
     "memory_bound": {"min_s", "median_s", "max_s", "variant", "bytes", "GB_per_s",
                      "variants": {name: timing}, "regular_store": timing, "first_touch": timing},
     "methods": {name: {"min_s", "median_s", "max_s", "times_s", "ratio_to_memory_bound",
                        "ratio_to_regular_store_bound",
                        "tracks_per_s", "description", "reference", "max_abs_dev_mm",
                        "first_touch_s"?, "error"?, ...}},
     "simulator": {"protons_per_s", "n_protons", "tracks_kept", "physics", ...} | {"error"},
     "peak_rss": {name: {"peak_rss_MB", "floor_MB", "overhead_MB"}} (optional),
     "study": {...the study's figures...}}
"""

from __future__ import annotations

import ctypes
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numba
import numpy as np
from threadpoolctl import threadpool_info, threadpool_limits

from ppnn.core.errors import PPNNError
from ppnn.core.jsonable import to_jsonable
from ppnn.core.parallel import fill_parallel
from ppnn.core.resources import peak_rss_MB
from ppnn.io.atomic import write_json_atomic
from ppnn.nn.modelio import LoadedModel, load_model
from ppnn.nn.shipped import SHIPPED_MODELS_DIR, select_shipped_model
from ppnn.bench.plus_timing import PLUS_METHODS, PlusBenchPredict, compute_bound, plus_context
from ppnn.reco.base import estimator_metadata
from ppnn.reco.registry import ESTIMATORS, make_estimator
from ppnn.sim.phantom import water_phantom
from ppnn.sim.transport import SimulationConfig, simulate

# torch is imported only where a PPNN needs it (set_threads, the random-init model, the
# bf16 wrapper): it adds 184 MB resident and 4-5 s (measured), which would otherwise enter
# the peak-RSS subprocesses of the non-PPNN methods (measure_peak_rss).

__all__ = [
    "STUDY_TIMES",
    "ALL_METHODS",
    "DEFAULT_METHODS",
    "BenchConfig",
    "Timing",
    "BenchMethod",
    "synthetic_measurements",
    "time_repeats",
    "set_threads",
    "blas_info",
    "environment_info",
    "cpu_model",
    "memory_bound",
    "BENCH_ONLY",
    "bench_method",
    "run_benchmark",
    "format_table",
    "write_json",
    "peak_rss_MB",
    "measure_peak_rss",
]

#: The study's execution-time comparison (section "Execution time comparison"):
#: 1.6 M tracks, 10 repeats, CPU of an Azure Standard NC6 machine.
STUDY_TIMES: dict[str, Any] = {
    "n_tracks": 1_600_000,
    "ppnn_s": 0.47, "ppnn_err_s": 0.01,
    "mlp_optimised_s": 7.11, "mlp_optimised_err_s": 0.08,
    "machine": "Azure Standard NC6 (CPU)",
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
_REFERENCE: dict[str, str] = {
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
        PPNN model; None: ``data/models/ppnn-water200-full`` if present, else a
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
        if int(self.simulator_protons) < 0 or int(self.check_tracks) < 1:
            raise PPNNError("BenchConfig.simulator_protons must be >= 0 and check_tracks >= 1")

    @property
    def z_mm(self) -> np.ndarray:
        """Plane depths (P,) in mm, entrance and exit included."""
        n = int(round(self.thickness_mm / self.plane_spacing_mm))
        return np.linspace(0.0, self.thickness_mm, n + 1)


@dataclass(frozen=True)
class Timing:
    """Wall-clock seconds of repeated calls."""

    times_s: tuple[float, ...]

    @property
    def min_s(self) -> float:
        return min(self.times_s)

    @property
    def median_s(self) -> float:
        return float(statistics.median(self.times_s))

    @property
    def max_s(self) -> float:
        return max(self.times_s)

    def to_dict(self) -> dict[str, Any]:
        """``{"min_s", "median_s", "max_s", "times_s"}``."""
        return {"min_s": self.min_s, "median_s": self.median_s, "max_s": self.max_s,
                "times_s": list(self.times_s)}


@dataclass
class BenchMethod:
    """A timed callable ``predict(x_in, theta_in, x_out, theta_out, out=...)`` and its notes."""

    name: str
    predict: Callable[..., np.ndarray]
    info: dict[str, Any] = field(default_factory=dict)
    after: Callable[[], dict[str, Any]] | None = None  # extra figures after a call


# ----------------------------------------------------------------------------- inputs
def synthetic_measurements(n_tracks: int, *, seed: int, thickness_mm: float = 200.0,
                           field_half_width_mm: float = 50.0, divergence_rad: float = 0.002,
                           sigma_theta_rad: float = 0.0385, sigma_x_mm: float = 3.60,
                           correlation: float = 0.80) -> dict[str, np.ndarray]:
    """Seeded entry/exit measurements (N,) float32 with realistic spreads.

    Entry positions uniform over +-``field_half_width_mm``, entry angles normal
    (``divergence_rad``); the exit deviates from the straight projection by a
    correlated Gaussian pair (angle sigma 38.5 mrad, position sigma 3.60 mm,
    correlation 0.80: 200 MeV after 200 mm water, Schulte 2008 eq. 8 as in
    shared/physics/REFERENCE.md section 3).

    Returns ``{"x_in_mm", "theta_in_rad", "x_out_mm", "theta_out_rad"}``.
    """
    rng = np.random.default_rng(seed)
    n = int(n_tracks)
    x_in = rng.uniform(-field_half_width_mm, field_half_width_mm, n)
    th_in = rng.normal(0.0, divergence_rad, n)
    u = rng.standard_normal((2, n))
    dth = sigma_theta_rad * u[0]
    dx = sigma_x_mm * (correlation * u[0] + np.sqrt(1.0 - correlation**2) * u[1])
    return {
        "x_in_mm": x_in.astype(np.float32),
        "theta_in_rad": th_in.astype(np.float32),
        "x_out_mm": (x_in + thickness_mm * np.tan(th_in) + dx).astype(np.float32),
        "theta_out_rad": (th_in + dth).astype(np.float32),
    }


def _args(data: dict[str, np.ndarray], rows: slice | None = None) -> tuple[np.ndarray, ...]:
    keys = ("x_in_mm", "theta_in_rad", "x_out_mm", "theta_out_rad")
    return tuple(data[k] if rows is None else data[k][rows] for k in keys)


# ----------------------------------------------------------------------------- timing helpers
def time_repeats(fn: Callable[[], Any], repeats: int, *, warmup: int = 1,
                 budget_s: float | None = None) -> Timing:
    """Time ``fn()`` ``repeats`` times with ``time.perf_counter`` after ``warmup`` calls.

    ``budget_s``: if the (last) warm-up call took ``w`` seconds, at most
    ``max(1, budget_s // w)`` repeats are made (slow methods get fewer repeats;
    the count made is ``len(Timing.times_s)``).
    """
    w = 0.0
    for _ in range(warmup):
        t0 = time.perf_counter()
        fn()
        w = time.perf_counter() - t0
    if budget_s is not None and w > 0:
        repeats = max(1, min(repeats, int(budget_s // w)))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return Timing(tuple(times))


def set_threads(n: int | None) -> dict[str, Any]:
    """Set numba, torch and BLAS thread counts to ``n`` (None: leave). Returns what is in effect."""
    info: dict[str, Any] = {}
    if n is not None:
        numba.set_num_threads(min(int(n), numba.config.NUMBA_NUM_THREADS))
    info["numba"] = numba.get_num_threads()
    if "torch" in sys.modules or n is not None:
        import torch  # see the note at the top: only when a thread count is set or torch is in use

        if n is not None:
            torch.set_num_threads(int(n))
        info["torch"] = torch.get_num_threads()
    if n is not None:
        threadpool_limits(int(n))
        info["blas_via"] = "threadpoolctl"
    return info


def blas_info() -> dict[str, Any]:
    """numpy's BLAS libraries as threadpoolctl reports them."""
    return {"source": "threadpoolctl", "libraries": [
        {k: v for k, v in d.items() if k in ("internal_api", "version", "architecture",
                                              "num_threads", "threading_layer", "prefix")}
        for d in threadpool_info()]}


def cpu_model() -> str:
    """The CPU's ``model name`` from /proc/cpuinfo (platform.processor() elsewhere)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:  # pragma: no cover
        pass
    return platform.processor() or "unknown"


def environment_info() -> dict[str, Any]:
    """CPU, core count, library versions, BLAS kernel and thread-related environment."""
    import torch  # see the note at the top (the benchmark's own process, not the RSS children)

    info: dict[str, Any] = {
        "cpu_model": cpu_model(),
        "cpu_count": os.cpu_count(),
        "python_version": platform.python_version(),
        "numpy_version": np.__version__,
        "numba_version": numba.__version__,
        "blas": blas_info(),
        "env": {k: os.environ.get(k) for k in ("OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE",
                                                 "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS",
                                                 "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")},
        "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
    }
    info["torch_version"] = torch.__version__
    info["torch_cpu_capability"] = torch.backends.cpu.get_cpu_capability()
    return info


# ----------------------------------------------------------------------------- memory bound
def _libc_memset():
    try:
        fn = ctypes.CDLL(None).memset
    except (OSError, AttributeError):  # pragma: no cover - non-glibc platform
        return None
    fn.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_size_t]
    fn.restype = ctypes.c_void_p
    return fn


def _memset_threads(out: np.ndarray, threads: int) -> Callable[[], Any] | None:
    """Zero ``out`` with libc ``memset`` (non-temporal stores for large sizes) in
    ``threads`` slices; ctypes releases the GIL, so the slices run in parallel."""
    memset = _libc_memset()
    if memset is None or not out.flags.c_contiguous:
        return None
    base, nbytes = out.ctypes.data, out.nbytes
    step = (nbytes // threads) // 4096 * 4096
    parts = [(base + i * step, step if i < threads - 1 else nbytes - i * step) for i in range(threads)]
    if threads == 1:
        return lambda: memset(base, 0, nbytes)
    pool = ThreadPoolExecutor(threads)

    def run() -> None:
        list(pool.map(lambda a: memset(a[0], 0, a[1]), parts))

    return run


def _fill_variants(out: np.ndarray) -> dict[str, Callable[[], Any]]:
    """The ways of filling ``out`` whose fastest is the memory bound."""
    v: dict[str, Callable[[], Any]] = {
        "numpy-fill": lambda: out.__setitem__(Ellipsis, 0),
        "copyto-scalar": lambda: np.copyto(out, out.dtype.type(1.0)),
        "numba-parallel-fill": lambda: fill_parallel(out, 0.0),
    }
    for t in sorted({1, numba.get_num_threads()}):
        fn = _memset_threads(out, t)
        if fn is not None:
            v[f"libc-memset-{t}thread{'s' if t > 1 else ''}"] = fn
    return v


def _first_touch(shape: tuple[int, ...], dtype: Any, repeats: int) -> dict[str, Any]:
    """``np.empty`` + parallel fill of a fresh buffer (page faults included)."""
    def fresh() -> None:
        buf = np.empty(shape, dtype=dtype)
        fill_parallel(buf, 0.0)
        del buf

    d = time_repeats(fresh, repeats, warmup=0).to_dict()
    d["variant"] = "np.empty + numba-parallel-fill"
    return d


def memory_bound(out: np.ndarray, repeats: int, *, first_touch: bool = True) -> dict[str, Any]:
    """Time filling ``out`` (warm) by several means; the fastest median is the bound.

    Variants: ``numpy-fill`` (``out[...] = 0``), ``copyto-scalar``
    (``np.copyto(out, 1.0)``), ``numba-parallel-fill`` (all numba threads),
    ``libc-memset-*`` (glibc memset, streaming stores for large sizes; 1 and all threads).
    ``first_touch``: also ``np.empty`` + fill of a fresh buffer of the same shape
    (the page faults of a naive run).  (:func:`run_benchmark` times the same
    variants interleaved with the methods.)
    """
    timings = {name: time_repeats(fn, repeats) for name, fn in _fill_variants(out).items()}
    return _bound_summary(timings, out, repeats if first_touch else 0)


def _bound_summary(timings: dict[str, Timing], out: np.ndarray, first_touch_repeats: int) -> dict[str, Any]:
    """The bound (fastest median fill), every variant, the best ordinary-store fill and,
    with ``first_touch_repeats`` > 0, a fresh buffer's first touch."""
    best = min(timings, key=lambda k: timings[k].median_s)
    res: dict[str, Any] = dict(timings[best].to_dict())
    res.update({"variant": best, "bytes": int(out.nbytes), "GB_per_s": out.nbytes / timings[best].median_s / 1e9,
                "variants": {k: v.to_dict() for k, v in timings.items()}})
    regular = [k for k in timings if not k.startswith("libc-memset")]
    best_regular = min(regular, key=lambda k: timings[k].median_s)
    res["regular_store"] = {"variant": best_regular, **timings[best_regular].to_dict(),
                            "note": "fastest fill without streaming (non-temporal) stores: what a kernel "
                                    "writing with ordinary stores (numpy, numba, BLAS) can reach"}
    if first_touch_repeats > 0:
        res["first_touch"] = _first_touch(out.shape, out.dtype, max(1, min(first_touch_repeats, 3)))
    return res


# ----------------------------------------------------------------------------- methods
def _default_model_dir(cfg: BenchConfig) -> str | None:
    if cfg.model_dir is not None:
        return cfg.model_dir
    name = "ppnn-water230-full" if abs(cfg.energy_MeV - 230.0) < 1e-6 else "ppnn-water200-full"
    cand = SHIPPED_MODELS_DIR / name
    return str(cand) if (cand / "meta.json").exists() else None


def _bench_model(cfg: BenchConfig) -> tuple[LoadedModel, str]:
    """The configured (or shipped) model, else a random-init PPNN of the study's shape; and a label."""
    model_dir = _default_model_dir(cfg)
    if model_dir is not None:
        m = load_model(Path(model_dir), expect_z_mm=cfg.z_mm)
        return m, f"model {m.model_id}"
    import torch  # see the note at the top

    from ppnn.nn.network import PPNN, PPNNConfig  # imports torch

    gen = torch.Generator().manual_seed(cfg.seed)
    net = PPNN(PPNNConfig(n_outputs=cfg.z_mm.size - 2), generator=gen).eval()
    # spreads of the synthetic inputs as normalisation, so the grid covers the data
    net.set_normalisation(torch.tensor([0.0, 0.0]), torch.tensor([3.6, 0.0385]),
                          torch.zeros(cfg.z_mm.size - 2), torch.ones(cfg.z_mm.size - 2))
    loaded = LoadedModel.from_net(net, meta={"model_id": "random-init", "energy_MeV": cfg.energy_MeV,
                                        "architecture": {"features": list(net.config.features)}},
                         z_mm=cfg.z_mm, path=Path("."))
    return loaded, "random-init PPNN (no model found; timing only)"


class BFloat16Autocast:
    """Bench-only precision study (``ppnn-bf16``): a registry PPNN estimator run under
    ``torch.autocast("cpu", dtype=torch.bfloat16)``; its paths move by about 0.1 mm."""

    name = "ppnn-bf16"

    def __init__(self, estimator: Any) -> None:
        self.estimator = estimator
        self.z_mm = estimator.z_mm

    def predict(self, x_in_mm, theta_in_rad, x_out_mm, theta_out_rad, *, out=None) -> np.ndarray:
        """The wrapped estimator's ``predict`` with bfloat16 matrix products."""
        import torch  # see the note at the top

        with torch.autocast("cpu", dtype=torch.bfloat16):
            return self.estimator.predict(x_in_mm, theta_in_rad, x_out_mm, theta_out_rad, out=out)


def bench_method(name: str, cfg: BenchConfig, *, cache: dict | None = None) -> BenchMethod:
    """The timed callable for ``name``: the registry's estimator (or a bench-only wrapper of one).

    ``cache`` shares the loaded PPNN between the ``ppnn*`` methods.  Raises on a
    missing dependency or model.
    """
    if name not in ALL_METHODS:
        raise PPNNError(f"method {name!r}: not known to the benchmark (known: {', '.join(ALL_METHODS)})")
    cache = {} if cache is None else cache
    if name in PLUS_METHODS:
        return _plus_method(name, cfg, cache)
    info = ESTIMATORS.get(name, ESTIMATORS["ppnn-torch"])  # bench-only wrappers wrap the torch PPNN
    if not info.needs_model:
        est = make_estimator(name, cfg.z_mm, energy_MeV=cfg.energy_MeV)
        return BenchMethod(name, est.predict, {"metadata": estimator_metadata(est)})
    if "ppnn" not in cache:
        cache["ppnn"] = _bench_model(cfg)
    loaded, desc = cache["ppnn"]
    options = {"grid": cfg.pwl_grid, "subgrid": cfg.pwl_subgrid} if name == "ppnn-pwl" else {}
    t0 = time.perf_counter()
    est = make_estimator(info.name, cfg.z_mm, model=loaded, **options)
    entry: dict[str, Any] = {"model": desc, "build_s": time.perf_counter() - t0}
    if name == "ppnn-bf16":
        est = BFloat16Autocast(est)
        entry["note"] = "torch.autocast bfloat16 on CPU"
    if hasattr(est, "batch_size"):
        entry["batch_size"] = est.batch_size
    def grid_figures() -> dict[str, Any]:  # the piecewise form's regions and fallback fraction
        return {k: v for k, v in est.metadata().items() if k != "method"}

    return BenchMethod(name, est.predict, entry,
                       after=grid_figures if name == "ppnn-pwl" or hasattr(est, "n_regions") else None)


def _plus_model(cfg: BenchConfig) -> LoadedModel:
    """The configured PPNN+ model, else the shipped one for the energy and planes (full physics)."""
    path = cfg.plus_model_dir
    if path is None:
        path = select_shipped_model(energy_MeV=cfg.energy_MeV, z_mm=cfg.z_mm,
                                    phantom={"name": "water", "slabs": [{"material": "G4_WATER",
                                                                         "thickness_mm": cfg.thickness_mm}]},
                                    physics="full", arch="ppnn-plus")
    return load_model(Path(path), expect_z_mm=cfg.z_mm)


def _plus_method(name: str, cfg: BenchConfig, cache: dict) -> BenchMethod:
    """A ``ppnn-plus*`` row: the x projection's path and sigma with the y projection as context."""
    if "ppnn-plus" not in cache:
        cache["ppnn-plus"] = _plus_model(cfg)
        cache["plus-context"] = plus_context(cfg.n_tracks, seed=cfg.seed, thickness_mm=cfg.thickness_mm,
                                             synthetic=synthetic_measurements)
    loaded = cache["ppnn-plus"]
    t0 = time.perf_counter()
    est = make_estimator("ppnn-plus", cfg.z_mm, model=loaded, engine="torch" if name == "ppnn-plus-torch" else "fused",
                         num_threads=cfg.threads)
    entry: dict[str, Any] = {"model": f"model {loaded.model_id}", "build_s": time.perf_counter() - t0,
                             "engine": est.engine, "batch_size": est.batch_size,
                             "output": "x path (N, P) float32 and x sigma (N, P-2) float32; the y projection "
                                       "and the exit energy are inputs",
                             "output_bytes": int(cfg.n_tracks * (2 * cfg.z_mm.size - 2) * 4)}
    return BenchMethod(name, PlusBenchPredict(est, cache["plus-context"]), entry)


# ----------------------------------------------------------------------------- simulator
def time_simulator(cfg: BenchConfig, repeats: int) -> dict[str, Any]:
    """Protons per second of :func:`ppnn.sim.transport.simulate` (water, cfg geometry).

    One untimed warm-up with 2 % of the protons (JIT compilation) first.
    """
    def config(n: int) -> Any:
        return SimulationConfig(phantom=water_phantom(cfg.thickness_mm), energy_MeV=cfg.energy_MeV,
                                physics=cfg.simulator_physics, n_protons=n, seed=cfg.seed,
                                plane_spacing_mm=cfg.plane_spacing_mm)

    simulate(config(max(200, cfg.simulator_protons // 50)))
    kept: list[int] = []

    def run() -> None:
        kept.append(simulate(config(cfg.simulator_protons)).n_tracks)

    t = time_repeats(run, repeats, warmup=0)
    res = t.to_dict()
    res.update({"n_protons": cfg.simulator_protons, "tracks_kept": kept[-1], "physics": cfg.simulator_physics,
                "protons_per_s": cfg.simulator_protons / t.median_s,
                "energy_MeV": cfg.energy_MeV, "thickness_mm": cfg.thickness_mm})
    return res


# ----------------------------------------------------------------------------- main entry
def run_benchmark(cfg: BenchConfig, *, progress: Callable[[str], None] | None = None,
                  peak_rss: bool = False) -> dict[str, Any]:
    """Run the benchmark described by ``cfg``; returns the JSON-able result (schema above).

    ``progress(message)`` is called before each step.  Methods whose dependency
    or model is missing get ``{"error": message}`` instead of timings.
    ``peak_rss``: also run :func:`measure_peak_rss` (one subprocess per method).
    """
    say = progress or (lambda msg: None)
    threads = set_threads(cfg.threads)
    z = cfg.z_mm
    n, p = int(cfg.n_tracks), z.size
    say(f"inputs: {n} tracks x {p} planes (seed {cfg.seed})")
    data = synthetic_measurements(n, seed=cfg.seed, thickness_mm=cfg.thickness_mm)
    out = np.empty((n, p), dtype=np.float32)
    res: dict[str, Any] = {"schema": "ppnn-bench/1", "n_tracks": n, "n_planes": p,
                           "n_interior_points": p - 2, "repeats": cfg.repeats,
                           "config": to_jsonable(asdict(cfg)), "seed": cfg.seed,
                           "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                           "output": "float32 (N, P) preallocated, one projection (x, theta)",
                           "input": {"x_in": "uniform +-50 mm", "theta_in_sigma_rad": 0.002,
                                     "exit_sigma_x_mm": 3.60, "exit_sigma_theta_rad": 0.0385,
                                     "correlation": 0.80}}
    res.update(environment_info())
    res["threads"] = cfg.threads if cfg.threads is not None else threads.get("numba")
    res["threads_in_effect"] = threads
    out[...] = 0  # first touch outside every timing
    m_check = min(n, cfg.check_tracks)
    check_out: dict[str, np.ndarray] = {}
    cache: dict[str, Any] = {}
    methods: dict[str, Any] = {}
    built: dict[str, BenchMethod] = {}
    quota: dict[str, int] = {}
    times: dict[str, list[float]] = {}
    fills = _fill_variants(out)
    for name in cfg.methods:
        say(f"build + warm-up {name}")
        entry: dict[str, Any] = {"description": ALL_METHODS[name]}
        methods[name] = entry
        try:
            bm = bench_method(name, cfg, cache=cache)
            entry.update(bm.info)
            t0 = time.perf_counter()
            bm.predict(*_args(data), out=out)
            w = time.perf_counter() - t0
            entry["warmup_s"] = w
            built[name] = bm
            quota[name] = max(1, min(cfg.repeats, int(cfg.budget_s // w))) if w > 0 else cfg.repeats
            times[name] = []
        except Exception as exc:  # noqa: BLE001 - a missing part must not stop the others
            entry["error"] = f"{type(exc).__name__}: {exc}"
    for fn in fills.values():
        fn()  # warm-up
    fill_times: dict[str, list[float]] = {k: [] for k in fills}
    # round robin: every repeat times the fills and each method once, so that load
    # from other processes is shared alike by the bound and the methods
    for r in range(cfg.repeats):
        say(f"round {r + 1}/{cfg.repeats}")
        for k, fn in fills.items():
            t0 = time.perf_counter()
            fn()
            fill_times[k].append(time.perf_counter() - t0)
        for name, bm in built.items():
            if len(times[name]) >= quota[name]:
                continue
            try:
                t0 = time.perf_counter()
                bm.predict(*_args(data), out=out)
                times[name].append(time.perf_counter() - t0)
            except Exception as exc:  # noqa: BLE001
                methods[name]["error"] = f"{type(exc).__name__}: {exc}"
    mb = _bound_summary({k: Timing(tuple(v)) for k, v in fill_times.items()}, out,
                        cfg.repeats if cfg.first_touch else 0)
    mb["definition"] = "fastest median among the fill variants, timed in the same rounds as the methods"
    res["memory_bound"] = mb
    bound = mb["median_s"]
    for name, bm in built.items():
        entry = methods[name]
        if "error" in entry or not times[name]:
            continue
        t = Timing(tuple(times[name]))
        entry.update(t.to_dict())
        entry["repeats"] = len(t.times_s)
        entry["ratio_to_memory_bound"] = t.median_s / bound
        entry["ratio_to_regular_store_bound"] = t.median_s / mb["regular_store"]["median_s"]
        entry["tracks_per_s"] = n / t.median_s
        try:
            if bm.after is not None:
                entry.update(to_jsonable(bm.after()))
            rows = slice(0, m_check)
            check_out[name] = np.array(bm.predict(*_args(data, rows), out=None), dtype=np.float64)
            if cfg.first_touch and name in ("mlp", "mlp-numba", "ppnn-pwl"):
                entry["first_touch_s"] = time_repeats(lambda: bm.predict(*_args(data)), 1, warmup=0).min_s
        except Exception as exc:  # noqa: BLE001
            entry["error"] = f"{type(exc).__name__}: {exc}"
    del out
    for name, entry in methods.items():
        ref = _REFERENCE.get(name)
        if ref is None or name not in check_out:
            continue
        entry["reference"] = ref
        if ref in check_out:
            entry["max_abs_dev_mm"] = float(np.max(np.abs(check_out[name] - check_out[ref])))
            entry["check_tracks"] = m_check
    res["methods"] = methods
    if "ppnn-plus" in cache:
        say("PPNN+: compute bound")
        res["ppnn_plus"] = _plus_summary(cfg, cache["ppnn-plus"], methods, mb, res["threads"])
    if cfg.simulator_protons > 0:
        say(f"simulator ({cfg.simulator_protons} protons, {cfg.simulator_physics})")
        try:
            res["simulator"] = time_simulator(cfg, max(1, min(cfg.repeats, 3)))
        except Exception as exc:  # noqa: BLE001
            res["simulator"] = {"error": f"{type(exc).__name__}: {exc}"}
    if peak_rss:
        say("peak RSS, one subprocess per method")
        res["peak_rss"] = measure_peak_rss(cfg)
    res["study"] = STUDY_TIMES
    res["load_average_end"] = list(os.getloadavg()) if hasattr(os, "getloadavg") else None
    res["finished_utc"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    return res


def _plus_summary(cfg: BenchConfig, loaded: LoadedModel, methods: dict, mb: dict, threads: Any) -> dict[str, Any]:
    """The PPNN+ goal of issue 12: inference time vs 10x the memory bound, next to the compute bound."""
    bound = mb["median_s"]
    out: dict[str, Any] = {"memory_bound_s": bound, "goal_s": 10 * bound,
                           "goal": "inference on N tracks at most 10x the memory bound (one projection's "
                                   "(N, P) float32 output), exact to 1e-5 mm against the torch reference"}
    for name in PLUS_METHODS:
        e = methods.get(name, {})
        if "median_s" in e:
            out[f"{name}_s"] = e["median_s"]
            out[f"{name}_ratio_to_memory_bound"] = e["median_s"] / bound
    if cfg.compute_bound:
        n_threads = int(threads) if threads else 1
        cb = compute_bound(loaded.net, cfg.n_tracks, n_threads)
        out["compute"] = cb
        out["compute_bound_ratio_to_memory_bound"] = cb["compute_bound_s"] / bound
        out["compute_bound_paths_only_ratio_to_memory_bound"] = cb["compute_bound_paths_only_s"] / bound
        out["goal_reachable"] = bool(cb["compute_bound_s"] <= 10 * bound)
        if "ppnn-plus_s" in out:
            out["ppnn-plus_ratio_to_compute_bound"] = out["ppnn-plus_s"] / cb["compute_bound_s"]
    if "max_abs_dev_mm" in methods.get("ppnn-plus", {}):
        out["max_abs_dev_mm_vs_torch"] = methods["ppnn-plus"]["max_abs_dev_mm"]
    return out


def format_table(res: dict[str, Any]) -> str:
    """Printable table: memory bound, each method's times and ratio to the bound."""
    mb = res["memory_bound"]
    lines = [
        f"CPU {res.get('cpu_model')}, threads {res.get('threads')}, N = {res['n_tracks']} tracks x "
        f"{res['n_planes']} planes float32 ({mb['bytes'] / 1e9:.2f} GB), repeats {res['repeats']}",
        f"{'method':<16}{'min s':>9}{'median s':>10}{'max s':>9}{'x bound':>9}{'x reg.':>8}{'Mtracks/s':>11}"
        f"{'max dev mm':>12}{'peak RSS MB':>13}",
    ]
    rss = res.get("peak_rss", {})

    def rss_of(name: str) -> str:
        r = rss.get(name, {})
        return f"{r['peak_rss_MB']:.0f}" if "peak_rss_MB" in r else "-"

    reg = mb.get("regular_store", mb)
    lines.append(f"{'memory bound':<16}{mb['min_s']:>9.4f}{mb['median_s']:>10.4f}{mb['max_s']:>9.4f}"
                 f"{1.0:>9.2f}{mb['median_s'] / reg['median_s']:>8.2f}{res['n_tracks'] / mb['median_s'] / 1e6:>11.1f}"
                 f"{'':>12}{rss_of('floor'):>13}   ({mb['variant']}, {mb['GB_per_s']:.1f} GB/s)")
    if "regular_store" in mb:
        lines.append(f"{'  regular store':<16}{reg['min_s']:>9.4f}{reg['median_s']:>10.4f}{reg['max_s']:>9.4f}"
                     f"{reg['median_s'] / mb['median_s']:>9.2f}{1.0:>8.2f}   ({reg['variant']})")
    if "first_touch" in mb:
        ft = mb["first_touch"]
        lines.append(f"{'  first touch':<16}{ft['min_s']:>9.4f}{ft['median_s']:>10.4f}{ft['max_s']:>9.4f}"
                     f"{ft['median_s'] / mb['median_s']:>9.2f}")
    for name, e in res["methods"].items():
        if "error" in e:
            lines.append(f"{name:<16}  n/a: {e['error'][:90]}")
            continue
        dev = f"{e['max_abs_dev_mm']:.2e}" if "max_abs_dev_mm" in e else "-"
        lines.append(f"{name:<16}{e['min_s']:>9.4f}{e['median_s']:>10.4f}{e['max_s']:>9.4f}"
                     f"{e['ratio_to_memory_bound']:>9.2f}{e.get('ratio_to_regular_store_bound', float('nan')):>8.2f}"
                     f"{e['tracks_per_s'] / 1e6:>11.2f}{dev:>12}{rss_of(name):>13}")
    sim = res.get("simulator")
    if sim:
        if "error" in sim:
            lines.append(f"simulator: n/a: {sim['error'][:100]}")
        else:
            lines.append(f"simulator ({sim['physics']}, {sim['n_protons']} protons): median {sim['median_s']:.2f} s, "
                         f"{sim['protons_per_s']:.0f} protons/s")
    ms = res["methods"]
    if all(k in ms and "median_s" in ms[k] for k in ("mlp", "mlp-reference")):
        lines.append(f"mlp-reference / mlp = {ms['mlp-reference']['median_s'] / ms['mlp']['median_s']:.1f}x")
    if all(k in ms and "median_s" in ms[k] for k in ("mlp-numba", "mlp-reference")):
        lines.append(f"mlp-reference / mlp-numba = "
                     f"{ms['mlp-reference']['median_s'] / ms['mlp-numba']['median_s']:.1f}x")
    pp = res.get("ppnn_plus")
    if pp and "compute" in pp:
        c = pp["compute"]
        got = f"ppnn-plus {pp['ppnn-plus_s']:.3f} s = {pp['ppnn-plus_ratio_to_memory_bound']:.1f}x the bound; " \
            if "ppnn-plus_s" in pp else ""
        lines.append(f"PPNN+: {got}goal 10x = {pp['goal_s']:.3f} s; compute bound {c['compute_bound_s']:.3f} s "
                     f"= {pp['compute_bound_ratio_to_memory_bound']:.1f}x ({c['flops_per_path']} FLOP/path, "
                     f"{max(c['gemm_rate_network_GFLOP_s'], c['gemm_rate_square_GFLOP_s']):.1f} GFLOP/s on "
                     f"{c['threads']} threads)")
    st = res.get("study", STUDY_TIMES)
    lines.append(f"study ({st['machine']}, 1.6 M tracks): PPNN {st['ppnn_s']} s, optimised MLP "
                 f"{st['mlp_optimised_s']} s")
    return "\n".join(lines)


def write_json(res: dict[str, Any], path: str | os.PathLike) -> Path:
    """Write ``res`` as JSON atomically (:func:`ppnn.io.atomic.write_json_atomic`)."""
    return write_json_atomic(path, to_jsonable(res), indent=2)


# ----------------------------------------------------------------------------- peak RSS
def _rss_child(spec_json: str) -> None:
    """Subprocess body: build inputs + output, record the floor, predict once, print peaks."""
    spec = json.loads(spec_json)
    cfg = BenchConfig(**{**spec["config"], "methods": tuple(spec["config"]["methods"])})
    name = spec["method"]
    set_threads(cfg.threads)
    bm = bench_method(name, cfg) if name != "floor" else None
    data = synthetic_measurements(cfg.n_tracks, seed=cfg.seed, thickness_mm=cfg.thickness_mm)
    out = np.empty((cfg.n_tracks, cfg.z_mm.size), dtype=np.float32)
    out[...] = 0
    floor = peak_rss_MB()
    if bm is not None:
        bm.predict(*_args(data), out=out)
    peak = peak_rss_MB()
    print(json.dumps({"floor": floor, "peak": peak}))


def measure_peak_rss(cfg: BenchConfig, methods: Sequence[str] | None = None,
                     timeout_s: float = 900.0) -> dict[str, Any]:
    """Peak RSS (MB) of one ``predict`` on ``cfg.n_tracks`` tracks, each method in a fresh process.

    ``floor`` is a process holding only the inputs and the (touched) output buffer;
    each method's ``floor_MB`` is its own process's high-water mark just before
    ``predict`` (libraries, model and buffers loaded), ``overhead_MB`` = peak - floor.
    """
    names = ["floor", *(methods if methods is not None else cfg.methods)]
    spec_cfg = to_jsonable(asdict(cfg))
    env = dict(os.environ)
    res: dict[str, Any] = {}
    for name in names:
        spec = json.dumps({"config": spec_cfg, "method": name})
        code = "import sys, ppnn.bench.harness as b; b._rss_child(sys.argv[1])"
        try:
            proc = subprocess.run([sys.executable, "-c", code, spec], capture_output=True, text=True,
                                  timeout=timeout_s, env=env)
        except subprocess.TimeoutExpired:
            res[name] = {"error": f"timed out after {timeout_s} s"}
            continue
        if proc.returncode != 0:
            res[name] = {"error": (proc.stderr.strip().splitlines() or ["failed"])[-1][:300]}
            continue
        d = json.loads(proc.stdout.strip().splitlines()[-1])
        peak = d["peak"].get("VmHWM_MB", d["peak"]["ru_maxrss_MB"])
        floor = d["floor"].get("VmHWM_MB", d["floor"]["ru_maxrss_MB"])
        # VmHWM: ru_maxrss of a fork+exec child can carry the parent's high-water mark
        res[name] = {"peak_rss_MB": peak, "floor_MB": floor, "overhead_MB": peak - floor}
    res["note"] = (f"{cfg.n_tracks} tracks, one projection, float32 output "
                   f"{cfg.n_tracks * cfg.z_mm.size * 4 / 1e6:.0f} MB; fresh process per method")
    return res
