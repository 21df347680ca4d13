"""The estimator step of a task: predict one block of paths and bin its squared errors.

* :class:`CPUStep` - the registry's estimator (:func:`ppnn.reco.pipeline.predict_xy`)
  into two reused (block, P) float32 buffers, then the exact binning kernel
  (:func:`ppnn.distributed.exact.bin_squared_errors`).  The paths of a block live only
  while it is binned.
A step belongs to one task (its buffers and device sums are not shared between the
threads of a worker); the estimator and its device copy are built once per process.

* :class:`TorchStep` - the same on a torch device (CUDA when present): linear
  estimators (``slp``, ``mlp``, ``mlp-numba``: their (4, P) operator) as one float64
  matrix product, ``ppnn`` as its network (a copy moved to the device; the loaded
  model is never changed), and the binning as exact int64 ``index_add_`` on the
  device.  Integer sums make the binning bit-identical to the CPU's for equal paths;
  the paths of a GPU matrix product can differ from the CPU kernel's in the last
  bit, so the backend is part of a job's fingerprint and of its result.
* :func:`device_available` - whether torch sees CUDA, without importing torch on
  a machine with no NVIDIA device node (torch is slow to import).

Units: positions mm, angles rad, energies MeV; squared errors mm^2.
"""

from __future__ import annotations

import copy
import os
from typing import Any

import numpy as np

from ppnn.core.errors import PPNNError
from ppnn.distributed.exact import Q_MAX, SQ_BITS, bin_squared_errors
from ppnn.distributed.partials import Partial
from ppnn.reco.pipeline import fields_for, predict_xy

__all__ = ["BACKENDS", "CPUStep", "TorchStep", "device_available", "make_step", "torch_capable", "torch_prepare"]

#: backend names a job records: the CPU estimators, or torch on CUDA
BACKENDS: tuple[str, ...] = ("cpu", "cuda")


def device_available() -> bool:
    """True when ``torch.cuda.is_available()``; False at once where no NVIDIA device node exists."""
    if not any(os.path.exists(p) for p in ("/dev/nvidiactl", "/dev/nvidia0", "/dev/dxg")):
        return False
    # imported here: torch is slow to import and only a CUDA machine needs it
    import torch

    return bool(torch.cuda.is_available())


def torch_capable(estimator: Any) -> bool:
    """Whether :class:`TorchStep` can run ``estimator`` (a fixed linear operator, or the PPNN)."""
    if getattr(estimator, "accepts_energy", False):
        return False
    op = getattr(estimator, "operator", None)
    if op is not None and np.ndim(op) == 2 and np.shape(op)[0] == 4:
        return True
    return getattr(estimator, "name", None) == "ppnn" and hasattr(getattr(estimator, "model", None), "net")


