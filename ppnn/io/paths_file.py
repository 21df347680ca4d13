"""The ``ppnn-paths`` HDF5 layout written by ``reconstruct`` (predicted x and y at every plane).

Datasets: ``z_mm`` (P,), ``x_pred_mm``, ``y_pred_mm`` (N, P), mm; for an estimator that
predicts its uncertainty (``ppnn-plus``) also ``x_sigma_mm``, ``y_sigma_mm`` (N, P-2), mm:
the predicted standard deviation of the position at the interior planes ``z_mm[1:-1]``
(the entrance and exit positions are measured).  Attribute ``metadata_json``: method,
estimator metadata, model id, ... (see docs/format.md).
"""

from __future__ import annotations

import json
from typing import Any

import h5py
import numpy as np

__all__ = ["PATHS_FORMAT", "PATHS_FORMAT_VERSION", "create_paths_datasets", "create_sigma_datasets"]

PATHS_FORMAT = "ppnn-paths"
PATHS_FORMAT_VERSION = 1


def create_paths_datasets(h5: h5py.File, z_mm: np.ndarray, n_tracks: int, dtype: Any,
                          meta: dict[str, Any]) -> tuple[h5py.Dataset, h5py.Dataset]:
    """Write the header of a paths file and create its two (N, P) datasets.

    Parameters
    ----------
    h5 : open, writable h5py.File (normally a temporary file renamed on success)
    z_mm : (P,) plane depths in mm
    n_tracks : N
    dtype : numpy dtype of the predicted positions (float32 or float64)
    meta : JSON-able metadata (method, estimator metadata, MLP coefficients, model id...)

    Returns
    -------
    (x_pred_mm, y_pred_mm) : the (N, P) datasets, units mm, chunked by 4096 rows
    """
    p = len(z_mm)
    h5.attrs["format"] = PATHS_FORMAT
    h5.attrs["format_version"] = PATHS_FORMAT_VERSION
    h5.attrs["metadata_json"] = json.dumps(meta)
    h5.create_dataset("z_mm", data=np.asarray(z_mm, dtype=np.float64)).attrs["units"] = "mm"
    rows = max(1, min(n_tracks, 4096))
    dx = h5.create_dataset("x_pred_mm", (n_tracks, p), dtype=dtype, chunks=(rows, p))
    dy = h5.create_dataset("y_pred_mm", (n_tracks, p), dtype=dtype, chunks=(rows, p))
    dx.attrs["units"] = dy.attrs["units"] = "mm"
    return dx, dy


def create_sigma_datasets(h5: h5py.File, n_tracks: int, n_planes: int, dtype: Any
                          ) -> tuple[h5py.Dataset, h5py.Dataset]:
    """Create ``x_sigma_mm``, ``y_sigma_mm`` (N, P-2) beside the paths (optional datasets).

    Parameters
    ----------
    h5 : open, writable h5py.File with the paths header (:func:`create_paths_datasets`)
    n_tracks : N
    n_planes : P, the planes of ``z_mm``; the sigmas are at the P - 2 interior ones
    dtype : float32 or float64

    Returns
    -------
    (x_sigma_mm, y_sigma_mm) : the (N, P-2) datasets, units mm, chunked by 4096 rows
    """
    q = max(int(n_planes) - 2, 1)
    rows = max(1, min(n_tracks, 4096))
    sx = h5.create_dataset("x_sigma_mm", (n_tracks, q), dtype=dtype, chunks=(rows, q))
    sy = h5.create_dataset("y_sigma_mm", (n_tracks, q), dtype=dtype, chunks=(rows, q))
    for d in (sx, sy):
        d.attrs["units"] = "mm"
        d.attrs["planes"] = "interior: z_mm[1:-1]"
    return sx, sy
