"""The stage machinery of a distributed job: chunk tasks, their partial files, the manifest, the reduction.

A stage is ``n`` chunk tasks, each returning an exact partial (:mod:`ppnn.distributed.partials`)
that a worker also writes to ``<out>/partials/chunk-<i>.safetensors`` (atomic).  The pieces:

* :func:`update_manifest` - ``<out>/manifest.json``: each stage's status, fingerprint and plan;
* :func:`partial_path`, :func:`reusable_partials` - the chunk files of an earlier, interrupted
  run of the same job (same fingerprint), reused on resume; stale ones are removed;
* :func:`run_chunks` - submit the missing chunks, report progress, futures in chunk order;
* :func:`reduce_partials` - a fixed pairwise tree of Dask add tasks over the chunk futures
  (:func:`ppnn.distributed.exact.tree_sum`), so the total is the same integers for any cluster;
* :class:`StageStats`, :data:`Progress` - the figures of a stage and the progress callback.

Used by :mod:`ppnn.distributed.scan_job`, :mod:`ppnn.distributed.radiograph_job` and :mod:`ppnn.distributed.ct_job`.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from distributed import Client, as_completed

from ppnn.core.progress import StageProgress
from ppnn.core.errors import PPNNError
from ppnn.distributed.exact import tree_sum
from ppnn.distributed.partials import Partial, load_partial
from ppnn.distributed.tasks import add_task
from ppnn.io.atomic import write_json_atomic

__all__ = ["PARTIALS_DIR", "Progress", "StageStats", "notify", "update_manifest", "partial_path",
           "reusable_partials", "chunk_meta", "run_chunks", "reduce_partials"]

#: the stage progress callback ``progress(stage, done, total)`` (:data:`ppnn.core.progress.StageProgress`),
#: stage ``"simulate"``, ``"reconstruct+bin"``, ``"simulate+reconstruct+bin"``, ``"radiograph"``, ``"ct"`` or ``"reduce"``
Progress = StageProgress

#: name of the folder of chunk partials inside a job's output folder
PARTIALS_DIR = "partials"


@dataclass(frozen=True)
class StageStats:
    """Figures of one stage (wall-clock seconds; ``items``: protons or tracks)."""

    stage: str
    n_chunks: int
    computed: int
    reused: int
    seconds: float
    items: int

    def to_json_dict(self) -> dict[str, Any]:
        """JSON-able dict with the throughput (``items_per_s``, None for a zero duration)."""
        return {**self.__dict__, "items_per_s": self.items / self.seconds if self.seconds > 0 else None}


def notify(progress: Progress | None, stage: str, done: int, total: int) -> None:
    """Call ``progress(stage, done, total)`` when a callback is given."""
    if progress is not None:
        progress(stage, done, total)


def update_manifest(out: Path, stage: str, entry: dict[str, Any]) -> None:
    """Rewrite ``<out>/manifest.json`` (atomic) with ``entry`` for ``stage``; other stages are kept.

    A missing, unreadable or foreign manifest is started afresh.
    """
    mf = out / "manifest.json"
    try:
        m = json.loads(mf.read_text())
        m = m if isinstance(m, dict) and m.get("format") == "ppnn-scan" else {}
    except (OSError, ValueError):
        m = {}
    m.update({"format": "ppnn-scan", "version": 1})
    m.setdefault("stages", {})[stage] = entry
    write_json_atomic(mf, m, sort_keys=True)


def partial_path(folder: Path, index: int) -> Path:
    """The chunk file of chunk ``index`` in ``folder``: ``chunk-<index, 6 digits>.safetensors``."""
    return folder / f"chunk-{index:06d}.safetensors"


def reusable_partials(folder: Path, fingerprint: str, n: int, resume: bool) -> dict[int, Partial]:
    """Chunk partials of this job already on disk, by chunk index in ``[0, n)``.

    A file whose metadata names another job (or any file when ``resume`` is false), an
    unreadable file and leftover temporaries (a worker killed while writing) are removed.
    """
    out: dict[int, Partial] = {}
    if not folder.is_dir():
        return out
    for tmp in folder.glob(".chunk-*"):  # a worker killed while writing
        tmp.unlink(missing_ok=True)
    for p in sorted(folder.glob("chunk-*.safetensors")):
        try:
            arrays, meta = load_partial(p)
        except PPNNError:
            arrays, meta = {}, {}
        i = meta.get("chunk")
        if resume and meta.get("job") == fingerprint and isinstance(i, int) and 0 <= i < n and p == partial_path(folder, i):
            out[i] = arrays
        else:
            p.unlink(missing_ok=True)
    return out


def chunk_meta(fingerprint: str, index: int, what: dict[str, Any]) -> dict[str, Any]:
    """Metadata of a chunk file: the job's fingerprint, the chunk index and ``what`` (its range)."""
    return {"job": fingerprint, "chunk": index, **what}


def run_chunks(client: Client, stage: str, n: int, reused: dict[int, Partial], submit: Callable[[int], Any],
               progress: Progress | None, on_result: Callable[[int, Any], None] | None = None) -> list[Any]:
    """Submit the chunks of ``range(n)`` not in ``reused`` (``submit(i)`` returns a future).

    Reports ``progress(stage, done, n)`` as chunks finish; ``on_result(i, future)`` is called
    for each computed chunk.  Returns the ``n`` futures in chunk order (reused partials
    scattered).  A failed task raises its error here, after every future is cancelled.
    """
    futures: dict[int, Any] = {}
    if reused:
        idx = sorted(reused)
        futures.update(zip(idx, client.scatter([reused[i] for i in idx])))
    pending: dict[str, int] = {}
    try:
        for i in range(n):
            if i not in futures:
                f = submit(i)
                futures[i] = f
                pending[f.key] = i
        done = len(reused)
        notify(progress, stage, done, n)
        for f in as_completed([futures[i] for i in pending.values()]):
            if f.status != "finished":
                f.result()  # raises the task's error
            if on_result is not None:
                on_result(pending[f.key], f)
            done += 1
            notify(progress, stage, done, n)
    except BaseException:
        client.cancel(list(futures.values()))
        raise
    return [futures[i] for i in range(n)]


def reduce_partials(client: Client, futures: list[Any], tag: str, progress: Progress | None) -> Partial:
    """Pairwise tree of add tasks over ``futures`` in chunk order; the total, on the client.

    The tree's task keys are ``reduce-<tag>-<node, 6 digits>``; progress is reported as
    stage ``"reduce"``.  A failed node raises its error after every node is cancelled.
    """
    nodes: list[Any] = []

    def add(a: Any, b: Any) -> Any:
        f = client.submit(add_task, a, b, key=f"reduce-{tag}-{len(nodes):06d}")
        nodes.append(f)
        return f

    try:
        root = tree_sum(futures, add)
        notify(progress, "reduce", 0, len(nodes))
        for done, f in enumerate(as_completed(nodes), 1):
            if f.status != "finished":
                f.result()
            notify(progress, "reduce", done, len(nodes))
        return root.result()
    except BaseException:
        client.cancel(nodes)
        raise
