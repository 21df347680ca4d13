"""Monte Carlo of protons through voxel phantoms (:mod:`ppnn.sim.voxel_phantom`).

The same condensed-history physics as the slab simulator (:mod:`ppnn.sim.transport`;
the tables come from its :func:`~ppnn.sim.transport.build_kernel_tables`, the
per-step physics and random streams from its kernel), run by the numba kernel
:func:`ppnn.sim._voxel_kernel.voxel_transport_kernel` whose steps end where the
material changes (``stepping="boundary"``, the default; see the kernel's docstring
for ``"step-limit"`` and ``"every-face"`` and ``docs/imaging.md`` for the measured
comparison that chose it).

The beam enters at z = 0 along +z (a pencil, as the slab simulator, or a parallel
field uniform over a rectangle for imaging, or a cone: the field's entrance points lit from a
point source ``source_distance_mm`` upstream of the rotation axis); the object is rotated by
``angle_rad`` about the y axis through its rotation centre (a CT projection).
Only protons that reach the exit plane (z = ``phantom.thickness_mm``) are kept.
Proton ``i`` draws from the stream of ``(seed, i)`` exactly as in the slab kernel, so a
voxelised slab phantom with a pencil beam gives the slab simulator's tracks.

A non-ideal scanner (``VoxelSimulationConfig.scanner``, :mod:`ppnn.sim.scanner`) is
applied as in the slab simulator, by its very stages: the upstream stage
(:func:`ppnn.sim.scanner_kernel.scanner_upstream_kernel`: the beam - the pencil, or the
imaging field as a parallel beam - through the upstream tracker planes and air to
z = 0) gives the voxel kernel its entrance states, and the downstream stage and
energy detector (:func:`ppnn.sim.scanner_kernel.scanner_downstream_kernel`) start from its
exit states; the rows then also hold what the scanner measures
(:data:`ppnn.sim.transport.MEASURED_FIELDS`).  ``alive`` then means "reached the energy
detector".  None or the ideal scanner change nothing (bit for bit).

With ``dose=`` (:class:`ppnn.sim.dose.DoseTally`) the kernel also scores the energy deposited
in the phantom's grid and each proton's energy balance (:mod:`ppnn.sim.dose`); without it
nothing is scored and no output changes.
"""

from __future__ import annotations

import dataclasses
import math
import queue
import time
from collections.abc import Iterator
from dataclasses import dataclass
from functools import lru_cache
from typing import Literal

import numpy as np
from scipy import ndimage
from tqdm import tqdm

from ppnn import __version__
from ppnn.core.progress import Progress
from ppnn.core.errors import PhysicsConfigError
from ppnn.io.trackset import TrackSet, TrackSetMeta
from ppnn.sim.dose import DoseTally
from ppnn.sim.phantom import Phantom, Slab
from ppnn.sim.scanner import BEAM_KINDS, Scanner
from ppnn.sim.transport import (
    HIT_FIELDS, KERNEL_OUTPUTS, MEASURED_FIELDS, KernelTables, SimulationConfig, build_kernel_tables,
    run_scanner_downstream, run_scanner_upstream, scanner_measurements, kernel_outputs, physics_args, plane_depths_mm, run_split,
)
from ppnn.sim.voxel_phantom import VoxelGrid, VoxelPhantom, rasterise

__all__ = [
    "STEPPING_MODES",
    "VoxelSimulationConfig",
    "VoxelTables",
    "voxel_tables",
    "safety_map",
    "run_voxel_chunk",
    "iterate_voxel",
    "simulate_voxel",
]

#: stepping modes of the kernel (index = kernel ``mode``)
STEPPING_MODES: tuple[str, ...] = ("boundary", "step-limit", "every-face")
_BEAMS = ("pencil", "field", "cone")


