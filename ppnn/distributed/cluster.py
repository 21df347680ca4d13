"""The Dask cluster a job runs on: an embedded LocalCluster sized to the machine, or any scheduler.

:func:`connect` yields a ``distributed.Client``:

* no ``scheduler``: a ``LocalCluster`` on the loopback interface with ``workers``
  processes of ``threads_per_worker`` threads (default: one single-threaded worker per
  core, since the estimators' and the simulator's own threads are set to the worker's
  thread count through ``PPNN_THREADS``/``NUMBA_NUM_THREADS``/``OMP_NUM_THREADS``);
* ``scheduler="tcp://HOST:PORT"``: the cluster behind that scheduler (its workers need
  this package installed and the job's files at the same paths).

Dask moves task arguments and results between its processes with pickle: connect only
to a scheduler you trust (Dask's own security settings add TLS).  Nothing this package
writes to disk is pickled.
"""

from __future__ import annotations

import importlib.util
import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from distributed import Client, LocalCluster

from ppnn.core.errors import PPNNError

__all__ = ["ClusterConfig", "ClusterInfo", "connect", "machine_cores"]


def machine_cores() -> int:
    """Cores this process may use (affinity mask, else the CPU count)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


@dataclass(frozen=True)
class ClusterConfig:
    """Where a job runs.

    Parameters
    ----------
    workers : int or None
        Workers of the embedded LocalCluster (default: cores // threads_per_worker).
    threads_per_worker : int or None
        Threads per worker (default 1).
    scheduler : str or None
        Address of a running Dask scheduler (``tcp://HOST:PORT``); then ``workers``,
        ``threads_per_worker`` and ``processes`` are not used.
    processes : bool
        Workers as processes (default) or as threads of this process (faster to start,
        for tests; HDF5 reads are then serialised by h5py's lock).
    dashboard : bool
        Serve the Dask dashboard on a free loopback port when bokeh is installed.
    """

    workers: int | None = None
    threads_per_worker: int | None = None
    scheduler: str | None = None
    processes: bool = True
    dashboard: bool = True

    def __post_init__(self) -> None:
        for name in ("workers", "threads_per_worker"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= 4096):
                raise PPNNError(f"{name}: expected an int in [1, 4096], got {v!r}")
        if self.scheduler is not None:
            s = str(self.scheduler)
            if "://" not in s or not s.split("://", 1)[1]:
                raise PPNNError(f"scheduler: expected an address like tcp://HOST:PORT, got {s!r}")
            object.__setattr__(self, "scheduler", s)

    def local_shape(self) -> tuple[int, int]:
        """``(workers, threads_per_worker)`` of the embedded cluster."""
        t = self.threads_per_worker or 1
        return (self.workers or max(1, machine_cores() // t)), t


@dataclass(frozen=True)
class ClusterInfo:
    """What a job reports about its cluster."""

    scheduler: str
    workers: int
    threads: int
    dashboard_link: str | None
    embedded: bool

    def to_json_dict(self) -> dict[str, Any]:
        """JSON-able dict."""
        return dict(self.__dict__)


def _worker_env(threads: int) -> dict[str, str]:
    t = str(threads)
    return {"PPNN_THREADS": t, "NUMBA_NUM_THREADS": t, "OMP_NUM_THREADS": t, "MKL_NUM_THREADS": t,
            "OPENBLAS_NUM_THREADS": t}


@contextmanager
def connect(config: ClusterConfig) -> Iterator[tuple[Client, ClusterInfo]]:
    """Yield ``(client, info)`` for ``config``; an embedded cluster is closed afterwards."""
    if config.scheduler is not None:
        try:
            client = Client(config.scheduler, timeout="20s")
        except (OSError, TimeoutError) as exc:
            raise PPNNError(f"scheduler {config.scheduler}: cannot connect ({exc})") from None
        try:
            ws = client.scheduler_info(n_workers=-1)["workers"]
            info = ClusterInfo(config.scheduler, len(ws), sum(int(w.get("nthreads", 1)) for w in ws.values()),
                               client.dashboard_link if config.dashboard else None, False)
            yield client, info
        finally:
            client.close()
        return
    n, t = config.local_shape()
    # the scheduler's HTTP server (health, metrics; the dashboard when bokeh is installed) always on a
    # free loopback port: a fixed port (Dask's 8787) may be taken, which Dask reports with a warning
    dash = config.dashboard and importlib.util.find_spec("bokeh") is not None
    # processes: loopback TCP and the worker threads set through the environment; threads:
    # Dask's in-process transport (no network at all)
    kw: dict[str, Any] = {"env": _worker_env(t), "host": "127.0.0.1"} if config.processes else {}
    cluster = LocalCluster(n_workers=n, threads_per_worker=t, processes=config.processes,
                           dashboard_address="127.0.0.1:0", **kw)
    try:
        client = Client(cluster)
        try:
            info = ClusterInfo(cluster.scheduler_address, n, n * t, client.dashboard_link if dash else None, True)
            yield client, info
        finally:
            client.close()
    finally:
        cluster.close()
