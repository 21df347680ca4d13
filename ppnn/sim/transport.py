"""Condensed-history Monte Carlo of protons through slab phantoms (the study's set-up).

A mono-energetic pencil beam enters at z = 0 along +z; each proton is
transported in 3-D (continuous Bethe energy loss with Bohr straggling,
Gottschalk differential-Moliere multiple scattering with a Rutherford tail,
and in ``physics="full"`` the nuclear stage of :mod:`ppnn.physics.nuclear`) by the
numba kernel :func:`ppnn.sim._kernel.transport_kernel`.  Steps never cross a
scoring plane or a slab face.  Only protons that reach the exit plane are
kept, as in the study.  See ``docs/simulator.md``.

Determinism: proton ``i`` (global index over the run) draws from its own
random stream seeded by ``(seed, i)``, so the output does not depend on the
number of threads or on ``chunk_size``.

A :class:`ppnn.sim.scanner.Scanner` (``SimulationConfig.scanner``) adds the beam
shape, tracker planes and an energy detector around the phantom, with their own
random streams: the scanner ``ideal`` (or none) runs exactly the study's set-up and
gives the same tracks bit for bit.  A non-ideal scanner adds the measured fields
(:data:`MEASURED_FIELDS`) to the output; see ``docs/scanner.md``.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ppnn import __version__
from ppnn.core.progress import Progress
from ppnn.sim.beam import Beam
from ppnn.core.errors import PhysicsConfigError
from ppnn.physics.materials import Material, get_material
from ppnn.sim.phantom import Phantom
from ppnn.sim.scanner import BEAM_KINDS, Scanner, TRACKER_MATERIALS, energy_before_MeV, extrapolate_to_surface, scanner_material
from ppnn.physics.scattering import ES_MeV, K_TAIL, scattering_power_rad2_per_mm, tail_r2_over_hbarc2_per_MeV2, tail_rate_per_mm
from ppnn.physics.stopping import PROTON_MASS_MeV, bohr_kappa_MeV2_per_mm, stopping_power_MeV_per_mm

__all__ = [
    "SimulationConfig",
    "KernelTables",
    "build_kernel_tables",
    "plane_depths_mm",
    "simulate",
    "simulate_to_file",
    "run_chunk",
    "MEASURED_FIELDS",
    "HIT_FIELDS",
    "KERNEL_OUTPUTS",
    "kernel_outputs",
    "physics_args",
    "run_split",
]

_N_GRID = 2048  # ln E grid points of the kernel tables
_E_GRID_MIN_MeV = 0.5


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


@dataclass(frozen=True)
class KernelTables:
    """Everything the kernel needs, as numpy arrays (see :mod:`ppnn.sim._kernel`)."""

    z_mm: np.ndarray  # (P,) planes
    stop_z: np.ndarray  # (n_stops,) step stops: planes after 0 and slab faces
    stop_plane: np.ndarray  # (n_stops,) int64 plane index or -1
    stop_mat: np.ndarray  # (n_stops,) int64 material index of the interval ending at the stop
    ln_e0: float
    inv_dln_e: float
    stab: np.ndarray  # (n_mat, K, 6) per-step quantities (see ppnn.sim._kernel)
    etab: np.ndarray  # (n_mat, K, 4) discrete-event cross sections, 1/mm
    tail_r2: np.ndarray  # (n_mat,) <r^2>/(hbar c)^2, MeV^-2
    tail_k: float  # theta_c * pv = K_TAIL * E_s, MeV
    use_nuclear: bool
    nuc: dict = field(default_factory=dict)
    materials: tuple[Material, ...] = ()
    scan: dict = field(default_factory=dict)  # scanner stages (see _scanner_tables); empty: none


def _dummy_nuclear(n_mat: int) -> dict:
    return {
        "energy_grid_MeV": np.array([1.0, 1000.0]),
        "nonel_p_prob": np.zeros(2),
        "nonel_eps_icdf": np.zeros((2, 2)),
        "nonel_eps_edges": np.array([0.0, 1.0]),
        "nonel_theta_icdf_rad": np.zeros((2, 1, 2)),
        "el_theta_icdf_rad": np.zeros((2, 2)),
        "el_target_mass_MeV": np.ones(n_mat),
    }


def _nuclear_tables(materials: tuple[Material, ...], grid_MeV: np.ndarray) -> tuple[np.ndarray, dict]:
    """(n_mat, K, 3) macroscopic nonel/el/pp cross sections on ``grid_MeV`` and the sampling arrays."""
    try:
        from ppnn.physics.nuclear import build_nuclear_tables
    except ImportError as exc:  # pragma: no cover - nuclear.py is part of the package
        raise PhysicsConfigError(f"physics='full' needs ppnn.physics.nuclear, which failed to import: {exc}") from None
    nt = build_nuclear_tables(materials)
    g = np.asarray(nt.energy_grid_MeV, dtype=np.float64)
    lg = np.log(g)
    sig = np.empty((len(materials), grid_MeV.size, 3))
    for q, name in enumerate(("macro_nonel_per_mm", "macro_el_per_mm", "macro_pp_per_mm")):
        a = np.asarray(getattr(nt, name), dtype=np.float64)
        for m in range(len(materials)):
            sig[m, :, q] = np.interp(np.log(grid_MeV), lg, a[m])
    arrays = {
        "energy_grid_MeV": np.ascontiguousarray(g),
        "nonel_p_prob": np.ascontiguousarray(nt.nonel_p_prob, dtype=np.float64),
        "nonel_eps_icdf": np.ascontiguousarray(nt.nonel_eps_icdf, dtype=np.float64),
        "nonel_eps_edges": np.ascontiguousarray(nt.nonel_eps_edges, dtype=np.float64),
        "nonel_theta_icdf_rad": np.ascontiguousarray(nt.nonel_theta_icdf_rad, dtype=np.float64),
        "el_theta_icdf_rad": np.ascontiguousarray(nt.el_theta_icdf_rad, dtype=np.float64),
        "el_target_mass_MeV": np.ascontiguousarray(nt.el_target_mass_MeV, dtype=np.float64),
    }
    return sig, arrays


def build_kernel_tables(config: SimulationConfig) -> KernelTables:
    """Tabulate stopping, straggling, scattering and discrete-event rates for ``config``."""
    ph = config.phantom
    names = ph.material_names
    mats = tuple(get_material(n) for n in names)
    z = plane_depths_mm(ph.thickness_mm, config.plane_spacing_mm)
    faces = ph.boundaries_mm[1:]
    stops = np.unique(np.concatenate([z[1:], faces]))
    # merge stops closer than 1e-9 mm (a face on a plane)
    keep = np.concatenate([[True], np.diff(stops) > 1e-9])
    stops = stops[keep]
    stop_plane = np.full(stops.size, -1, dtype=np.int64)
    idx = np.searchsorted(stops, z[1:] - 1e-9)
    stop_plane[idx] = np.arange(1, z.size)
    stops[idx] = z[1:]
    slab_of = np.searchsorted(ph.boundaries_mm[1:], stops - 1e-6)  # interval (prev, stop] lies in this slab
    slab_of = np.minimum(slab_of, len(ph.slabs) - 1)
    stop_mat = np.array([names.index(ph.slabs[s].material) for s in slab_of], dtype=np.int64)

    e_max = max(1.1 * config.energy_MeV, 10.0)
    grid = np.geomspace(_E_GRID_MIN_MeV, e_max, _N_GRID)
    ln_e0 = math.log(grid[0])
    dln = math.log(grid[1] / grid[0])
    etab = np.zeros((len(mats), _N_GRID, 4))
    stab = np.zeros((len(mats), _N_GRID, 6))
    pv = grid * (grid + 2 * PROTON_MASS_MeV) / (grid + PROTON_MASS_MeV)
    for m, mat in enumerate(mats):
        s_ = stopping_power_MeV_per_mm(grid, mat)
        t_ = scattering_power_rad2_per_mm(grid, config.energy_MeV, mat)
        stab[m, :, 0] = s_
        stab[m, :, 1] = np.gradient(s_, grid)
        stab[m, :, 2] = t_
        stab[m, :, 3] = np.gradient(t_, grid)
        stab[m, :, 4] = bohr_kappa_MeV2_per_mm(grid, mat)
        # no tail where theta_c would exceed 0.5 rad (low energies: small-angle form invalid)
        etab[m, :, 0] = np.where(K_TAIL * ES_MeV / pv < 0.5, tail_rate_per_mm(mat), 0.0)
    use_nuclear = config.physics == "full"
    if use_nuclear:
        sig, nuc = _nuclear_tables(mats, grid)
        etab[:, :, 1:4] = sig
    else:
        nuc = _dummy_nuclear(len(mats))
    stab[:, :, 5] = etab.sum(axis=2)
    tail_r2 = np.array([tail_r2_over_hbarc2_per_MeV2(m) for m in mats])
    scan = _scanner_tables(config, grid) if config.scanner_active else {}
    return KernelTables(
        z, stops, stop_plane, stop_mat, ln_e0, 1.0 / dln, np.ascontiguousarray(stab), np.ascontiguousarray(etab), tail_r2,
        K_TAIL * ES_MeV, use_nuclear, nuc, mats, scan,
    )  # fmt: skip


def _scanner_tables(config: SimulationConfig, grid: np.ndarray) -> dict:
    """Arrays of the scanner stages: planes per side, stopping/straggling of their materials, the beam."""
    sc = config.scanner
    names = sorted({p.material for p in (*sc.upstream, *sc.downstream)} | {"G4_AIR"})
    ttab = np.zeros((len(names), grid.size, 2))
    for m, name in enumerate(names):
        mat = scanner_material(name)
        ttab[m, :, 0] = stopping_power_MeV_per_mm(grid, mat)
        ttab[m, :, 1] = bohr_kappa_MeV2_per_mm(grid, mat)
    L = config.phantom.thickness_mm

    def side(planes, up: bool) -> dict:
        return {
            "z": np.array([-p.distance_mm if up else L + p.distance_mm for p in planes], dtype=np.float64),
            "sigma": np.array([p.sigma_p_mm for p in planes], dtype=np.float64),
            "t": np.array([p.thickness_mm for p in planes], dtype=np.float64),
            "xx0": np.array([p.radiation_lengths for p in planes], dtype=np.float64),
            "m": np.array([names.index(p.material) for p in planes], dtype=np.int64),
        }

    beam = sc.beam
    if beam is None:  # the config's pencil beam, sampled in the scanner's stream
        kind, spot, div, fx, fy, src, spots, e_sig = 0, config.spot_sigma_mm, config.divergence_sigma_rad, 0.0, 0.0, 1.0, np.zeros((1, 2)), 0.0
    else:
        kind = BEAM_KINDS.index(beam.kind)
        spot, div, fx, fy = beam.spot_sigma_mm, beam.divergence_sigma_rad, beam.field_x_mm, beam.field_y_mm
        src = beam.source_distance_mm if beam.kind == "cone" else 1.0
        spots = np.ascontiguousarray(beam.spots_mm())
        e_sig = beam.energy_sigma_MeV(config.energy_MeV)
    return {
        "up": side(sc.upstream, True),
        "down": side(sc.downstream, False),
        "ttab": np.ascontiguousarray(ttab),
        "air": sc.gap == "air",
        "air_x0_mm": TRACKER_MATERIALS["G4_AIR"].X0_mm,
        "air_m": names.index("G4_AIR"),
        "beam": (int(kind), float(spot), float(div), float(fx), float(fy), float(src), spots),
        "e_sigma_MeV": float(e_sig),
        "det": (sc.energy_detector.resolution_percent / 100.0, sc.energy_detector.resolution_MeV),
        # the upstream stage runs when it changes something: planes, or a beam of the scanner
        "use_upstream": bool(sc.upstream) or beam is not None,
    }


def _n_threads() -> int:
    """Worker threads: ``PPNN_THREADS`` or ``NUMBA_NUM_THREADS`` if set, else the CPU count."""
    for var in ("PPNN_THREADS", "NUMBA_NUM_THREADS"):
        v = os.environ.get(var)
        if v and v.isdigit() and int(v) > 0:
            return int(v)
    return max(1, os.cpu_count() or 1)


KERNEL_OUTPUTS = ("x_mm", "y_mm", "e_plane", "theta_in_rad", "phi_in_rad", "theta_out_rad", "phi_out_rad",
                  "energy_in_MeV", "energy_out_MeV", "nuclear", "alive")  # fmt: skip
"""Output arrays of the transport kernels, in their argument order (the voxel kernel adds ``n_steps``)."""


def kernel_outputs(n: int, p: int) -> dict[str, np.ndarray]:
    """Preallocated :data:`KERNEL_OUTPUTS` for ``n`` protons and ``p`` planes.

    ``x_mm``, ``y_mm``, ``e_plane`` (n, p) float32; angles (rad) and energies (MeV) (n,)
    float32; ``nuclear`` (n,) int8; ``alive`` (n,) bool.
    """
    out = {k: np.empty((n, p), np.float32) for k in KERNEL_OUTPUTS[:3]}
    out.update({k: np.empty(n, np.float32) for k in KERNEL_OUTPUTS[3:9]})
    out["nuclear"] = np.empty(n, np.int8)
    out["alive"] = np.empty(n, np.bool_)
    return out


def physics_args(tables: KernelTables) -> tuple:
    """The kernels' physics-table arguments, ``ln_e0 .. el_mass`` in their order (slab and voxel kernels)."""
    nu = tables.nuc
    return (tables.ln_e0, tables.inv_dln_e, tables.stab, tables.etab, tables.tail_r2, tables.tail_k,
            tables.use_nuclear, nu["energy_grid_MeV"], nu["nonel_p_prob"], nu["nonel_eps_icdf"],
            nu["nonel_eps_edges"], nu["nonel_theta_icdf_rad"], nu["el_theta_icdf_rad"], nu["el_target_mass_MeV"])