def _pair(name: str, v: tuple[float, float]) -> tuple[float, float]:
    try:
        lo, hi = (float(a) for a in v)
    except (TypeError, ValueError):
        raise PhysicsConfigError(f"VoxelSimulationConfig.{name} must be (low, high) in mm, got {v!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and hi >= lo):
        raise PhysicsConfigError(f"VoxelSimulationConfig.{name} must be finite with high >= low, got {v!r}")
    return lo, hi


@dataclass(frozen=True)
class VoxelSimulationConfig:
    """A run through a voxel phantom.

    Parameters
    ----------
    phantom : VoxelPhantom
    energy_MeV : float > 0
        Beam kinetic energy, MeV.
    physics : {"em", "full"}
    n_protons : int > 0
    seed : int >= 0
    angle_rad : float
        Rotation of the object about y (CT projection angle), rad.
    beam : {"pencil", "field", "cone"}
        ``"pencil"``: at (0, 0) with ``spot_sigma_mm``; ``"field"``: uniform over
        ``field_x_mm`` x ``field_y_mm`` (mm, beam frame), parallel; ``"cone"``: the entrance
        point (z = 0) drawn as the field's, the direction the unit vector from the point source
        :attr:`source_mm` to it (the same draws as the field's, no divergence draws).
    spot_sigma_mm, divergence_sigma_rad : float >= 0
        Both 0 for a cone (a point source).
    plane_spacing_mm : float > 0
        Scoring planes 0, d, 2d, ... and the exit (``thickness_mm``: entrance and exit only).
    max_step_mm : float > 0
        Largest depth advance of one step, mm (1 mm: the steps of the slab simulator with
        its 1 mm planes).
    stepping : {"boundary", "step-limit", "every-face"}
    chunk_size : int > 0
    scanner : Scanner or None
        Tracker planes and energy detector (:mod:`ppnn.sim.scanner`) around the phantom; None
        or an ideal scanner: the ideal set-up.  Its beam must be the run's (no ``[beam]``
        table): the voxel transport's pencil or field.  A cone takes no scanner (None or ideal).
    source_distance_mm : float or None
        Cone only (required): distance from the point source to the rotation axis along the
        beam axis, mm; the source is at beam-frame ``(c_x, 0, c_z - D)`` (``(c_x, c_z)`` the
        phantom's rotation centre) and must lie upstream of the entrance face (``D > c_z``).
    """

    phantom: VoxelPhantom
    energy_MeV: float = 200.0
    physics: Literal["em", "full"] = "em"
    n_protons: int = 10_000
    seed: int = 1
    angle_rad: float = 0.0
    beam: Literal["pencil", "field"] = "pencil"
    field_x_mm: tuple[float, float] = (0.0, 0.0)
    field_y_mm: tuple[float, float] = (0.0, 0.0)
    spot_sigma_mm: float = 0.0
    divergence_sigma_rad: float = 0.0
    plane_spacing_mm: float = 1.0
    max_step_mm: float = 1.0
    stepping: str = "boundary"
    chunk_size: int = 100_000
    scanner: Scanner | None = None
    source_distance_mm: float | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.phantom, VoxelPhantom):
            raise PhysicsConfigError(
                f"VoxelSimulationConfig.phantom must be a VoxelPhantom, got {type(self.phantom).__name__}")
        # the slab config validates energy, physics, counts, seed, beam sigmas and spacing the same way
        SimulationConfig(Phantom((Slab(self.phantom.background, self.phantom.thickness_mm),)), self.energy_MeV,
                         self.physics, self.n_protons, self.seed, self.plane_spacing_mm, self.spot_sigma_mm,
                         self.divergence_sigma_rad, self.chunk_size)
        for name in ("energy_MeV", "spot_sigma_mm", "divergence_sigma_rad", "plane_spacing_mm", "angle_rad"):
            v = float(getattr(self, name))
            if not math.isfinite(v):
                raise PhysicsConfigError(f"VoxelSimulationConfig.{name} must be finite, got {v!r}")
            object.__setattr__(self, name, v)
        for name in ("n_protons", "seed", "chunk_size"):
            object.__setattr__(self, name, int(getattr(self, name)))
        if self.beam not in _BEAMS:
            raise PhysicsConfigError(f"VoxelSimulationConfig.beam must be one of {', '.join(_BEAMS)}, got {self.beam!r}")
        object.__setattr__(self, "field_x_mm", _pair("field_x_mm", self.field_x_mm))
        object.__setattr__(self, "field_y_mm", _pair("field_y_mm", self.field_y_mm))
        self._check_cone()
        if self.stepping not in STEPPING_MODES:
            raise PhysicsConfigError(
                f"VoxelSimulationConfig.stepping must be one of {', '.join(STEPPING_MODES)}, got {self.stepping!r}")
        try:
            ms = float(self.max_step_mm)
        except (TypeError, ValueError):
            raise PhysicsConfigError(f"VoxelSimulationConfig.max_step_mm must be a number, got {self.max_step_mm!r}") from None
        if not (math.isfinite(ms) and ms > 0):
            raise PhysicsConfigError(f"VoxelSimulationConfig.max_step_mm must be > 0 mm, got {self.max_step_mm!r}")
        object.__setattr__(self, "max_step_mm", ms)
        if self.scanner is not None:
            if not isinstance(self.scanner, Scanner):
                raise PhysicsConfigError(
                    f"VoxelSimulationConfig.scanner must be a Scanner or None, got {type(self.scanner).__name__}")
            if self.scanner.beam is not None:
                raise PhysicsConfigError(
                    f"VoxelSimulationConfig: scanner {self.scanner.name!r} defines a beam; the voxel transport "
                    f"uses its own {self.beam} beam (remove the scanner's [beam] table)")

    def _check_cone(self) -> None:
        d = self.source_distance_mm
        if self.beam != "cone":
            if d is not None:
                raise PhysicsConfigError(f"VoxelSimulationConfig.source_distance_mm is for a cone beam only "
                                         f"(beam {self.beam!r})")
            return
        try:
            d = float(d)
        except (TypeError, ValueError):
            raise PhysicsConfigError(f"VoxelSimulationConfig: a cone beam needs source_distance_mm in mm, "
                                     f"got {self.source_distance_mm!r}") from None
        cz = self.phantom.rotation_center_mm[1]
        if not (math.isfinite(d) and d > cz):
            raise PhysicsConfigError(f"VoxelSimulationConfig.source_distance_mm must exceed the rotation axis' "
                                     f"depth {cz:g} mm (source upstream of the entrance face), got {d!r}")
        if self.spot_sigma_mm != 0.0 or self.divergence_sigma_rad != 0.0:
            raise PhysicsConfigError("VoxelSimulationConfig: a cone beam is a point source "
                                     "(spot_sigma_mm and divergence_sigma_rad must be 0)")
        if self.scanner is not None and not self.scanner.is_ideal:
            raise PhysicsConfigError(f"VoxelSimulationConfig: a cone beam takes no scanner (got {self.scanner.name!r})")
        object.__setattr__(self, "source_distance_mm", d)

    @property
    def source_mm(self) -> tuple[float, float, float]:
        """Beam-frame (x, y, z) of a cone's point source, mm (``(c_x, 0, c_z - D)``; no cone: a ``PhysicsConfigError``)."""
        if self.beam != "cone":
            raise PhysicsConfigError(f"VoxelSimulationConfig.source_mm: beam {self.beam!r} has no point source")
        cx, cz = self.phantom.rotation_center_mm
        return float(cx), 0.0, float(cz) - self.source_distance_mm

    @property
    def scanner_active(self) -> bool:
        """True when a non-ideal scanner is simulated (measured fields are recorded)."""
        return self.scanner is not None and not self.scanner.is_ideal

    def scanner_stage_config(self) -> SimulationConfig:
        """The slab run whose scanner stages this run uses: the phantom's thickness and background, the
        beam energy, seed and pencil; its scoring planes are the two faces."""
        return SimulationConfig(Phantom((Slab(self.phantom.background, self.phantom.thickness_mm),)),
                                self.energy_MeV, "em", self.n_protons, self.seed, self.phantom.thickness_mm,
                                self.spot_sigma_mm if self.beam == "pencil" else 0.0, self.divergence_sigma_rad,
                                self.chunk_size, scanner=self.scanner)

    @property
    def z_mm(self) -> np.ndarray:
        """(P,) scoring-plane depths, mm."""
        return plane_depths_mm(self.phantom.thickness_mm, self.plane_spacing_mm)

    def to_json_dict(self) -> dict:
        """JSON-able description (stored with every output)."""
        return {
            "phantom": self.phantom.to_json_dict(), "energy_MeV": self.energy_MeV, "physics": self.physics,
            "n_protons": self.n_protons, "seed": self.seed, "angle_rad": self.angle_rad, "beam": self.beam,
            "field_x_mm": list(self.field_x_mm), "field_y_mm": list(self.field_y_mm),
            "spot_sigma_mm": self.spot_sigma_mm, "divergence_sigma_rad": self.divergence_sigma_rad,
            "plane_spacing_mm": self.plane_spacing_mm, "max_step_mm": self.max_step_mm,
            "stepping": self.stepping, "chunk_size": self.chunk_size,
            **({} if self.scanner is None else {"scanner": self.scanner.to_json_dict()}),
            **({} if self.beam != "cone" else {"source_distance_mm": self.source_distance_mm}),
        }  # fmt: skip


