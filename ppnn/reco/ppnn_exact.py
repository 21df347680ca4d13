"""The default PPNN inference: the exact piecewise-affine evaluation, its tables cached on disk.

A ReLU PPNN of the two inputs (dx, dtheta) is piecewise affine in them;
:class:`ppnn.reco.ppnn_pwl.PiecewiseLinearPPNN` evaluates it exactly (to float32
rounding of the torch network; ``docs/performance.md``).  Building its region tables
evaluates the network at ~3 M grid points, so the tables are written once per model
(and grid) to a cache directory, one folder of ``.npy`` files per network, and mapped
back into memory afterwards
(``numpy.load(mmap_mode="c", allow_pickle=False)``: plain arrays, nothing unpickled).

Networks with other inputs than two features use the fused numba float32
forward pass (:class:`ppnn.reco.ppnn_fused.FusedPPNN`, the same float32 function as
torch).  torch (:class:`ppnn.reco.ppnn_estimator.PPNNEstimator`, method
``ppnn-torch``) stays the reference and the training path.

Cache directory: ``$PPNN_CACHE_DIR/pwl`` if set, else ``~/.cache/ppnn/pwl``;
the key is a SHA-256 of the network's folded float64 weights, the grid
parameters and :data:`TABLE_VERSION`.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np

from ppnn.core.errors import ModelError
from ppnn.io.atomic import atomic_dir
from ppnn.nn.modelio import LoadedModel
from ppnn.nn.pwl import dense_weights, input_normalisation, linear_skip
from ppnn.reco.ppnn_fused import FusedPPNN
from ppnn.reco.ppnn_pwl import PiecewiseLinearPPNN

__all__ = ["TABLE_VERSION", "cache_dir", "table_key", "exact_ppnn"]

#: bump when the layout of the cached tables changes
TABLE_VERSION = "pwl-tables/3"  # 3: test lists per mixed sub-cell (2: pre-activation tables; 1: one .npz)

#: the cached tables: one ``<name>.npy`` per name
_ARRAYS = PiecewiseLinearPPNN.TABLE_ARRAYS


def cache_dir() -> Path:
    """Directory of the cached piecewise-affine tables (see the module docstring)."""
    root = os.environ.get("PPNN_CACHE_DIR")
    return (Path(root) if root else Path.home() / ".cache" / "ppnn") / "pwl"


def table_key(net, features, *, grid: int, subgrid: int, half_width_sigma: float) -> str:
    """SHA-256 (hex) of the folded weights, the features and the grid parameters."""
    h = hashlib.sha256(TABLE_VERSION.encode())
    ws, bs = dense_weights(net)
    lw, lb = linear_skip(net)
    for a in (*ws, *bs, lw, lb, *input_normalisation(net)):
        h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    h.update(repr((tuple(features), int(grid), int(subgrid), float(half_width_sigma))).encode())
    return h.hexdigest()


def _load(path: Path, net, features, z_mm) -> PiecewiseLinearPPNN | None:
    """The estimator of the cached tables in folder ``path``, or None (absent or unreadable).

    Each table is a ``.npy`` file mapped into memory (``mmap_mode="c"``: pages are read
    from the page cache as the kernel touches them, never written back), so the ~100 MB of
    tables are not copied into fresh memory at an app's first evaluation.
    """
    try:
        arrays = {k: np.load(path / f"{k}.npy", mmap_mode="c", allow_pickle=False) for k in (*_ARRAYS, "scalars")}
    except (OSError, ValueError):
        return None  # absent or unreadable: rebuilt (and rewritten) by the caller
    scalars = arrays.pop("scalars")
    if scalars.shape != (4,):
        return None
    grid, subgrid, n_regions, n_mixed = (int(v) for v in scalars)
    return PiecewiseLinearPPNN.from_tables(net, features, z_mm, arrays, grid=grid, subgrid=subgrid,
                                           n_regions=n_regions, n_mixed_cells=n_mixed)


def _save(est: PiecewiseLinearPPNN, path: Path) -> None:
    """Write the tables as ``.npy`` files into folder ``path`` (a temporary folder renamed
    onto it: a reader sees either the previous folder or the whole new one)."""
    with atomic_dir(path, replace=True) as tmp:
        np.save(tmp / "scalars.npy",
                np.array([est.grid, est.subgrid, est.n_regions, est.n_mixed_cells], dtype=np.int64))
        for k, v in est.tables().items():
            np.save(tmp / f"{k}.npy", v)


def exact_ppnn(model: LoadedModel, z_mm: np.ndarray, *, grid: int = 256, subgrid: int = 8,
               half_width_sigma: float = 5.0, use_cache: bool = True):
    """The default PPNN estimator (method ``ppnn``) of a loaded model for planes ``z_mm`` (P,) mm.

    Returns a :class:`~ppnn.reco.ppnn_pwl.PiecewiseLinearPPNN` (two input features) or a
    :class:`~ppnn.reco.ppnn_fused.FusedPPNN` (other features), renamed ``ppnn``, with
    ``model`` and ``inference`` (``"piecewise-affine"`` or ``"fused-float32"``)
    attributes.  Positions mm, angles rad.

    Raises
    ------
    ModelError
        A PPNN+ model (method ``ppnn-plus``), or planes that do not match the network.
    """
    if (model.meta.get("architecture") or {}).get("type") == "ppnn-plus":
        raise ModelError(f"model {getattr(model.path, 'name', model.path)} is a PPNN+ model: use method ppnn-plus")
    net, features = model, tuple(model.features)  # the model's numpy tensors: no torch module is built
    try:
        if len(features) != 2:
            est, inference = FusedPPNN(net, features, z_mm), "fused-float32"
        else:
            inference = "piecewise-affine"
            est = None
            path = cache_dir() / (table_key(net, features, grid=grid, subgrid=subgrid,
                                            half_width_sigma=half_width_sigma) + ".tables")
            if use_cache:
                est = _load(path, net, features, z_mm)
            if est is None:
                est = PiecewiseLinearPPNN(net, features, z_mm, grid=grid, subgrid=subgrid,
                                          half_width_sigma=half_width_sigma)
                if use_cache:
                    try:
                        _save(est, path)
                    except OSError:
                        pass  # a read-only home: the tables are rebuilt next time, the paths are the same
    except ValueError as exc:  # planes or features the network does not take
        raise ModelError(str(exc)) from None
    est.name = "ppnn"
    est.model = model
    est.inference = inference
    if (model.meta.get("training_data") or {}).get("inputs") == "measured":
        est.inputs = "measured"  # trained on a scanner's measurement: the pipeline feeds it that (docs/scanner.md)
    kernel_metadata = est.metadata
    # as PPNNEstimator.metadata: the model's provenance, plus how the network is evaluated
    est.metadata = lambda: {**kernel_metadata(), "inference": inference, "n_planes": len(est.z_mm),
                            **model.provenance()}
    return est
