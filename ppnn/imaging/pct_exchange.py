"""Track sets to and from RTKConsortium/PCT's pair files: a scan made here goes through PCT's
``pctbinning``/``pctfdk``, and a PCT user's pairs come here for every estimator.

Export (:func:`export_pct`): one pair file per run (``run_id``; a set without runs is run 0),
rows in track order; the entrance and exit planes at ``w = w_entrance_mm`` and
``w_entrance_mm + L`` (default: centred on w = 0, as PCT's trackers at -L/2 and +L/2), the
positions and angles of the track set's first and last plane, the measurement column
(E_in, E_out) in MeV or, with ``wepl=True``, (0, WEPL mm) (:func:`ppnn.imaging.wepl.wepl_mm`),
the TrackID 1 for a primary and 2 for an exiting secondary (``nuclear`` code 2).

Import (:func:`import_pct`): every file is one run (its number from the name,
:func:`ppnn.io.pct_pairs.run_of_file`), the runs in ascending order; a two-plane track set
(``interior_truth`` False, ``z_mm = [0, w_out - w_in]``) with the positions, the projected
angles ``atan(du/dw)``, ``atan(dv/dw)``, the energies (a WEPL file: E_in = ``energy_MeV`` and
E_out from the CSDA range in water, :func:`ppnn.imaging.wepl.energy_out_for_wepl_MeV`), the
nuclear code 2 for TrackID > 1, ``run_id`` and, given a step, ``angle_rad``.

Round trip (track set -> pairs -> track set): positions, energies, run ids and the order are
exact (float32 both sides); the angles pass through float32 unit vectors and come back within
a few float32 ulps. Units: mm, MeV, rad.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ppnn import __version__
from ppnn.core.errors import TrackSetError
from ppnn.imaging.wepl import energy_out_for_wepl_MeV, wepl_mm
from ppnn.io.pct_pairs import (
    PAIR_COLUMNS,
    PairFileError,
    angles_from_directions,
    carries_wepl,
    directions_from_angles,
    read_pair_file,
    run_of_file,
    write_pair_file,
)
from ppnn.io.trackset import NUCLEAR_NONE, NUCLEAR_NONELASTIC, TrackSet, TrackSetMeta, open_trackset, write_trackset

__all__ = ["PCTImportOptions", "pair_file_name", "pairs_of_tracks", "export_pct", "import_pct"]

_FIELDS = ("theta_in_rad", "theta_out_rad", "phi_in_rad", "phi_out_rad", "energy_in_MeV", "energy_out_MeV", "nuclear")


def pair_file_name(out: str | os.PathLike, run: int) -> Path:
    """The file of run ``run`` for the output name ``out``: ``pairs.mhd`` -> ``pairs0007.mhd``."""
    out = Path(out)
    return out.with_name(f"{out.stem}{run:04d}{out.suffix}")


def pairs_of_tracks(fields: dict[str, np.ndarray], w_in_mm: float, w_out_mm: float, *,
                    wepl: bool = False) -> np.ndarray:
    """The (N, 5, 3) float32 pair rows of ``fields`` (entrance/exit ``x_in``, ``y_in``, ``x_out``,
    ``y_out`` mm and the :data:`_FIELDS` of a track set), the planes at ``w_in_mm``/``w_out_mm``."""
    n = fields["x_in"].shape[0]
    a = np.empty((n, PAIR_COLUMNS, 3), dtype=np.float32)
    a[:, 0, 0], a[:, 0, 1], a[:, 0, 2] = fields["x_in"], fields["y_in"], w_in_mm
    a[:, 1, 0], a[:, 1, 1], a[:, 1, 2] = fields["x_out"], fields["y_out"], w_out_mm
    a[:, 2] = directions_from_angles(fields["theta_in_rad"], fields["phi_in_rad"])
    a[:, 3] = directions_from_angles(fields["theta_out_rad"], fields["phi_out_rad"])
    if wepl:
        a[:, 4, 0] = 0.0
        a[:, 4, 1] = wepl_mm(fields["energy_in_MeV"], fields["energy_out_MeV"])
    else:
        a[:, 4, 0], a[:, 4, 1] = fields["energy_in_MeV"], fields["energy_out_MeV"]
    a[:, 4, 2] = np.where(fields["nuclear"] == NUCLEAR_NONELASTIC, 2.0, 1.0)
    return a


def export_pct(tracks_path: str | os.PathLike, out: str | os.PathLike, *, wepl: bool = False,
               w_entrance_mm: float | None = None) -> list[Path]:
    """Write the track set ``tracks_path`` as PCT pair files named after ``out`` (see the module
    docstring); returns the files written, in run order. ``out`` must end in ``.mhd`` or ``.mha``."""
    if Path(out).suffix not in (".mhd", ".mha"):
        raise PairFileError(f"{out}: a pair file name ends in .mhd (or .mha)")
    with open_trackset(tracks_path) as reader:
        n = reader.n_tracks
        if n == 0:
            raise TrackSetError(f"{tracks_path}: no tracks to export")
        xs = reader.read_plane_columns("x_mm", [0, -1])
        ys = reader.read_plane_columns("y_mm", [0, -1])
        names = list(_FIELDS) + (["run_id"] if "run_id" in reader.optional_fields else [])
        f = reader.read_fields(slice(0, n), names)
        length_mm = float(reader.z_mm[-1] - reader.z_mm[0])
    f.update(x_in=xs[:, 0], x_out=xs[:, 1], y_in=ys[:, 0], y_out=ys[:, 1])
    w_in = -0.5 * length_mm if w_entrance_mm is None else float(w_entrance_mm)
    pairs = pairs_of_tracks(f, w_in, w_in + length_mm, wepl=wepl)
    run_id = f.get("run_id", np.zeros(n, dtype=np.int32))
    written = []
    for r in np.unique(run_id):
        written.append(write_pair_file(pair_file_name(out, int(r)), pairs[run_id == r]))
    return written


@dataclass(frozen=True)
class PCTImportOptions:
    """How to read pair files into a track set.

    energy_MeV : beam energy, MeV (required for WEPL files: their E_in; default the median E_in).
    physics : the physics label stored in the track set (``"full"`` unless known otherwise).
    angle_step_deg, angle_start_deg : projection angle of run r = start + r * step, deg (None: no angles).
    """

    energy_MeV: float | None = None
    physics: str = "full"
    angle_step_deg: float | None = None
    angle_start_deg: float = 0.0

    def __post_init__(self) -> None:
        if self.energy_MeV is not None and not (math.isfinite(self.energy_MeV) and self.energy_MeV > 0):
            raise TrackSetError(f"energy_MeV must be > 0, got {self.energy_MeV}")
        for name in ("angle_step_deg", "angle_start_deg"):
            v = getattr(self, name)
            if v is not None and not math.isfinite(v):
                raise TrackSetError(f"{name} must be finite, got {v}")


def _read_runs(paths: Sequence[str | os.PathLike]) -> tuple[list[int], list[np.ndarray]]:
    """Runs (ascending) and their pair arrays; one line for no files, a repeated run, a file
    without rows, or planes that differ between rows or files."""
    if not paths:
        raise PairFileError("no pair files given (no runs)")
    by_run: dict[int, Path] = {}
    for p in paths:
        r = run_of_file(p)
        if r in by_run:
            raise PairFileError(f"{p}: run {r} is also {by_run[r]}")
        by_run[r] = Path(p)
    runs = sorted(by_run)
    arrays = [read_pair_file(by_run[r]) for r in runs]
    w_ref = None
    for r, a in zip(runs, arrays, strict=True):
        where = f"{by_run[r]}: "
        if a.shape[0] == 0:
            raise PairFileError(f"{where}no protons in the run")
        w = (a[0, 0, 2], a[0, 1, 2])
        if np.any(a[:, 0, 2] != w[0]) or np.any(a[:, 1, 2] != w[1]):
            raise PairFileError(f"{where}the entrance or exit w differs between rows (one tracker plane per side)")
        if not w[1] > w[0]:
            raise PairFileError(f"{where}the exit plane w = {w[1]:g} mm is not downstream of the entrance w = {w[0]:g} mm")
        if w_ref is not None and w != w_ref:
            raise PairFileError(f"{where}planes at w = {w} mm, other runs at {w_ref} mm")
        w_ref = w
    return runs, arrays


def import_pct(paths: Sequence[str | os.PathLike], out_path: str | os.PathLike | None = None,
               options: PCTImportOptions = PCTImportOptions()) -> TrackSet:
    """Read PCT pair files (one per run) into a two-plane track set; write it to ``out_path`` if given.

    Bad input (no files, an unreadable or malformed file, a WEPL file without ``energy_MeV``,
    planes that differ, a direction not along +w) -> :class:`ppnn.core.errors.TrackSetError`."""
    runs, arrays = _read_runs(paths)
    a = np.concatenate(arrays, axis=0)
    run_id = np.concatenate([np.full(x.shape[0], r, dtype=np.int32) for r, x in zip(runs, arrays, strict=True)])
    w_in, w_out = float(a[0, 0, 2]), float(a[0, 1, 2])
    wepl_file = carries_wepl(a)
    if wepl_file and options.energy_MeV is None:
        raise PairFileError(f"{paths[0]}: the pairs carry WEPL, not energies: give the beam energy (--energy-MeV)")
    energy = options.energy_MeV if options.energy_MeV is not None else float(np.median(a[:, 4, 0]))
    if wepl_file:
        e_in = np.full(a.shape[0], energy, dtype=np.float32)
        e_out = energy_out_for_wepl_MeV(energy, a[:, 4, 1].astype(np.float64)).astype(np.float32)
    else:
        e_in, e_out = a[:, 4, 0], a[:, 4, 1]
    th_in, ph_in = angles_from_directions(a[:, 2], f"{paths[0]}: entrance ")
    th_out, ph_out = angles_from_directions(a[:, 3], f"{paths[0]}: exit ")
    angle = None
    if options.angle_step_deg is not None:
        angle = np.deg2rad(options.angle_start_deg + run_id * options.angle_step_deg).astype(np.float32)
    meta = TrackSetMeta(
        phantom={"name": "pct-pairs", "thickness_mm": w_out - w_in}, energy_MeV=energy, physics=options.physics,
        seed=None, protons_simulated=int(a.shape[0]), software_version=__version__, source="pct-pairs",
        extra={"pair_files": [str(p) for p in paths], "runs": runs, "planes_w_mm": [w_in, w_out],
               "measurement": "wepl" if wepl_file else "energy"},
        interior_truth=False,
    )
    ts = TrackSet(
        z_mm=np.array([0.0, w_out - w_in]), x_mm=a[:, :2, 0], y_mm=a[:, :2, 1],
        theta_in_rad=th_in, theta_out_rad=th_out, phi_in_rad=ph_in, phi_out_rad=ph_out,
        energy_in_MeV=e_in, energy_out_MeV=e_out,
        nuclear=np.where(a[:, 4, 2] > 1, NUCLEAR_NONELASTIC, NUCLEAR_NONE).astype(np.int8),
        meta=meta, run_id=run_id, angle_rad=angle,
    )
    if out_path is not None:
        write_trackset(out_path, ts)
    return ts
