"""Validation of track-set arrays (plane depths, per-track fields, optional fields, 1/(beta p)^2).

Each check raises :class:`ppnn.core.errors.TrackSetError` naming the field, the row and
the rule; ``where`` prefixes the message (a path or a context).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from ppnn.core.errors import TrackSetError
from ppnn.io.trackset.schema import (
    ANGLE_FIELDS,
    ENERGY_FIELDS,
    NUCLEAR_CODES,
    OPTIONAL_2D_FIELDS,
    OPTIONAL_TRACK_FIELDS,
    TRACK_FIELDS,
)

__all__ = [
    "check_z",
    "check_values",
    "coerce_fields",
    "coerce_optional",
    "check_beta",
]

_HALF_PI = 0.5 * math.pi
_VALIDATE_ROWS = 65_536  # rows per block when checking finiteness (bounded temporaries)


def check_z(z: Any, where: str = "") -> np.ndarray:
    """``z_mm`` as a (P,) float64 array, P >= 2, finite, from 0 and strictly increasing (mm)."""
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


def check_values(name: str, a: np.ndarray, where: str = "", row0: int = 0) -> None:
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
    if name in ANGLE_FIELDS:
        m = float(np.max(np.abs(a)))
        if m > _HALF_PI:
            raise TrackSetError(
                f"{where}{name} has |angle| up to {m:.4g} > pi/2: projected angles must be in "
                f"radians (values look like degrees)"
            )
    elif name in ENERGY_FIELDS:
        m = float(np.min(a))
        if m < 0:
            raise TrackSetError(f"{where}{name} has a negative energy ({m:.4g} MeV)")


def coerce_fields(fields: Mapping[str, Any], n_planes: int, where: str = "", row0: int = 0) -> dict[str, np.ndarray]:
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
        check_values(name, arr, where, row0)
        out[name] = arr.astype(np.int8, copy=False) if name == "nuclear" else arr
    return out


def coerce_optional(name: str, a: Any, n: int, where: str = "", row0: int = 0) -> np.ndarray | None:
    """Check one :data:`OPTIONAL_TRACK_FIELDS` array: (n,), integer ids >= 0 or finite angles."""
    if a is None:
        return None
    dtype, _ = OPTIONAL_TRACK_FIELDS[name]
    raw = np.asarray(a)
    if name in OPTIONAL_2D_FIELDS:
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


def check_beta(a: Any, n_planes: int, where: str = "") -> np.ndarray | None:
    """``mean_inv_beta2p2_MeV2`` as a (P,) float64 array, finite and > 0 (MeV^-2); None stays None."""
    if a is None:
        return None
    a = np.asarray(a, dtype=np.float64)
    if a.shape != (n_planes,):
        raise TrackSetError(f"{where}mean_inv_beta2p2_MeV2 must have shape ({n_planes},), got {a.shape}")
    if not np.isfinite(a).all() or (a <= 0).any():
        raise TrackSetError(f"{where}mean_inv_beta2p2_MeV2 must be finite and > 0 (MeV^-2)")
    return a
