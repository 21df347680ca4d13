"""ROOT files in the layouts GATE writes, with known truth, written by uproot (test helper).

Layouts read from the GATE sources:

* GATE 10 ``PhaseSpaceActor`` (opengate ``GatePhaseSpaceActor.cpp``,
  ``GateDigiAttributeList.cpp``): one tree per actor, named after it; ``D``
  attributes float64, ``I`` int32, ``S`` strings, 3-vectors ``NAME_X/_Y/_Z``.
  The protonct example (opengate ``contrib/protonct/protonct.py``, RTKConsortium/PCT
  ``gate/protonct.py``): trees ``PhaseSpaceIn`` / ``PhaseSpaceOut`` in
  ``PhaseSpaceIn.root`` / ``PhaseSpaceOut.root``, 1 nm vacuum planes at z = -110 /
  +110 mm, attributes RunID, EventID, TrackID, KineticEnergy, LocalTime (PCT:
  PreGlobalTime), Position, Direction; a proton filter (no particle branch); a
  fan beam from a 16 mm box at z = -1060 mm focused on z = -1000 mm.
  ``Position`` is the post-step point (the plane's far face, 0.5 nm past its centre).
* GATE 9 (``GatePhaseSpaceActor.cc``): tree ``PhaseSpace``; float32 Ekine, Weight,
  X, Y, Z, dX, dY, dZ (pre-step point of the first step in the volume), int32
  AtomicNumber, Mass, TrackID, ParentID, EventID, RunID, strings ParticleName,
  ProductionVolume, CreatorProcess, ProcessDefinedStep; PDGCode (long) with
  enablePDGCode; int32 NuclearProcess, Order (and CreatorProcess as int) with
  enableNuclearFlag.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import uproot

#: beam frame (u, v, w) -> GATE world frame: gate = R @ (u, v, w); proper rotations (det +1)
BEAM_TO_GATE: dict[str, np.ndarray] = {
    "+z": np.eye(3),
    "-z": np.array([[-1, 0, 0], [0, 1, 0], [0, 0, -1]], float),  # 180 deg about y
    "+x": np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0]], float),  # +90 deg about y: z_g = -u, x_g = w
    "-x": np.array([[0, 0, -1], [0, 1, 0], [1, 0, 0]], float),  # -90 deg about y: z_g = u, x_g = -w
    "+y": np.array([[0, 1, 0], [0, 0, 1], [1, 0, 0]], float),  # x_g = v, y_g = w, z_g = u
    "-y": np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], float),  # x_g = u, y_g = -w, z_g = v
}
HALF_NM_MM = 0.5e-6  # half the thickness of protonct's 1 nm planes, mm
PLANES_W_MM = (-110.0, 110.0)  # protonct plane centres along the beam


def write_root(path: Path, trees: dict[str, dict[str, np.ndarray]]) -> Path:
    """Write ``{tree: {branch: array}}`` with the arrays' dtypes (str arrays as strings)."""
    with uproot.recreate(path) as f:
        for name, b in trees.items():
            f.mktree(name, {k: ("string" if v.dtype.kind in "UO" else v.dtype) for k, v in b.items()})
            if next(iter(b.values())).size:
                f[name].extend(b)
    return path


@dataclass
class Scan:
    """A two-plane proton CT scan with its truth (beam frame, one row per (run, event))."""

    run: np.ndarray
    event: np.ndarray
    u_in: np.ndarray
    v_in: np.ndarray
    d_in: np.ndarray  # (n, 3) direction (du, dv, dw)
    e_in: np.ndarray
    exits: np.ndarray  # bool: a proton reaches the exit plane going forward
    track_out: np.ndarray  # TrackID of the exiting (most energetic) proton
    u_out: np.ndarray
    v_out: np.ndarray
    d_out: np.ndarray
    e_out: np.ndarray
    t_in: np.ndarray  # ns
    t_out: np.ndarray
    extra_out: dict  # other protons on the exit plane: arrays of row index, track, energy, direction sign
    back_in: dict  # backward protons on the entrance plane (after the primary)

    @property
    def kept(self) -> np.ndarray:
        return np.flatnonzero(self.exits)

    @property
    def secondary(self) -> np.ndarray:
        return self.track_out != 1