def run_split(work: Callable[[int, int], None], n: int) -> None:
    """Call ``work(lo, hi)`` over ``0 .. n`` in a thread pool (serially below 2000 protons or on one core).

    4 pieces per thread balance the load; the kernels' results do not depend on the split.
    """
    threads = _n_threads()
    if threads == 1 or n < 2000:
        work(0, n)
        return
    edges = np.linspace(0, n, 4 * threads + 1).astype(int)
    with ThreadPoolExecutor(max_workers=threads) as pool:
        list(pool.map(work, edges[:-1], edges[1:]))


def run_chunk(config: SimulationConfig, tables: KernelTables, index0: int, n: int) -> dict[str, np.ndarray]:
    """Transport protons ``index0 .. index0+n-1``; returns all rows plus ``alive`` and ``inv_b2p2_sum`` (P,).

    With an active scanner the rows also hold the raw scanner outputs ``hits_x_mm``,
    ``hits_y_mm`` (n, K), ``energy_det_MeV``, ``energy_meas_MeV`` and the derived
    :data:`MEASURED_FIELDS`; ``alive`` then means "reached the energy detector".
    """
    from ppnn.sim._kernel import mean_inv_beta2p2_kernel, transport_kernel

    out = kernel_outputs(n, tables.z_mm.size)
    sc = tables.scan
    use_up = bool(sc) and sc["use_upstream"]
    init = np.empty((n if use_up else 0, 6), np.float64)
    if sc:
        ku, kd = sc["up"]["z"].size, sc["down"]["z"].size
        extra = {
            "hits_up_x": np.zeros((n, ku), np.float64), "hits_up_y": np.zeros((n, ku), np.float64),
            "hits_down_x": np.zeros((n, kd), np.float64), "hits_down_y": np.zeros((n, kd), np.float64),
            "alive_up": np.ones(n, np.bool_), "alive_down": np.ones(n, np.bool_),
            "energy_det_MeV": np.zeros(n, np.float64), "energy_meas_MeV": np.zeros(n, np.float64),
        }

    def work(lo: int, hi: int) -> None:
        if use_up:
            _upstream(config, tables, index0 + lo, hi - lo, init[lo:hi], extra["hits_up_x"][lo:hi],
                      extra["hits_up_y"][lo:hi], extra["alive_up"][lo:hi])
        transport_kernel(
            np.uint64(config.seed), np.int64(index0 + lo), hi - lo, float(config.energy_MeV),
            float(config.spot_sigma_mm), float(config.divergence_sigma_rad), use_up, init[lo:hi],
            tables.stop_z, tables.stop_plane, tables.stop_mat, *physics_args(tables),
            *(out[k][lo:hi] for k in KERNEL_OUTPUTS),
        )  # fmt: skip
        if sc:
            if use_up:
                out["alive"][lo:hi] &= extra["alive_up"][lo:hi]
            _downstream(config, tables, index0 + lo, out, extra, lo, hi)

    run_split(work, n)
    if sc:
        out.update(_measured(config, tables, out, extra))
    out["inv_b2p2_sum"] = mean_inv_beta2p2_kernel(out["e_plane"], out["alive"], PROTON_MASS_MeV)
    return out


