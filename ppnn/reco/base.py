"""The path-estimator protocol and input checks shared by all estimators.

Every estimator works per transverse direction: (x, theta) or (y, phi).  Inputs
are N entry/exit positions (mm) and projected angles (rad); the output is the
(N, P) array of predicted positions (mm) at the P plane depths ``z_mm``,
entrance and exit planes included (their columns equal the measured positions).
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

from ppnn.core.errors import PPNNError, PhysicsConfigError
from ppnn.core.jsonable import to_jsonable

__all__ = ["PathEstimator", "estimator_metadata", "check_z", "check_inputs", "prepare_out", "chunk_rows"]


@runtime_checkable
class PathEstimator(Protocol):
    """What ``reconstruct`` and the commands need from an estimator."""

    name: str
    z_mm: np.ndarray

    def predict(self, x_in_mm: np.ndarray, theta_in_rad: np.ndarray, x_out_mm: np.ndarray,
                theta_out_rad: np.ndarray, *, out: np.ndarray | None = None) -> np.ndarray:
        """(N,) inputs -> (N, P) positions in mm, endpoints included."""
        ...

    def metadata(self) -> dict:
        """JSON-able description: method, coefficients, model id, ..."""
        ...


def estimator_metadata(estimator: Any) -> Any:
    """``estimator.metadata()`` made JSON-able (the provenance written with every result).

    An object without ``metadata`` (a test double, a bench wrapper) is described by
    its ``name``; an error inside ``metadata()`` is not hidden.
    """
    meta = getattr(estimator, "metadata", None)
    if meta is None:
        return {"method": getattr(estimator, "name", type(estimator).__name__)}
    return to_jsonable(meta())


def check_z(z_mm: np.ndarray) -> np.ndarray:
    """Validate plane depths: 1-D, finite, strictly increasing, at least 2 planes (mm)."""
    z = np.asarray(z_mm, dtype=np.float64)
    if z.ndim != 1 or z.size < 2:
        raise PhysicsConfigError(f"z_mm: expected a 1-D array of >= 2 plane depths, got shape {z.shape}")
    if not np.all(np.isfinite(z)) or not np.all(np.diff(z) > 0):
        raise PhysicsConfigError("z_mm: expected finite, strictly increasing plane depths (mm)")
    return z


def check_inputs(*arrays: np.ndarray, names: tuple[str, ...] = (
        "x_in_mm", "theta_in_rad", "x_out_mm", "theta_out_rad")) -> tuple[np.ndarray, ...]:
    """Validate equal-length 1-D finite inputs; returns them as arrays (dtype kept)."""
    out = []
    n = None
    for name, a in zip(names, arrays):
        a = np.asarray(a)
        if a.ndim != 1:
            raise PPNNError(f"{name}: expected a 1-D array (N,), got shape {a.shape}")
        if n is None:
            n = a.shape[0]
        elif a.shape[0] != n:
            raise PPNNError(f"{name}: expected length {n} like {names[0]}, got {a.shape[0]}")
        if not np.all(np.isfinite(a)):
            raise PPNNError(f"{name}: contains NaN or inf")
        out.append(a)
    return tuple(out)


def prepare_out(out: np.ndarray | None, n: int, p: int, dtype: np.dtype) -> np.ndarray:
    """Return ``out`` checked for shape (n, p), or a new array of ``dtype``."""
    if out is None:
        return np.empty((n, p), dtype=dtype)
    if out.shape != (n, p):
        raise PPNNError(f"out: expected shape {(n, p)}, got {out.shape}")
    if out.dtype not in (np.float32, np.float64):
        raise PPNNError(f"out: expected float32 or float64, got {out.dtype}")
    return out


def chunk_rows(p: int, itemsize: int, target_bytes: int = 3 << 20) -> int:
    """Rows per chunk so that one output chunk (rows x p) stays near ``target_bytes``
    (about the L2 cache), at least 256."""
    return max(256, target_bytes // max(1, p * itemsize))