def make_scan(runs: int = 3, per_run: int = 400, seed: int = 0, *, energy_MeV: float = 200.0,
              fan: bool = True, event_times: bool = False) -> Scan:
    """The protonct geometry: fan beam, 220 mm between the planes, a 'phantom' that scatters.

    ``fan=False``: a pencil beam instead; ``event_times``: times are global (PreGlobalTime), each
    event starting at a random time within its run's second (as with a source activity).
    """
    rng = np.random.default_rng(seed)
    n = runs * per_run
    run = np.repeat(np.arange(runs), per_run)
    event = np.tile(np.arange(per_run), runs)
    x0 = rng.uniform(-8.0, 8.0, n) if fan else rng.normal(0, 1e-4, n)  # 16 mm box at w = -1060 -> w = -1000
    y0 = rng.normal(0.0, 1e-7, n)  # 1 nm thick box
    d = np.stack([-x0, -y0 + rng.normal(0, 0.06, n), np.full(n, 60.0)], axis=1)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    s_in = (PLANES_W_MM[0] + HALF_NM_MM + 1060.0) / d[:, 2]
    u_in, v_in = x0 + s_in * d[:, 0], y0 + s_in * d[:, 1]
    e_in = np.full(n, energy_MeV)
    exits = rng.random(n) > 0.1
    secondary = exits & (rng.random(n) < 0.06)
    track_out = np.where(secondary, rng.integers(3, 30, n), 1)
    L = PLANES_W_MM[1] - PLANES_W_MM[0]
    tan_u, tan_v = d[:, 0] / d[:, 2], d[:, 1] / d[:, 2]
    u_out = u_in + tan_u * L + rng.normal(0, 2.5, n)
    v_out = v_in + tan_v * L + rng.normal(0, 2.5, n)
    tu, tv = tan_u + rng.normal(0, 0.02, n), tan_v + rng.normal(0, 0.02, n)
    d_out = np.stack([tu, tv, np.ones(n)], axis=1)
    d_out /= np.linalg.norm(d_out, axis=1, keepdims=True)
    e_out = np.where(secondary, rng.uniform(20, 90, n), rng.uniform(100, 180, n))
    t_in = s_in / 170.0 + rng.normal(0, 1e-3, n)  # LocalTime, ns (0.566 c = 170 mm/ns at 200 MeV)
    if event_times:
        t_in += (run + rng.random(n)) * 1e9
    t_out = t_in + L / 150.0
    # other protons on the exit plane: slow forward secondaries, and fast backward ones (never chosen)
    o = np.flatnonzero(exits & ~secondary & (rng.random(n) < 0.05))
    b = np.flatnonzero(exits & (rng.random(n) < 0.02))
    extra_out = {"row": np.r_[o, b], "track": np.r_[np.full(o.size, 2), np.full(b.size, 40)],
                 "energy": np.r_[np.full(o.size, 25.0), np.full(b.size, 199.0)],
                 "sign": np.r_[np.ones(o.size), -np.ones(b.size)]}
    k = np.flatnonzero(rng.random(n) < 0.02)
    back_in = {"row": k, "track": np.full(k.size, 50), "energy": np.full(k.size, 30.0)}
    return Scan(run, event, u_in, v_in, d, e_in, exits, track_out, u_out, v_out, d_out, e_out,
                t_in, t_out, extra_out, back_in)