def _upstream(config: SimulationConfig, tables: KernelTables, index0: int, n: int, init: np.ndarray,
              hx: np.ndarray, hy: np.ndarray, alive: np.ndarray) -> None:
    from ppnn.sim._kernel import scanner_upstream_kernel

    sc = tables.scan
    up = sc["up"]
    kind, spot, div, fx, fy, src, spots = sc["beam"]
    scanner_upstream_kernel(
        np.uint64(config.seed), np.int64(index0), n, float(config.energy_MeV), sc["e_sigma_MeV"],
        kind, spot, div, fx, fy, src, spots,
        up["z"], up["sigma"], up["t"], up["xx0"], up["m"],
        sc["air"], sc["air_x0_mm"], sc["air_m"], sc["ttab"], tables.ln_e0, tables.inv_dln_e,
        init, hx, hy, alive,
    )  # fmt: skip


def _downstream(config: SimulationConfig, tables: KernelTables, index0: int, out: dict, extra: dict,
                lo: int, hi: int) -> None:
    from ppnn.sim._kernel import scanner_downstream_kernel

    sc = tables.scan
    dn = sc["down"]
    alive_down = extra["alive_down"][lo:hi]
    scanner_downstream_kernel(
        np.uint64(config.seed), np.int64(index0), hi - lo, float(tables.z_mm[-1]),
        out["x_mm"][lo:hi, -1], out["y_mm"][lo:hi, -1], out["theta_out_rad"][lo:hi], out["phi_out_rad"][lo:hi],
        out["energy_out_MeV"][lo:hi], out["alive"][lo:hi],
        dn["z"], dn["sigma"], dn["t"], dn["xx0"], dn["m"],
        sc["air"], sc["air_x0_mm"], sc["air_m"], sc["ttab"], tables.ln_e0, tables.inv_dln_e, *sc["det"],
        extra["hits_down_x"][lo:hi], extra["hits_down_y"][lo:hi], extra["energy_det_MeV"][lo:hi],
        extra["energy_meas_MeV"][lo:hi], alive_down,
    )  # fmt: skip
    out["alive"][lo:hi] &= alive_down


