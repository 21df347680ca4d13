"""The in-memory track set (:class:`TrackSet`), built from arrays or concatenated.

Shapes: N tracks, P planes; positions (N, P) float32 mm, per-track fields (N,).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ppnn.core.errors import TrackSetError
from ppnn.io.trackset.meta import TrackSetMeta
from ppnn.io.trackset.schema import OPTIONAL_TRACK_FIELDS, TRACK_FIELDS
from ppnn.io.trackset.checks import check_beta, check_z, coerce_fields, coerce_optional

__all__ = [
    "TrackSet",
    "tracks_from_arrays",
    "concat_tracksets",
]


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
        z = check_z(self.z_mm, "TrackSet.")
        object.__setattr__(self, "z_mm", z)
        fields = coerce_fields({k: getattr(self, k) for k in TRACK_FIELDS}, z.size, "TrackSet.")
        for k, v in fields.items():
            object.__setattr__(self, k, v)
        n = fields["x_mm"].shape[0]
        for k in OPTIONAL_TRACK_FIELDS:
            object.__setattr__(self, k, coerce_optional(k, getattr(self, k), n, "TrackSet."))
        object.__setattr__(
            self, "mean_inv_beta2p2_MeV2", check_beta(self.mean_inv_beta2p2_MeV2, z.size, "TrackSet.")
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
    z = check_z(z_mm, "tracks_from_arrays: ")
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
