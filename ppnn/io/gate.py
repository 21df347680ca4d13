"""Import GATE 10 (opengate) / GATE 9 phase-space ROOT files as a track set.

GATE's ``PhaseSpaceActor`` on thin planes writes one entry per particle entering a
plane.  Two layouts are read:

* **planes through the phantom**: many planes, the true path at each; the track set
  holds the truth (``interior_truth``);
* **a scanner's two planes** (GATE 10 ``opengate/contrib/protonct``, RTKConsortium/PCT
  ``gate/protonct.py``: trees ``PhaseSpaceIn`` / ``PhaseSpaceOut``, one run per
  projection angle): entry and exit measurements only (``interior_truth = False``).

Usage::

    ts = import_gate_phasespace(["PhaseSpaceIn.root", "PhaseSpaceOut.root"], "scan.h5",
                                angle_step_deg=0.5)

The steps (beam frame, planes, pairing by (RunID, EventID, TrackID), the exiting proton
and its ancestors, checks, resampling, nuclear codes) and the memory needed are in
``docs/gate.md``.  The beam frame and plane geometry live in :mod:`ppnn.io.gate_hits`,
the pairing in :mod:`ppnn.io.gate_pairing`, the ROOT reading in :mod:`ppnn.io.gate_root`;
this module holds the options and the driver.  Errors: :class:`TrackSetError` (one line);
dropped or guessed things: :class:`GateImportWarning`.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ppnn import __version__
from ppnn.core.errors import TrackSetError
from ppnn.io.gate_hits import (
    AXIS_LETTERS,
    BEAM_AXES,
    FRAMES,
    GateImportWarning,
    Hits,
    detect_axis,
    interp_matrix,
    to_beam_frame,
)
from ppnn.io.gate_pairing import (
    AncestryFill,
    ExitingProtons,
    check_pairing,
    dense_keys,
    fill_from_ancestry,
    place_planes,
    select_exiting,
)
from ppnn.io.gate_root import BRANCH_CANDIDATES, PROTON_PDG, TreeData, read_trees
from ppnn.io.trackset import (
    NUCLEAR_ELASTIC,
    NUCLEAR_NONE,
    NUCLEAR_NONELASTIC,
    TrackSet,
    TrackSetMeta,
    write_trackset,
)
from ppnn.physics.scattering import inv_beta2p2_MeV2

__all__ = [
    "BEAM_AXES",
    "BRANCH_CANDIDATES",
    "PROTON_PDG",
    "GateImportOptions",
    "GateImportWarning",
    "import_gate_phasespace",
    "parse_runs",
    "read_angle_table",
]


@dataclass(frozen=True)
class GateImportOptions:
    """Options of :func:`import_gate_phasespace` (validated on construction).

    Parameters
    ----------
    z_planes_mm : sequence of float, optional
        Scoring planes, mm from the entrance plane, within the recorded planes.
        Default: the recorded plane depths, shifted so the entrance is at 0.
    plane_spacing_mm : float > 0, optional
        Instead of ``z_planes_mm``: planes every this many mm, exit included.
        Refused for two-plane data (there is no interior path to resample).
    energy_MeV : float > 0, optional
        Beam energy, MeV; default: median entrance energy of the primaries.
    tree : str, optional
        Read only this tree of each file (default: every TTree).
    physics : str
        Free text stored in the metadata (``"gate:QGSP_BIC_EMZ"``).
    phantom : dict, optional
        Phantom description (JSON-able).
    protons_simulated : int >= 0, optional
        Primaries of the run(s); default: events with a proton on the entrance plane.
    seed : int, optional
        GATE's random seed, stored.
    plane_tolerance_mm : float > 0
        Entries closer than this in depth belong to the same plane.
    min_plane_fraction : float in [0, 1)
        Depth clusters with fewer proton entries than this fraction of the busiest
        plane are stray (ignored, with a warning).
    beam_axis : {"+z", "-z", "+x", "-x", "+y", "-y"}, optional
        Beam direction in GATE's world frame; default: detected from the mean
        direction of the protons (a note says so).
    plane_z_mm : sequence of float, optional
        Position of each plane tree on the beam axis (GATE world coordinate of
        that axis, mm), one per tree in reading order (files as given, trees in
        file order).  Needed when the trees hold volume-frame positions
        (GATE 9 ``useVolumeFrame``, GATE 10 ``*PositionLocal``) or no position
        along the beam axis (GATE 9 ``enableXPosition false`` for a beam along x).
    runs : (first, stop), optional
        Keep runs ``first <= RunID < stop`` (PCT's ``--min-run``/``--max-run``).
    angle_step_deg : float, optional
        Projection angle of run r: ``angle_start_deg + r * angle_step_deg``
        (protonct: 720 runs, 0.5 deg).  Stored per track as ``angle_rad``.
    angle_start_deg : float
        Angle of run 0, deg.
    angles_deg : mapping run -> deg, optional
        Instead of a step: a table of angles (:func:`read_angle_table`).
    """

    z_planes_mm: tuple[float, ...] | None = None
    plane_spacing_mm: float | None = None
    energy_MeV: float | None = None
    tree: str | None = None
    physics: str = "gate"
    phantom: dict | None = None
    protons_simulated: int | None = None
    seed: int | None = None
    plane_tolerance_mm: float = 0.05
    min_plane_fraction: float = 0.01
    beam_axis: str | None = None
    plane_z_mm: tuple[float, ...] | None = None
    runs: tuple[int, int] | None = None
    angle_step_deg: float | None = None
    angle_start_deg: float = 0.0
    angles_deg: Mapping[int, float] | None = None

    def __post_init__(self) -> None:
        def floats(name: str) -> None:
            v = getattr(self, name)
            if v is None:
                return
            try:
                a = tuple(float(x) for x in np.asarray(v, dtype=np.float64).ravel())
            except (TypeError, ValueError):
                raise TrackSetError(f"{name} must be a sequence of numbers (mm), got {v!r}") from None
            if not all(map(math.isfinite, a)):
                raise TrackSetError(f"{name} must be finite, got {v!r}")
            object.__setattr__(self, name, a)

        floats("z_planes_mm")
        floats("plane_z_mm")
        for name in ("plane_spacing_mm", "energy_MeV"):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise TrackSetError(f"{name} must be a number > 0, got {v!r}")
        if self.z_planes_mm is not None and self.plane_spacing_mm is not None:
            raise TrackSetError("give z_planes_mm or plane_spacing_mm, not both")
        if not (self.plane_tolerance_mm > 0):
            raise TrackSetError(f"plane_tolerance_mm must be > 0, got {self.plane_tolerance_mm!r}")
        if not (0 <= self.min_plane_fraction < 1):
            raise TrackSetError(f"min_plane_fraction must be in [0, 1), got {self.min_plane_fraction!r}")
        if self.beam_axis is not None and self.beam_axis not in FRAMES:
            raise TrackSetError(f"beam_axis must be one of {', '.join(BEAM_AXES)}, got {self.beam_axis!r}")
        if self.protons_simulated is not None and not (
                isinstance(self.protons_simulated, (int, np.integer)) and self.protons_simulated >= 0):
            raise TrackSetError(f"protons_simulated must be an int >= 0, got {self.protons_simulated!r}")
        if self.runs is not None:
            a, b = (int(x) for x in self.runs)
            if not (0 <= a < b):
                raise TrackSetError(f"runs must be (first, stop) with 0 <= first < stop, got {self.runs!r}")
            object.__setattr__(self, "runs", (a, b))
        if self.angle_step_deg is not None and self.angles_deg is not None:
            raise TrackSetError("give angle_step_deg or an angle table, not both")
        for name in ("angle_step_deg", "angle_start_deg"):
            v = getattr(self, name)
            if v is not None and not math.isfinite(float(v)):
                raise TrackSetError(f"{name} must be finite, got {v!r}")
        if self.angles_deg is not None:
            table = {int(k): float(v) for k, v in dict(self.angles_deg).items()}
            if not table or not all(math.isfinite(v) for v in table.values()):
                raise TrackSetError("the angle table must map runs to finite angles (deg)")
            object.__setattr__(self, "angles_deg", table)


def parse_runs(text: str) -> tuple[int, int]:
    """``"A:B"`` -> (A, B), runs A <= RunID < B (``":B"`` from 0); one-line error otherwise."""
    a, sep, b = text.partition(":")
    try:
        if not sep:
            raise ValueError
        first, stop = int(a) if a.strip() else 0, int(b)
    except ValueError:
        raise TrackSetError(f"--runs must be FIRST:STOP (runs FIRST <= RunID < STOP), got {text!r}") from None
    if not 0 <= first < stop:
        raise TrackSetError(f"--runs {text}: need 0 <= FIRST < STOP")
    return first, stop


def read_angle_table(path: str | os.PathLike) -> dict[int, float]:
    """Projection angles per run from a text file: lines ``RUN ANGLE_DEG`` (spaces or a comma).

    Lines starting with ``#`` and blank lines are ignored.  Raises a one-line
    :class:`TrackSetError` naming the file and line of a bad entry.
    """
    p = Path(path)
    try:
        lines = p.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise TrackSetError(f"{p}: cannot read the angle table: {exc}") from None
    table: dict[int, float] = {}
    for i, line in enumerate(lines, 1):
        s = line.split("#", 1)[0].replace(",", " ").split()
        if not s:
            continue
        try:
            if len(s) != 2:
                raise ValueError
            run, ang = int(s[0]), float(s[1])
            if run < 0 or not math.isfinite(ang) or run in table:
                raise ValueError
        except ValueError:
            raise TrackSetError(f"{p}:{i}: expected 'RUN ANGLE_DEG' (a new run >= 0, a finite angle), got {line.strip()!r}") from None
        table[run] = ang
    if not table:
        raise TrackSetError(f"{p}: the angle table is empty")
    return table


# --------------------------------------------------------------------------- import


def _options(options: GateImportOptions | None, kwargs: Mapping[str, Any]) -> GateImportOptions:
    """``options`` (default: the defaults) updated by keyword arguments named like its fields."""
    opts = options if options is not None else GateImportOptions()
    if kwargs:
        bad = set(kwargs) - {f.name for f in dataclasses.fields(GateImportOptions)}
        if bad:
            raise TypeError(f"import_gate_phasespace: unknown option(s) {sorted(bad)}")
        opts = dataclasses.replace(opts, **kwargs)
    return opts


def _scoring_planes(opts: GateImportOptions, w_planes: np.ndarray, hits: Hits,
                    src: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(z_in, z_out, x, y, beta)``: recorded and scoring depths (mm from the entrance plane), the
    positions (N, P_out) float32 mm on the scoring planes and the mean 1/(beta p)^2 there (MeV^-2)."""
    z_in = w_planes - w_planes[0]
    two_plane = w_planes.size == 2
    if opts.plane_spacing_mm is not None:
        if two_plane:
            raise TrackSetError("two recorded planes: the path between them is unknown, so it cannot be resampled "
                                "(--plane-spacing-mm); reconstruct on a depth grid instead (reconstruct --depth-step-mm D)")
        z_out = np.arange(0.0, z_in[-1] + 1e-9, float(opts.plane_spacing_mm))
        if z_out[-1] < z_in[-1] - 1e-6:
            z_out = np.append(z_out, z_in[-1])
        else:
            z_out[-1] = z_in[-1]
    elif opts.z_planes_mm is None:
        z_out = z_in.copy()
    else:
        z_out = np.asarray(opts.z_planes_mm, dtype=np.float64)
        if z_out.ndim != 1 or z_out.size < 2 or z_out[0] < -1e-9 or z_out[-1] > z_in[-1] + 1e-6:
            raise TrackSetError(
                f"z_planes_mm must be a 1-D array within the recorded planes [0, {z_in[-1]:.3f}] mm "
                f"(relative to the entrance plane at w = {w_planes[0]:.3f} mm)")
        if two_plane and not (z_out.size == 2 and np.allclose(z_out, z_in, atol=1e-6)):
            raise TrackSetError("two recorded planes: no interior planes can be made (z_planes_mm); reconstruct on a "
                                "depth grid instead (reconstruct --depth-step-mm D)")
    beta_in = np.mean(inv_beta2p2_MeV2(np.maximum(hits.energy[src].astype(np.float64), 1e-6)), axis=0)
    if z_out.shape == z_in.shape and np.allclose(z_out, z_in, rtol=0, atol=1e-9):
        return z_in, z_in, hits.u[src], hits.v[src], beta_in
    wm = interp_matrix(z_in, z_out)
    x = (hits.u[src].astype(np.float64) @ wm).astype(np.float32)
    y = (hits.v[src].astype(np.float64) @ wm).astype(np.float32)
    return z_in, z_out, x, y, beta_in @ wm


def _nuclear_codes(hits: Hits, is_secondary: np.ndarray, s_out: np.ndarray) -> np.ndarray:
    """(N,) int8 nuclear codes: a secondary exits -> NONELASTIC, else GATE 9's flag when present, else NONE."""
    nuclear = np.where(is_secondary, NUCLEAR_NONELASTIC, NUCLEAR_NONE).astype(np.int8)
    if hits.nuclear is not None:  # GATE 9 enableNuclearFlag: 0 none, 1 hadElastic, 2 protonInelastic
        flag = hits.nuclear[s_out]
        nuclear = np.where(is_secondary, NUCLEAR_NONELASTIC,
                           np.where(flag == 2, NUCLEAR_NONELASTIC,
                                    np.where(flag == 1, NUCLEAR_ELASTIC, NUCLEAR_NONE))).astype(np.int8)
    return nuclear


def _runs_and_angles(opts: GateImportOptions, trees: list[TreeData], hits: Hits,
                     chosen: np.ndarray) -> tuple[np.ndarray | None, np.ndarray | None]:
    """``(run_id, angle_rad)`` per track (None without RunID / without angles); angles from a table or a step."""
    has_run = trees[0].run is not None
    run_id = hits.run[chosen] if has_run else None
    angle_rad = None
    if opts.angle_step_deg is not None or opts.angles_deg is not None:
        if not has_run:
            raise TrackSetError("projection angles were given but the phase space has no RunID (one run per projection)")
        if opts.angles_deg is not None:
            runs_present = np.unique(run_id)
            missing = [int(r) for r in runs_present if int(r) not in opts.angles_deg]
            if missing:
                raise TrackSetError(f"the angle table has no angle for run(s) {missing[:10]}{' ...' if len(missing) > 10 else ''}")
            lut = np.array([opts.angles_deg.get(int(r), 0.0) for r in range(int(runs_present.max()) + 1)])
            angle_rad = np.deg2rad(lut[run_id]).astype(np.float32)
        else:
            angle_rad = np.deg2rad(opts.angle_start_deg + run_id.astype(np.float64) * opts.angle_step_deg).astype(np.float32)
    return run_id, angle_rad


def _import_extra(opts: GateImportOptions, paths: list[Any], trees: list[TreeData], axis: str, w_planes: np.ndarray,
                  hits: Hits, exiting: ExitingProtons, fill: AncestryFill, run_id: np.ndarray | None,
                  notes: list[str], warned: list[str]) -> dict[str, Any]:
    """``meta.extra`` of an imported track set: files, trees, frame, planes, branches, counts, notes, warnings."""
    b0 = trees[0].branches
    runs_list = np.unique(run_id).tolist() if run_id is not None else None
    return {
        "root_files": [str(p) for p in paths],
        "trees": [{"name": t.where, "entries": t.n_entries, "proton_entries": t.n} for t in trees],
        "beam_axis": axis,
        "frame": {k: f"{'-' if s < 0 else ''}{AXIS_LETTERS[c]}_gate" for k, (c, s) in zip(("x", "y", "z"), FRAMES[axis])},
        "recorded_planes_w_mm": [float(v) for v in w_planes],
        "entrance_w_mm": float(w_planes[0]),
        "position_point": b0.position_point,
        "energy_point": b0.energy_point,
        "branches": {"energy": b0.energy, "position": [p for p in b0.position if p], "direction": list(b0.direction),
                     "particle": b0.particle, "run": b0.run, "parent": b0.parent, "time": b0.time,
                     "nuclear": b0.nuclear},
        "events_seen": exiting.n_events,
        "exiting_events": int(exiting.chosen.size),
        "tracks_incomplete_dropped": fill.n_incomplete,
        "tracks_filled_from_primary": fill.n_from_primary,
        "exiting_secondaries": int(fill.is_secondary.sum()),
        "energy_MeV_inferred": opts.energy_MeV is None,
        "runs": runs_list,
        "run_selection": list(opts.runs) if opts.runs else None,
        "angles": ({"step_deg": opts.angle_step_deg, "start_deg": opts.angle_start_deg}
                   if opts.angle_step_deg is not None else ({"table_deg": {str(k): v for k, v in opts.angles_deg.items()}}
                                                            if opts.angles_deg is not None else None)),
        "nuclear_codes_note": ("0: the primary exits; 2: a secondary exits" + (
            "; 1: the primary scattered elastically (GATE 9 NuclearProcess)" if hits.nuclear is not None else
            "; 1 cannot be known without GATE 9's NuclearProcess flag")),
        "notes": notes,
        "warnings": warned,
    }


def import_gate_phasespace(
    root_paths: str | os.PathLike | Sequence[str | os.PathLike],
    out_path: str | os.PathLike | None,
    options: GateImportOptions | None = None,
    **kwargs: Any,
) -> TrackSet:
    """Read GATE phase-space ROOT files and write (and return) a track set.

    Parameters
    ----------
    root_paths : path or sequence of paths
        ROOT files of one scan: one tree for all planes, or one tree (or file)
        per plane (GATE 10 protonct: ``PhaseSpaceIn.root`` and ``PhaseSpaceOut.root``).
    out_path : path or None
        Track-set file to write (atomically); None: return only.
    options : GateImportOptions, optional
        Import options; keyword arguments (the option names) build or update them.

    Returns
    -------
    TrackSet
        ``source="gate-import"``; ``run_id`` and ``event_id`` per track (run 0
        without RunID: ``run_id`` then absent), ``angle_rad`` when angles are
        given; ``meta.interior_truth`` False for two-plane data; ``meta.extra``
        records the files, trees, beam axis, planes, counts, notes and warnings.

    Raises
    ------
    TrackSetError
        One line naming the file, tree or plane and the problem.  Dropped or
        guessed things emit a :class:`GateImportWarning` (also kept in
        ``extra["warnings"]``).
    """
    opts = _options(options, kwargs)
    paths = [root_paths] if isinstance(root_paths, (str, os.PathLike)) else list(root_paths)
    if not paths:
        raise TrackSetError("import_gate_phasespace: no ROOT files given")
    notes: list[str] = []
    warned: list[str] = []
    trees = read_trees(paths, tree=opts.tree, runs=opts.runs)
    names = [t.where for t in trees]
    axis = detect_axis(trees, opts.beam_axis, notes)
    volume = [t.where for t in trees if t.branches.position_frame == "volume"]
    if volume and opts.plane_z_mm is None:
        raise TrackSetError(f"{volume[0]}: positions are in the plane volume's own frame (*PositionLocal branches): "
                            f"give --plane-z-mm with each plane tree's position on the beam axis")
    hits = to_beam_frame(trees, axis, need_depth=opts.plane_z_mm is None)
    for t in trees:
        t.release()

    planes = place_planes(opts, trees, hits, axis, names, notes, warned)
    keys = dense_keys(hits, planes, trees, notes)
    exiting = select_exiting(hits, planes, keys, axis, warned)
    fill = fill_from_ancestry(hits, planes, keys, exiting, warned)
    check_pairing(hits, planes, fill, trees)
    src, chosen = fill.src, fill.chosen

    w_planes = planes.w_planes
    z_in, z_out, x, y, beta = _scoring_planes(opts, w_planes, hits, src)
    two_plane = w_planes.size == 2
    s_in, s_out = src[:, 0], src[:, -1]
    dw_in, dw_out = hits.dw[s_in].astype(np.float64), hits.dw[s_out].astype(np.float64)
    if opts.energy_MeV is None:
        prim0 = exiting.on0 & fill.is_prim
        energy_MeV = float(np.round(np.median(hits.energy[prim0] if prim0.any() else hits.energy[s_in]), 3))
    else:
        energy_MeV = float(opts.energy_MeV)
    nuclear = _nuclear_codes(hits, fill.is_secondary, s_out)
    run_id, angle_rad = _runs_and_angles(opts, trees, hits, chosen)

    extra = _import_extra(opts, paths, trees, axis, w_planes, hits, exiting, fill, run_id, notes, warned)
    if trees[0].branches.particle is None:
        notes.append("no particle branch (PDGCode, ParticleName): every entry taken as a proton (the actor's filter)")
    if hits.parent is None:
        notes.append("no ParentID: the primary is TrackID 1")
    if two_plane:
        notes.append(f"two planes {z_in[-1]:.4g} mm apart: entry and exit measurements only (no true path); "
                     f"reconstruct with --depth-step-mm")
    ps_default = max(exiting.n_events, src.shape[0])
    meta = TrackSetMeta(
        phantom=opts.phantom if opts.phantom is not None else {"name": "gate-import", "thickness_mm": float(z_in[-1])},
        energy_MeV=energy_MeV,
        physics=opts.physics,
        seed=opts.seed,
        protons_simulated=int(opts.protons_simulated if opts.protons_simulated is not None else ps_default),
        software_version=__version__,
        source="gate-import",
        extra=extra,
        interior_truth=not two_plane,
    )
    ts = TrackSet(
        z_mm=z_out, x_mm=x, y_mm=y,
        theta_in_rad=np.arctan(hits.du[s_in] / dw_in), theta_out_rad=np.arctan(hits.du[s_out] / dw_out),
        phi_in_rad=np.arctan(hits.dv[s_in] / dw_in), phi_out_rad=np.arctan(hits.dv[s_out] / dw_out),
        energy_in_MeV=hits.energy[s_in], energy_out_MeV=hits.energy[s_out],
        nuclear=nuclear, meta=meta, mean_inv_beta2p2_MeV2=beta,
        run_id=run_id, event_id=hits.event[chosen], angle_rad=angle_rad,
    )
    if out_path is not None:
        write_trackset(out_path, ts)
    return ts