#: (N,) fields a non-ideal scanner adds: its measurement extrapolated to the phantom surfaces
#: (``_in`` at z = 0, ``_out`` at the exit face) and the energy detector reading (raw, and
#: corrected to the exit face by the mean loss in the downstream planes and air)
MEASURED_FIELDS: tuple[str, ...] = (
    "x_in_meas_mm", "y_in_meas_mm", "theta_in_meas_rad", "phi_in_meas_rad",
    "x_out_meas_mm", "y_out_meas_mm", "theta_out_meas_rad", "phi_out_meas_rad",
    "energy_meas_MeV", "energy_out_meas_MeV",
)  # fmt: skip
#: (N, K) tracker hits in beam order (upstream planes, then downstream), mm
HIT_FIELDS: tuple[str, ...] = ("x_hits_mm", "y_hits_mm")


def _measured(config: SimulationConfig, tables: KernelTables, out: dict, extra: dict) -> dict[str, np.ndarray]:
    """What the scanner measures, from the raw stage outputs (vectorised over the chunk)."""
    sc_cfg = config.scanner
    sc = tables.scan
    L = float(tables.z_mm[-1])
    res: dict[str, np.ndarray] = {}
    for tag, planes, key, surface, col in (("in", sc_cfg.upstream, "up", 0.0, 0),
                                           ("out", sc_cfg.downstream, "down", L, -1)):
        for axis, angle in (("x", "theta"), ("y", "phi")):
            if planes:
                pos, ang = extrapolate_to_surface(sc[key]["z"], extra[f"hits_{key}_{axis}"], surface,
                                                  sc[key]["sigma"])
            else:  # no planes on this side: the true surface values
                pos = out[f"{axis}_mm"][:, col]
                ang = out[f"{angle}_{tag}_rad"]
            res[f"{axis}_{tag}_meas_mm"] = np.asarray(pos, dtype=np.float32)
            res[f"{angle}_{tag}_meas_rad"] = np.asarray(ang, dtype=np.float32)
    e_meas = extra["energy_meas_MeV"]
    res["energy_meas_MeV"] = e_meas.astype(np.float32)
    # back to the exit face: the air between the last plane and the face, then the planes
    e = e_meas.copy()
    planes = sc_cfg.downstream
    if sc["air"] and planes:
        gaps = np.diff(np.concatenate([[0.0], [p.distance_mm for p in planes]]))
        air = TRACKER_MATERIALS["G4_AIR"]
        for k in range(len(planes) - 1, -1, -1):
            e = energy_before_MeV((planes[k],), e)
            e = e + stopping_power_MeV_per_mm(np.maximum(e, 1.0), air) * gaps[k]
    else:
        e = energy_before_MeV(planes, e)
    res["energy_out_meas_MeV"] = np.where(e_meas > 0, e, 0.0).astype(np.float32)
    res["x_hits_mm"] = np.concatenate([extra["hits_up_x"], extra["hits_down_x"]], axis=1).astype(np.float32)
    res["y_hits_mm"] = np.concatenate([extra["hits_up_y"], extra["hits_down_y"]], axis=1).astype(np.float32)
    res["energy_det_MeV"] = extra["energy_det_MeV"]
    return res