@dataclass(frozen=True)
class VoxelTables:
    """The slab simulator's physics tables for the phantom's materials, the grid and the stops."""

    physics: KernelTables
    grid: VoxelGrid
    z_mm: np.ndarray
    stop_z: np.ndarray
    stop_plane: np.ndarray
    safety: np.ndarray  # (nz, ny, nx) uint8: Chebyshev distance in voxels to another material (cap 255)
    scan: KernelTables | None = None  # the scanner stages' tables (scanner_stage_config), None: no scanner


@lru_cache(maxsize=8)
def _grid(phantom: VoxelPhantom) -> tuple[VoxelGrid, np.ndarray]:
    g = rasterise(phantom)
    return g, safety_map(g.material_index)


def safety_map(material_index: np.ndarray) -> np.ndarray:
    """(nz, ny, nx) uint8: Chebyshev distance (voxels, capped at 255) from each voxel to the nearest
    voxel of another material; the grid's edges extend outwards, so the outside never counts."""
    idx = material_index
    squeeze = idx.shape[1] == 1  # a 2-D grid: distances in (z, x) only
    a = idx[:, 0, :] if squeeze else idx
    out = np.full(a.shape, 255, dtype=np.int64)
    for m in np.unique(a):
        mask = a == m
        if mask.all():
            continue
        d = ndimage.distance_transform_cdt(mask, metric="chessboard")
        out[mask] = np.minimum(d[mask], 255)
    out = out.astype(np.uint8)
    return np.ascontiguousarray(out[:, None, :] if squeeze else out)


