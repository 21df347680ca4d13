"""Import GATE 10 (opengate) / GATE 9 phase-space ROOT files as a track set.

GATE's ``PhaseSpaceActor`` on thin planes writes one entry per particle
entering a plane (``docs/gate.md``).  Two layouts are common:

* **planes through the phantom** (the study's set-up): many planes, the true
  path at each; the track set holds the truth (``interior_truth``);
* **a scanner's two planes** (GATE 10 ``opengate/contrib/protonct`` and
  RTKConsortium/PCT ``gate/protonct.py``: 1 nm vacuum planes at z = -110 and
  +110 mm, trees ``PhaseSpaceIn`` / ``PhaseSpaceOut``, one run per projection
  angle of a rotating phantom): entry and exit measurements only, so the track
  set says ``interior_truth = False`` and estimators reconstruct on a depth
  grid of the user's choice.

Steps (all vectorised): read the proton entries of every tree
(:mod:`ppnn.io.gate_root`); find the beam axis (``+z`` ... ``-y``, from the
mean direction unless given) and turn GATE's frame into the beam frame (u, v,
w), w along the beam; find the planes (clusters of depths, or one plane per
tree placed by ``plane_z_mm``); pair entries by (RunID, EventID, TrackID) as
PCT's ``pctpairprotons.py`` pairs on (RunID, EventID); follow the exiting
proton of each event (the most energetic proton entering the last plane going
forward), fill the planes it did not cross from its ancestors (``ParentID``)
and, for the planes before its first one, from the event's primary (TrackID 1
when ``ParentID`` is absent); check the pairing (duplicates, event ranges,
time order, energy order, entrance-exit correlation) and refuse or warn in one
line; resample onto the scoring planes; write the track-set format with the
run of every track and, when given, its projection angle.

Nuclear codes: the exiting proton is a secondary -> :data:`NUCLEAR_NONELASTIC`;
the primary -> :data:`NUCLEAR_NONE`, or the GATE 9 flag ``NuclearProcess`` of
its exit entry when present (1 hadElastic -> :data:`NUCLEAR_ELASTIC`, 2 ->
:data:`NUCLEAR_NONELASTIC`).

Memory: the proton entries take 56 bytes each, the pairing peaks at about
200 bytes per entry (tracemalloc: 0.80 GB for 4.0 million entries, 20 000
events x 201 planes); a 10^5-proton, 201-plane run needs about 4 GB.
"""

from __future__ import annotations

import dataclasses
import math
import os
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ppnn import __version__
from ppnn.core.errors import TrackSetError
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

#: beam axis -> (u, v, w) as (GATE component index 0=x 1=y 2=z, sign); proper rotations, w along the beam
_FRAMES: dict[str, tuple[tuple[int, int], tuple[int, int], tuple[int, int]]] = {
    "+z": ((0, 1), (1, 1), (2, 1)),
    "-z": ((0, -1), (1, 1), (2, -1)),
    "+x": ((2, -1), (1, 1), (0, 1)),
    "-x": ((2, 1), (1, 1), (0, -1)),
    "+y": ((2, 1), (0, 1), (1, 1)),
    "-y": ((0, 1), (2, 1), (1, -1)),
}
BEAM_AXES: tuple[str, ...] = tuple(_FRAMES)  #: accepted values of ``beam_axis``
_AXIS = "xyz"
_MAX_GENERATIONS = 16  # ancestry depth followed when filling planes of a secondary
_BROAD_BEAM_MM = 10.0  # entrance spread above which the entrance-exit correlation is tested (MCS over
# 300 mm of water is about 6 mm rms, Gottschalk 2010 NIM B 268 1529: a real pairing then has r > 0.8)
_MIN_CORRELATION = 0.5  # below this the exit positions do not follow from the entrance ones
_MAX_BAD_FRACTION = 0.01  # tolerated fraction of backwards times / energy gains / unmatched events
_MAX_DUPLICATE_FRACTION = 0.1  # tolerated fraction of tracks entering one plane twice (backscatter re-entries
# are far rarer; runs merged without RunID, or two jobs' files of one plane, give 50-100 %)
_ENERGY_GAIN_MeV = 1.0  # a proton may not gain more than this between two planes


