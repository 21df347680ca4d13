"""Import GATE 10 (opengate) / Geant4 phase-space ROOT files as a track set.

GATE's ``PhaseSpaceActor`` attached to thin planes placed through the phantom
writes one entry per particle entering a plane (see ``docs/gate.md``).  This
module reads those trees with uproot (chunk by chunk, protons only), groups the
entries by event, follows the proton that exits (the one reaching the last
plane; the most energetic if several), fills the planes it did not cross
itself (a secondary proton created inside the phantom) from its ancestors,
resamples the path by linear interpolation in z onto the scoring planes and
writes the track-set format (:mod:`ppnn.io.trackset`).

Branch names accepted (first found wins; GATE 10 writes 3-vectors as ``_X``,
``_Y``, ``_Z`` branches; GATE 9 names in brackets):

* event: ``EventID`` (plus ``RunID`` if present); track: ``TrackID``;
  parent: ``ParentID``;
* particle: ``PDGCode`` (2212) [``PDGcode``] or ``ParticleName`` ("proton");
* energy, MeV: ``KineticEnergy`` (pre-step in GATE 10), ``PreKineticEnergy``,
  ``PostKineticEnergy`` [``Ekine``];
* position, mm: ``PrePosition_*`` (the plane's entry face), ``Position_*``,
  ``PostPosition_*`` [``X``, ``Y``, ``Z``];
* direction: ``PreDirection_*``, ``Direction_*``, ``PostDirection_*``
  [``dX``, ``dY``, ``dZ``].

The beam must travel along +z.  Nuclear codes: the exiting proton is the
primary (``ParentID == 0``) -> :data:`NUCLEAR_NONE`; a secondary ->
:data:`NUCLEAR_NONELASTIC`.  Nuclear elastic scattering of the primary cannot
be told from a phase space, so :data:`NUCLEAR_ELASTIC` never appears in an
import.

Memory: about 46 bytes per proton entry (a 10^5-proton, 201-plane run needs
about 1 GB).
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ppnn import __version__
from ppnn.core.errors import TrackSetError
from ppnn.physics.scattering import inv_beta2p2_MeV2
from ppnn.io.trackset import (
    NUCLEAR_NONE,
    NUCLEAR_NONELASTIC,
    TrackSet,
    TrackSetMeta,
    write_trackset,
)

__all__ = ["BRANCH_CANDIDATES", "PROTON_PDG", "import_gate_phasespace", "read_phasespace_hits"]

PROTON_PDG = 2212  #: PDG Monte Carlo code of the proton (PDG review, "Monte Carlo particle numbering")

#: role -> accepted branch names, in order of preference
BRANCH_CANDIDATES: dict[str, tuple[str, ...]] = {
    "event": ("EventID",),
    "track": ("TrackID",),
    "parent": ("ParentID",),
    "energy": ("KineticEnergy", "PreKineticEnergy", "PostKineticEnergy", "Ekine"),
    "x": ("PrePosition_X", "Position_X", "PostPosition_X", "X"),
    "y": ("PrePosition_Y", "Position_Y", "PostPosition_Y", "Y"),
    "z": ("PrePosition_Z", "Position_Z", "PostPosition_Z", "Z"),
    "ux": ("PreDirection_X", "Direction_X", "PostDirection_X", "dX"),
    "uy": ("PreDirection_Y", "Direction_Y", "PostDirection_Y", "dY"),
    "uz": ("PreDirection_Z", "Direction_Z", "PostDirection_Z", "dZ"),
}
_PARTICLE_CANDIDATES = ("PDGCode", "PDGcode", "ParticleName")
_MAX_GENERATIONS = 16  # ancestry depth followed when filling planes of a secondary


@dataclass
class _Hits:
    """Proton entries of all trees, compact dtypes (one element per entry)."""

    event: np.ndarray  # int64 (run, event) key
    track: np.ndarray  # int32
    parent: np.ndarray  # int32
    z: np.ndarray  # float64, mm (absolute, GATE frame)
    x: np.ndarray  # float32, mm
    y: np.ndarray
    energy: np.ndarray  # float32, MeV
    ux: np.ndarray  # float32 direction cosines
    uy: np.ndarray
    uz: np.ndarray
    z_values: np.ndarray | None = None  # distinct entry depths of all particles (rounded to 1 nm), mm
    z_counts: np.ndarray | None = None  # entries of all particles at each of them

    @property
    def n(self) -> int:
        return int(self.event.size)


def _resolve(keys: Sequence[str], where: str) -> tuple[dict[str, str], str, str | None]:
    found: dict[str, str] = {}
    keyset = set(keys)
    for role, cands in BRANCH_CANDIDATES.items():
        name = next((c for c in cands if c in keyset), None)
        if name is None:
            raise TrackSetError(
                f"{where}: branch for {role} missing: expected one of {', '.join(cands)}; "
                f"found {', '.join(sorted(keyset)) or 'no branches'}"
            )
        found[role] = name
    particle = next((c for c in _PARTICLE_CANDIDATES if c in keyset), None)
    if particle is None:
        raise TrackSetError(
            f"{where}: branch for the particle type missing: expected PDGCode or ParticleName; "
            f"found {', '.join(sorted(keyset))}"
        )
    return found, particle, ("RunID" if "RunID" in keyset else None)


@contextmanager
def _open_trees(path: Path, tree: str | None) -> Iterator[list[tuple[str, Any]]]:
    """The (name, tree) pairs of a ROOT file, closed on exit."""
    import uproot

    if not path.exists():
        raise TrackSetError(f"{path}: no such file")
    try:
        f = uproot.open(path)
    except Exception as exc:  # noqa: BLE001 - uproot raises many types for bad files
        raise TrackSetError(f"{path}: not a readable ROOT file (not ROOT, or truncated): {type(exc).__name__}: {exc}") from None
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
            raise TrackSetError(f"{path}: not a readable ROOT file (not ROOT, or truncated): {type(exc).__name__}: {exc}") from None
        yield trees
    finally:
        f.close()


def read_phasespace_hits(root_paths: Sequence[str | os.PathLike], *, tree: str | None = None, step_size: str = "50 MB") -> _Hits:
    """Read the proton entries of every tree of every file (all considered one run).

    Raises :class:`TrackSetError` naming a missing branch, an unreadable file or
    a NaN value.
    """
    parts: dict[str, list[np.ndarray]] = {k: [] for k in _Hits.__dataclass_fields__}
    for p in root_paths:
        path = Path(p)
        with _open_trees(path, tree) as trees:
            for tname, t in trees:
                _read_tree(t, f"{path}:{tname}", step_size, parts)
    if not parts["event"]:
        raise TrackSetError("no phase-space trees were read")
    zv, zinv = np.unique(np.concatenate(parts.pop("z_values")), return_inverse=True)
    zc = np.bincount(zinv, weights=np.concatenate(parts.pop("z_counts"))).astype(np.int64)
    hits = _Hits(**{k: np.concatenate(v) for k, v in parts.items()})
    hits.z_values, hits.z_counts = zv, zc
    return hits


def _read_tree(t: Any, where: str, step_size: str, parts: dict) -> None:
    try:
        keys = list(t.keys())
    except Exception as exc:  # noqa: BLE001
        raise TrackSetError(f"{where}: cannot list branches: {exc}") from None
    names, particle, run = _resolve(keys, where)
    wanted = sorted({*names.values(), particle, *([run] if run else [])})
    try:
        for batch in t.iterate(wanted, step_size=step_size, library="np"):
            _add_batch(batch, names, particle, run, where, parts)
    except TrackSetError:
        raise
    except Exception as exc:  # noqa: BLE001 - truncated baskets, decompression errors
        raise TrackSetError(
            f"{where}: cannot read the tree (truncated or damaged file?): {type(exc).__name__}: {exc}"
        ) from None


def _add_batch(batch: dict, names: dict[str, str], particle: str, run: str | None, where: str, parts: dict) -> None:
    pv = batch[particle]
    if particle == "ParticleName":
        is_p = np.asarray(pv).astype(str) == "proton"
    else:
        is_p = np.asarray(pv) == PROTON_PDG
    for role in ("energy", "x", "y", "z", "ux", "uy", "uz"):
        a = np.asarray(batch[names[role]])
        if a.dtype.kind not in "fiu":
            raise TrackSetError(f"{where}: branch {names[role]} has type {a.dtype}, expected a number")
        if not np.isfinite(a[is_p]).all():
            raise TrackSetError(f"{where}: branch {names[role]} contains NaN or inf for protons")
    z_all = np.asarray(batch[names["z"]], dtype=np.float64)
    zv, zc = np.unique(np.round(z_all[np.isfinite(z_all)], 6), return_counts=True)
    parts["z_values"].append(zv)
    parts["z_counts"].append(zc)
    ev = np.asarray(batch[names["event"]])[is_p].astype(np.int64)
    if run is not None:
        ev = ev + (np.asarray(batch[run])[is_p].astype(np.int64) << 40)  # (run, event) key
    parts["event"].append(ev)
    parts["track"].append(np.asarray(batch[names["track"]])[is_p].astype(np.int32))
    parts["parent"].append(np.asarray(batch[names["parent"]])[is_p].astype(np.int32))
    parts["z"].append(np.asarray(batch[names["z"]])[is_p].astype(np.float64))
    for role in ("x", "y", "energy", "ux", "uy", "uz"):
        parts[role].append(np.asarray(batch[names[role]])[is_p].astype(np.float32))


def _find_planes(
    z: np.ndarray, uz: np.ndarray, cnt: np.ndarray, tol_mm: float, min_fraction: float
) -> tuple[np.ndarray, np.ndarray]:
    """Cluster entry depths into planes.

    ``uz``, ``cnt``: distinct depths of the entries of all particles and their
    counts; ``z``: the proton entries' depths.  Returns the plane depths (P,)
    and each proton entry's plane index (-1: a stray depth).
    """
    inv = np.clip(np.searchsorted(uz, np.round(z, 6)), 0, uz.size - 1)
    cluster = np.concatenate([[0], np.cumsum(np.diff(uz) > tol_mm)])
    n_cl = int(cluster[-1]) + 1
    per_cl = np.bincount(cluster, weights=cnt, minlength=n_cl)
    # representative depth: the most frequent value of the cluster
    order = np.lexsort((-cnt, cluster))
    first = np.unique(cluster[order], return_index=True)[1]
    rep = uz[order[first]]
    keep = per_cl >= min_fraction * per_cl.max()
    new_id = np.full(n_cl, -1, dtype=np.int64)
    new_id[keep] = np.arange(int(keep.sum()))
    return rep[keep], new_id[cluster[inv]]


def _interp_matrix(z_in: np.ndarray, z_out: np.ndarray) -> np.ndarray:
    """(P_in, P_out) matrix W with values_out = values_in @ W (linear interpolation in z)."""
    j = np.clip(np.searchsorted(z_in, z_out, side="right") - 1, 0, z_in.size - 2)
    w = (z_out - z_in[j]) / (z_in[j + 1] - z_in[j])
    m = np.zeros((z_in.size, z_out.size))
    cols = np.arange(z_out.size)
    m[j, cols] = 1.0 - w
    m[j + 1, cols] += w
    return m


def import_gate_phasespace(
    root_paths: str | os.PathLike | Sequence[str | os.PathLike],
    out_path: str | os.PathLike | None,
    *,
    z_planes_mm: Sequence[float] | np.ndarray | None = None,
    plane_spacing_mm: float | None = None,
    energy_MeV: float | None = None,
    tree: str | None = None,
    physics: str = "gate",
    phantom: dict | None = None,
    protons_simulated: int | None = None,
    seed: int | None = None,
    plane_tolerance_mm: float = 0.05,
    min_plane_fraction: float = 0.01,
) -> TrackSet:
    """Read GATE phase-space ROOT files and write (and return) a track set.

    Parameters
    ----------
    root_paths : path or sequence of paths
        ROOT files of one run: one tree for all planes, or one tree (or file)
        per plane; every TTree of every file is read unless ``tree`` is given.
    out_path : path or None
        Track-set file to write (atomically); None: return only.
    z_planes_mm : (P,) array, optional
        Scoring planes, mm from the entrance plane; must lie within the
        recorded planes.  Default: the recorded plane depths, shifted so the
        first (entrance) plane is at 0.
    plane_spacing_mm : float > 0, optional
        Instead of ``z_planes_mm``: planes every this many mm from the
        entrance, the exit plane always included.
    energy_MeV : float, optional
        Beam energy, MeV; default: median entrance energy of the primaries.
    physics : str
        Free text stored in the metadata (e.g. ``"gate:QGSP_BIC"``).
    phantom : dict, optional
        Phantom description (JSON-able); default ``{"name": "gate-import",
        "thickness_mm": <last - first plane>}``.
    protons_simulated : int, optional
        Primaries of the run; default: events with a proton on the entrance plane.
    plane_tolerance_mm : float
        Entries whose z differ by less than this belong to the same plane.
    min_plane_fraction : float
        z clusters with fewer entries than this fraction of the busiest plane
        are treated as stray (ignored).

    Returns
    -------
    TrackSet
        ``source="gate-import"``; ``extra`` records the files, the recorded
        planes (absolute z, mm) and the counts of events seen and dropped.
    """
    paths = [root_paths] if isinstance(root_paths, (str, os.PathLike)) else list(root_paths)
    if not paths:
        raise TrackSetError("import_gate_phasespace: no ROOT files given")
    hits = read_phasespace_hits(paths, tree=tree)
    if hits.n == 0:
        raise TrackSetError(f"no proton entries in {', '.join(map(str, paths))}")
    z_abs, plane = _find_planes(hits.z, hits.z_values, hits.z_counts, plane_tolerance_mm, min_plane_fraction)
    if z_abs.size < 2:
        raise TrackSetError(f"found {z_abs.size} plane(s) at z = {z_abs.tolist()} mm; need at least 2 (entrance and exit)")
    ok = plane >= 0
    n_planes_in = z_abs.size
    last = n_planes_in - 1
    ev_all_first = np.unique(hits.event[ok & (plane == 0)])
    n_events = int(ev_all_first.size)

    # --- the exiting proton of each event: on the last plane, going forward, highest energy
    cand = np.flatnonzero(ok & (plane == last) & (hits.uz > 0))
    if cand.size == 0:
        raise TrackSetError(
            f"no proton reaches the last plane (z = {z_abs[-1]:.3f} mm) in {', '.join(map(str, paths))} "
            f"({n_events} events seen)"
        )
    cand = cand[np.lexsort((-hits.energy[cand], hits.event[cand]))]
    chosen = cand[np.unique(hits.event[cand], return_index=True)[1]]
    n_sel = chosen.size

    # --- first entry of every (event, track) on every plane, sorted by (event, track, plane)
    evd = np.unique(hits.event, return_inverse=True)[1].astype(np.int64)  # dense event index
    tmax = int(hits.track.max()) + 1
    key = evd * tmax + hits.track
    idx = np.flatnonzero(ok)
    k2 = key[idx] * n_planes_in + plane[idx]
    order = np.argsort(k2, kind="stable")  # stable: the earlier entry of a re-entry comes first
    idx, k2 = idx[order], k2[order]
    first = np.ones(idx.size, dtype=bool)
    first[1:] = k2[1:] != k2[:-1]
    idx, k2 = idx[first], k2[first]
    ks, ps = k2 // n_planes_in, k2 % n_planes_in
    kstart = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]])
    kcount = np.diff(np.r_[kstart, ks.size])
    ukeys = ks[kstart]
    parent_of = hits.parent[idx[kstart]]
    event_of = evd[idx[kstart]]

    # --- fill (n_sel, P_in) path tables, walking up the ancestry for missing planes
    src = np.full((n_sel, n_planes_in), -1, dtype=np.int64)  # entry index per plane
    cur = key[chosen]
    alive = np.ones(n_sel, dtype=bool)
    for _ in range(_MAX_GENERATIONS):  # loop over generations, vectorised over tracks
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
        par = parent_of[kpos]
        alive &= (par > 0) & (src < 0).any(axis=1)
        cur = event_of[kpos] * tmax + par
    complete = (src >= 0).all(axis=1)
    n_incomplete = int((~complete).sum())
    src, chosen = src[complete], chosen[complete]
    if src.shape[0] == 0:
        raise TrackSetError(f"no exiting proton has an entry on every plane ({n_incomplete} incomplete tracks)")
    is_secondary = hits.parent[chosen] != 0

    # --- resample onto the scoring planes
    z_in = z_abs - z_abs[0]
    if z_planes_mm is None and plane_spacing_mm is not None:
        if not plane_spacing_mm > 0:
            raise TrackSetError(f"plane_spacing_mm must be > 0, got {plane_spacing_mm}")
        z_out = np.arange(0.0, z_in[-1] + 1e-9, float(plane_spacing_mm))
        if z_out[-1] < z_in[-1] - 1e-6:
            z_out = np.append(z_out, z_in[-1])
        else:
            z_out[-1] = z_in[-1]
    elif z_planes_mm is None:
        z_out = z_in.copy()
    else:
        z_out = np.asarray(z_planes_mm, dtype=np.float64)
        if z_out.ndim != 1 or z_out.size < 2 or z_out[0] < -1e-9 or z_out[-1] > z_in[-1] + 1e-6:
            raise TrackSetError(
                f"z_planes_mm must be a 1-D array within the recorded planes [0, {z_in[-1]:.3f}] mm "
                f"(relative to the entrance plane at z = {z_abs[0]:.3f} mm)"
            )
    beta_in = np.mean(inv_beta2p2_MeV2(np.maximum(hits.energy[src].astype(np.float64), 1e-6)), axis=0)
    if z_out.shape == z_in.shape and np.allclose(z_out, z_in, rtol=0, atol=1e-9):
        x, y, beta = hits.x[src], hits.y[src], beta_in
    else:
        w = _interp_matrix(z_in, z_out)
        x = (hits.x[src].astype(np.float64) @ w).astype(np.float32)
        y = (hits.y[src].astype(np.float64) @ w).astype(np.float32)
        beta = beta_in @ w

    s_in, s_out = src[:, 0], src[:, -1]
    uz_in = hits.uz[s_in].astype(np.float64)
    if (uz_in <= 0).any():
        raise TrackSetError("an exiting proton enters the first plane going backwards (Direction_Z <= 0)")
    uz_out = hits.uz[s_out].astype(np.float64)
    if energy_MeV is None:
        prim0 = ok & (plane == 0) & (hits.parent == 0)
        energy_MeV = float(np.round(np.median(hits.energy[prim0] if prim0.any() else hits.energy[s_in]), 3))
        inferred = True
    else:
        inferred = False

    extra = {
        "root_files": [str(p) for p in paths],
        "tree": tree,
        "recorded_planes_z_mm": [float(v) for v in z_abs],
        "entrance_z_mm": float(z_abs[0]),
        "events_seen": n_events,
        "tracks_incomplete_dropped": n_incomplete,
        "exiting_secondaries": int(is_secondary.sum()),
        "energy_MeV_inferred": inferred,
        "nuclear_codes_note": "0: exiting proton is the primary; 2: it is a secondary. Elastic (1) cannot be known from a phase space.",
    }
    meta = TrackSetMeta(
        phantom=phantom if phantom is not None else {"name": "gate-import", "thickness_mm": float(z_in[-1])},
        energy_MeV=float(energy_MeV),
        physics=physics,
        seed=seed,
        protons_simulated=int(protons_simulated if protons_simulated is not None else max(n_events, src.shape[0])),
        software_version=__version__,
        source="gate-import",
        extra=extra,
    )
    ts = TrackSet(
        z_mm=z_out,
        x_mm=x,
        y_mm=y,
        theta_in_rad=np.arctan(hits.ux[s_in] / uz_in),
        theta_out_rad=np.arctan(hits.ux[s_out] / uz_out),
        phi_in_rad=np.arctan(hits.uy[s_in] / uz_in),
        phi_out_rad=np.arctan(hits.uy[s_out] / uz_out),
        energy_in_MeV=hits.energy[s_in],
        energy_out_MeV=hits.energy[s_out],
        nuclear=np.where(is_secondary, NUCLEAR_NONELASTIC, NUCLEAR_NONE).astype(np.int8),
        meta=meta,
        mean_inv_beta2p2_MeV2=beta,
    )
    if out_path is not None:
        write_trackset(out_path, ts)
    return ts
