"""The timed methods: each benchmark method name built into a :class:`ppnn.bench.config.BenchMethod`.

Registry estimators (:mod:`ppnn.reco.registry`) on the benchmark's planes, the shipped or a
random-init PPNN, the bf16 precision wrapper and PPNN+ (:mod:`ppnn.bench.plus_timing`).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from ppnn.bench.config import ALL_METHODS, BenchConfig, BenchMethod
from ppnn.bench.plus_timing import PLUS_METHODS, PlusBenchPredict, plus_context
from ppnn.core.errors import PPNNError
from ppnn.nn.modelio import LoadedModel, load_model
from ppnn.nn.shipped import SHIPPED_MODELS_DIR, select_shipped_model
from ppnn.reco.base import estimator_metadata
from ppnn.reco.registry import ESTIMATORS, make_estimator
from ppnn.sim.synthetic import synthetic_measurements

__all__ = [
    "BFloat16Autocast",
    "bench_method",
]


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