def _plane_entries(scan: Scan, which: str) -> dict[str, np.ndarray]:
    """Entries of one plane in the beam frame, in GATE's order (run, event, then time)."""
    if which == "in":
        rows = np.arange(scan.run.size)
        rows = np.r_[rows, scan.back_in["row"]]
        track = np.r_[np.ones(scan.run.size, int), scan.back_in["track"]]
        energy = np.r_[scan.e_in, scan.back_in["energy"]]
        uvw = np.stack([scan.u_in[rows], scan.v_in[rows], np.full(rows.size, PLANES_W_MM[0] + HALF_NM_MM)], 1)
        d = scan.d_in[rows].copy()
        d[scan.run.size:] *= -1  # backward
        time = np.r_[scan.t_in, scan.t_in[scan.back_in["row"]] + 2.0]
        seq = np.r_[np.zeros(scan.run.size), np.ones(scan.back_in["row"].size)]
    else:
        k = scan.kept
        xo = scan.extra_out
        rows = np.r_[k, xo["row"]]
        track = np.r_[scan.track_out[k], xo["track"]]
        energy = np.r_[scan.e_out[k], xo["energy"]]
        uvw = np.stack([scan.u_out[rows] + np.r_[np.zeros(k.size), np.full(xo["row"].size, 5.0)],
                        scan.v_out[rows], np.full(rows.size, PLANES_W_MM[1] + HALF_NM_MM)], 1)
        d = scan.d_out[rows].copy()
        d[k.size:] *= xo["sign"][:, None]
        time = np.r_[scan.t_out[k], scan.t_out[xo["row"]] + 0.5]
        seq = np.r_[np.zeros(k.size), np.ones(xo["row"].size)]
    order = np.lexsort((seq, rows))
    return {"row": rows[order], "track": track[order], "energy": energy[order], "uvw": uvw[order],
            "d": d[order], "time": time[order]}


def gate10_protonct_trees(scan: Scan, *, axis: str = "+z", time: str = "LocalTime", parent: bool = False,
                          pdg: bool = False, names: tuple[str, str] = ("PhaseSpaceIn", "PhaseSpaceOut"),
                          out_of: Scan | None = None) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """(In, Out) branch dicts exactly as GATE 10 protonct writes them (``out_of``: the exit plane of another scan)."""
    rot = BEAM_TO_GATE[axis]
    res = []
    for which, sc in (("in", scan), ("out", out_of or scan)):
        e = _plane_entries(sc, which)
        pos = e["uvw"] @ rot.T
        dirs = e["d"] @ rot.T
        b = {"RunID": sc.run[e["row"]].astype(np.int32), "EventID": sc.event[e["row"]].astype(np.int32),
             "TrackID": e["track"].astype(np.int32), "KineticEnergy": e["energy"].astype(np.float64),
             time: e["time"].astype(np.float64)}
        for i, c in enumerate("XYZ"):
            b[f"Position_{c}"] = pos[:, i].astype(np.float64)
        for i, c in enumerate("XYZ"):
            b[f"Direction_{c}"] = dirs[:, i].astype(np.float64)
        if parent:  # the exiting secondaries come from a neutron (TrackID 2) that crossed no plane
            b["ParentID"] = np.where(e["track"] == 1, 0, 2).astype(np.int32)
        if pdg:
            b["PDGCode"] = np.full(e["row"].size, 2212, np.int32)
        res.append(b)
    return res[0], res[1]


def write_protonct(dirpath: Path, scan: Scan, **kw) -> tuple[Path, Path]:
    """``PhaseSpaceIn.root`` and ``PhaseSpaceOut.root`` of a GATE 10 protonct run."""
    names = kw.get("names", ("PhaseSpaceIn", "PhaseSpaceOut"))
    b_in, b_out = gate10_protonct_trees(scan, **kw)
    return (write_root(dirpath / f"{names[0]}.root", {names[0]: b_in}),
            write_root(dirpath / f"{names[1]}.root", {names[1]: b_out}))