def _truth(fields: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    return fields["x_mm"], fields["y_mm"]


class CPUStep:
    """Predict and bin blocks of at most ``block_rows`` tracks on the CPU.

    Parameters
    ----------
    estimator : PathEstimator
        From :func:`ppnn.reco.registry.estimator_for_tracks`.
    block_rows : int
        Rows per estimator call (memory: about ``block_rows * P * 4 * 4`` bytes with the
        block's true positions).
    """

    backend = "cpu"

    def __init__(self, estimator: Any, block_rows: int) -> None:
        self.estimator = estimator
        self.block_rows = int(block_rows)
        p = len(estimator.z_mm)
        self._bx = np.empty((self.block_rows, p), np.float32)
        self._by = np.empty((self.block_rows, p), np.float32)
        #: the fields a block needs (true positions included)
        self.fields: tuple[str, ...] = fields_for(estimator)

    def bin_block(self, fields: dict[str, np.ndarray], keys: np.ndarray, partial: Partial) -> None:
        """Add one block (at most ``block_rows`` tracks) into ``partial`` (``sq_fixed``, ``count``)."""
        c = keys.shape[0]
        px, py = predict_xy(self.estimator, fields, out_x=self._bx[:c], out_y=self._by[:c])
        tx, ty = _truth(fields)
        bin_squared_errors(px, py, tx, ty, keys, partial["sq_fixed"], partial["count"])

    def finish(self, partial: Partial) -> Partial:
        """The task's partial (already on the host)."""
        return partial


class TorchStep:
    """Predict and bin on a torch device (``"cuda"``; ``"cpu"`` runs the same code for tests).

    Parameters
    ----------
    estimator : PathEstimator
        A :func:`torch_capable` estimator.
    block_rows : int
        Rows per device call.
    device : str
        torch device.
    n_groups : int
        Bootstrap groups (rows of the device accumulator).
    """

    def __init__(self, estimator: Any, block_rows: int, device: str, n_groups: int,
                 prepared: tuple[Any, Any] | None = None) -> None:
        # imported here: torch is slow to import and the CPU backend never needs it
        import torch

        self.torch = torch
        self.device = torch.device(device)
        self.backend = "cuda" if self.device.type == "cuda" else f"torch-{self.device.type}"
        self.estimator = estimator
        self.block_rows = int(block_rows)
        self.fields: tuple[str, ...] = fields_for(estimator)
        self._op, self._net = prepared if prepared is not None else torch_prepare(estimator, device)
        self._features = getattr(getattr(estimator, "model", None), "features", None)
        p = len(estimator.z_mm)
        self._sq = torch.zeros((n_groups, p), dtype=torch.int64, device=self.device)
        self._cnt = torch.zeros(n_groups, dtype=torch.int64, device=self.device)
        self._n_groups = int(n_groups)

    def _predict(self, x_in, th_in, x_out, th_out):
        torch = self.torch
        if self._op is not None:
            a = torch.as_tensor(np.stack([x_in, th_in, x_out, th_out], axis=1).astype(np.float64), device=self.device)
            return (a @ self._op).to(torch.float32)  # (n, P)
        # imported here with torch (see __init__)
        from ppnn.nn.network import feature_matrix

        f = feature_matrix(self._features, x_in, th_in, x_out, th_out)  # (n, F) float32
        with torch.inference_mode():
            off = self._net.predict(torch.as_tensor(f, device=self.device)).float()  # (n, P-2) mm from x_in
        xi = torch.as_tensor(np.asarray(x_in, np.float32), device=self.device)
        xo = torch.as_tensor(np.asarray(x_out, np.float32), device=self.device)
        return torch.cat([xi[:, None], off + xi[:, None], xo[:, None]], dim=1)

    def bin_block(self, fields: dict[str, np.ndarray], keys: np.ndarray, partial: Partial) -> None:
        """Predict one block on the device and add its quantised squared errors there."""
        torch = self.torch
        tx, ty = _truth(fields)
        px = self._predict(tx[:, 0], fields["theta_in_rad"], tx[:, -1], fields["theta_out_rad"])
        py = self._predict(ty[:, 0], fields["phi_in_rad"], ty[:, -1], fields["phi_out_rad"])
        dx = px.double() - torch.as_tensor(tx, device=self.device).double()
        dy = py.double() - torch.as_tensor(ty, device=self.device).double()
        v = 0.5 * (dx * dx + dy * dy) * float(2.0**SQ_BITS)
        if not bool((v < float(Q_MAX)).all()):
            raise PPNNError(f"a squared error is NaN or above {Q_MAX / 2.0**SQ_BITS:g} mm^2: "
                            "the estimator returned no usable path")
        g = torch.as_tensor(np.asarray(keys, np.int64) % self._n_groups, device=self.device)
        self._sq.index_add_(0, g, torch.floor(v + 0.5).to(torch.int64))
        self._cnt += torch.bincount(g, minlength=self._n_groups)

    def finish(self, partial: Partial) -> Partial:
        """Add the device sums into ``partial``."""
        partial["sq_fixed"] += self._sq.cpu().numpy()
        partial["count"] += self._cnt.cpu().numpy()
        return partial


def torch_prepare(estimator: Any, device: str) -> tuple[Any, Any]:
    """``(operator, network)`` of ``estimator`` on a torch ``device`` (one of them None).

    The network is a copy (``copy.deepcopy``): the loaded model is never moved or changed.
    """
    # imported here: torch is slow to import and the CPU backend never needs it
    import torch

    if not torch_capable(estimator):
        raise PPNNError(f"method {getattr(estimator, 'name', '?')} has no torch/CUDA backend (use --device cpu)")
    op = getattr(estimator, "operator", None)
    if op is not None:
        return torch.as_tensor(np.asarray(op, np.float64), device=device), None
    return None, copy.deepcopy(estimator.model.net).to(device).eval()


def _torch_device(backend: str) -> str:
    return {"cuda": "cuda", "torch-cpu": "cpu"}[backend]


def make_step(estimator: Any, block_rows: int, backend: str, n_groups: int,
              prepared: tuple[Any, Any] | None = None) -> CPUStep | TorchStep:
    """A new step (one per task: its buffers are not shared) of ``backend``.

    ``backend``: ``"cpu"``, ``"cuda"``, or ``"torch-cpu"`` (the torch code on the CPU, for
    tests); ``prepared``: :func:`torch_prepare`'s result, reused across tasks.
    """
    if backend == "cpu":
        return CPUStep(estimator, block_rows)
    if backend in ("cuda", "torch-cpu"):
        return TorchStep(estimator, block_rows, _torch_device(backend), n_groups, prepared)
    raise PPNNError(f"backend: expected one of cpu, cuda, torch-cpu, got {backend!r}")