def voxel_tables(config: VoxelSimulationConfig) -> VoxelTables:
    """Tables of ``config``: physics of the phantom's materials (index = grid index), grid, stops."""
    grid, safety = _grid(config.phantom)
    # one slab per material, in grid order: build_kernel_tables indexes materials by first appearance
    stand_in = Phantom(tuple(Slab(m, 1.0) for m in grid.material_names), "voxel-materials")
    phys = build_kernel_tables(SimulationConfig(stand_in, config.energy_MeV, config.physics, 1, config.seed))
    if tuple(m.name for m in phys.materials) != grid.material_names:  # pragma: no cover - ordering contract
        raise PhysicsConfigError("voxel_tables: material order of the kernel tables differs from the grid's")
    z = config.z_mm
    scan = None
    if config.scanner_active:
        scan = build_kernel_tables(config.scanner_stage_config())
        if config.beam == "field":  # the field as the scanner stage's parallel beam, centred (shifted after)
            _k, spot, div, _fx, _fy, src, spots = scan.scan["beam"]
            (x0, x1), (y0, y1) = config.field_x_mm, config.field_y_mm
            beam = (BEAM_KINDS.index("parallel"), 0.0, div, x1 - x0, y1 - y0, src, spots)
            scan = dataclasses.replace(scan, scan={**scan.scan, "beam": beam})
    return VoxelTables(phys, grid, z, np.ascontiguousarray(z[1:]), np.arange(1, z.size, dtype=np.int64), safety,
                       scan)


