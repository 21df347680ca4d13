"""The depths at which paths are reconstructed: a track set's planes, or a grid the user gives.

A track set with the true path (simulations, GATE planes through the phantom)
is reconstructed at its own planes by default, so predictions and truth line
up.  A two-plane scan (GATE 10 protonct, ``meta.interior_truth`` False) has
only the entrance and exit planes: every estimator then predicts on a depth
grid ``0, d, 2d, ..., L`` (``--depth-step-mm d``, exit plane always included),
which it can do because an estimator needs only the entry and exit
measurements and the depths.

Units: mm.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ppnn.core.errors import PPNNError

__all__ = ["TracksOnGrid", "depth_grid_mm", "reconstruction_depths_mm", "per_plane_on_grid", "on_depth_grid"]

_MERGE_MM = 1e-6  # a last step shorter than this is merged into the exit plane


def depth_grid_mm(thickness_mm: float, step_mm: float) -> np.ndarray:
    """Depths ``0, step, 2 step, ..., thickness`` (mm), the exit plane always last.

    Parameters
    ----------
    thickness_mm : float > 0
        Depth of the exit plane, mm.
    step_mm : float, 0 < step <= thickness
        Grid step, mm; the last step is shorter when ``thickness`` is not a multiple.

    Returns
    -------
    (P,) float64 array, strictly increasing from 0 to ``thickness_mm``.
    """
    L, d = float(thickness_mm), float(step_mm)
    if not (np.isfinite(L) and L > 0):
        raise PPNNError(f"depth grid: the thickness must be > 0 mm, got {thickness_mm!r}")
    if not (np.isfinite(d) and 0 < d <= L):
        raise PPNNError(f"--depth-step-mm must be > 0 and at most the thickness {L:g} mm, got {step_mm!r}")
    n = int(np.floor(L / d + 1e-9))
    z = d * np.arange(n + 1, dtype=np.float64)
    if L - z[-1] > _MERGE_MM:
        z = np.append(z, L)
    else:
        z[-1] = L
    return z


def reconstruction_depths_mm(z_mm: Any, depth_step_mm: float | None = None, *,
                             interior_truth: bool = True, where: str = "") -> np.ndarray:
    """The depths to reconstruct a track set at.

    Parameters
    ----------
    z_mm : (P,) array
        The track set's plane depths, mm (``z_mm[0] = 0``, ``z_mm[-1]`` the exit).
    depth_step_mm : float, optional
        A user grid step (``--depth-step-mm``); None: the track set's planes.
    interior_truth : bool
        The track set's ``meta.interior_truth``.  A set without interior truth
        (a two-plane scan) needs ``depth_step_mm``: its own planes are only the ends.
    where : str
        Prefix of error messages (e.g. the file name).

    Returns
    -------
    (P',) float64 array of depths, mm.
    """
    z = np.asarray(z_mm, dtype=np.float64)
    if depth_step_mm is None:
        if not interior_truth:
            raise PPNNError(f"{where}the track set has only entrance and exit planes ({z[-1]:g} mm apart): "
                            f"give a depth grid with --depth-step-mm (e.g. 1)")
        return z
    return depth_grid_mm(z[-1], depth_step_mm)


def per_plane_on_grid(values: Any, z_from_mm: Any, z_to_mm: Any) -> np.ndarray | None:
    """A per-plane table (e.g. mean 1/(beta^2 p^2), MeV^-2) linearly interpolated onto other depths.

    Returns None when ``values`` is None; the table itself when the depths are the same.
    """
    if values is None:
        return None
    v = np.asarray(values, dtype=np.float64)
    zf, zt = np.asarray(z_from_mm, dtype=np.float64), np.asarray(z_to_mm, dtype=np.float64)
    if v.shape != zf.shape:
        raise PPNNError(f"per-plane table has shape {v.shape}, its depths {zf.shape}")
    if zt.shape == zf.shape and np.allclose(zt, zf, rtol=0, atol=1e-9):
        return v
    return np.interp(zt, zf, v)


@dataclass(frozen=True)
class TracksOnGrid:
    """A track set's description at the reconstruction depths: what an estimator factory reads.

    ``z_mm`` (P',) the depths, mm; ``meta`` the track set's :class:`ppnn.io.trackset.TrackSetMeta`;
    ``mean_inv_beta2p2_MeV2`` (P',) its per-plane table interpolated onto ``z_mm`` (or None).
    """

    z_mm: np.ndarray
    meta: Any
    mean_inv_beta2p2_MeV2: np.ndarray | None


def on_depth_grid(tracks: Any, depth_step_mm: float | None = None, *, where: str = "") -> TracksOnGrid:
    """``tracks`` (a TrackSet or TrackSetReader) seen on the depths :func:`reconstruction_depths_mm` chooses.

    Pass the result where an estimator is built for a track set (it has the
    ``z_mm``, ``meta`` and ``mean_inv_beta2p2_MeV2`` such factories read); the
    estimator then predicts at ``result.z_mm`` from the entry and exit columns
    of the track set's ``x_mm``/``y_mm``.
    """
    z = reconstruction_depths_mm(tracks.z_mm, depth_step_mm, interior_truth=tracks.meta.interior_truth, where=where)
    return TracksOnGrid(z, tracks.meta, per_plane_on_grid(tracks.mean_inv_beta2p2_MeV2, tracks.z_mm, z))
