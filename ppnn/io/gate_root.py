"""Reading GATE phase-space trees (GATE 10 ``PhaseSpaceActor`` and GATE 9) with uproot.

This module knows the ROOT side only: which branch plays which role (the names
GATE 10 and GATE 9 write, read from their sources: opengate
``core/opengate_core/opengate_lib/digitizer/GateDigiAttributeList.cpp``, Gate
``source/digits_hits/src/GatePhaseSpaceActor.cc``), which entries are protons,
and how one tree becomes compact numpy arrays.  Geometry (beam axis, planes,
pairing) is :mod:`ppnn.io.gate`'s business.

GATE 10 writes one tree per actor, named after the actor, with ``D`` attributes
as float64, ``I`` as int32, ``S`` as strings and 3-vectors as ``NAME_X``,
``NAME_Y``, ``NAME_Z``.  ``KineticEnergy`` is the pre-step kinetic energy,
``Position`` and ``Direction`` the post-step point (``PrePosition`` etc. the
pre-step one).  GATE 9 writes a tree ``PhaseSpace`` with float32 ``Ekine``,
``X``, ``Y``, ``Z``, ``dX``, ``dY``, ``dZ`` of the pre-step point of a track's
first step in the volume, int32 ``TrackID``, ``ParentID``, ``EventID``,
``RunID``, optionally ``PDGCode`` (``enablePDGCode``) and the int32 nuclear
flags ``NuclearProcess``, ``Order`` (``enableNuclearFlag``).

Units: mm, MeV, ns (Geant4's).
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ppnn.core.errors import TrackSetError

__all__ = [
    "PROTON_PDG",
    "BRANCH_CANDIDATES",
    "POSITION_FAMILIES",
    "DIRECTION_FAMILIES",
    "TreeBranches",
    "TreeData",
    "one_line",
    "resolve_branches",
    "read_trees",
]

PROTON_PDG = 2212  #: PDG Monte Carlo code of the proton (PDG review, "Monte Carlo particle numbering")

#: 3-vector branch families: (names of x, y, z), the step point, the frame; first present wins
POSITION_FAMILIES: tuple[tuple[tuple[str, str, str], str, str], ...] = (
    (("PrePosition_X", "PrePosition_Y", "PrePosition_Z"), "pre-step", "world"),
    (("Position_X", "Position_Y", "Position_Z"), "post-step", "world"),  # GATE 10: Position = post-step
    (("PostPosition_X", "PostPosition_Y", "PostPosition_Z"), "post-step", "world"),
    (("X", "Y", "Z"), "pre-step", "world"),  # GATE 9 (volume frame with useVolumeFrame)
    (("PrePositionLocal_X", "PrePositionLocal_Y", "PrePositionLocal_Z"), "pre-step", "volume"),
    (("PostPositionLocal_X", "PostPositionLocal_Y", "PostPositionLocal_Z"), "post-step", "volume"),
)
DIRECTION_FAMILIES: tuple[tuple[tuple[str, str, str], str, str], ...] = (
    (("PreDirection_X", "PreDirection_Y", "PreDirection_Z"), "pre-step", "world"),
    (("Direction_X", "Direction_Y", "Direction_Z"), "post-step", "world"),
    (("PostDirection_X", "PostDirection_Y", "PostDirection_Z"), "post-step", "world"),
    (("dX", "dY", "dZ"), "pre-step", "world"),
    (("PreDirectionLocal_X", "PreDirectionLocal_Y", "PreDirectionLocal_Z"), "pre-step", "volume"),
)
_ENERGY = (("KineticEnergy", "pre-step"), ("PreKineticEnergy", "pre-step"),
           ("PostKineticEnergy", "post-step"), ("Ekine", "pre-step"))
_TIME = ("PreGlobalTime", "GlobalTime", "LocalTime", "Time")  # GATE 10 (both protonct copies), GATE 9
_PARTICLE = ("PDGCode", "PDGcode", "ParticleName")

#: role -> accepted branch names, in order of preference (documentation; optional roles marked)
BRANCH_CANDIDATES: dict[str, tuple[str, ...]] = {
    "event": ("EventID",),
    "run (optional)": ("RunID",),
    "track": ("TrackID",),
    "parent (optional)": ("ParentID",),
    "particle (optional)": (*_PARTICLE, "AtomicNumber+Mass"),
    "energy": tuple(n for n, _ in _ENERGY),
    "position": ("PrePosition_*", "Position_*", "PostPosition_*", "X/Y/Z", "PrePositionLocal_*",
                 "PostPositionLocal_*"),
    "direction": ("PreDirection_*", "Direction_*", "PostDirection_*", "dX/dY/dZ", "PreDirectionLocal_*"),
    "time (optional)": _TIME,
    "nuclear flag (optional, GATE 9)": ("NuclearProcess",),
}


def one_line(exc: BaseException) -> str:
    """``Type: message`` of an exception on one line (uproot's messages span several)."""
    return f"{type(exc).__name__}: {' '.join(str(exc).split())}"


@dataclass(frozen=True)
class TreeBranches:
    """Which branch of one tree plays which role (None: absent)."""

    event: str
    track: str
    energy: str
    energy_point: str  # "pre-step" | "post-step"
    position: tuple[str | None, str | None, str | None]  # x, y, z (a component may be disabled)
    position_point: str
    position_frame: str  # "world" | "volume"
    direction: tuple[str, str, str]
    run: str | None = None
    parent: str | None = None
    particle: str | None = None  # PDGCode/PDGcode/ParticleName, "AtomicNumber+Mass" or None (all protons)
    time: str | None = None
    nuclear: str | None = None

    def wanted(self) -> list[str]:
        """Every branch to read."""
        names = [self.event, self.track, self.energy, *self.direction,
                 *(p for p in self.position if p is not None)]
        for b in (self.run, self.parent, self.time, self.nuclear):
            if b is not None:
                names.append(b)
        if self.particle == "AtomicNumber+Mass":
            names += ["AtomicNumber", "Mass"]
        elif self.particle is not None:
            names.append(self.particle)
        return sorted(set(names))


def resolve_branches(keys: Sequence[str], where: str) -> TreeBranches:
    """Branch roles of a tree with branches ``keys``; raises naming a missing required one."""
    keyset = set(keys)
    found = ", ".join(sorted(keyset)) or "no branches"

    def need(role: str, names: Sequence[str]) -> str:
        name = next((n for n in names if n in keyset), None)
        if name is None:
            raise TrackSetError(f"{where}: branch for {role} missing: expected {' or '.join(names)}; found {found}")
        return name

    event = need("the event", ("EventID",))
    track = need("the track", ("TrackID",))
    energy = need("the kinetic energy", [n for n, _ in _ENERGY])
    energy_point = dict(_ENERGY)[energy]
    pos = next((f for f in POSITION_FAMILIES if any(n in keyset for n in f[0])), None)
    if pos is None:
        raise TrackSetError(f"{where}: no position branches: expected PrePosition_X/_Y/_Z, Position_*, "
                            f"PostPosition_* (GATE 10) or X, Y, Z (GATE 9); found {found}")
    dirs = next((f for f in DIRECTION_FAMILIES if all(n in keyset for n in f[0])), None)
    if dirs is None:
        raise TrackSetError(f"{where}: direction branches missing: expected PreDirection_X/_Y/_Z, Direction_*, "
                            f"PostDirection_* (GATE 10) or dX, dY, dZ (GATE 9); found {found}")
    particle = next((n for n in _PARTICLE if n in keyset), None)
    if particle is None and {"AtomicNumber", "Mass"} <= keyset:
        particle = "AtomicNumber+Mass"
    return TreeBranches(
        event=event, track=track, energy=energy, energy_point=energy_point,
        position=tuple(n if n in keyset else None for n in pos[0]),  # type: ignore[arg-type]
        position_point=pos[1], position_frame=pos[2], direction=dirs[0],
        run="RunID" if "RunID" in keyset else None,
        parent="ParentID" if "ParentID" in keyset else None,
        particle=particle,
        time=next((n for n in _TIME if n in keyset), None),
        nuclear="NuclearProcess" if "NuclearProcess" in keyset else None,
    )


@dataclass
class TreeData:
    """The selected proton entries of one tree (one element per entry) and its description."""

    where: str  # "FILE:TREE"
    branches: TreeBranches
    n_entries: int  # all entries of the tree
    event: np.ndarray  # int64
    track: np.ndarray  # int32
    energy: np.ndarray  # float32, MeV
    pos: list[np.ndarray | None]  # x, y, z float64, mm (None: branch absent)
    dir: list[np.ndarray]  # x, y, z float32 direction cosines
    run: np.ndarray | None = None  # int32
    parent: np.ndarray | None = None  # int32
    time: np.ndarray | None = None  # float64, ns
    nuclear: np.ndarray | None = None  # int8, GATE 9 NuclearProcess (0 none, 1 hadElastic, 2 inelastic)
    #: per position component: (distinct values rounded to 1e-6 mm, counts) over the entries of the
    #: *other* particles (a plane that only a neutron or an electron crossed still exists); empty
    #: for a proton-filtered tree
    other_hist: list[tuple[np.ndarray, np.ndarray] | None] | None = None
    n_kept: int = -1  # selected entries, kept by release()

    @property
    def n(self) -> int:
        """Selected (proton) entries."""
        return self.n_kept if self.n_kept >= 0 else int(self.event.size)

    def release(self) -> None:
        """Free the per-entry arrays (once copied elsewhere); ``n``, the branches and which
        optional arrays existed (empty arrays instead of None) stay."""
        self.n_kept = self.n
        empty = np.zeros(0)
        self.event, self.track, self.energy = empty.astype(np.int64), empty.astype(np.int32), empty
        self.pos = [None if a is None else empty for a in self.pos]
        self.dir = [empty, empty, empty]
        for name in ("run", "parent", "time", "nuclear"):
            if getattr(self, name) is not None:
                setattr(self, name, empty)


@contextmanager
def _open_trees(path: Path, tree: str | None) -> Iterator[list[tuple[str, Any]]]:
    """The (name, tree) pairs of a ROOT file, closed on exit."""
    import uproot  # lazily: uproot is slow to import, and the app imports this layer

    if not path.exists():
        raise TrackSetError(f"{path}: no such file")
    try:
        f = uproot.open(path)
    except Exception as exc:  # noqa: BLE001 - uproot raises many types for bad files
        raise TrackSetError(f"{path}: not a readable ROOT file (not ROOT, or truncated): {one_line(exc)}") from None
    try:
        try:
            if tree is not None:
                if tree not in f:
                    raise TrackSetError(f"{path}: no tree named {tree!r} (trees: {', '.join(f.keys(cycle=False)) or 'none'})")
                trees = [(tree, f[tree])]
            else:
                names = [k for k, c in f.classnames(cycle=False).items() if c in ("TTree", "ROOT::RNTuple")]
                if not names:
                    raise TrackSetError(f"{path}: contains no TTree (keys: {', '.join(f.keys(cycle=False)) or 'none'})")
                trees = [(n, f[n]) for n in names]
        except TrackSetError:
            raise
        except Exception as exc:  # noqa: BLE001
            raise TrackSetError(f"{path}: not a readable ROOT file (not ROOT, or truncated): {one_line(exc)}") from None
        yield trees
    finally:
        f.close()


def _proton_mask(batch: dict, b: TreeBranches) -> np.ndarray:
    n = np.asarray(batch[b.event]).shape[0]
    if b.particle is None:
        return np.ones(n, dtype=bool)  # the actor's filter kept protons only (no particle branch written)
    if b.particle == "ParticleName":
        return np.asarray(batch[b.particle]).astype(str) == "proton"
    if b.particle == "AtomicNumber+Mass":  # GATE 9 with enableParticleName false: Z = 1, A = 1
        return (np.asarray(batch["AtomicNumber"]) == 1) & (np.asarray(batch["Mass"]) == 1)
    return np.asarray(batch[b.particle]) == PROTON_PDG


def _numeric(batch: dict, name: str, where: str) -> np.ndarray:
    a = np.asarray(batch[name])
    if a.dtype.kind not in "fiu":
        raise TrackSetError(f"{where}: branch {name} has type {a.dtype}, expected a number")
    return a


def _read_tree(t: Any, where: str, step_size: str, runs: tuple[int, int] | None) -> TreeData:
    try:
        keys = list(t.keys())
        n_entries = int(t.num_entries)
    except Exception as exc:  # noqa: BLE001
        raise TrackSetError(f"{where}: cannot list branches: {one_line(exc)}") from None
    b = resolve_branches(keys, where)
    if n_entries == 0:
        raise TrackSetError(f"{where}: the tree is empty (0 entries): a plane that recorded nothing "
                            f"(is its actor attached to a plane the beam crosses?)")
    if runs is not None and b.run is None:
        raise TrackSetError(f"{where}: a run selection was given but the tree has no RunID branch")
    parts: dict[str, list[np.ndarray]] = {k: [] for k in (
        "event", "track", "energy", "px", "py", "pz", "dx", "dy", "dz", "run", "parent", "time", "nuclear",
        "hx", "hy", "hz", "cx", "cy", "cz")}
    try:
        for batch in t.iterate(b.wanted(), step_size=step_size, library="np"):
            keep = _proton_mask(batch, b)
            in_runs = np.ones(keep.size, dtype=bool)
            if b.run is not None:
                run = _numeric(batch, b.run, where)
                if runs is not None:
                    in_runs = (run >= runs[0]) & (run < runs[1])
                    keep &= in_runs
                parts["run"].append(run[keep].astype(np.int32))
            other = in_runs & ~keep
            for c, name in zip("xyz", b.position):
                if name is not None and other.any():
                    a = _numeric(batch, name, where)[other].astype(np.float64)
                    vals, cnt = np.unique(np.round(a[np.isfinite(a)], 6), return_counts=True)
                    parts["h" + c].append(vals)
                    parts["c" + c].append(cnt)
            for role, name in (("energy", b.energy), ("dx", b.direction[0]), ("dy", b.direction[1]),
                               ("dz", b.direction[2]), *zip(("px", "py", "pz"), b.position)):
                if name is None:
                    continue
                a = _numeric(batch, name, where)[keep]
                if not np.isfinite(a).all():
                    raise TrackSetError(f"{where}: branch {name} contains NaN or inf for protons")
                parts[role].append(a.astype(np.float64 if role[0] == "p" else np.float32))
            parts["event"].append(_numeric(batch, b.event, where)[keep].astype(np.int64))
            parts["track"].append(_numeric(batch, b.track, where)[keep].astype(np.int32))
            if b.parent is not None:
                parts["parent"].append(_numeric(batch, b.parent, where)[keep].astype(np.int32))
            if b.time is not None:
                parts["time"].append(_numeric(batch, b.time, where)[keep].astype(np.float64))
            if b.nuclear is not None:
                parts["nuclear"].append(_numeric(batch, b.nuclear, where)[keep].astype(np.int8))
    except TrackSetError:
        raise
    except Exception as exc:  # noqa: BLE001 - truncated baskets, decompression errors
        raise TrackSetError(f"{where}: cannot read the tree (truncated or damaged file?): {one_line(exc)}") from None

    def cat(k: str, dtype: Any) -> np.ndarray:
        chunks = parts.pop(k)  # freed as soon as joined: peak memory one copy, not two
        return np.concatenate(chunks) if chunks else np.zeros(0, dtype)

    d = TreeData(
        where=where, branches=b, n_entries=n_entries,
        event=cat("event", np.int64), track=cat("track", np.int32), energy=cat("energy", np.float32),
        pos=[cat(k, np.float64) if name is not None else None for k, name in zip(("px", "py", "pz"), b.position)],
        dir=[cat(k, np.float32) for k in ("dx", "dy", "dz")],
        run=cat("run", np.int32) if b.run is not None else None,
        parent=cat("parent", np.int32) if b.parent is not None else None,
        time=cat("time", np.float64) if b.time is not None else None,
        nuclear=cat("nuclear", np.int8) if b.nuclear is not None else None,
        other_hist=[_merge_hist(parts["h" + c], parts["c" + c]) if name is not None else None
                    for c, name in zip("xyz", b.position)],
    )
    if d.n == 0:
        sel = f" in runs {runs[0]}:{runs[1]}" if runs is not None else ""
        raise TrackSetError(f"{where}: no proton entries{sel} among its {n_entries} entries")
    if d.event.min() < 0 or d.event.max() >= 2**31 or (d.run is not None and d.run.min() < 0):
        raise TrackSetError(f"{where}: EventID or RunID out of range (negative, or beyond int32)")
    return d


def _merge_hist(values: list[np.ndarray], counts: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Merge per-batch (distinct values, counts) into one sorted table."""
    if not values:
        return np.zeros(0), np.zeros(0, np.int64)
    v, inv = np.unique(np.concatenate(values), return_inverse=True)
    return v, np.bincount(inv, weights=np.concatenate(counts)).astype(np.int64)


def read_trees(root_paths: Sequence[str | os.PathLike], *, tree: str | None = None,
               runs: tuple[int, int] | None = None, step_size: str = "16 MB") -> list[TreeData]:
    """Read the proton entries of every tree (or of ``tree``) of every file, in order.

    Parameters
    ----------
    root_paths : sequence of paths
        ROOT files, read in the order given; the trees of a file in file order.
    tree : str, optional
        Only this tree of each file (default: every TTree).
    runs : (first, stop), optional
        Keep runs ``first <= RunID < stop`` only (needs a RunID branch).

    Returns
    -------
    list of TreeData
        One per tree; raises :class:`TrackSetError` (one line) for a missing file,
        a file that is not ROOT or is truncated, a missing branch, NaN values, an
        empty tree or a tree without protons.
    """
    out: list[TreeData] = []
    for p in root_paths:
        path = Path(p)
        with _open_trees(path, tree) as trees:
            for tname, t in trees:
                out.append(_read_tree(t, f"{path}:{tname}", step_size, runs))
    if not out:
        raise TrackSetError("no phase-space trees were read")
    return out