def run_voxel_chunk(config: VoxelSimulationConfig, tables: VoxelTables, index0: int, n: int, *,
                    dose: DoseTally | None = None, float64: bool = False) -> dict[str, np.ndarray]:
    """Transport protons ``index0 .. index0 + n - 1``; all rows, with ``alive`` and ``n_steps``.

    Keys: ``x_mm``, ``y_mm``, ``e_plane`` (n, P) float32 (beam frame), the angles and
    energies (n,) float32 (``float64``: float64, the kernel's own precision, for checks of
    the entrance geometry; the same draws), ``nuclear`` (n,) int8, ``alive`` (n,) bool, ``n_steps`` (n,) int32;
    with a scanner also the slab simulator's scanner outputs (:func:`ppnn.sim.transport.run_chunk`).
    ``dose``: add the energy deposited in the phantom's grid (object frame) and the energy
    balance of these protons to it (:mod:`ppnn.sim.dose`); None: nothing scored (the rows do not
    depend on it).  One accumulator per concurrent piece, integer sums: the same bytes for
    any number of threads.
    """
    from ppnn.sim._voxel_kernel import TALLY_COLUMNS, voxel_transport_kernel  # numba compile on first use only

    out = kernel_outputs(n, tables.z_mm.size, np.float64 if float64 else np.float32)
    out["n_steps"] = np.empty(n, np.int32)
    g = tables.grid
    x0, y0, z0 = g.origin_mm
    dx, dy, dz = g.voxel_mm
    cx, cz = g.rotation_center_mm
    ca, sa = math.cos(config.angle_rad), math.sin(config.angle_rad)
    mode = STEPPING_MODES.index(config.stepping)
    beam = _BEAMS.index(config.beam)
    src = config.source_mm if config.beam == "cone" else (0.0, 0.0, -1.0)
    scan = tables.scan if config.scanner_active else None
    use_up = scan is not None and scan.scan["use_upstream"]
    init = np.empty((n if use_up else 0, 6), np.float64)
    score = dose is not None
    if score and dose.energy_q.shape != g.shape:
        raise PhysicsConfigError(f"run_voxel_chunk: dose tally of shape {dose.energy_q.shape}, grid {g.shape}")
    tally = np.zeros((n, TALLY_COLUMNS) if score else (0, TALLY_COLUMNS), np.float64)
    pool: queue.SimpleQueue[np.ndarray] = queue.SimpleQueue()  # free deposit grids (one per concurrent piece)
    grids: list[np.ndarray] = []
    no_grid = np.zeros((1, 1, 1), np.int64)
    if scan is not None:
        stage = config.scanner_stage_config()
        ku, kd = scan.scan["up"]["z"].size, scan.scan["down"]["z"].size
        extra = {
            "hits_up_x": np.zeros((n, ku), np.float64), "hits_up_y": np.zeros((n, ku), np.float64),
            "hits_down_x": np.zeros((n, kd), np.float64), "hits_down_y": np.zeros((n, kd), np.float64),
            "alive_up": np.ones(n, np.bool_), "alive_down": np.ones(n, np.bool_),
            "energy_det_MeV": np.zeros(n, np.float64), "energy_meas_MeV": np.zeros(n, np.float64),
        }  # fmt: skip
        # the upstream stage samples a centred field: shift it (and its hits) onto the run's field
        shift = (0.5 * sum(config.field_x_mm), 0.5 * sum(config.field_y_mm)) if config.beam == "field" else (0.0, 0.0)

    def work(lo: int, hi: int) -> None:
        if use_up:
            run_scanner_upstream(stage, scan, index0 + lo, hi - lo, init[lo:hi], extra["hits_up_x"][lo:hi],
                      extra["hits_up_y"][lo:hi], extra["alive_up"][lo:hi])
            for c, (a, hk) in enumerate(((shift[0], "hits_up_x"), (shift[1], "hits_up_y"))):
                if a != 0.0:
                    init[lo:hi, c] += a
                    extra[hk][lo:hi] += a
        edep = no_grid
        if score:
            try:
                edep = pool.get_nowait()
            except queue.Empty:
                edep = np.zeros(g.shape, np.int64)
                grids.append(edep)
        voxel_transport_kernel(
            np.uint64(config.seed), np.int64(index0 + lo), hi - lo, config.energy_MeV, beam,
            config.spot_sigma_mm, config.divergence_sigma_rad, *config.field_x_mm, *config.field_y_mm, *src,
            use_up, init[lo:hi], tables.stop_z, tables.stop_plane, config.max_step_mm, mode,
            g.material_index, tables.safety, min(v for v in (dx, dy, dz) if math.isfinite(v)), x0, y0, z0, dx,
            dy if math.isfinite(dy) else 1.0, dz, ca, sa, cx, cz,
            *physics_args(tables.physics),
            *(out[k][lo:hi] for k in (*KERNEL_OUTPUTS, "n_steps")),
            score, edep, tally[lo:hi] if score else tally,
        )  # fmt: skip
        if score:
            pool.put(edep)
        if scan is not None:
            if use_up:
                out["alive"][lo:hi] &= extra["alive_up"][lo:hi]
            run_scanner_downstream(stage, scan, index0 + lo, out, extra, lo, hi)

    run_split(work, n)
    if score:
        dose.add(sum(grids[1:], grids[0]) if grids else np.zeros(g.shape, np.int64), tally)
    if scan is not None:
        out.update(scanner_measurements(stage, scan, out, extra))
    return out