class GateImportWarning(UserWarning):
    """Something in the phase space was dropped or guessed (the text says what)."""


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
        if self.beam_axis is not None and self.beam_axis not in _FRAMES:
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


# --------------------------------------------------------------------------- hits
@dataclass
class _Hits:
    """Proton entries of all trees in the beam frame (one element per entry)."""

    tree: np.ndarray  # int32 index into the tree list
    run: np.ndarray  # int32 (0 without RunID)
    event: np.ndarray  # int64
    track: np.ndarray  # int32
    parent: np.ndarray | None  # int32
    u: np.ndarray  # float32 transverse, mm
    v: np.ndarray
    w: np.ndarray | None  # float64 depth along the beam, mm (None: from plane_z_mm)
    du: np.ndarray  # float32 direction cosines in the beam frame
    dv: np.ndarray
    dw: np.ndarray
    energy: np.ndarray  # float32, MeV
    time: np.ndarray | None  # float64, ns
    nuclear: np.ndarray | None  # int8 GATE 9 NuclearProcess


def _warn(msg: str, log: list[str]) -> None:
    log.append(msg)
    warnings.warn(msg, GateImportWarning, stacklevel=3)


def _common(trees: list[TreeData], attr: str) -> bool:
    """True when every tree has the optional array ``attr``; refuses a mix for RunID."""
    have = [getattr(t, attr) is not None for t in trees]
    if attr == "run" and any(have) and not all(have):
        a = trees[have.index(True)].where
        b = trees[have.index(False)].where
        raise TrackSetError(f"{a} has a RunID branch but {b} has none: files written with different attributes")
    return all(have)


def _detect_axis(trees: list[TreeData], given: str | None, notes: list[str]) -> str:
    n = sum(t.n for t in trees)
    mean = np.array([sum(float(t.dir[c].astype(np.float64).sum()) for t in trees) / n for c in range(3)])
    text = f"({mean[0]:.3f}, {mean[1]:.3f}, {mean[2]:.3f})"
    c = int(np.argmax(np.abs(mean)))
    if given is not None:
        (ci, s) = _FRAMES[given][2]
        if s * mean[ci] <= 0:
            raise TrackSetError(
                f"beam axis {given} given, but the protons travel along {'+' if mean[c] > 0 else '-'}{_AXIS[c]} "
                f"(mean direction {text}): give --beam-axis={'+' if mean[c] > 0 else '-'}{_AXIS[c]}")
        return given
    if abs(mean[c]) < 0.5:
        raise TrackSetError(f"cannot tell the beam axis from the mean proton direction {text}: give --beam-axis")
    axis = f"{'+' if mean[c] > 0 else '-'}{_AXIS[c]}"
    notes.append(f"beam axis {axis} detected from the mean proton direction {text}; --beam-axis overrides it")
    return axis


def _to_beam_frame(trees: list[TreeData], axis: str, need_depth: bool) -> _Hits:
    (cu, su), (cv, sv), (cw, sw) = _FRAMES[axis]
    for t in trees:
        for c in (cu, cv):
            if t.pos[c] is None:
                raise TrackSetError(
                    f"{t.where}: no transverse position {_AXIS[c]} (branch missing): with the beam along "
                    f"{axis} the positions {_AXIS[cu]} and {_AXIS[cv]} are needed")
        if need_depth and t.pos[cw] is None:
            raise TrackSetError(
                f"{t.where}: no position along the beam axis {axis} ({_AXIS[cw]} branch missing, e.g. GATE 9 "
                f"enable{_AXIS[cw].upper()}Position false): give --plane-z-mm with each plane tree's "
                f"{_AXIS[cw]}, in reading order")

    has_run, has_parent = _common(trees, "run"), _common(trees, "parent")
    has_time, has_nuc = _common(trees, "time"), _common(trees, "nuclear")
    for t in trees:
        t.n_kept = t.n

    def move(name: str, comp: int | None, sign: int, dtype: Any) -> np.ndarray:
        """Concatenate one field over the trees, freeing each tree's copy as it goes (bounded peak)."""
        parts = []
        for t in trees:
            holder = getattr(t, name)
            a = holder if comp is None else holder[comp]
            parts.append((a if sign > 0 else -a).astype(dtype, copy=False))
            empty = np.zeros(0, a.dtype)
            if comp is None:
                setattr(t, name, empty)
            else:
                holder[comp] = empty
        return np.concatenate(parts)

    return _Hits(
        tree=np.concatenate([np.full(t.n, i, np.int32) for i, t in enumerate(trees)]),
        run=move("run", None, 1, np.int32) if has_run else np.zeros(sum(t.n for t in trees), np.int32),
        event=move("event", None, 1, np.int64),
        track=move("track", None, 1, np.int32),
        parent=move("parent", None, 1, np.int32) if has_parent else None,
        u=move("pos", cu, su, np.float32),
        v=move("pos", cv, sv, np.float32),
        w=move("pos", cw, sw, np.float64) if need_depth else None,
        du=move("dir", cu, su, np.float32),
        dv=move("dir", cv, sv, np.float32),
        dw=move("dir", cw, sw, np.float32),
        energy=move("energy", None, 1, np.float32),
        time=move("time", None, 1, np.float64) if has_time else None,
        nuclear=move("nuclear", None, 1, np.int8) if has_nuc else None,
    )


