"""Protons per second of the Monte Carlo simulator (:func:`ppnn.sim.transport.simulate`) on the benchmark's water geometry.
"""

from __future__ import annotations

from typing import Any

from ppnn.bench.config import BenchConfig
from ppnn.bench.timing import time_repeats
from ppnn.sim.phantom import water_phantom
from ppnn.sim.transport import SimulationConfig, simulate

__all__ = [
    "time_simulator",
]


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