_FIELDS = ("x_mm", "y_mm", "theta_in_rad", "theta_out_rad", "phi_in_rad", "phi_out_rad",
           "energy_in_MeV", "energy_out_MeV", "nuclear")  # fmt: skip


def _progress_fn(progress: Progress, total: int):
    if callable(progress):
        return progress, None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total, unit="p", unit_scale=True, desc="simulate", leave=False)
        last = [0]

        def upd(done: int, _total: int) -> None:
            bar.update(done - last[0])
            last[0] = done

        return upd, bar
    return None, None


def _iterate(config: SimulationConfig, progress: Progress):
    """Yield (kept-rows dict, n_started, inv_b2p2 sum, n_alive, nuclear counts) per chunk."""
    tables = build_kernel_tables(config)
    fn, bar = _progress_fn(progress, config.n_protons)
    try:
        done = 0
        while done < config.n_protons:
            n = min(config.chunk_size, config.n_protons - done)
            out = run_chunk(config, tables, done, n)
            alive = out["alive"]
            n_alive = int(alive.sum())
            names = _FIELDS + (MEASURED_FIELDS + HIT_FIELDS if tables.scan else ())
            rows = {k: out[k] if n_alive == n else out[k][alive] for k in names}  # no copy if all exit
            done += n
            if fn is not None:
                fn(done, config.n_protons)
            yield tables, rows, out["inv_b2p2_sum"], n_alive
    finally:
        if bar is not None:
            bar.close()


