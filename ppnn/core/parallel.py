"""Shared numba parallel helpers: block size, dynamic scheduling, the parallel fill, I/O checks.

Used by the fast kernels of :mod:`ppnn.reco.mlp_numba` and :mod:`ppnn.nn.pwl` and by the
benchmarks' memory bound.  Shapes: inputs (N,), outputs (N, P).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import numba
import numpy as np
from numba import njit, prange

__all__ = ["BLOCK", "dynamic_schedule", "fill_parallel", "check_io"]

BLOCK = 1024  # tracks per parallel work item (a block's output rows: ~0.8 MB float32)
_CHUNK = 4     # blocks handed out per scheduling step (dynamic: robust to a busy core)


@contextmanager
def dynamic_schedule() -> Iterator[None]:
    """Hand out prange work in chunks of ``_CHUNK`` blocks instead of one static range per
    thread, for the duration of the ``with`` block (the previous chunk size is restored).

    Why: on a loaded machine a static split waits for the slowest thread."""
    old = numba.set_parallel_chunksize(_CHUNK)
    try:
        yield
    finally:
        numba.set_parallel_chunksize(old)


# ----------------------------------------------------------------------------- memory bound
@njit(parallel=True, cache=True)
def _fill(out, value):  # pragma: no cover - compiled
    n = out.shape[0]
    p = out.shape[1]
    nb = (n + BLOCK - 1) // BLOCK
    for b in prange(nb):
        for i in range(b * BLOCK, min(n, (b + 1) * BLOCK)):
            for k in range(p):
                out[i, k] = value


def fill_parallel(out: np.ndarray, value: float = 0.0) -> np.ndarray:
    """Fill a C-contiguous 2-D array with ``value`` using all numba threads.

    The store-bandwidth reference for the benchmarks (every estimator must at
    least write its (N, P) output once).
    """
    if out.ndim != 2 or not out.flags.c_contiguous:
        raise ValueError(f"fill_parallel: expected a C-contiguous 2-D array, got shape {out.shape}")
    with dynamic_schedule():
        _fill(out, out.dtype.type(value))
    return out



def check_io(arrays, out, p: int, default_dtype=np.float32):
    """Contiguous (N,) inputs and a checked or new (N, P) output array."""
    arrays = [np.ascontiguousarray(a) for a in arrays]
    n = arrays[0].shape[0] if arrays[0].ndim == 1 else -1
    for name, a in zip(("x_in_mm", "theta_in_rad", "x_out_mm", "theta_out_rad"), arrays):
        if a.ndim != 1 or a.shape[0] != n:
            raise ValueError(f"{name}: expected shape (N,) = ({n},), got {a.shape}")
    if out is None:
        out = np.empty((n, p), dtype=default_dtype)
    elif out.shape != (n, p) or out.dtype not in (np.float32, np.float64) or not out.flags.c_contiguous:
        raise ValueError(
            f"out: expected a C-contiguous float32/float64 array of shape ({n}, {p}), "
            f"got {out.dtype} {out.shape}"
        )
    return arrays, out

