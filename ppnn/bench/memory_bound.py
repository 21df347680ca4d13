"""The memory bound: the fastest way of filling a preallocated float32 (N, P) buffer.

Every path estimator writes its (N, P) output at least once, so the fastest fill (numpy
fill, ``np.copyto`` of a scalar, a numba parallel fill, libc ``memset``) bounds every method
from below.  Times in s, bandwidth in GB/s.
"""

from __future__ import annotations

import ctypes
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numba
import numpy as np

from ppnn.bench.timing import Timing, time_repeats
from ppnn.core.parallel import fill_parallel

__all__ = [
    "memset_threads",
    "fill_variants",
    "memory_bound",
    "bound_summary",
]


def _libc_memset():
    try:
        fn = ctypes.CDLL(None).memset
    except (OSError, AttributeError):  # pragma: no cover - non-glibc platform
        return None
    fn.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_size_t]
    fn.restype = ctypes.c_void_p
    return fn


def memset_threads(out: np.ndarray, threads: int) -> Callable[[], Any] | None:
    """Zero ``out`` with libc ``memset`` (non-temporal stores for large sizes) in
    ``threads`` slices; ctypes releases the GIL, so the slices run in parallel."""
    memset = _libc_memset()
    if memset is None or not out.flags.c_contiguous:
        return None
    base, nbytes = out.ctypes.data, out.nbytes
    step = (nbytes // threads) // 4096 * 4096
    parts = [(base + i * step, step if i < threads - 1 else nbytes - i * step) for i in range(threads)]
    if threads == 1:
        return lambda: memset(base, 0, nbytes)
    pool = ThreadPoolExecutor(threads)

    def run() -> None:
        list(pool.map(lambda a: memset(a[0], 0, a[1]), parts))

    return run


def fill_variants(out: np.ndarray) -> dict[str, Callable[[], Any]]:
    """The ways of filling ``out`` whose fastest is the memory bound."""
    v: dict[str, Callable[[], Any]] = {
        "numpy-fill": lambda: out.__setitem__(Ellipsis, 0),
        "copyto-scalar": lambda: np.copyto(out, out.dtype.type(1.0)),
        "numba-parallel-fill": lambda: fill_parallel(out, 0.0),
    }
    for t in sorted({1, numba.get_num_threads()}):
        fn = memset_threads(out, t)
        if fn is not None:
            v[f"libc-memset-{t}thread{'s' if t > 1 else ''}"] = fn
    return v


def _first_touch(shape: tuple[int, ...], dtype: Any, repeats: int) -> dict[str, Any]:
    """``np.empty`` + parallel fill of a fresh buffer (page faults included)."""
    def fresh() -> None:
        buf = np.empty(shape, dtype=dtype)
        fill_parallel(buf, 0.0)
        del buf

    d = time_repeats(fresh, repeats, warmup=0).to_dict()
    d["variant"] = "np.empty + numba-parallel-fill"
    return d


def memory_bound(out: np.ndarray, repeats: int, *, first_touch: bool = True) -> dict[str, Any]:
    """Time filling ``out`` (warm) by several means; the fastest median is the bound.

    Variants: ``numpy-fill`` (``out[...] = 0``), ``copyto-scalar``
    (``np.copyto(out, 1.0)``), ``numba-parallel-fill`` (all numba threads),
    ``libc-memset-*`` (glibc memset, streaming stores for large sizes; 1 and all threads).
    ``first_touch``: also ``np.empty`` + fill of a fresh buffer of the same shape
    (the page faults of a naive run).  (:func:`run_benchmark` times the same
    variants interleaved with the methods.)
    """
    timings = {name: time_repeats(fn, repeats) for name, fn in fill_variants(out).items()}
    return bound_summary(timings, out, repeats if first_touch else 0)


def bound_summary(timings: dict[str, Timing], out: np.ndarray, first_touch_repeats: int) -> dict[str, Any]:
    """The bound (fastest median fill), every variant, the best ordinary-store fill and,
    with ``first_touch_repeats`` > 0, a fresh buffer's first touch."""
    best = min(timings, key=lambda k: timings[k].median_s)
    res: dict[str, Any] = dict(timings[best].to_dict())
    res.update({"variant": best, "bytes": int(out.nbytes), "GB_per_s": out.nbytes / timings[best].median_s / 1e9,
                "variants": {k: v.to_dict() for k, v in timings.items()}})
    regular = [k for k in timings if not k.startswith("libc-memset")]
    best_regular = min(regular, key=lambda k: timings[k].median_s)
    res["regular_store"] = {"variant": best_regular, **timings[best_regular].to_dict(),
                            "note": "fastest fill without streaming (non-temporal) stores: what a kernel "
                                    "writing with ordinary stores (numpy, numba, BLAS) can reach"}
    if first_touch_repeats > 0:
        res["first_touch"] = _first_touch(out.shape, out.dtype, max(1, min(first_touch_repeats, 3)))
    return res