def _meta(config: SimulationConfig, n_kept: int, codes: np.ndarray, seconds: float):
    from ppnn.io.trackset import TrackSetMeta

    extra = {
        "simulation": config.to_json_dict(),
        "beam": config.beam.to_json_dict(),
        "protons_kept": int(n_kept),
        "fraction_kept": n_kept / config.n_protons,
        "nuclear_code_counts": {str(c): int(v) for c, v in enumerate(codes)},
        "wall_time_s": round(seconds, 3),
        "model": "ppnn condensed history: Bethe + Bohr straggling, Gottschalk T_dM + Rutherford tail"
        + (", ICRU 63 nuclear stage" if config.physics == "full" else ""),
    }
    if config.scanner is not None:
        extra["scanner"] = config.scanner.to_json_dict()
        extra["scanner_plane_z_mm"] = config.scanner.plane_z_mm(config.phantom.thickness_mm).tolist()
        if config.scanner_active:
            extra["scanner_model"] = ("tracker planes: thin scatterers (Highland, PDG 2022 eq. 34.15) + Bethe/Bohr; "
                                      "hits + sigma_p Gaussian; lines through the hits extrapolated to the faces")
    return TrackSetMeta(
        phantom=config.phantom.to_json_dict(),
        energy_MeV=config.energy_MeV,
        physics=config.physics,
        seed=config.seed,
        protons_simulated=config.n_protons,
        software_version=__version__,
        source="ppnn-simulator",
        extra=extra,
    )


