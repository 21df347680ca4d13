"""The progress-callback types shared by the simulator, the imaging drivers and the Dask jobs.

A long computation reports how far it is with a callback ``progress(done, total)``
(:data:`ProgressCallback`; both counts in the computation's own unit: protons,
tracks, projections).  A computation of several stages (the Dask jobs) adds the
stage's name first, ``progress(stage, done, total)`` (:data:`StageProgress`).

Functions that can also draw a bar themselves accept :data:`Progress`: ``False``
reports nothing, ``True`` draws a tqdm bar on stderr, a callable is called as a
:data:`ProgressCallback`.  A callback must not raise; its return value is ignored.
"""

from __future__ import annotations

from collections.abc import Callable

__all__ = ["ProgressCallback", "StageProgress", "Progress"]

#: ``progress(done, total)``: ``done`` of ``total`` units finished (0 <= done <= total)
ProgressCallback = Callable[[int, int], None]
#: ``progress(stage, done, total)``: as :data:`ProgressCallback`, for the named stage
StageProgress = Callable[[str, int, int], None]
#: ``False`` (silent), ``True`` (a tqdm bar on stderr) or a :data:`ProgressCallback`
Progress = bool | ProgressCallback
