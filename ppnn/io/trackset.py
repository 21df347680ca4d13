"""Track sets: the true proton paths at the scoring planes, in memory and on disk (HDF5).

A track set holds, for N protons that reached the exit plane, the transverse
positions at P scoring planes (index 0 the entrance plane ``z = 0``, index P-1
the exit plane), the projected angles ``atan(dx/dz)``, ``atan(dy/dz)`` at
entrance and exit, the kinetic energies at entrance and exit and a nuclear
interaction code.  The file format is documented in ``docs/format.md``.

Units: mm, MeV, rad.  Every dataset on disk carries a ``units`` attribute.

Writes are atomic: a temporary file in the target directory, then
:func:`os.replace`.  Reading validates structure, shapes, dtypes, units,
finiteness and ranges, and raises :class:`ppnn.core.errors.TrackSetError` naming the
problem.  :func:`open_trackset` reads lazily by chunks so that a summary of a
10^6-track file never holds the whole file in memory.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from ppnn.core.errors import TrackSetError
from ppnn.io.atomic import PendingFile

__all__ = [
    "NUCLEAR_NONE",
    "NUCLEAR_ELASTIC",
    "NUCLEAR_NONELASTIC",
    "NUCLEAR_CODES",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "PER_TRACK_FIELDS",
    "TRACK_FIELDS",
    "OPTIONAL_TRACK_FIELDS",
    "UNITS",
    "TrackSetMeta",
    "TrackSet",
    "TrackSetWriter",
    "TrackSetReader",
    "write_trackset",
    "read_trackset",
    "open_trackset",
    "summarize_trackset",
    "concat_tracksets",
    "tracks_from_arrays",
    "require_interior_truth",
]

NUCLEAR_NONE = 0  #: no nuclear interaction on the track
NUCLEAR_ELASTIC = 1  #: only nuclear elastic events (p-O elastic, p-p elastic): same proton
NUCLEAR_NONELASTIC = 2  #: a non-elastic event happened: the exiting proton is a secondary
#: code -> name, as written in summaries
NUCLEAR_CODES: dict[int, str] = {
    NUCLEAR_NONE: "none",
    NUCLEAR_ELASTIC: "elastic",
    NUCLEAR_NONELASTIC: "nonelastic",
}

FORMAT_NAME = "ppnn-trackset"  #: value of the file attribute ``format``
#: newest value of the file attribute ``format_version``.  1: the original layout; 2: adds
#: the optional per-track datasets :data:`OPTIONAL_TRACK_FIELDS` and the file attribute
#: ``interior_truth``.  Writers record the lowest version a file needs (a file using
#: nothing of version 2 is written as version 1); readers accept 1..FORMAT_VERSION.
FORMAT_VERSION = 2

#: per-track (N,) float32 fields
_SCALAR_FIELDS = (
    "theta_in_rad",
    "theta_out_rad",
    "phi_in_rad",
    "phi_out_rad",
    "energy_in_MeV",
    "energy_out_MeV",
)
_ANGLE_FIELDS = _SCALAR_FIELDS[:4]
_ENERGY_FIELDS = _SCALAR_FIELDS[4:]
#: every per-track field, in file order: (N, P) positions, (N,) scalars, (N,) nuclear code
TRACK_FIELDS: tuple[str, ...] = ("x_mm", "y_mm", *_SCALAR_FIELDS, "nuclear")
#: the (N,) fields (everything but the positions)
PER_TRACK_FIELDS: tuple[str, ...] = (*_SCALAR_FIELDS, "nuclear")
#: optional (N,) fields (format version 2): name -> (dtype on disk, ``units``).  Absent
#: from a file means unknown; a writer stores them when every appended chunk has them.
OPTIONAL_TRACK_FIELDS: dict[str, tuple[type, str]] = {
    "run_id": (np.int32, "1"),  # GATE RunID: the run (projection) the track belongs to
    "event_id": (np.int64, "1"),  # GATE EventID within its run
    "angle_rad": (np.float32, "rad"),  # projection angle of the track's run
    # what a scanner measures (ppnn.sim.scanner; docs/scanner.md): tracker lines extrapolated
    # to the entrance (z = 0) and exit faces, the energy detector reading, and that reading
    # corrected to the exit face by the mean loss in the downstream planes
    "x_in_meas_mm": (np.float32, "mm"),
    "y_in_meas_mm": (np.float32, "mm"),
    "theta_in_meas_rad": (np.float32, "rad"),
    "phi_in_meas_rad": (np.float32, "rad"),
    "x_out_meas_mm": (np.float32, "mm"),
    "y_out_meas_mm": (np.float32, "mm"),
    "theta_out_meas_rad": (np.float32, "rad"),
    "phi_out_meas_rad": (np.float32, "rad"),
    "energy_meas_MeV": (np.float32, "MeV"),
    "energy_out_meas_MeV": (np.float32, "MeV"),
    # (N, K) tracker hits in beam order (K planes: meta.extra["scanner_plane_z_mm"])
    "x_hits_mm": (np.float32, "mm"),
    "y_hits_mm": (np.float32, "mm"),
}
#: the optional fields of shape (N, K) rather than (N,)
_OPTIONAL_2D = frozenset({"x_hits_mm", "y_hits_mm"})

#: dataset -> value of its ``units`` attribute
UNITS: dict[str, str] = {
    "z_mm": "mm",
    "x_mm": "mm",
    "y_mm": "mm",
    "theta_in_rad": "rad",
    "theta_out_rad": "rad",
    "phi_in_rad": "rad",
    "phi_out_rad": "rad",
    "energy_in_MeV": "MeV",
    "energy_out_MeV": "MeV",
    "nuclear": "1",
    "mean_inv_beta2p2_MeV2": "MeV^-2",
    **{k: u for k, (_, u) in OPTIONAL_TRACK_FIELDS.items()},
}

_HALF_PI = 0.5 * math.pi
_VALIDATE_ROWS = 65_536  # rows per block when checking finiteness (bounded temporaries)


# --------------------------------------------------------------------------- metadata
@dataclass(frozen=True)
class TrackSetMeta:
    """Provenance of a track set (stored as HDF5 file attributes).

    Parameters
    ----------
    phantom : dict
        JSON-able description, e.g. ``{"name": "water", "slabs": [{"material":
        "G4_WATER", "thickness_mm": 200.0}]}``.
    energy_MeV : float > 0
        Beam kinetic energy, MeV.
    physics : str
        ``"em"``, ``"full"`` or free text for imports (``"gate:QGSP_BIC"``).
    seed : int or None
        Seed of the random process that made the tracks (None: unknown).
    protons_simulated : int >= 0
        Primaries started (tracks kept <= this).
    software_version : str
        ``ppnn.__version__`` of the writer.
    source : str
        ``"ppnn-simulator"``, ``"gate-import"``, ``"synthetic"``, ...
    extra : dict
        JSON-able free metadata (beam, timing, nuclear statistics, ...).
    interior_truth : bool
        True: ``x_mm``/``y_mm`` at the interior planes are the true path (simulations,
        GATE runs with planes through the phantom).  False: only the entrance and exit
        planes are measurements and nothing is known in between (a two-plane GATE
        scan); figures that compare paths with the truth refuse such a set.
    """

    phantom: dict
    energy_MeV: float
    physics: str
    seed: int | None
    protons_simulated: int
    software_version: str
    source: str = "ppnn-simulator"
    extra: dict = field(default_factory=dict)
    interior_truth: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.phantom, Mapping):
            raise TrackSetError(f"TrackSetMeta.phantom must be a dict, got {type(self.phantom).__name__}")
        try:
            e = float(self.energy_MeV)
        except (TypeError, ValueError):
            raise TrackSetError(f"TrackSetMeta.energy_MeV must be a number, got {self.energy_MeV!r}") from None
        if not (math.isfinite(e) and e > 0):
            raise TrackSetError(f"TrackSetMeta.energy_MeV must be finite and > 0 MeV, got {self.energy_MeV!r}")
        object.__setattr__(self, "energy_MeV", e)
        if not isinstance(self.physics, str):
            raise TrackSetError(f"TrackSetMeta.physics must be a str, got {self.physics!r}")
        if self.seed is not None:
            if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)):
                raise TrackSetError(f"TrackSetMeta.seed must be an int or None, got {self.seed!r}")
            object.__setattr__(self, "seed", int(self.seed))
        ps = self.protons_simulated
        if isinstance(ps, bool) or not isinstance(ps, (int, np.integer)) or ps < 0:
            raise TrackSetError(f"TrackSetMeta.protons_simulated must be an int >= 0, got {ps!r}")
        object.__setattr__(self, "protons_simulated", int(ps))
        for name in ("software_version", "source"):
            if not isinstance(getattr(self, name), str):
                raise TrackSetError(f"TrackSetMeta.{name} must be a str, got {getattr(self, name)!r}")
        if not isinstance(self.extra, Mapping):
            raise TrackSetError(f"TrackSetMeta.extra must be a dict, got {type(self.extra).__name__}")
        for name in ("phantom", "extra"):
            try:
                json.dumps(getattr(self, name), allow_nan=False)
            except (TypeError, ValueError) as exc:
                raise TrackSetError(f"TrackSetMeta.{name} must be JSON-serialisable: {exc}") from None
        object.__setattr__(self, "phantom", dict(self.phantom))
        object.__setattr__(self, "extra", dict(self.extra))
        if not isinstance(self.interior_truth, (bool, np.bool_)):
            raise TrackSetError(f"TrackSetMeta.interior_truth must be a bool, got {self.interior_truth!r}")
        object.__setattr__(self, "interior_truth", bool(self.interior_truth))

    def to_attrs(self, format_version: int | None = None) -> dict[str, Any]:
        """HDF5 file attributes (seed omitted when None; ``interior_truth`` only when False).

        ``format_version`` defaults to the lowest version these metadata need (2 when
        ``interior_truth`` is False, else 1); a writer storing optional fields passes 2.
        """
        needed = 1 if self.interior_truth else 2
        version = needed if format_version is None else max(int(format_version), needed)
        attrs: dict[str, Any] = {
            "format": FORMAT_NAME,
            "format_version": np.int64(version),
            "phantom": json.dumps(self.phantom, sort_keys=True),
            "energy_MeV": np.float64(self.energy_MeV),
            "physics": self.physics,
            "protons_simulated": np.int64(self.protons_simulated),
            "software_version": self.software_version,
            "source": self.source,
            "extra": json.dumps(self.extra, sort_keys=True),
        }
        if not self.interior_truth:
            attrs["interior_truth"] = np.int8(0)
        if self.seed is not None:
            attrs["seed"] = np.int64(self.seed)
        return attrs

    @classmethod
    def from_attrs(cls, attrs: Mapping[str, Any], path: str | os.PathLike = "") -> TrackSetMeta:
        """Rebuild from HDF5 file attributes; raises :class:`TrackSetError` naming a bad one."""
        where = f"{path}: " if path else ""

        def get(name: str) -> Any:
            if name not in attrs:
                raise TrackSetError(f"{where}file attribute {name!r} is missing")
            v = attrs[name]
            return v.decode() if isinstance(v, bytes) else v

        def get_json(name: str) -> dict:
            try:
                v = json.loads(get(name))
            except (TypeError, ValueError) as exc:
                raise TrackSetError(f"{where}file attribute {name!r} is not valid JSON: {exc}") from None
            if not isinstance(v, dict):
                raise TrackSetError(f"{where}file attribute {name!r} must be a JSON object")
            return v

        seed = attrs.get("seed")
        try:
            return cls(
                phantom=get_json("phantom"),
                energy_MeV=float(get("energy_MeV")),
                physics=str(get("physics")),
                seed=None if seed is None else int(seed),
                protons_simulated=int(get("protons_simulated")),
                software_version=str(get("software_version")),
                source=str(attrs.get("source", "unknown")),
                extra=get_json("extra") if "extra" in attrs else {},
                interior_truth=bool(int(attrs.get("interior_truth", 1))),  # absent (version 1): True
            )
        except TrackSetError as exc:
            msg = str(exc)
            raise TrackSetError(msg if msg.startswith(where) else where + msg) from None
        except (TypeError, ValueError) as exc:
            raise TrackSetError(f"{where}bad file attribute: {exc}") from None


# --------------------------------------------------------------------------- validation
def _check_z(z: Any, where: str = "") -> np.ndarray:
    try:
        z = np.asarray(z, dtype=np.float64)
    except (TypeError, ValueError):
        raise TrackSetError(f"{where}z_mm must be numeric") from None
    if z.ndim != 1 or z.size < 2:
        raise TrackSetError(f"{where}z_mm must have shape (P,) with P >= 2, got shape {z.shape}")
    if not np.isfinite(z).all():
        raise TrackSetError(f"{where}z_mm contains NaN or inf")
    if abs(z[0]) > 1e-9:
        raise TrackSetError(f"{where}z_mm must start at 0 (the entrance plane), got z_mm[0] = {z[0]!r} mm")
    if not (np.diff(z) > 0).all():
        k = int(np.argmin(np.diff(z) > 0))
        raise TrackSetError(
            f"{where}z_mm must be strictly increasing; z_mm[{k}] = {z[k]!r} >= z_mm[{k + 1}] = {z[k + 1]!r}"
        )
    return z


def _check_values(name: str, a: np.ndarray, where: str = "", row0: int = 0) -> None:
    """Finiteness and range checks of one field (a block of rows starting at ``row0``)."""
    if name == "nuclear":
        bad = ~np.isin(a, list(NUCLEAR_CODES))
        if bad.any():
            i = int(np.argmax(bad))
            raise TrackSetError(
                f"{where}nuclear has unknown code {int(a[i])} at row {row0 + i} "
                f"(known codes: {sorted(NUCLEAR_CODES)})"
            )
        return
    for start in range(0, a.shape[0], _VALIDATE_ROWS):
        block = a[start : start + _VALIDATE_ROWS]
        fin = np.isfinite(block)
        if not fin.all():
            i = int(np.argmin(fin.reshape(fin.shape[0], -1).all(axis=1)))
            raise TrackSetError(f"{where}{name} contains NaN or inf (row {row0 + start + i})")
    if a.size == 0:
        return
    if name in _ANGLE_FIELDS:
        m = float(np.max(np.abs(a)))
        if m > _HALF_PI:
            raise TrackSetError(
                f"{where}{name} has |angle| up to {m:.4g} > pi/2: projected angles must be in "
                f"radians (values look like degrees)"
            )
    elif name in _ENERGY_FIELDS:
        m = float(np.min(a))
        if m < 0:
            raise TrackSetError(f"{where}{name} has a negative energy ({m:.4g} MeV)")


def _coerce_fields(fields: Mapping[str, Any], n_planes: int, where: str = "", row0: int = 0) -> dict[str, np.ndarray]:
    """Check presence, shapes, dtypes and values of the per-track fields; returns typed arrays."""
    out: dict[str, np.ndarray] = {}
    n: int | None = None
    for name in TRACK_FIELDS:
        if name not in fields or fields[name] is None:
            raise TrackSetError(f"{where}field {name!r} is missing")
        raw = np.asarray(fields[name])
        if name == "nuclear":
            if raw.dtype.kind not in "iub":
                raise TrackSetError(f"{where}nuclear must be an integer array (int8 codes), got dtype {raw.dtype}")
            arr = raw
        else:
            if raw.dtype.kind not in "fiu":
                raise TrackSetError(f"{where}{name} must be a float array, got dtype {raw.dtype}")
            arr = raw.astype(np.float32, copy=False)
        want_ndim = 2 if name in ("x_mm", "y_mm") else 1
        if arr.ndim != want_ndim:
            shape = "(N, P)" if want_ndim == 2 else "(N,)"
            raise TrackSetError(f"{where}{name} must have shape {shape}, got {arr.shape}")
        if want_ndim == 2 and arr.shape[1] != n_planes:
            raise TrackSetError(
                f"{where}{name} has shape {arr.shape} but z_mm has {n_planes} planes (expected (N, {n_planes}))"
            )
        if n is None:
            n = arr.shape[0]
        elif arr.shape[0] != n:
            raise TrackSetError(f"{where}{name} has {arr.shape[0]} rows, x_mm has {n}")
        _check_values(name, arr, where, row0)
        out[name] = arr.astype(np.int8, copy=False) if name == "nuclear" else arr
    return out


def _coerce_optional(name: str, a: Any, n: int, where: str = "", row0: int = 0) -> np.ndarray | None:
    """Check one :data:`OPTIONAL_TRACK_FIELDS` array: (n,), integer ids >= 0 or finite angles."""
    if a is None:
        return None
    dtype, _ = OPTIONAL_TRACK_FIELDS[name]
    raw = np.asarray(a)
    if name in _OPTIONAL_2D:
        if raw.ndim != 2 or raw.shape[0] != n:
            raise TrackSetError(f"{where}{name} must have shape ({n}, K) (one column per tracker plane), got {raw.shape}")
    elif raw.shape != (n,):
        raise TrackSetError(f"{where}{name} must have shape ({n},) like the other per-track fields, got {raw.shape}")
    if np.dtype(dtype).kind == "i":
        if raw.dtype.kind not in "iu":
            raise TrackSetError(f"{where}{name} must be an integer array, got dtype {raw.dtype}")
        if raw.size and int(raw.min()) < 0:
            i = int(np.argmin(raw))
            raise TrackSetError(f"{where}{name} has a negative value {int(raw[i])} at row {row0 + i}")
    else:
        if raw.dtype.kind not in "fiu":
            raise TrackSetError(f"{where}{name} must be a float array, got dtype {raw.dtype}")
        fin = np.isfinite(raw)
        if not fin.all():
            raise TrackSetError(f"{where}{name} contains NaN or inf (row {row0 + int(np.argmin(fin))})")
    return raw.astype(dtype, copy=False)


def require_interior_truth(source: Any, what: str) -> None:
    """Raise a one-line :class:`TrackSetError` when ``source`` has no true interior path.

    Parameters
    ----------
    source : TrackSet, TrackSetReader or TrackSetMeta
        The track set (its ``meta.interior_truth`` is read; a path is named if known).
    what : str
        What needs the truth, e.g. ``"evaluate (RMSE against the true path)"``.
    """
    meta = source if isinstance(source, TrackSetMeta) else getattr(source, "meta", None)
    if meta is None or meta.interior_truth:
        return
    where = f"{source.path}: " if getattr(source, "path", None) is not None else ""
    raise TrackSetError(
        f"{where}{what} needs the true path between the planes, but this track set "
        f"({meta.source}) holds only entrance and exit measurements; reconstruct it on a depth "
        f"grid instead (python -m ppnn reconstruct --depth-step-mm D)"
    )


def _check_beta(a: Any, n_planes: int, where: str = "") -> np.ndarray | None:
    if a is None:
        return None
    a = np.asarray(a, dtype=np.float64)
    if a.shape != (n_planes,):
        raise TrackSetError(f"{where}mean_inv_beta2p2_MeV2 must have shape ({n_planes},), got {a.shape}")
    if not np.isfinite(a).all() or (a <= 0).any():
        raise TrackSetError(f"{where}mean_inv_beta2p2_MeV2 must be finite and > 0 (MeV^-2)")
    return a


# --------------------------------------------------------------------------- in memory
@dataclass(frozen=True, eq=False)  # eq=False: arrays have no truth value; identity semantics
class TrackSet:
    """N proton tracks at P scoring planes (see module docstring; units mm, MeV, rad).

    Arrays are checked and converted on construction: ``z_mm`` (P,) float64
    strictly increasing from 0; ``x_mm``, ``y_mm`` (N, P) float32; the angles
    and energies (N,) float32 (angles within +-pi/2, energies >= 0); ``nuclear``
    (N,) int8 with codes :data:`NUCLEAR_CODES`; all finite.
    """

    z_mm: np.ndarray
    x_mm: np.ndarray
    y_mm: np.ndarray
    theta_in_rad: np.ndarray
    theta_out_rad: np.ndarray
    phi_in_rad: np.ndarray
    phi_out_rad: np.ndarray
    energy_in_MeV: np.ndarray
    energy_out_MeV: np.ndarray
    nuclear: np.ndarray
    meta: TrackSetMeta
    mean_inv_beta2p2_MeV2: np.ndarray | None = None
    run_id: np.ndarray | None = None  # (N,) int32, optional (see OPTIONAL_TRACK_FIELDS)
    event_id: np.ndarray | None = None  # (N,) int64, optional
    angle_rad: np.ndarray | None = None  # (N,) float32, optional
    # a scanner's measurement (ppnn.sim.scanner), optional: (N,) float32, hits (N, K)
    x_in_meas_mm: np.ndarray | None = None
    y_in_meas_mm: np.ndarray | None = None
    theta_in_meas_rad: np.ndarray | None = None
    phi_in_meas_rad: np.ndarray | None = None
    x_out_meas_mm: np.ndarray | None = None
    y_out_meas_mm: np.ndarray | None = None
    theta_out_meas_rad: np.ndarray | None = None
    phi_out_meas_rad: np.ndarray | None = None
    energy_meas_MeV: np.ndarray | None = None
    energy_out_meas_MeV: np.ndarray | None = None
    x_hits_mm: np.ndarray | None = None
    y_hits_mm: np.ndarray | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.meta, TrackSetMeta):
            raise TrackSetError(f"TrackSet.meta must be a TrackSetMeta, got {type(self.meta).__name__}")
        z = _check_z(self.z_mm, "TrackSet.")
        object.__setattr__(self, "z_mm", z)
        fields = _coerce_fields({k: getattr(self, k) for k in TRACK_FIELDS}, z.size, "TrackSet.")
        for k, v in fields.items():
            object.__setattr__(self, k, v)
        n = fields["x_mm"].shape[0]
        for k in OPTIONAL_TRACK_FIELDS:
            object.__setattr__(self, k, _coerce_optional(k, getattr(self, k), n, "TrackSet."))
        object.__setattr__(
            self, "mean_inv_beta2p2_MeV2", _check_beta(self.mean_inv_beta2p2_MeV2, z.size, "TrackSet.")
        )

    @property
    def n_tracks(self) -> int:
        """Number of tracks N."""
        return int(self.x_mm.shape[0])

    @property
    def n_planes(self) -> int:
        """Number of scoring planes P (entrance and exit included)."""
        return int(self.z_mm.shape[0])

    @property
    def thickness_mm(self) -> float:
        """Depth of the exit plane, mm."""
        return float(self.z_mm[-1])

    def __len__(self) -> int:
        return self.n_tracks

    def fields(self) -> dict[str, np.ndarray]:
        """The per-track arrays by name (views, not copies)."""
        return {k: getattr(self, k) for k in TRACK_FIELDS}

    def optional_fields(self) -> dict[str, np.ndarray]:
        """The :data:`OPTIONAL_TRACK_FIELDS` this set has, by name (views)."""
        return {k: getattr(self, k) for k in OPTIONAL_TRACK_FIELDS if getattr(self, k) is not None}

    @property
    def has_interior_truth(self) -> bool:
        """True when the interior planes hold the true path (``meta.interior_truth`` and P > 2)."""
        return self.meta.interior_truth and self.n_planes > 2

    def subset(self, index: slice | np.ndarray | Sequence[int]) -> TrackSet:
        """Tracks selected by a slice, an integer index array or a boolean mask (N,).

        The metadata (``protons_simulated`` included) and the per-plane
        ``mean_inv_beta2p2_MeV2`` are kept unchanged.
        """
        if not isinstance(index, slice):
            index = np.asarray(index)
            if index.size == 0:
                index = index.astype(np.int64)
            if index.dtype == bool and index.shape != (self.n_tracks,):
                raise TrackSetError(f"subset: boolean mask has shape {index.shape}, expected ({self.n_tracks},)")
            if index.dtype.kind not in "biu":
                raise TrackSetError(f"subset: index must be a slice, integers or a boolean mask, got {index.dtype}")
        parts = {**self.fields(), **self.optional_fields()}
        return dataclasses.replace(self, **{k: v[index] for k, v in parts.items()})


def tracks_from_arrays(
    z_mm: Any,
    x_mm: Any,
    y_mm: Any,
    *,
    energy_in_MeV: Any,
    energy_out_MeV: Any,
    meta: TrackSetMeta,
    theta_in_rad: Any = None,
    theta_out_rad: Any = None,
    phi_in_rad: Any = None,
    phi_out_rad: Any = None,
    nuclear: Any = None,
    mean_inv_beta2p2_MeV2: Any = None,
) -> TrackSet:
    """Build a :class:`TrackSet`; missing angles come from the first/last path segment.

    Angles not given are ``atan(dx/dz)`` of the straight segment between the
    first two (entrance) or last two (exit) planes; ``nuclear`` defaults to
    :data:`NUCLEAR_NONE`.  Energies may be scalars (broadcast to N).
    """
    z = _check_z(z_mm, "tracks_from_arrays: ")
    x = np.asarray(x_mm, dtype=np.float32)
    y = np.asarray(y_mm, dtype=np.float32)
    if x.ndim != 2 or y.shape != x.shape:
        raise TrackSetError(f"tracks_from_arrays: x_mm and y_mm must have the same shape (N, P); got {x.shape}, {y.shape}")
    n = x.shape[0]
    dz0, dz1 = z[1] - z[0], z[-1] - z[-2]

    def seg(a: np.ndarray, i0: int, i1: int, dz: float) -> np.ndarray:
        return np.arctan((a[:, i1].astype(np.float64) - a[:, i0]) / dz).astype(np.float32)

    return TrackSet(
        z_mm=z,
        x_mm=x,
        y_mm=y,
        theta_in_rad=seg(x, 0, 1, dz0) if theta_in_rad is None else theta_in_rad,
        theta_out_rad=seg(x, -2, -1, dz1) if theta_out_rad is None else theta_out_rad,
        phi_in_rad=seg(y, 0, 1, dz0) if phi_in_rad is None else phi_in_rad,
        phi_out_rad=seg(y, -2, -1, dz1) if phi_out_rad is None else phi_out_rad,
        energy_in_MeV=np.broadcast_to(np.asarray(energy_in_MeV, dtype=np.float32), (n,)),
        energy_out_MeV=np.broadcast_to(np.asarray(energy_out_MeV, dtype=np.float32), (n,)),
        nuclear=np.zeros(n, np.int8) if nuclear is None else nuclear,
        meta=meta,
        mean_inv_beta2p2_MeV2=mean_inv_beta2p2_MeV2,
    )


def concat_tracksets(tracksets: Sequence[TrackSet]) -> TrackSet:
    """Concatenate track sets of the same geometry (e.g. chunks of one simulation).

    Requires equal ``z_mm``, beam energy, phantom and physics.  The result's
    ``protons_simulated`` is the sum; ``seed`` is kept if all agree (else None);
    ``extra`` is the first set's; ``mean_inv_beta2p2_MeV2`` is the track-weighted
    mean when every part has one (else None).
    """
    parts = list(tracksets)
    if not parts:
        raise TrackSetError("concat_tracksets: no track sets given")
    first = parts[0]
    for i, ts in enumerate(parts[1:], 1):
        if ts.z_mm.shape != first.z_mm.shape or not np.allclose(ts.z_mm, first.z_mm, rtol=0, atol=1e-9):
            raise TrackSetError(f"concat_tracksets: part {i} has different z_mm planes than part 0")
        for name in ("energy_MeV", "phantom", "physics", "interior_truth"):
            if getattr(ts.meta, name) != getattr(first.meta, name):
                raise TrackSetError(
                    f"concat_tracksets: part {i} has {name}={getattr(ts.meta, name)!r}, "
                    f"part 0 has {getattr(first.meta, name)!r}"
                )
    seeds = {ts.meta.seed for ts in parts}
    meta = dataclasses.replace(
        first.meta,
        protons_simulated=sum(ts.meta.protons_simulated for ts in parts),
        seed=first.meta.seed if len(seeds) == 1 else None,
    )
    beta = None
    if all(ts.mean_inv_beta2p2_MeV2 is not None for ts in parts):
        w = np.array([ts.n_tracks for ts in parts], dtype=np.float64)
        if w.sum() > 0:
            beta = np.average(np.stack([ts.mean_inv_beta2p2_MeV2 for ts in parts]), axis=0, weights=w)
    cat = {k: np.concatenate([getattr(ts, k) for ts in parts]) for k in TRACK_FIELDS}
    for k in OPTIONAL_TRACK_FIELDS:
        have = [getattr(ts, k) is not None for ts in parts]
        if all(have):
            cat[k] = np.concatenate([getattr(ts, k) for ts in parts])
        elif any(have):
            raise TrackSetError(f"concat_tracksets: the optional field {k!r} is in parts "
                                f"{[i for i, h in enumerate(have) if h]} but not in the others")
    return TrackSet(z_mm=first.z_mm, meta=meta, mean_inv_beta2p2_MeV2=beta, **cat)


# --------------------------------------------------------------------------- writing
def _chunk_rows(n_planes: int) -> int:
    """Rows per HDF5 chunk of the (N, P) datasets: about 1 MiB of float32, at most 4096."""
    return int(max(64, min(4096, (1 << 20) // (4 * max(1, n_planes)))))


def _pending(path: Path) -> PendingFile:
    try:
        return PendingFile(path)
    except OSError as exc:
        raise TrackSetError(f"{path}: cannot create a file in {path.parent}: {exc}") from None


class TrackSetWriter:
    """Chunked, atomic writer of a track-set file.

    Tracks are appended to a temporary file next to ``path``; :meth:`close`
    writes the metadata and renames it onto ``path`` (an existing file there is
    replaced only then).  As a context manager an exception inside the block
    discards the temporary file and leaves ``path`` untouched.

    Parameters
    ----------
    path : path-like
        Target file (``.h5``).
    z_mm : (P,) array
        Plane depths, mm, strictly increasing from 0.
    meta : TrackSetMeta
        Metadata; may be updated at :meth:`close` (e.g. ``protons_simulated``).
    compression : {"gzip", None}
        HDF5 filter of the datasets (off by default: faster).
    """

    def __init__(
        self,
        path: str | os.PathLike,
        z_mm: Any,
        meta: TrackSetMeta,
        *,
        compression: str | None = None,
    ) -> None:
        if not isinstance(meta, TrackSetMeta):
            raise TrackSetError(f"TrackSetWriter: meta must be a TrackSetMeta, got {type(meta).__name__}")
        if compression not in (None, "gzip"):
            raise TrackSetError(f"TrackSetWriter: compression must be 'gzip' or None, got {compression!r}")
        self.path = Path(path)
        self.z_mm = _check_z(z_mm, "TrackSetWriter: ")
        self.meta = meta
        self.n_tracks = 0
        self._beta: np.ndarray | None = None
        self._pending = _pending(self.path)
        self._tmp = self._pending.tmp
        self._closed = False
        self._optional: tuple[str, ...] | None = None  # optional fields, fixed by the first non-empty chunk
        p = self.z_mm.size
        opts: dict[str, Any] = {"compression": compression} if compression else {}
        self._opts = opts
        try:
            self._h5 = h5py.File(self._tmp, "w")
            ds = self._h5.create_dataset("z_mm", data=self.z_mm)
            ds.attrs["units"] = UNITS["z_mm"]
            rows = _chunk_rows(p)
            for name in TRACK_FIELDS:
                if name in ("x_mm", "y_mm"):
                    shape, maxshape, chunks, dtype = (0, p), (None, p), (rows, p), np.float32
                else:
                    shape, maxshape, chunks = (0,), (None,), (65_536,)
                    dtype = np.int8 if name == "nuclear" else np.float32
                d = self._h5.create_dataset(name, shape=shape, maxshape=maxshape, chunks=chunks, dtype=dtype, **opts)
                d.attrs["units"] = UNITS[name]
        except BaseException:
            self.abort()
            raise

    def append(self, chunk: TrackSet | Mapping[str, Any]) -> None:
        """Append tracks: a :class:`TrackSet` or a mapping with the :data:`TRACK_FIELDS` arrays.

        Optional fields (:data:`OPTIONAL_TRACK_FIELDS`) are stored when the first
        non-empty chunk has them; every later chunk must then have the same ones.
        """
        if self._closed:
            raise TrackSetError(f"{self.path}: writer is closed")
        where = f"{self.path}: appended chunk: "
        if isinstance(chunk, TrackSet):
            if chunk.z_mm.shape != self.z_mm.shape or not np.allclose(chunk.z_mm, self.z_mm, rtol=0, atol=1e-9):
                raise TrackSetError(f"{self.path}: appended track set has different z_mm planes")
            fields = {**chunk.fields(), **chunk.optional_fields()}
        else:
            fields = _coerce_fields(chunk, self.z_mm.size, where, self.n_tracks)
            m = fields["x_mm"].shape[0]
            for k in OPTIONAL_TRACK_FIELDS:
                if chunk.get(k) is not None:
                    fields[k] = _coerce_optional(k, chunk[k], m, where, self.n_tracks)
        n = fields["x_mm"].shape[0]
        if n == 0:
            return
        # a zero-width (N, 0) field (tracker hits of a scanner without planes) holds nothing: not stored
        have = tuple(k for k in OPTIONAL_TRACK_FIELDS if k in fields and 0 not in np.shape(fields[k])[1:])
        if self._optional is None:
            self._optional = have
            for k in have:
                tail = tuple(np.shape(fields[k])[1:])  # () or (K,) for the (N, K) hits
                chunks = (65_536,) if not tail else (_chunk_rows(tail[0]), *tail)
                d = self._h5.create_dataset(k, shape=(0, *tail), maxshape=(None, *tail), chunks=chunks,
                                            dtype=OPTIONAL_TRACK_FIELDS[k][0], **self._opts)
                d.attrs["units"] = UNITS[k]
        elif have != self._optional:
            raise TrackSetError(f"{where}has optional fields {list(have)}, the first chunk had {list(self._optional)}")
        for k in have:
            if tuple(np.shape(fields[k])[1:]) != self._h5[k].shape[1:]:
                raise TrackSetError(f"{where}{k} has shape {np.shape(fields[k])}, the first chunk had (N, {self._h5[k].shape[1]})")
        n0 = self.n_tracks
        for name in (*TRACK_FIELDS, *have):
            d = self._h5[name]
            d.resize(n0 + n, axis=0)
            d[n0 : n0 + n] = fields[name]
        self.n_tracks = n0 + n

    def set_mean_inv_beta2p2(self, values_MeV2: Any) -> None:
        """Set the per-plane mean 1/(beta^2 p^2), MeV^-2, shape (P,)."""
        self._beta = _check_beta(values_MeV2, self.z_mm.size, f"{self.path}: ")

    def close(
        self,
        meta_updates: Mapping[str, Any] | None = None,
        *,
        mean_inv_beta2p2_MeV2: Any = None,
    ) -> Path:
        """Write metadata and atomically rename onto ``path``; returns ``path``.

        ``meta_updates`` replaces :class:`TrackSetMeta` fields; its ``extra``
        is merged into the existing one.  A key ``"mean_inv_beta2p2_MeV2"`` in
        it is accepted as the keyword of the same name.
        """
        if self._closed:
            return self.path
        try:
            upd = dict(meta_updates or {})
            if "mean_inv_beta2p2_MeV2" in upd:
                mean_inv_beta2p2_MeV2 = upd.pop("mean_inv_beta2p2_MeV2")
            if mean_inv_beta2p2_MeV2 is not None:
                self.set_mean_inv_beta2p2(mean_inv_beta2p2_MeV2)
            if "extra" in upd:
                upd["extra"] = {**self.meta.extra, **dict(upd["extra"])}
            bad = set(upd) - {f.name for f in dataclasses.fields(TrackSetMeta)}
            if bad:
                raise TrackSetError(f"{self.path}: unknown metadata field(s) {sorted(bad)}")
            self.meta = dataclasses.replace(self.meta, **upd)
            if self._beta is not None:
                ds = self._h5.create_dataset("mean_inv_beta2p2_MeV2", data=self._beta)
                ds.attrs["units"] = UNITS["mean_inv_beta2p2_MeV2"]
            for k, v in self.meta.to_attrs(2 if self._optional else None).items():
                self._h5.attrs[k] = v
            self._h5.close()
            self._pending.commit()
        except BaseException:
            self.abort()
            raise
        self._closed = True
        return self.path

    def abort(self) -> None:
        """Discard the temporary file; ``path`` is left as it was."""
        self._closed = True
        h5 = getattr(self, "_h5", None)
        if h5 is not None:
            try:
                h5.close()
            except Exception:  # noqa: BLE001 - best effort while cleaning up
                pass
        self._pending.discard()

    def __enter__(self) -> TrackSetWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            self.abort()
        else:
            self.close()


def write_trackset(path: str | os.PathLike, ts: TrackSet, *, compression: str | None = None) -> Path:
    """Write ``ts`` to ``path`` atomically (temporary file, then rename); returns the path."""
    if not isinstance(ts, TrackSet):
        raise TrackSetError(f"write_trackset: expected a TrackSet, got {type(ts).__name__}")
    with TrackSetWriter(path, ts.z_mm, ts.meta, compression=compression) as w:
        w.append(ts)
        if ts.mean_inv_beta2p2_MeV2 is not None:
            w.set_mean_inv_beta2p2(ts.mean_inv_beta2p2_MeV2)
    return Path(path)


# --------------------------------------------------------------------------- reading
_FLOAT_KINDS = "f"


class TrackSetReader:
    """Lazy reader of a track-set file (use :func:`open_trackset`).

    Opening validates the structure (attributes, datasets, shapes, dtypes,
    units, ``z_mm``); values (finiteness, ranges) are validated per chunk as
    they are read.
    """

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        where = f"{self.path}: "
        if not self.path.exists():
            raise TrackSetError(f"{self.path}: no such file")
        try:
            self._h5 = h5py.File(self.path, "r", rdcc_nbytes=16 << 20)
        except OSError as exc:
            raise TrackSetError(
                f"{self.path}: not a readable HDF5 track-set file (not HDF5, or truncated): {exc}"
            ) from None
        try:
            self._validate_structure(where)
        except BaseException:
            self._h5.close()
            raise

    def _validate_structure(self, where: str) -> None:
        h5 = self._h5
        fmt = h5.attrs.get("format")
        fmt = fmt.decode() if isinstance(fmt, bytes) else fmt
        if fmt != FORMAT_NAME:
            raise TrackSetError(f"{where}not a ppnn track-set file (file attribute 'format' is {fmt!r}, expected {FORMAT_NAME!r})")
        version = int(h5.attrs.get("format_version", -1))
        if not 1 <= version <= FORMAT_VERSION:
            raise TrackSetError(f"{where}format_version {version} is not supported (this reader: 1..{FORMAT_VERSION})")
        self.meta = TrackSetMeta.from_attrs(h5.attrs, self.path)
        for name in ("z_mm", *TRACK_FIELDS):
            if name not in h5:
                raise TrackSetError(f"{where}dataset {name!r} is missing")
            if not isinstance(h5[name], h5py.Dataset):
                raise TrackSetError(f"{where}{name!r} is not a dataset")
        names = ["z_mm", *TRACK_FIELDS] + (["mean_inv_beta2p2_MeV2"] if "mean_inv_beta2p2_MeV2" in h5 else [])
        for name in names:
            d = h5[name]
            kind = d.dtype.kind
            if name == "nuclear":
                if kind not in "iu":
                    raise TrackSetError(f"{where}dataset 'nuclear' has dtype {d.dtype}, expected int8")
            elif kind not in _FLOAT_KINDS:
                raise TrackSetError(f"{where}dataset {name!r} has dtype {d.dtype}, expected float32/float64")
            units = d.attrs.get("units")
            units = units.decode() if isinstance(units, bytes) else units
            if units is None:
                raise TrackSetError(f"{where}dataset {name!r} has no 'units' attribute (expected {UNITS[name]!r})")
            if units != UNITS[name]:
                raise TrackSetError(f"{where}dataset {name!r} has units {units!r}, expected {UNITS[name]!r}")
        self.z_mm = _check_z(h5["z_mm"][()], where)
        p = self.z_mm.size
        n = h5["x_mm"].shape[0] if h5["x_mm"].ndim >= 1 else -1
        for name in TRACK_FIELDS:
            want = (n, p) if name in ("x_mm", "y_mm") else (n,)
            if h5[name].shape != want:
                what = "(N, P)" if len(want) == 2 else "(N,)"
                raise TrackSetError(
                    f"{where}dataset {name!r} has shape {h5[name].shape}, expected {what} = {want} "
                    f"(z_mm has {p} planes, x_mm has {n} tracks)"
                )
        self.n_tracks = int(n)
        self.n_planes = int(p)
        self.mean_inv_beta2p2_MeV2 = (
            _check_beta(h5["mean_inv_beta2p2_MeV2"][()], p, where) if "mean_inv_beta2p2_MeV2" in h5 else None
        )
        optional = []
        for name in OPTIONAL_TRACK_FIELDS:
            if name not in h5:
                continue
            d = h5[name]
            ndim = 2 if name in _OPTIONAL_2D else 1
            if not isinstance(d, h5py.Dataset) or d.ndim != ndim or d.shape[0] != n:
                want = f"({n}, K)" if ndim == 2 else f"({n},)"
                raise TrackSetError(f"{where}dataset {name!r} must have shape {want} like the other per-track fields")
            want_kind = "iu" if np.dtype(OPTIONAL_TRACK_FIELDS[name][0]).kind == "i" else "f"
            if d.dtype.kind not in want_kind:
                raise TrackSetError(f"{where}dataset {name!r} has dtype {d.dtype}")
            units = d.attrs.get("units")
            units = units.decode() if isinstance(units, bytes) else units
            if units != UNITS[name]:
                raise TrackSetError(f"{where}dataset {name!r} has units {units!r}, expected {UNITS[name]!r}")
            optional.append(name)
        #: the optional fields present in the file
        self.optional_fields: tuple[str, ...] = tuple(optional)

    # -- reading
    def _read_field(self, name: str, rows: slice | np.ndarray) -> np.ndarray:
        d = self._h5[name]
        a = d[rows] if isinstance(rows, slice) else _take_rows(d, rows)
        if name in OPTIONAL_TRACK_FIELDS:
            return a.astype(OPTIONAL_TRACK_FIELDS[name][0], copy=False)
        return a.astype(np.int8 if name == "nuclear" else np.float32, copy=False)

    def read_fields(self, rows: slice | np.ndarray, fields: Sequence[str] | None = None, *, row0: int = 0) -> dict[str, np.ndarray]:
        """Validated arrays of ``fields`` (default: :data:`TRACK_FIELDS`) for ``rows`` (slice or int index).

        Optional fields present in the file (:attr:`optional_fields`) may be asked for by name.
        """
        names = TRACK_FIELDS if fields is None else tuple(fields)
        out = {}
        for name in names:
            if name in OPTIONAL_TRACK_FIELDS and name in self.optional_fields:
                a = self._read_field(name, rows)
                out[name] = _coerce_optional(name, a, a.shape[0], f"{self.path}: ", row0)
                continue
            if name not in TRACK_FIELDS:
                known = ", ".join((*TRACK_FIELDS, *self.optional_fields))
                raise TrackSetError(f"{self.path}: unknown field {name!r} (fields in this file: {known})")
            a = self._read_field(name, rows)
            _check_values(name, a, f"{self.path}: ", row0)
            out[name] = a
        return out

    def read_plane_columns(self, name: str, planes: Sequence[int]) -> np.ndarray:
        """Columns ``planes`` of the (N, P) field ``name`` (``x_mm`` or ``y_mm``) for every track:
        (N, len(planes)) float32 mm, validated (finite).

        Reads only those columns (a few MB however many planes the file has): the
        entrance and exit positions without the whole (N, P) array in memory.
        """
        if name not in ("x_mm", "y_mm"):
            raise TrackSetError(f"{self.path}: read_plane_columns: {name!r} is not a per-plane field (x_mm, y_mm)")
        d = self._h5[name]
        p = d.shape[1]
        # one column at a time: half the time of one two-column (fancy) selection, measured
        a = np.stack([np.asarray(d[:, int(c) % p], dtype=np.float32) for c in planes], axis=1)
        _check_values(name, a, f"{self.path}: ")
        return a

    def iter_chunks(self, chunk_size: int = 100_000, fields: Sequence[str] | None = None, *,
                    reuse: bool = False) -> Iterator[dict[str, np.ndarray]]:
        """Yield consecutive blocks of at most ``chunk_size`` tracks as ``{field: array}``.

        ``fields`` selects datasets (default all :data:`TRACK_FIELDS`).  Each
        block is validated (finite, ranges) before it is yielded.  ``reuse``: every
        block is read into the same buffers (one allocation per field), so a block's
        arrays are valid only until the next block is read - for consumers that keep
        nothing of a block (a fresh 16 MB array per block and field cost up to 1 s of
        page faults over a 300 k-track file in the app server, measured).
        """
        if int(chunk_size) < 1:
            raise TrackSetError(f"iter_chunks: chunk_size must be >= 1, got {chunk_size}")
        step = int(chunk_size)
        if not reuse:
            for start in range(0, self.n_tracks, step):
                yield self.read_fields(slice(start, min(start + step, self.n_tracks)), fields, row0=start)
            return
        names = TRACK_FIELDS if fields is None else tuple(fields)
        if any(n not in TRACK_FIELDS for n in names):  # optional fields: their own reading and coercion
            yield from self.iter_chunks(chunk_size, fields)
            return
        bufs = {n: np.empty((min(step, self.n_tracks), *self._h5[n].shape[1:]),
                            dtype=np.int8 if n == "nuclear" else np.float32) for n in names}
        for start in range(0, self.n_tracks, step):
            stop = min(start + step, self.n_tracks)
            out = {}
            for n in names:
                view = bufs[n][:stop - start]
                self._h5[n].read_direct(view, np.s_[start:stop])
                _check_values(n, view, f"{self.path}: ", start)
                out[n] = view
            yield out

    def read(self, rows: slice | np.ndarray | Sequence[int] | None = None) -> TrackSet:
        """Read tracks (all, a slice, an int index array or a boolean mask) as a :class:`TrackSet`."""
        sel = _normalise_rows(rows, self.n_tracks, self.path)
        row0 = sel.start if isinstance(sel, slice) else 0
        fields = self.read_fields(sel, (*TRACK_FIELDS, *self.optional_fields), row0=row0)
        return TrackSet(z_mm=self.z_mm, meta=self.meta, mean_inv_beta2p2_MeV2=self.mean_inv_beta2p2_MeV2, **fields)

    def close(self) -> None:
        """Close the file."""
        self._h5.close()

    def __len__(self) -> int:
        return self.n_tracks

    def __enter__(self) -> TrackSetReader:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close()


def _normalise_rows(rows: Any, n: int, path: Path) -> slice | np.ndarray:
    if rows is None:
        return slice(0, n)
    if isinstance(rows, slice):
        return slice(*rows.indices(n))
    idx = np.asarray(rows)
    if idx.dtype == bool:
        if idx.shape != (n,):
            raise TrackSetError(f"{path}: boolean rows mask has shape {idx.shape}, expected ({n},)")
        return np.flatnonzero(idx)
    if idx.dtype.kind not in "iu" or idx.ndim != 1:
        raise TrackSetError(f"{path}: rows must be None, a slice, a 1-D int index or a boolean mask")
    idx = idx.astype(np.int64)
    if idx.size and (idx.min() < -n or idx.max() >= n):
        raise TrackSetError(f"{path}: row index out of range for {n} tracks")
    return np.where(idx < 0, idx + n, idx)


def _take_rows(d: h5py.Dataset, idx: np.ndarray, block: int = 65_536) -> np.ndarray:
    """Rows ``idx`` (any order, repeats allowed) of a dataset, reading block by block."""
    out = np.empty((idx.size, *d.shape[1:]), dtype=d.dtype)
    if idx.size == 0:
        return out
    order = np.argsort(idx, kind="stable")
    sidx = idx[order]
    starts = np.arange(sidx[0] - sidx[0] % block, sidx[-1] + 1, block)
    bounds = np.searchsorted(sidx, np.append(starts, sidx[-1] + 1))
    for b0, lo, hi in zip(starts, bounds[:-1], bounds[1:]):  # loop over blocks, not tracks
        if hi > lo:
            local = sidx[lo:hi] - b0
            span = int(local[-1]) + 1
            if hi - lo <= 256 and (hi - lo) * 32 < span:
                # a few scattered rows (example tracks): read just their chunks, not the whole slab
                # (10 rows of a 300 k x 201 set: 1.4 ms instead of 0.1 s CPU)
                uniq, inv = np.unique(local, return_inverse=True)
                out[order[lo:hi]] = d[b0 + uniq][inv]
            else:
                out[order[lo:hi]] = d[b0 : b0 + span][local]
    return out


def open_trackset(path: str | os.PathLike) -> TrackSetReader:
    """Open a track-set file lazily (context manager); structure validated now, values per chunk."""
    return TrackSetReader(path)


def read_trackset(path: str | os.PathLike, rows: slice | np.ndarray | Sequence[int] | None = None) -> TrackSet:
    """Read and validate a track-set file (all tracks, or ``rows``: slice, int index or bool mask)."""
    with open_trackset(path) as r:
        return r.read(rows)


# --------------------------------------------------------------------------- summary
class _Moments:
    """Streaming count/mean/M2/min/max (Chan et al. parallel combination)."""

    def __init__(self) -> None:
        self.n, self.mean, self.m2 = 0, 0.0, 0.0
        self.lo, self.hi = math.inf, -math.inf

    def add(self, a: np.ndarray) -> None:
        a = np.asarray(a, dtype=np.float64)
        if a.size == 0:
            return
        nb, mb = a.size, float(a.mean())
        m2b = float(((a - mb) ** 2).sum())
        n = self.n + nb
        d = mb - self.mean
        self.mean += d * nb / n
        self.m2 += m2b + d * d * self.n * nb / n
        self.n = n
        self.lo, self.hi = min(self.lo, float(a.min())), max(self.hi, float(a.max()))

    def result(self) -> dict[str, float | None]:
        if self.n == 0:
            return {"mean": None, "std": None, "min": None, "max": None}
        return {
            "mean": self.mean,
            "std": math.sqrt(self.m2 / self.n),
            "min": self.lo,
            "max": self.hi,
        }


def summarize_trackset(path: str | os.PathLike, *, chunk_size: int = 100_000) -> dict[str, Any]:
    """Counts, energy and angle statistics and nuclear fractions of a file, chunk by chunk.

    Memory is O(chunk_size) whatever the file size: the (N, P) positions are
    read only at the exit plane, block by block.

    Returns
    -------
    dict
        ``path``, ``n_tracks``, ``n_planes``, ``thickness_mm``, ``energy_MeV``,
        ``physics``, ``source``, ``seed``, ``protons_simulated``,
        ``fraction_kept`` (None if protons_simulated is 0), ``phantom``,
        ``energy_in_MeV`` / ``energy_out_MeV`` / ``theta_out_rad`` /
        ``phi_out_rad`` / ``x_out_mm`` / ``y_out_mm`` stats (mean, std, min, max),
        ``nuclear_counts`` and ``nuclear_fractions`` by code name, ``has_mean_inv_beta2p2``,
        ``interior_truth``, ``optional_fields`` and ``n_runs`` (distinct ``run_id``; None
        without ``run_id``).
    """
    stats_names = ("energy_in_MeV", "energy_out_MeV", "theta_out_rad", "phi_out_rad")
    with open_trackset(path) as r:
        mom = {k: _Moments() for k in (*stats_names, "x_out_mm", "y_out_mm")}
        counts = np.zeros(256, dtype=np.int64)
        runs: set[int] = set()
        p = r.n_planes
        for start in range(0, r.n_tracks, int(chunk_size)):
            sl = slice(start, min(start + int(chunk_size), r.n_tracks))
            block = r.read_fields(sl, (*stats_names, "nuclear"), row0=start)
            for k in stats_names:
                mom[k].add(block[k])
            for k, out in (("x_mm", "x_out_mm"), ("y_mm", "y_out_mm")):
                col = r._h5[k][sl, p - 1].astype(np.float32, copy=False)
                _check_values(k, col, f"{r.path}: ", start)
                mom[out].add(col)
            counts += np.bincount(block["nuclear"].astype(np.int64), minlength=256)[:256]
            if "run_id" in r.optional_fields:
                runs.update(np.unique(r.read_fields(sl, ("run_id",), row0=start)["run_id"]).tolist())
        n = r.n_tracks
        ps = r.meta.protons_simulated
        return {
            "path": str(r.path),
            "n_tracks": n,
            "n_planes": p,
            "thickness_mm": float(r.z_mm[-1]),
            "energy_MeV": r.meta.energy_MeV,
            "physics": r.meta.physics,
            "source": r.meta.source,
            "seed": r.meta.seed,
            "protons_simulated": ps,
            "fraction_kept": (n / ps) if ps > 0 else None,
            "phantom": r.meta.phantom,
            **{k: m.result() for k, m in mom.items()},
            "nuclear_counts": {name: int(counts[c]) for c, name in NUCLEAR_CODES.items()},
            "nuclear_fractions": {name: (float(counts[c]) / n if n else None) for c, name in NUCLEAR_CODES.items()},
            "has_mean_inv_beta2p2": r.mean_inv_beta2p2_MeV2 is not None,
            "interior_truth": r.meta.interior_truth,
            "optional_fields": list(r.optional_fields),
            "n_runs": len(runs) if "run_id" in r.optional_fields else None,
            "software_version": r.meta.software_version,
            "extra": r.meta.extra,
        }
