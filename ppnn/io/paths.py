"""The ``ppnn-paths`` HDF5 layout written by ``reconstruct`` (predicted x and y at every plane)."""

from __future__ import annotations

import json
from typing import Any

import h5py
import numpy as np

__all__ = ["PATHS_FORMAT", "PATHS_FORMAT_VERSION", "create_paths_datasets"]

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
