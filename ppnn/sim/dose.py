"""Energy deposited by the voxel transport and the dose it gives (mGy).

:class:`DoseTally` collects what the voxel kernel scores when asked to
(:func:`ppnn.sim.voxel_transport.run_voxel_chunk` with ``dose=``): the energy deposited in
each voxel of the phantom's grid (object frame, summed over every run fed to it, e.g. the
projections of a CT) and the energy balance of the primaries (entrance energy = deposited
inside the grid + deposited outside it + carried away by secondaries + exit energy).  What
the kernel deposits where is in :mod:`ppnn.sim._voxel_kernel`; ``docs/imaging.md`` ("Dose")
lists what is approximated.

Dose of a voxel: deposited energy (MeV, times :data:`ppnn.core.constants.JOULE_PER_MeV`)
over its mass (density x volume), in mGy.  A 2-D grid (one voxel layer, infinite along y)
stands for a slab whose y extent is the beam field's: the transport is invariant along y,
the field uniform over that extent, so every slab inside it gets the same dose.  A field
without a y extent (a line, as the CT's) stands for a slab one voxel high (the image's voxel
edge, ``slab_mm``: the protons of the scan spread uniformly over the slice thickness).

:func:`rebin` puts energy and mass on another axis-aligned grid (an image) by the
overlap of the voxels (energy and mass uniform within a voxel); :func:`slice_dose` (a CT
slice, x-z) and :func:`radiograph_dose` (a radiograph, x-y) give the maps and figures of the
imaging outputs.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from ppnn.core.constants import JOULE_PER_MeV
from ppnn.core.errors import PhysicsConfigError
from ppnn.physics.materials import get_material
from ppnn.sim.voxel_phantom import VoxelGrid

__all__ = [
    "AIR_DENSITY_LIMIT_g_cm3",
    "BALANCE_FIELDS",
    "DoseTally",
    "slab_y_extent_mm",
    "voxel_mass_kg",
    "dose_mGy",
    "rebin",
    "dose_summary",
    "slice_dose",
    "radiograph_dose",
]

#: voxels of a lower mean density (g/cm3) count as air (left out of the mean dose)
AIR_DENSITY_LIMIT_g_cm3 = 0.01
#: energy-balance sums of a :class:`DoseTally`, MeV (the kernel's tally columns, in order)
BALANCE_FIELDS: tuple[str, ...] = ("entrance_MeV", "deposited_MeV", "outside_MeV", "secondaries_MeV", "exit_MeV")


class DoseTally:
    """Deposited energy on a voxel grid and the energy balance, summed over runs.

    ``energy_q`` (nz, ny, nx) int64: deposits in units of
    1 / :data:`ppnn.sim._voxel_kernel.DOSE_QUANTUM_PER_MeV` MeV (integer: the sum does not depend on
    the order of the threads); ``balance``: the :data:`BALANCE_FIELDS` sums, MeV; ``n_protons``
    started; ``keep_per_proton``: also keep every proton's (n, 5) balance row (tests).
    """

    def __init__(self, grid: VoxelGrid, *, keep_per_proton: bool = False) -> None:
        self.grid = grid
        self.energy_q = np.zeros(grid.shape, np.int64)
        self.balance = dict.fromkeys(BALANCE_FIELDS, 0.0)
        self.n_protons = 0
        self.keep_per_proton = keep_per_proton
        self.per_proton: list[np.ndarray] = []

    def add(self, energy_q: np.ndarray, rows: np.ndarray) -> None:
        """Add a chunk: its deposits ``energy_q`` (the grid's shape, int64) and balance rows (n, 5), MeV."""
        if energy_q.shape != self.energy_q.shape:
            raise PhysicsConfigError(f"DoseTally: deposits of shape {energy_q.shape}, grid {self.energy_q.shape}")
        self.energy_q += energy_q
        sums = rows.sum(axis=0)
        for k, v in zip(BALANCE_FIELDS, sums):
            self.balance[k] += float(v)
        self.n_protons += rows.shape[0]
        if self.keep_per_proton:
            self.per_proton.append(rows.copy())

    @property
    def energy_MeV(self) -> np.ndarray:
        """(nz, ny, nx) float64 deposited energy per voxel, MeV."""
        from ppnn.sim._voxel_kernel import DOSE_QUANTUM_PER_MeV

        return self.energy_q / DOSE_QUANTUM_PER_MeV

    def balance_residual(self) -> float:
        """(entrance - deposited - outside - secondaries - exit) / entrance over all protons."""
        b = self.balance
        if b["entrance_MeV"] <= 0:
            return 0.0
        return (b["entrance_MeV"] - sum(b[k] for k in BALANCE_FIELDS[1:])) / b["entrance_MeV"]


def slab_y_extent_mm(grid: VoxelGrid, field_y_mm: tuple[float, float], slab_mm: float | None = None) -> float:
    """y extent (mm) a voxel of ``grid`` stands for: its edge for a 3-D grid; for a 2-D grid the field's
    y extent, or ``slab_mm`` (default the grid's voxel edge) when the field is a line in y."""
    dx, dy, _dz = grid.voxel_mm
    if math.isfinite(dy):
        return float(dy)
    w = float(field_y_mm[1] - field_y_mm[0])
    return w if w > 0 else float(dx if slab_mm is None else slab_mm)


def voxel_mass_kg(grid: VoxelGrid, y_extent_mm: float) -> np.ndarray:
    """(nz, ny, nx) mass of every voxel, kg: density (g/cm3) x dx dz ``y_extent_mm`` (mm3) x 1e-6 kg/(g/cm3 mm3)."""
    dx, _dy, dz = grid.voxel_mm
    rho = np.array([get_material(n).density_g_cm3 for n in grid.material_names], np.float64)
    return rho[grid.material_index] * (dx * dz * y_extent_mm * 1e-6)


def dose_mGy(energy_MeV: np.ndarray, mass_kg: np.ndarray) -> np.ndarray:
    """Dose (mGy) of energies (MeV) deposited in masses (kg), elementwise; 0 where the mass is 0."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(mass_kg > 0, energy_MeV * JOULE_PER_MeV / np.where(mass_kg > 0, mass_kg, 1.0), 0.0) * 1e3


def _overlap(src_edges: np.ndarray, dst_edges: np.ndarray) -> np.ndarray:
    """(n_dst, n_src) fraction of each source bin inside each destination bin (1-D intervals)."""
    lo = np.maximum(dst_edges[:-1, None], src_edges[None, :-1])
    hi = np.minimum(dst_edges[1:, None], src_edges[None, 1:])
    return np.clip(hi - lo, 0.0, None) / np.diff(src_edges)[None, :]


def rebin(values: np.ndarray, grid: VoxelGrid, edges_mm: Mapping[str, np.ndarray],
          y_range_mm: tuple[float, float] | None = None) -> np.ndarray:
    """Sum an extensive quantity (energy, mass) of ``grid``'s voxels (nz, ny, nx) into the bins of ``edges_mm``.

    ``edges_mm`` maps an axis ("x", "y", "z") to its new bin edges (object frame, mm); an axis
    left out keeps the grid's voxels.  A 2-D grid's one layer spans ``y_range_mm`` (the field's
    y range) when "y" is rebinned.  Returns the rebinned array, axes in (z, y, x) order.
    """
    out = np.asarray(values, np.float64)
    for k, axis in enumerate(("z", "y", "x")):
        if axis not in edges_mm:
            continue
        i = 2 - k  # index in origin_mm / voxel_mm
        d = grid.voxel_mm[i]
        n = grid.shape[k]
        if math.isfinite(d):
            src = grid.origin_mm[i] + np.arange(n + 1) * d
        else:
            if y_range_mm is None:
                raise PhysicsConfigError("rebin: a 2-D grid needs y_range_mm to rebin along y")
            src = np.asarray(y_range_mm, np.float64)
        m = _overlap(src, np.asarray(edges_mm[axis], np.float64))
        # einsum's own loops, not BLAS: the sums do not depend on the BLAS thread count (a Dask worker's
        # threadpool limits), so one process and a cluster write the same bytes
        out = np.moveaxis(np.einsum("ij,j...->i...", m, np.moveaxis(out, k, 0), optimize=False), 0, k)
    return out


def dose_summary(energy_MeV: np.ndarray, mass_kg: np.ndarray, volume_mm3: np.ndarray | float) -> dict:
    """``{"dose_mGy": map, "dose_mean_mGy", "dose_center_mGy"}`` of energies and masses on one grid.

    The mean runs over the voxels whose mean density (mass / ``volume_mm3``) is at least
    :data:`AIR_DENSITY_LIMIT_g_cm3` (air left out); the centre is the voxel at the middle index of
    every axis (the middle one of an odd count, the one above the middle of an even count).
    """
    dose = dose_mGy(energy_MeV, mass_kg)
    rho = mass_kg / (np.asarray(volume_mm3, np.float64) * 1e-6)
    solid = rho >= AIR_DENSITY_LIMIT_g_cm3
    mean = float(dose[solid].mean()) if solid.any() else 0.0
    centre = float(dose[tuple(n // 2 for n in dose.shape)])
    return {"dose_mGy": dose, "dose_mean_mGy": mean, "dose_center_mGy": centre}


def _y_range(grid: VoxelGrid, field_y_mm: tuple[float, float]) -> tuple[float, float]:
    """The y range (mm) the field's protons stand for: the field's, or one voxel edge around its centre."""
    lo, hi = float(field_y_mm[0]), float(field_y_mm[1])
    if hi > lo:
        return lo, hi
    h = 0.5 * (grid.voxel_mm[0] if not math.isfinite(grid.voxel_mm[1]) else grid.voxel_mm[1])
    return lo - h, lo + h


def slice_dose(tally: DoseTally, x_edges_mm: np.ndarray, z_edges_mm: np.ndarray,
               field_y_mm: tuple[float, float], slab_mm: float) -> dict:
    """Dose of a CT slice on the image pixels ``z_edges_mm`` x ``x_edges_mm`` (object frame, mm).

    The slice stands for the slab of y extent :func:`slab_y_extent_mm` (a 2-D grid and a field that
    is a line in y: ``slab_mm``, the image's voxel edge; a 3-D grid: the voxel layer at the field's
    y, or the field's y range); :func:`dose_summary` of the (nz, nx) map.
    """
    g = tally.grid
    ly = slab_y_extent_mm(g, field_y_mm, slab_mm)
    edges: dict[str, np.ndarray] = {"x": x_edges_mm, "z": z_edges_mm}
    if math.isfinite(g.voxel_mm[1]):
        lo, hi = _y_range(g, field_y_mm)
        if field_y_mm[1] <= field_y_mm[0]:  # the voxel layer of the field's line
            y_edges = g.origin_mm[1] + np.arange(g.shape[1] + 1) * g.voxel_mm[1]
            j = int(np.clip(np.searchsorted(y_edges, lo + 0.5 * ly, side="right") - 1, 0, g.shape[1] - 1))
            lo, hi = y_edges[j], y_edges[j + 1]
        ly = hi - lo
        edges["y"] = np.array([lo, hi])
    energy = rebin(tally.energy_MeV, g, edges)[:, 0, :]
    mass = rebin(voxel_mass_kg(g, slab_y_extent_mm(g, field_y_mm, slab_mm)), g, edges)[:, 0, :]
    vol = np.diff(z_edges_mm)[:, None] * np.diff(x_edges_mm)[None, :] * ly
    return dose_summary(energy, mass, vol)


def radiograph_dose(tally: DoseTally, x_edges_mm: np.ndarray, y_edges_mm: np.ndarray,
                    field_y_mm: tuple[float, float]) -> dict:
    """Dose of a radiograph: the (ny, nx) map on its pixels (x, y edges, mm) is the mean dose of the
    object's column under each pixel (energy deposited in it over its mass, the grid's z extent);
    the mean and the centre (:func:`dose_summary`) are those of the voxels (grid z x image y x image x)."""
    g = tally.grid
    yr = _y_range(g, field_y_mm)
    edges = {"x": x_edges_mm, "y": y_edges_mm}
    energy = rebin(tally.energy_MeV, g, edges, yr)
    mass = rebin(voxel_mass_kg(g, slab_y_extent_mm(g, field_y_mm)), g, edges, yr)
    vol = g.voxel_mm[2] * np.diff(y_edges_mm)[None, :, None] * np.diff(x_edges_mm)[None, None, :]
    out = dose_summary(energy, mass, vol)
    out["dose_mGy"] = dose_mGy(energy.sum(axis=0), mass.sum(axis=0))
    return out
