"""The machine a benchmark runs on: thread counts (numba, torch, BLAS), CPU model, library versions, environment.

torch is imported only where a thread count is set or torch is already in use: its
resident memory would otherwise enter the peak-RSS subprocesses of the non-PPNN methods
(:mod:`ppnn.bench.peak_rss`).
"""

from __future__ import annotations

import os
import platform
import sys
from pathlib import Path
from typing import Any

import numba
import numpy as np
from threadpoolctl import threadpool_info, threadpool_limits

__all__ = [
    "set_threads",
    "blas_info",
    "cpu_model",
    "environment_info",
]


def set_threads(n: int | None) -> dict[str, Any]:
    """Set numba, torch and BLAS thread counts to ``n`` (None: leave). Returns what is in effect."""
    info: dict[str, Any] = {}
    if n is not None:
        numba.set_num_threads(min(int(n), numba.config.NUMBA_NUM_THREADS))
    info["numba"] = numba.get_num_threads()
    if "torch" in sys.modules or n is not None:
        import torch  # see the note at the top: only when a thread count is set or torch is in use

        if n is not None:
            torch.set_num_threads(int(n))
        info["torch"] = torch.get_num_threads()
    if n is not None:
        threadpool_limits(int(n))
        info["blas_via"] = "threadpoolctl"
    return info


def blas_info() -> dict[str, Any]:
    """numpy's BLAS libraries as threadpoolctl reports them."""
    return {"source": "threadpoolctl", "libraries": [
        {k: v for k, v in d.items() if k in ("internal_api", "version", "architecture",
                                              "num_threads", "threading_layer", "prefix")}
        for d in threadpool_info()]}


def cpu_model() -> str:
    """The CPU's ``model name`` from /proc/cpuinfo (platform.processor() elsewhere)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:  # pragma: no cover
        pass
    return platform.processor() or "unknown"


def environment_info() -> dict[str, Any]:
    """CPU, core count, library versions, BLAS kernel and thread-related environment."""
    import torch  # see the note at the top (the benchmark's own process, not the RSS children)

    info: dict[str, Any] = {
        "cpu_model": cpu_model(),
        "cpu_count": os.cpu_count(),
        "python_version": platform.python_version(),
        "numpy_version": np.__version__,
        "numba_version": numba.__version__,
        "blas": blas_info(),
        "env": {k: os.environ.get(k) for k in ("OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE",
                                                 "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS",
                                                 "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")},
        "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
    }
    info["torch_version"] = torch.__version__
    info["torch_cpu_capability"] = torch.backends.cpu.get_cpu_capability()
    return info
