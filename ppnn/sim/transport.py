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

The run configuration is :mod:`ppnn.sim.transport_config`, the kernel tables
:mod:`ppnn.sim.transport_tables`; this module re-exports their public names.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from ppnn import __version__
from ppnn.core.constants import PROTON_MASS_MeV
from ppnn.core.errors import PhysicsConfigError
from ppnn.core.progress import Progress
from ppnn.physics.stopping import stopping_power_MeV_per_mm
from ppnn.sim.scanner import TRACKER_MATERIALS, energy_before_MeV, extrapolate_to_surface
from ppnn.sim.transport_config import SimulationConfig, plane_depths_mm
from ppnn.sim.transport_tables import KernelTables, build_kernel_tables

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
    "n_threads",
    "run_scanner_upstream",
    "run_scanner_downstream",
    "scanner_measurements",
]


def n_threads() -> int:
    """Worker threads: ``PPNN_THREADS`` or ``NUMBA_NUM_THREADS`` if set, else the CPU count."""
    for var in ("PPNN_THREADS", "NUMBA_NUM_THREADS"):
        v = os.environ.get(var)
        if v and v.isdigit() and int(v) > 0:
            return int(v)
    return max(1, os.cpu_count() or 1)


KERNEL_OUTPUTS = ("x_mm", "y_mm", "e_plane", "theta_in_rad", "phi_in_rad", "theta_out_rad", "phi_out_rad",
                  "energy_in_MeV", "energy_out_MeV", "nuclear", "alive")  # fmt: skip
"""Output arrays of the transport kernels, in their argument order (the voxel kernel adds ``n_steps``)."""


def kernel_outputs(n: int, p: int, dtype: type = np.float32) -> dict[str, np.ndarray]:
    """Preallocated :data:`KERNEL_OUTPUTS` for ``n`` protons and ``p`` planes.

    ``x_mm``, ``y_mm``, ``e_plane`` (n, p) ``dtype`` (float32; float64 for checks of the
    kernels' own precision); angles (rad) and energies (MeV) (n,) ``dtype``; ``nuclear`` (n,)
    int8; ``alive`` (n,) bool.
    """
    out = {k: np.empty((n, p), dtype) for k in KERNEL_OUTPUTS[:3]}
    out.update({k: np.empty(n, dtype) for k in KERNEL_OUTPUTS[3:9]})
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
    threads = n_threads()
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
            run_scanner_upstream(config, tables, index0 + lo, hi - lo, init[lo:hi], extra["hits_up_x"][lo:hi],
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
            run_scanner_downstream(config, tables, index0 + lo, out, extra, lo, hi)

    run_split(work, n)
    if sc:
        out.update(scanner_measurements(config, tables, out, extra))
    out["inv_b2p2_sum"] = mean_inv_beta2p2_kernel(out["e_plane"], out["alive"], PROTON_MASS_MeV)
    return out


def run_scanner_upstream(config: SimulationConfig, tables: KernelTables, index0: int, n: int, init: np.ndarray,
                         hx: np.ndarray, hy: np.ndarray, alive: np.ndarray) -> None:
    """Run the scanner's upstream stage (beam, upstream tracker planes) for ``n`` protons from stream
    ``index0``: fills the entrance states ``init`` (N, 6), the hits ``hx``, ``hy`` and ``alive`` in place."""
    from ppnn.sim.scanner_kernel import scanner_upstream_kernel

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


def run_scanner_downstream(config: SimulationConfig, tables: KernelTables, index0: int, out: dict, extra: dict,
                           lo: int, hi: int) -> None:
    """Run the scanner's downstream stage (tracker planes, energy detector) on rows ``lo:hi`` of a chunk:
    fills ``extra``'s downstream hits and detector readings in place."""
    from ppnn.sim.scanner_kernel import scanner_downstream_kernel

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


def scanner_measurements(config: SimulationConfig, tables: KernelTables, out: dict, extra: dict) -> dict[str, np.ndarray]:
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