def _too_few(config: SimulationConfig) -> PhysicsConfigError:
    return PhysicsConfigError(
        f"0 of {config.n_protons} protons reached the exit plane at {config.phantom.thickness_mm:g} mm: "
        f"energy_MeV={config.energy_MeV:g} is too low to traverse the phantom '{config.phantom.name}'"
    )


def simulate(config: SimulationConfig, *, progress: Progress = False):
    """Run ``config`` in memory; returns a :class:`ppnn.io.trackset.TrackSet` of the protons that reached the exit.

    Raises
    ------
    PhysicsConfigError
        If no proton reaches the exit plane (the message says how many did: 0).
    """
    from ppnn.io.trackset import TrackSet

    t0 = time.perf_counter()
    names = _FIELDS + (MEASURED_FIELDS + HIT_FIELDS if config.scanner_active else ())
    parts: dict[str, list[np.ndarray]] = {k: [] for k in names}
    acc = None
    n_alive = 0
    z = None
    for tables, rows, s, na in _iterate(config, progress):
        z = tables.z_mm
        for k in names:
            parts[k].append(rows[k])
        acc = s if acc is None else acc + s
        n_alive += na
    if n_alive == 0:
        raise _too_few(config)
    cat = {k: np.concatenate(v) for k, v in parts.items()}
    codes = np.bincount(cat["nuclear"], minlength=3)
    meta = _meta(config, n_alive, codes, time.perf_counter() - t0)
    return TrackSet(z_mm=z, meta=meta, mean_inv_beta2p2_MeV2=acc / n_alive, **cat)


def simulate_to_file(config: SimulationConfig, path: str | os.PathLike, *, progress: Progress = False,
                     extra: dict[str, Any] | None = None) -> Path:
    """Run ``config`` chunk by chunk into the track-set file ``path`` (atomic; memory O(chunk_size)).

    ``extra`` is merged into the file's ``extra`` metadata (e.g. the physics fingerprint
    of :func:`ppnn.sim.datasets.physics_fingerprint`).
    """
    from ppnn.io.trackset import TrackSetWriter

    t0 = time.perf_counter()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    meta0 = _meta(config, 0, np.zeros(3, np.int64), 0.0)
    z = plane_depths_mm(config.phantom.thickness_mm, config.plane_spacing_mm)
    codes = np.zeros(3, np.int64)
    acc = np.zeros(z.size)
    n_alive = 0
    with TrackSetWriter(path, z, meta0) as wr:
        for _tables, rows, s, na in _iterate(config, progress):
            wr.append(rows)
            codes += np.bincount(rows["nuclear"], minlength=3)
            acc += s
            n_alive += na
        if n_alive == 0:
            raise _too_few(config)
        meta = _meta(config, n_alive, codes, time.perf_counter() - t0)
        wr.close({"extra": {**meta.extra, **dict(extra or {})}}, mean_inv_beta2p2_MeV2=acc / n_alive)
    return path