def _depth_table(trees: list[TreeData], axis: str, w_protons: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distinct depths w (mm, rounded to 1e-6) of the entries of all particles of all trees, and their counts."""
    c, s = _FRAMES[axis][2]
    vals = [np.round(w_protons, 6), *(np.round(s * t.other_hist[c][0], 6) for t in trees)]
    cnts = [np.ones(w_protons.size, np.int64), *(t.other_hist[c][1] for t in trees)]
    v, inv = np.unique(np.concatenate(vals), return_inverse=True)
    return v, np.bincount(inv, weights=np.concatenate(cnts)).astype(np.int64)


def _cluster_planes(w: np.ndarray, uw: np.ndarray, cnt: np.ndarray, tol_mm: float,
                    min_fraction: float) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Cluster entry depths into planes.

    ``uw``, ``cnt``: distinct depths of the entries of all particles and their
    counts; ``w``: the proton entries' depths.  Returns the plane depths (P,),
    each proton entry's plane index (-1: a stray depth) and the stray depths as text.
    """
    inv = np.clip(np.searchsorted(uw, np.round(w, 6)), 0, uw.size - 1)
    cluster = np.concatenate([[0], np.cumsum(np.diff(uw) > tol_mm)])
    n_cl = int(cluster[-1]) + 1
    per_cl = np.bincount(cluster, weights=cnt, minlength=n_cl)
    order = np.lexsort((-cnt, cluster))  # representative depth: the most frequent value of the cluster
    first = np.unique(cluster[order], return_index=True)[1]
    rep = uw[order[first]]
    keep = per_cl >= min_fraction * per_cl.max()
    new_id = np.full(n_cl, -1, dtype=np.int64)
    new_id[keep] = np.arange(int(keep.sum()))
    stray = [f"w = {rep[i]:.4g} mm ({int(per_cl[i])})" for i in np.flatnonzero(~keep)]
    return rep[keep], new_id[cluster[inv]], stray


def _interp_matrix(z_in: np.ndarray, z_out: np.ndarray) -> np.ndarray:
    """(P_in, P_out) matrix W with values_out = values_in @ W (linear interpolation in z)."""
    j = np.clip(np.searchsorted(z_in, z_out, side="right") - 1, 0, z_in.size - 2)
    wt = (z_out - z_in[j]) / (z_in[j + 1] - z_in[j])
    m = np.zeros((z_in.size, z_out.size))
    cols = np.arange(z_out.size)
    m[j, cols] = 1.0 - wt
    m[j + 1, cols] += wt
    return m


def _range_text(run: np.ndarray, event: np.ndarray) -> str:
    if event.size == 0:
        return "no events"
    r = f"run {run.min()}" if run.min() == run.max() else f"runs {run.min()}..{run.max()}"
    return f"events {event.min()}..{event.max()} ({r})"


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    a = a - a.mean()
    b = b - b.mean()
    den = math.sqrt(float((a * a).sum()) * float((b * b).sum()))
    return float((a * b).sum()) / den if den > 0 else 1.0


# --------------------------------------------------------------------------- import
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
    opts = options if options is not None else GateImportOptions()
    if kwargs:
        bad = set(kwargs) - {f.name for f in dataclasses.fields(GateImportOptions)}
        if bad:
            raise TypeError(f"import_gate_phasespace: unknown option(s) {sorted(bad)}")
        opts = dataclasses.replace(opts, **kwargs)
    paths = [root_paths] if isinstance(root_paths, (str, os.PathLike)) else list(root_paths)
    if not paths:
        raise TrackSetError("import_gate_phasespace: no ROOT files given")
    notes: list[str] = []
    warned: list[str] = []
    trees = read_trees(paths, tree=opts.tree, runs=opts.runs)
    names = [t.where for t in trees]
    axis = _detect_axis(trees, opts.beam_axis, notes)
    volume = [t.where for t in trees if t.branches.position_frame == "volume"]
    if volume and opts.plane_z_mm is None:
        raise TrackSetError(f"{volume[0]}: positions are in the plane volume's own frame (*PositionLocal branches): "
                            f"give --plane-z-mm with each plane tree's position on the beam axis")
    hits = _to_beam_frame(trees, axis, need_depth=opts.plane_z_mm is None)
    for t in trees:
        t.release()
    sw = _FRAMES[axis][2][1]

    # --- planes
    if opts.plane_z_mm is not None:
        if len(opts.plane_z_mm) != len(trees):
            raise TrackSetError(f"--plane-z-mm gives {len(opts.plane_z_mm)} position(s) for {len(trees)} plane tree(s) "
                                f"({', '.join(names)})")
        w_tree = sw * np.asarray(opts.plane_z_mm, dtype=np.float64)
        if np.unique(w_tree).size != w_tree.size:
            raise TrackSetError(f"--plane-z-mm places two trees at the same position: {list(opts.plane_z_mm)}")
        order = np.argsort(w_tree)
        w_planes = w_tree[order]
        tree_plane = np.empty(len(trees), dtype=np.int64)
        tree_plane[order] = np.arange(len(trees))
        plane = tree_plane[hits.tree]
        notes.append("planes placed by --plane-z-mm (recorded depths ignored)")
    else:
        uw, cnt = _depth_table(trees, axis, hits.w)
        w_planes, plane, stray = _cluster_planes(hits.w, uw, cnt, opts.plane_tolerance_mm, opts.min_plane_fraction)
        if w_planes.size == 1 and len(trees) >= 2:
            raise TrackSetError(
                f"all {len(trees)} trees record the same depth (w = {w_planes[0]:.4g} mm): positions in the volume "
                f"frame (GATE 9 useVolumeFrame)? give --plane-z-mm with each plane tree's position on the beam axis")
        if w_planes.size < 2:
            raise TrackSetError(f"found {w_planes.size} plane(s) at w = {w_planes.tolist()} mm along {axis}; "
                                f"need at least 2 (entrance and exit)")
        if (plane < 0).any():
            _warn(f"ignored {int((plane < 0).sum())} proton entries at {len(stray)} stray depth(s) (fewer than "
                  f"{100 * opts.min_plane_fraction:g} % of the busiest plane's entries, all particles): {', '.join(stray[:5])}"
                  f"{' ...' if len(stray) > 5 else ''}", warned)
    n_pl = int(w_planes.size)
    last = n_pl - 1
    ok = plane >= 0
    # the tree that fills each plane most (names planes in messages)
    pt = np.bincount(plane[ok] * len(trees) + hits.tree[ok], minlength=n_pl * len(trees)).reshape(n_pl, len(trees))
    plane_name = [f"plane {k} (w = {w_planes[k]:.4g} mm, {names[int(np.argmax(pt[k]))]})" for k in range(n_pl)]

    # --- dense keys: (run, event) -> event index, (event, track) -> track key
    ev_ids, evd = np.unique((hits.run.astype(np.int64) << 32) | hits.event, return_inverse=True)
    evd = evd.astype(np.int64, copy=False)
    tmax = int(hits.track.max()) + 1
    idx = np.flatnonzero(ok)
    k2 = (evd[idx] * tmax + hits.track[idx]) * n_pl + plane[idx]
    order = np.argsort(k2, kind="stable")  # stable: the earlier entry of a re-entry comes first
    idx, k2 = idx[order], k2[order]
    del order
    first = np.ones(idx.size, dtype=bool)
    first[1:] = k2[1:] != k2[:-1]
    # duplicates: (RunID, EventID, TrackID) seen more than once on one plane
    grp = np.flatnonzero(first)
    size = np.diff(np.r_[grp, idx.size])
    gpl = plane[idx[grp]]
    n_keys = np.bincount(gpl, minlength=n_pl)
    n_dup = np.bincount(gpl[size > 1], minlength=n_pl)
    frac = n_dup / np.maximum(n_keys, 1)
    if frac.max() > _MAX_DUPLICATE_FRACTION:
        k = int(np.argmax(frac))
        what = "(EventID, TrackID)" if trees[0].run is None else "(RunID, EventID, TrackID)"
        raise TrackSetError(
            f"{plane_name[k]}: {int(n_dup[k])} of {int(n_keys[k])} {what} have several entries: "
            + ("runs written without RunID (add RunID to the actor's attributes) or " if trees[0].run is None else "")
            + "files of several jobs given together (import each job separately)")
    if n_dup.sum():
        notes.append(f"kept the first entry of {int(n_dup.sum())} track(s) entering a plane twice (re-entries "
                     f"after backscatter)")
    idx, k2 = idx[first], k2[first]
    ks, ps = k2 // n_pl, k2 % n_pl
    kstart = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]])
    kcount = np.diff(np.r_[kstart, ks.size])
    ukeys = ks[kstart]
    event_of = evd[idx[kstart]]
    parent_of = hits.parent[idx[kstart]] if hits.parent is not None else None

    # --- events on the entrance plane, exiting protons on the last plane
    on0 = ok & (plane == 0)
    ev_in = np.unique(evd[on0])
    n_events = int(ev_in.size)
    cand = np.flatnonzero(ok & (plane == last) & (hits.dw > 0))
    if cand.size == 0:
        raise TrackSetError(
            f"no proton reaches the last plane going forward along the beam axis {axis} ({plane_name[last]}; "
            f"{n_events} events on the entrance plane): is the beam axis right (--beam-axis)?")
    cand = cand[np.lexsort((-hits.energy[cand], evd[cand]))]
    chosen = cand[np.unique(evd[cand], return_index=True)[1]]
    ev_out = evd[chosen]
    unmatched = ~np.isin(ev_out, ev_in)
    if unmatched.mean() > _MAX_BAD_FRACTION:
        e0, e1 = hits.event[chosen], hits.event[on0]
        r0, r1 = hits.run[chosen], hits.run[on0]
        raise TrackSetError(
            f"the planes disagree on the events: {int(unmatched.sum())} of {ev_out.size} events with a proton on "
            f"{plane_name[last]} ({_range_text(r0, e0)}) have no entry on {plane_name[0]} ({_range_text(r1, e1)}): "
            f"files of different runs or jobs?")
    # entrance events outside the exit plane's event range of their run (a cut or shifted exit file)
    run_of_ev = (ev_ids >> 32).astype(np.int64)
    evnum = ev_ids & 0xFFFFFFFF
    nrun = int(run_of_ev.max()) + 1
    lo = np.full(nrun, np.iinfo(np.int64).max)
    hi = np.full(nrun, -1)
    np.minimum.at(lo, run_of_ev[ev_out], evnum[ev_out])
    np.maximum.at(hi, run_of_ev[ev_out], evnum[ev_out])
    outside = (evnum[ev_in] < lo[run_of_ev[ev_in]]) | (evnum[ev_in] > hi[run_of_ev[ev_in]])
    if outside.sum() > max(50, 0.05 * ev_in.size):
        e1, r1 = hits.event[on0], hits.run[on0]
        raise TrackSetError(
            f"the planes disagree on the event range: {int(outside.sum())} of {ev_in.size} events on "
            f"{plane_name[0]} ({_range_text(r1, e1)}) lie outside the range of {plane_name[last]} "
            f"({_range_text(hits.run[chosen], hits.event[chosen])}): a truncated file, or files of different jobs?")
    if unmatched.any():
        _warn(f"{int(unmatched.sum())} exiting protons have no entry of their event on the entrance plane "
              f"(dropped)", warned)
    n_sel = chosen.size

    # --- fill (n_sel, P) entry tables: the track itself, then its ancestors (ParentID)
    src = np.full((n_sel, n_pl), -1, dtype=np.int64)
    cur = evd[chosen] * tmax + hits.track[chosen]
    alive = np.ones(n_sel, dtype=bool)
    for _ in range(_MAX_GENERATIONS if parent_of is not None else 1):  # generations, vectorised over tracks
        kpos = np.clip(np.searchsorted(ukeys, cur), 0, ukeys.size - 1)
        alive &= ukeys[kpos] == cur
        rows = np.flatnonzero(alive)
        if rows.size == 0:
            break
        cnt = kcount[kpos[rows]]
        rep_rows = np.repeat(rows, cnt)
        offs = np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        ent = np.repeat(kstart[kpos[rows]], cnt) + offs
        pl = ps[ent]
        empty = src[rep_rows, pl] < 0
        src[rep_rows[empty], pl[empty]] = idx[ent[empty]]
        if parent_of is None:
            break
        par = parent_of[kpos]
        alive &= (par > 0) & (src < 0).any(axis=1)
        cur = event_of[kpos] * tmax + par
    # --- planes before the first one the chain crossed: from the event's primary
    is_prim = (hits.parent == 0) if hits.parent is not None else (hits.track == 1)
    prim_track = np.full(ev_ids.size, tmax, dtype=np.int64)
    np.minimum.at(prim_track, evd[is_prim], hits.track[is_prim].astype(np.int64))
    filled = src >= 0
    first_pl = np.where(filled.any(axis=1), np.argmax(filled, axis=1), n_pl)
    r_, p_ = np.nonzero(~filled & (np.arange(n_pl)[None, :] < first_pl[:, None]))
    pk = prim_track[evd[chosen[r_]]]
    q = (evd[chosen[r_]] * tmax + pk) * n_pl + p_
    pos = np.clip(np.searchsorted(k2, q), 0, max(k2.size - 1, 0))
    hit = (pk < tmax) & (k2[pos] == q) if k2.size else np.zeros(q.size, bool)
    src[r_[hit], p_[hit]] = idx[pos[hit]]
    complete = (src >= 0).all(axis=1) & ~unmatched
    from_primary = np.zeros(n_sel, dtype=bool)
    from_primary[r_[hit]] = True
    n_from_primary = int((from_primary & complete).sum())
    n_incomplete = int((~complete & ~unmatched).sum())
    if n_incomplete:
        miss = np.argmax(src[~complete & ~unmatched] < 0, axis=1)
        _warn(f"dropped {n_incomplete} of {n_sel} exiting protons with a plane their ancestry does not cover "
              f"(first missing: {plane_name[int(np.bincount(miss).argmax())]})", warned)
    src, chosen = src[complete], chosen[complete]
    back = hits.dw[src[:, 0]] <= 0
    if back.any():
        _warn(f"dropped {int(back.sum())} exiting protons whose entrance entry goes backwards", warned)
        src, chosen = src[~back], chosen[~back]
    if src.shape[0] == 0:
        raise TrackSetError(f"no exiting proton has an entry on every plane ({n_incomplete} incomplete tracks)")
    is_secondary = (hits.parent[chosen] != 0) if hits.parent is not None else (hits.track[chosen] != 1)

    # --- pairing checks on tracks that are the same track at entrance and exit
    same = hits.track[src[:, 0]] == hits.track[src[:, -1]]
    if hits.time is not None and same.sum() >= 20:
        t_in, t_out = hits.time[src[same, 0]], hits.time[src[same, -1]]
        bad = (t_out < t_in).mean()
        if bad > _MAX_BAD_FRACTION:
            raise TrackSetError(
                f"time runs backwards between {plane_name[0]} and {plane_name[last]} for {100 * bad:.0f} % of the "
                f"protons ({trees[0].branches.time}): plane files from different jobs?")
    if same.sum() >= 20:
        gain = (hits.energy[src[same, -1]] - hits.energy[src[same, 0]] > _ENERGY_GAIN_MeV).mean()
        if gain > _MAX_BAD_FRACTION:
            raise TrackSetError(
                f"{100 * gain:.0f} % of the protons gain energy between {plane_name[0]} and {plane_name[last]}: "
                f"plane files from different jobs?")
    prim_rows = np.flatnonzero(~is_secondary)
    if prim_rows.size >= 50:
        s0 = src[prim_rows, 0]
        for comp, dcomp in (("u", "du"), ("v", "dv")):
            a0 = getattr(hits, comp)[s0].astype(np.float64)
            slope = getattr(hits, dcomp)[s0].astype(np.float64) / hits.dw[s0]
            for k in range(1, n_pl):
                pred = a0 + slope * (w_planes[k] - w_planes[0])
                if pred.std() <= _BROAD_BEAM_MM:
                    continue
                r = _corr(pred, getattr(hits, comp)[src[prim_rows, k]].astype(np.float64))
                if r < _MIN_CORRELATION:
                    raise TrackSetError(
                        f"{plane_name[k]}: positions do not follow from the entrance (correlation {r:.2f} over "
                        f"{prim_rows.size} primaries, entrance spread {pred.std():.0f} mm): plane files from "
                        f"different jobs (or seeds)?")

    # --- scoring planes
    z_in = w_planes - w_planes[0]
    two_plane = n_pl == 2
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
        z_out = z_in
        x, y, beta = hits.u[src], hits.v[src], beta_in
    else:
        wm = _interp_matrix(z_in, z_out)
        x = (hits.u[src].astype(np.float64) @ wm).astype(np.float32)
        y = (hits.v[src].astype(np.float64) @ wm).astype(np.float32)
        beta = beta_in @ wm

    s_in, s_out = src[:, 0], src[:, -1]
    dw_in, dw_out = hits.dw[s_in].astype(np.float64), hits.dw[s_out].astype(np.float64)
    if opts.energy_MeV is None:
        prim0 = on0 & is_prim
        energy_MeV = float(np.round(np.median(hits.energy[prim0] if prim0.any() else hits.energy[s_in]), 3))
    else:
        energy_MeV = float(opts.energy_MeV)
    nuclear = np.where(is_secondary, NUCLEAR_NONELASTIC, NUCLEAR_NONE).astype(np.int8)
    if hits.nuclear is not None:  # GATE 9 enableNuclearFlag: 0 none, 1 hadElastic, 2 protonInelastic
        flag = hits.nuclear[s_out]
        nuclear = np.where(is_secondary, NUCLEAR_NONELASTIC,
                           np.where(flag == 2, NUCLEAR_NONELASTIC,
                                    np.where(flag == 1, NUCLEAR_ELASTIC, NUCLEAR_NONE))).astype(np.int8)

    # --- runs and angles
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

    b0 = trees[0].branches
    runs_list = np.unique(run_id).tolist() if run_id is not None else None
    extra: dict[str, Any] = {
        "root_files": [str(p) for p in paths],
        "trees": [{"name": t.where, "entries": t.n_entries, "proton_entries": t.n} for t in trees],
        "beam_axis": axis,
        "frame": {k: f"{'-' if s < 0 else ''}{_AXIS[c]}_gate" for k, (c, s) in zip(("x", "y", "z"), _FRAMES[axis])},
        "recorded_planes_w_mm": [float(v) for v in w_planes],
        "entrance_w_mm": float(w_planes[0]),
        "position_point": b0.position_point,
        "energy_point": b0.energy_point,
        "branches": {"energy": b0.energy, "position": [p for p in b0.position if p], "direction": list(b0.direction),
                     "particle": b0.particle, "run": b0.run, "parent": b0.parent, "time": b0.time,
                     "nuclear": b0.nuclear},
        "events_seen": n_events,
        "exiting_events": int(n_sel),
        "tracks_incomplete_dropped": n_incomplete,
        "tracks_filled_from_primary": n_from_primary,
        "exiting_secondaries": int(is_secondary.sum()),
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
    if b0.particle is None:
        notes.append("no particle branch (PDGCode, ParticleName): every entry taken as a proton (the actor's filter)")
    if hits.parent is None:
        notes.append("no ParentID: the primary is TrackID 1")
    if two_plane:
        notes.append(f"two planes {z_in[-1]:.4g} mm apart: entry and exit measurements only (no true path); "
                     f"reconstruct with --depth-step-mm")
    ps_default = max(n_events, src.shape[0])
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