_FIELDS = ("x_mm", "y_mm", "theta_in_rad", "theta_out_rad", "phi_in_rad", "phi_out_rad",
           "energy_in_MeV", "energy_out_MeV", "nuclear")  # fmt: skip


def iterate_voxel(config: VoxelSimulationConfig, *, progress: Progress = False,
                  tables: VoxelTables | None = None,
                  dose: DoseTally | None = None) -> Iterator[tuple[dict[str, np.ndarray], int]]:
    """Yield ``(rows of the protons that reached the exit, protons started in the chunk)`` per chunk.

    ``progress``: True for a tqdm bar on stderr, or a callable ``(done, total)``; ``dose``: a
    tally that every chunk adds its deposits to (:func:`run_voxel_chunk`).
    """
    tables = voxel_tables(config) if tables is None else tables
    bar = None
    fn = progress if callable(progress) else None
    if progress is True:
        bar = tqdm(total=config.n_protons, unit="p", unit_scale=True, desc="transport", leave=False)
    try:
        done = 0
        while done < config.n_protons:
            n = min(config.chunk_size, config.n_protons - done)
            out = run_voxel_chunk(config, tables, done, n, dose=dose)
            alive = out["alive"]
            names = (*_FIELDS, "n_steps", *((*MEASURED_FIELDS, *HIT_FIELDS) if config.scanner_active else ()))
            rows = {k: out[k][alive] for k in names}
            done += n
            if bar is not None:
                bar.update(n)
            if fn is not None:
                fn(done, config.n_protons)
            yield rows, n
    finally:
        if bar is not None:
            bar.close()


def simulate_voxel(config: VoxelSimulationConfig, *, progress: Progress = False):
    """Run ``config`` in memory; a :class:`ppnn.io.trackset.TrackSet` of the protons that reached the exit.

    The metadata records the voxel phantom (``phantom``), the run (``extra.simulation``),
    the mean steps per proton and the wall time.
    """
    t0 = time.perf_counter()
    parts: dict[str, list[np.ndarray]] = {k: [] for k in (*_FIELDS, "n_steps")}
    for rows, _n in iterate_voxel(config, progress=progress):
        for k, v in rows.items():
            parts.setdefault(k, []).append(v)
    cat = {k: np.concatenate(v) for k, v in parts.items()}
    steps = cat.pop("n_steps")
    if steps.size == 0:
        raise PhysicsConfigError(
            f"0 of {config.n_protons} protons reached the exit plane at {config.phantom.thickness_mm:g} mm of "
            f"phantom '{config.phantom.name}' (energy_MeV={config.energy_MeV:g})")
    meta = TrackSetMeta(
        phantom=config.phantom.to_json_dict(), energy_MeV=config.energy_MeV, physics=config.physics,
        seed=config.seed, protons_simulated=config.n_protons, software_version=__version__,
        source="ppnn-voxel-simulator",
        extra={"simulation": config.to_json_dict(), "protons_kept": int(steps.size),
               "mean_steps_per_proton": float(steps.mean()), "wall_time_s": round(time.perf_counter() - t0, 3),
               **({} if config.scanner is None else {"scanner": config.scanner.to_json_dict()})},
    )  # fmt: skip
    return TrackSet(z_mm=config.z_mm, meta=meta, **cat)
