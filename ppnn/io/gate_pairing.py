"""Pairing of GATE phase-space entries into tracks: planes, keys, exiting protons, ancestry, checks.

The middle steps of :func:`ppnn.io.gate.import_gate_phasespace`, one function per
step, all vectorised over entries or tracks: :func:`place_planes` assigns each
entry to a plane (clusters of depths, or one plane per tree), :func:`dense_keys`
keys entries by (run, event, track, plane) and drops re-entries,
:func:`select_exiting` picks the exiting proton of each event and checks that the
planes agree on the events, :func:`fill_from_ancestry` finds each exiting proton's
entry on every plane (its own, its ancestors' through ``ParentID``, the event
primary's before its first plane) and :func:`check_pairing` refuses plane files
that do not belong together.  Depths in mm along the beam (w), energies in MeV.
Errors: :class:`ppnn.core.errors.TrackSetError`, one line naming the plane.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ppnn.core.errors import TrackSetError
from ppnn.io.gate_hits import FRAMES, Hits, cluster_planes, corr, depth_table, range_text, warn_import
from ppnn.io.gate_root import TreeData

__all__ = [
    "PlaneAssignment",
    "TrackKeys",
    "ExitingProtons",
    "AncestryFill",
    "place_planes",
    "dense_keys",
    "select_exiting",
    "fill_from_ancestry",
    "check_pairing",
]

_MAX_GENERATIONS = 16  # ancestry depth followed when filling planes of a secondary
_BROAD_BEAM_MM = 10.0  # entrance spread above which the entrance-exit correlation is tested (MCS over
# 300 mm of water is about 6 mm rms, Gottschalk 2010 NIM B 268 1529: a real pairing then has r > 0.8)
_MIN_CORRELATION = 0.5  # below this the exit positions do not follow from the entrance ones
_MAX_BAD_FRACTION = 0.01  # tolerated fraction of backwards times / energy gains / unmatched events
_MAX_DUPLICATE_FRACTION = 0.1  # tolerated fraction of tracks entering one plane twice (backscatter re-entries
# are far rarer; runs merged without RunID, or two jobs' files of one plane, give 50-100 %)
_ENERGY_GAIN_MeV = 1.0  # a proton may not gain more than this between two planes


@dataclass(frozen=True)
class PlaneAssignment:
    """The recorded planes and the plane of every entry.

    ``w_planes`` (P,) depths along the beam, mm, increasing; ``plane`` (E,) int64 plane
    index of each entry (-1: a stray depth); ``plane_name`` P texts for messages.
    """

    w_planes: np.ndarray
    plane: np.ndarray
    plane_name: list[str]


@dataclass(frozen=True)
class TrackKeys:
    """Entries keyed by (event, track, plane), first entry per key kept (arrays over kept entries K).

    ``ev_ids`` (V,) the distinct ``run << 32 | event``; ``evd`` (E,) each entry's event index;
    ``tmax`` the track-key stride; ``idx`` (K,) entry indices sorted by key ``k2``;
    ``ps`` (K,) their planes; ``kstart``, ``kcount`` (T,) the runs of one (event, track)
    in ``idx``; ``ukeys`` (T,) those (event, track) keys; ``event_of``, ``parent_of`` (T,)
    their event index and ParentID (None without ParentID).
    """

    ev_ids: np.ndarray
    evd: np.ndarray
    tmax: int
    idx: np.ndarray
    k2: np.ndarray
    ps: np.ndarray
    kstart: np.ndarray
    kcount: np.ndarray
    ukeys: np.ndarray
    event_of: np.ndarray
    parent_of: np.ndarray | None


@dataclass(frozen=True)
class ExitingProtons:
    """The exiting proton of each event (arrays over the N0 selected events).

    ``on0`` (E,) entries on the entrance plane; ``n_events`` events seen there;
    ``chosen`` (N0,) the entry of each event's exiting proton on the last plane;
    ``unmatched`` (N0,) True where its event has no entrance entry.
    """

    on0: np.ndarray
    n_events: int
    chosen: np.ndarray
    unmatched: np.ndarray


@dataclass(frozen=True)
class AncestryFill:
    """Each kept exiting proton's entry on every plane.

    ``src`` (N, P) entry indices; ``chosen`` (N,) its exit entry; ``is_prim`` (E,)
    entries of primaries; ``is_secondary`` (N,); counts of dropped and primary-filled tracks.
    """

    src: np.ndarray
    chosen: np.ndarray
    is_prim: np.ndarray
    is_secondary: np.ndarray
    n_incomplete: int
    n_from_primary: int


def place_planes(opts: Any, trees: list[TreeData], hits: Hits, axis: str, names: list[str],
                 notes: list[str], warned: list[str]) -> PlaneAssignment:
    """Planes from ``opts.plane_z_mm`` (one per tree) or from clusters of recorded depths.

    ``opts`` is a :class:`ppnn.io.gate.GateImportOptions`; ``notes`` and ``warned``
    receive what was guessed or dropped.
    """
    sw = FRAMES[axis][2][1]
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
        uw, cnt = depth_table(trees, axis, hits.w)
        w_planes, plane, stray = cluster_planes(hits.w, uw, cnt, opts.plane_tolerance_mm, opts.min_plane_fraction)
        if w_planes.size == 1 and len(trees) >= 2:
            raise TrackSetError(
                f"all {len(trees)} trees record the same depth (w = {w_planes[0]:.4g} mm): positions in the volume "
                f"frame (GATE 9 useVolumeFrame)? give --plane-z-mm with each plane tree's position on the beam axis")
        if w_planes.size < 2:
            raise TrackSetError(f"found {w_planes.size} plane(s) at w = {w_planes.tolist()} mm along {axis}; "
                                f"need at least 2 (entrance and exit)")
        if (plane < 0).any():
            warn_import(f"ignored {int((plane < 0).sum())} proton entries at {len(stray)} stray depth(s) (fewer than "
                        f"{100 * opts.min_plane_fraction:g} % of the busiest plane's entries, all particles): "
                        f"{', '.join(stray[:5])}{' ...' if len(stray) > 5 else ''}", warned)
    n_pl = int(w_planes.size)
    ok = plane >= 0
    # the tree that fills each plane most (names planes in messages)
    pt = np.bincount(plane[ok] * len(trees) + hits.tree[ok], minlength=n_pl * len(trees)).reshape(n_pl, len(trees))
    plane_name = [f"plane {k} (w = {w_planes[k]:.4g} mm, {names[int(np.argmax(pt[k]))]})" for k in range(n_pl)]
    return PlaneAssignment(w_planes=w_planes, plane=plane, plane_name=plane_name)


def dense_keys(hits: Hits, planes: PlaneAssignment, trees: list[TreeData], notes: list[str]) -> TrackKeys:
    """Dense keys (run, event) -> event index, (event, track, plane) -> entry; refuses many duplicates.

    A (RunID, EventID, TrackID) seen twice on one plane keeps its first entry (a
    re-entry after backscatter); more than 10 % duplicates on a plane means merged
    runs without RunID or several jobs' files, and raises.
    """
    plane, plane_name = planes.plane, planes.plane_name
    n_pl = int(planes.w_planes.size)
    ok = plane >= 0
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
    return TrackKeys(ev_ids=ev_ids, evd=evd, tmax=tmax, idx=idx, k2=k2, ps=ps, kstart=kstart, kcount=kcount,
                     ukeys=ks[kstart], event_of=evd[idx[kstart]],
                     parent_of=hits.parent[idx[kstart]] if hits.parent is not None else None)


def select_exiting(hits: Hits, planes: PlaneAssignment, keys: TrackKeys, axis: str,
                   warned: list[str]) -> ExitingProtons:
    """Events on the entrance plane and the exiting proton of each (most energetic, going forward, last plane).

    Raises when no proton exits, when more than 1 % of exiting events have no
    entrance entry, or when many entrance events lie outside the exit plane's event range.
    """
    plane, plane_name = planes.plane, planes.plane_name
    evd, ev_ids = keys.evd, keys.ev_ids
    last = int(planes.w_planes.size) - 1
    ok = plane >= 0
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
            f"{plane_name[last]} ({range_text(r0, e0)}) have no entry on {plane_name[0]} ({range_text(r1, e1)}): "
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
            f"{plane_name[0]} ({range_text(r1, e1)}) lie outside the range of {plane_name[last]} "
            f"({range_text(hits.run[chosen], hits.event[chosen])}): a truncated file, or files of different jobs?")
    if unmatched.any():
        warn_import(f"{int(unmatched.sum())} exiting protons have no entry of their event on the entrance plane "
                    f"(dropped)", warned)
    return ExitingProtons(on0=on0, n_events=n_events, chosen=chosen, unmatched=unmatched)


def fill_from_ancestry(hits: Hits, planes: PlaneAssignment, keys: TrackKeys, exiting: ExitingProtons,
                       warned: list[str]) -> AncestryFill:
    """(N, P) entry table: the track itself, then its ancestors (ParentID), then the event's primary.

    Tracks with a plane nobody covers, or whose entrance entry goes backwards, are
    dropped with a warning; raises when none is left.
    """
    plane_name = planes.plane_name
    n_pl = int(planes.w_planes.size)
    evd, tmax, idx, k2, ps = keys.evd, keys.tmax, keys.idx, keys.k2, keys.ps
    kstart, kcount, ukeys, event_of, parent_of = keys.kstart, keys.kcount, keys.ukeys, keys.event_of, keys.parent_of
    chosen, unmatched = exiting.chosen, exiting.unmatched
    n_sel = chosen.size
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
    prim_track = np.full(keys.ev_ids.size, tmax, dtype=np.int64)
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
        warn_import(f"dropped {n_incomplete} of {n_sel} exiting protons with a plane their ancestry does not cover "
                    f"(first missing: {plane_name[int(np.bincount(miss).argmax())]})", warned)
    src, chosen = src[complete], chosen[complete]
    back = hits.dw[src[:, 0]] <= 0
    if back.any():
        warn_import(f"dropped {int(back.sum())} exiting protons whose entrance entry goes backwards", warned)
        src, chosen = src[~back], chosen[~back]
    if src.shape[0] == 0:
        raise TrackSetError(f"no exiting proton has an entry on every plane ({n_incomplete} incomplete tracks)")
    is_secondary = (hits.parent[chosen] != 0) if hits.parent is not None else (hits.track[chosen] != 1)
    return AncestryFill(src=src, chosen=chosen, is_prim=is_prim, is_secondary=is_secondary,
                        n_incomplete=n_incomplete, n_from_primary=n_from_primary)


def check_pairing(hits: Hits, planes: PlaneAssignment, fill: AncestryFill, trees: list[TreeData]) -> None:
    """Refuse plane files that do not belong together.

    On tracks that are the same track at entrance and exit: time must not run
    backwards and energy must not grow (each for more than 1 % of them); on
    primaries of a broad beam the positions on each plane must correlate with the
    straight-line prediction from the entrance.
    """
    src, plane_name, w_planes = fill.src, planes.plane_name, planes.w_planes
    n_pl = int(w_planes.size)
    last = n_pl - 1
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
    prim_rows = np.flatnonzero(~fill.is_secondary)
    if prim_rows.size >= 50:
        s0 = src[prim_rows, 0]
        for comp, dcomp in (("u", "du"), ("v", "dv")):
            a0 = getattr(hits, comp)[s0].astype(np.float64)
            slope = getattr(hits, dcomp)[s0].astype(np.float64) / hits.dw[s0]
            for k in range(1, n_pl):
                pred = a0 + slope * (w_planes[k] - w_planes[0])
                if pred.std() <= _BROAD_BEAM_MM:
                    continue
                r = corr(pred, getattr(hits, comp)[src[prim_rows, k]].astype(np.float64))
                if r < _MIN_CORRELATION:
                    raise TrackSetError(
                        f"{plane_name[k]}: positions do not follow from the entrance (correlation {r:.2f} over "
                        f"{prim_rows.size} primaries, entrance spread {pred.std():.0f} mm): plane files from "
                        f"different jobs (or seeds)?")