def gate9_trees(scan: Scan, *, axis: str = "-x", x_position: bool = False, particle_name: bool = False,
                pdg: bool = False, nuclear: np.ndarray | None = None, volume_frame: bool = False,
                others: bool = True) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """(In, Out) ``PhaseSpace`` branch dicts of GATE 9 (PCT's macros: beam along -X,
    ``enableXPosition false``, ``enableParticleName false``).  ``nuclear``: the
    NuclearProcess flag per scan row (``enableNuclearFlag``).  ``others`` adds an
    electron, a neutron and a deuteron entry per 50 events (filtered by Z and A)."""
    rot = BEAM_TO_GATE[axis]
    res = []
    for which in ("in", "out"):
        e = _plane_entries(scan, which)
        uvw = e["uvw"].copy()
        uvw[:, 2] -= 2 * HALF_NM_MM  # GATE 9: pre-step point, the plane's near face
        if volume_frame:
            uvw[:, 2] = -HALF_NM_MM  # local frame of the plane volume (its centre at 0)
        rows, track, energy, d = e["row"], e["track"], e["energy"], e["d"]
        z_num, a_num = np.ones(rows.size, int), np.ones(rows.size, int)
        pname = np.full(rows.size, "proton", dtype=object)
        pdg_code = np.full(rows.size, 2212, np.int64)
        if others:  # e-, neutron, deuteron with large energies: must be ignored
            r = np.arange(0, scan.run.size, 50)
            k = r.size
            rows = np.r_[rows, r, r, r]
            track = np.r_[track, np.full(k, 60), np.full(k, 61), np.full(k, 62)]
            energy = np.r_[energy, np.full(3 * k, 500.0)]
            uvw = np.r_[uvw, np.repeat(uvw[:1], 3 * k, 0)]
            d = np.r_[d, np.tile([[0.0, 0.0, 1.0]], (3 * k, 1))]
            z_num = np.r_[z_num, np.zeros(k, int), np.zeros(k, int), np.ones(k, int)]
            a_num = np.r_[a_num, np.zeros(k, int), np.ones(k, int), np.full(k, 2)]
            pname = np.r_[pname, np.full(k, "e-", object), np.full(k, "neutron", object), np.full(k, "deuteron", object)]
            pdg_code = np.r_[pdg_code, np.full(k, 11), np.full(k, 2112), np.full(k, 1000010020)]
            order = np.argsort(rows, kind="stable")
            rows, track, energy, uvw, d = rows[order], track[order], energy[order], uvw[order], d[order]
            z_num, a_num, pname, pdg_code = z_num[order], a_num[order], pname[order], pdg_code[order]
        pos = uvw @ rot.T  # volume frame: the plane is centred on the beam axis, not rotated
        dirs = d @ rot.T
        b: dict[str, np.ndarray] = {
            "AtomicNumber": z_num.astype(np.int32),
            "Ekine": energy.astype(np.float32),
            "Weight": np.ones(rows.size, np.float32),
            "Mass": a_num.astype(np.int32),
        }
        for i, c in enumerate("XYZ"):
            if c == "X" and not x_position:
                continue
            b[c] = pos[:, i].astype(np.float32)
        for i, c in enumerate("XYZ"):
            b[f"d{c}"] = dirs[:, i].astype(np.float32)
        if particle_name:
            b["ParticleName"] = pname.astype(str)
        b["ProductionVolume"] = np.full(rows.size, "world")
        if nuclear is None:
            b["CreatorProcess"] = np.where(track == 1, "", "protonInelastic")
        b["ProcessDefinedStep"] = np.full(rows.size, "Transportation")
        b["TrackID"] = track.astype(np.int32)
        b["ParentID"] = np.where(track == 1, 0, 1).astype(np.int32)
        b["EventID"] = scan.event[rows].astype(np.int32)
        b["RunID"] = scan.run[rows].astype(np.int32)
        if pdg:
            b["PDGCode"] = pdg_code.astype(np.int64)
        if nuclear is not None:
            b["CreatorProcess"] = np.where(track == 1, 0, 2).astype(np.int32)
            b["NuclearProcess"] = np.where(track == 1, nuclear[rows], 0).astype(np.int32)
            b["Order"] = (b["NuclearProcess"] > 0).astype(np.int32)
        res.append(b)
    return res[0], res[1]
