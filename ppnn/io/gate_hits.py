"""GATE phase-space entries in the beam frame, and the plane geometry found from them.

The first steps of :func:`ppnn.io.gate.import_gate_phasespace`: the beam axis
(``+z`` ... ``-y``) and GATE's frame turned into the beam frame (u, v, w; w along the
beam, mm), the proton entries of all trees as one :class:`Hits` table, the planes as
clusters of recorded depths, and small helpers (linear resampling between planes,
event-range text, correlation) used by the pairing checks.  Errors:
:class:`ppnn.core.errors.TrackSetError` naming the tree or plane.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from ppnn.core.errors import TrackSetError
from ppnn.io.gate_root import TreeData

__all__ = [
    "FRAMES",
    "BEAM_AXES",
    "AXIS_LETTERS",
    "GateImportWarning",
    "Hits",
    "warn_import",
    "common_branch",
    "detect_axis",
    "to_beam_frame",
    "depth_table",
    "cluster_planes",
    "interp_matrix",
    "range_text",
    "corr",
]

#: beam axis -> (u, v, w) as (GATE component index 0=x 1=y 2=z, sign); proper rotations, w along the beam
FRAMES: dict[str, tuple[tuple[int, int], tuple[int, int], tuple[int, int]]] = {
    "+z": ((0, 1), (1, 1), (2, 1)),
    "-z": ((0, -1), (1, 1), (2, -1)),
    "+x": ((2, -1), (1, 1), (0, 1)),
    "-x": ((2, 1), (1, 1), (0, -1)),
    "+y": ((2, 1), (0, 1), (1, 1)),
    "-y": ((0, 1), (2, 1), (1, -1)),
}
BEAM_AXES: tuple[str, ...] = tuple(FRAMES)  #: accepted values of ``beam_axis``
AXIS_LETTERS = "xyz"


class GateImportWarning(UserWarning):
    """Something in the phase space was dropped or guessed (the text says what)."""


@dataclass
class Hits:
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


def warn_import(msg: str, log: list[str]) -> None:
    """Append ``msg`` to ``log`` and emit it as a :class:`GateImportWarning` at the importer's caller."""
    log.append(msg)
    warnings.warn(msg, GateImportWarning, stacklevel=4)


def common_branch(trees: list[TreeData], attr: str) -> bool:
    """True when every tree has the optional array ``attr``; refuses a mix for RunID."""
    have = [getattr(t, attr) is not None for t in trees]
    if attr == "run" and any(have) and not all(have):
        a = trees[have.index(True)].where
        b = trees[have.index(False)].where
        raise TrackSetError(f"{a} has a RunID branch but {b} has none: files written with different attributes")
    return all(have)


def detect_axis(trees: list[TreeData], given: str | None, notes: list[str]) -> str:
    """The beam axis (a key of :data:`FRAMES`): ``given``, checked against the mean direction, or that direction's."""
    n = sum(t.n for t in trees)
    mean = np.array([sum(float(t.dir[c].astype(np.float64).sum()) for t in trees) / n for c in range(3)])
    text = f"({mean[0]:.3f}, {mean[1]:.3f}, {mean[2]:.3f})"
    c = int(np.argmax(np.abs(mean)))
    if given is not None:
        (ci, s) = FRAMES[given][2]
        if s * mean[ci] <= 0:
            raise TrackSetError(
                f"beam axis {given} given, but the protons travel along {'+' if mean[c] > 0 else '-'}{AXIS_LETTERS[c]} "
                f"(mean direction {text}): give --beam-axis={'+' if mean[c] > 0 else '-'}{AXIS_LETTERS[c]}")
        return given
    if abs(mean[c]) < 0.5:
        raise TrackSetError(f"cannot tell the beam axis from the mean proton direction {text}: give --beam-axis")
    axis = f"{'+' if mean[c] > 0 else '-'}{AXIS_LETTERS[c]}"
    notes.append(f"beam axis {axis} detected from the mean proton direction {text}; --beam-axis overrides it")
    return axis


def to_beam_frame(trees: list[TreeData], axis: str, need_depth: bool) -> Hits:
    """The proton entries of all ``trees`` as one :class:`Hits` in the beam frame of ``axis``."""
    (cu, su), (cv, sv), (cw, sw) = FRAMES[axis]
    for t in trees:
        for c in (cu, cv):
            if t.pos[c] is None:
                raise TrackSetError(
                    f"{t.where}: no transverse position {AXIS_LETTERS[c]} (branch missing): with the beam along "
                    f"{axis} the positions {AXIS_LETTERS[cu]} and {AXIS_LETTERS[cv]} are needed")
        if need_depth and t.pos[cw] is None:
            raise TrackSetError(
                f"{t.where}: no position along the beam axis {axis} ({AXIS_LETTERS[cw]} branch missing, e.g. GATE 9 "
                f"enable{AXIS_LETTERS[cw].upper()}Position false): give --plane-z-mm with each plane tree's "
                f"{AXIS_LETTERS[cw]}, in reading order")

    has_run, has_parent = common_branch(trees, "run"), common_branch(trees, "parent")
    has_time, has_nuc = common_branch(trees, "time"), common_branch(trees, "nuclear")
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

    return Hits(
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


def depth_table(trees: list[TreeData], axis: str, w_protons: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distinct depths w (mm, rounded to 1e-6) of the entries of all particles of all trees, and their counts."""
    c, s = FRAMES[axis][2]
    vals = [np.round(w_protons, 6), *(np.round(s * t.other_hist[c][0], 6) for t in trees)]
    cnts = [np.ones(w_protons.size, np.int64), *(t.other_hist[c][1] for t in trees)]
    v, inv = np.unique(np.concatenate(vals), return_inverse=True)
    return v, np.bincount(inv, weights=np.concatenate(cnts)).astype(np.int64)


def cluster_planes(w: np.ndarray, uw: np.ndarray, cnt: np.ndarray, tol_mm: float,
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


def interp_matrix(z_in: np.ndarray, z_out: np.ndarray) -> np.ndarray:
    """(P_in, P_out) matrix W with values_out = values_in @ W (linear interpolation in z)."""
    j = np.clip(np.searchsorted(z_in, z_out, side="right") - 1, 0, z_in.size - 2)
    wt = (z_out - z_in[j]) / (z_in[j + 1] - z_in[j])
    m = np.zeros((z_in.size, z_out.size))
    cols = np.arange(z_out.size)
    m[j, cols] = 1.0 - wt
    m[j + 1, cols] += wt
    return m


def range_text(run: np.ndarray, event: np.ndarray) -> str:
    """Short text of the (run, event) range of some entries, for error messages."""
    if event.size == 0:
        return "no events"
    r = f"run {run.min()}" if run.min() == run.max() else f"runs {run.min()}..{run.max()}"
    return f"events {event.min()}..{event.max()} ({r})"


def corr(a: np.ndarray, b: np.ndarray) -> float:
    """Pearson correlation of two 1-D arrays (1 when either is constant: nothing to contradict)."""
    a = a - a.mean()
    b = b - b.mean()
    den = math.sqrt(float((a * a).sum()) * float((b * b).sum()))
    return float((a * b).sum()) / den if den > 0 else 1.0
