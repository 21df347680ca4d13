"""The tables the transport kernel reads: stopping, scattering and straggling on a ln E grid, the
nuclear cross sections and the scanner's stage tables (:class:`KernelTables`).

Layout of ``stab`` and ``etab``: see :mod:`ppnn.sim._kernel`.  Energies in MeV, lengths in mm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ppnn.core.constants import PROTON_MASS_MeV
from ppnn.core.errors import PhysicsConfigError
from ppnn.physics.materials import Material, get_material
from ppnn.physics.scattering import ES_MeV, K_TAIL, scattering_power_rad2_per_mm, tail_r2_over_hbarc2_per_MeV2, tail_rate_per_mm
from ppnn.physics.stopping import bohr_kappa_MeV2_per_mm, stopping_power_MeV_per_mm
from ppnn.sim.scanner import BEAM_KINDS, TRACKER_MATERIALS, scanner_material
from ppnn.sim.transport_config import SimulationConfig, plane_depths_mm

__all__ = [
    "KernelTables",
    "build_kernel_tables",
]


_N_GRID = 2048  # ln E grid points of the kernel tables
_E_GRID_MIN_MeV = 0.5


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
