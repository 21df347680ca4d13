"""PPNN path estimator: the trained network behind the :class:`PathEstimator` protocol.

One projection at a time (x with theta, y with phi: call :meth:`PPNNEstimator.predict`
twice, as the study reconstructs both with the same network).  Inference runs in
batches under ``torch.inference_mode`` on the CPU in float32; the endpoint
columns of the result are the measured entry and exit positions.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
import torch

from ppnn.core.errors import ModelError
from ppnn.nn.modelio import LoadedModel, ensure_loaded
from ppnn.nn.network import feature_matrix
from ppnn.reco.base import check_inputs, prepare_out

__all__ = ["PPNNEstimator", "torch_threads", "loaded_for_estimator"]


def loaded_for_estimator(
    owner: str, model: str | os.PathLike | LoadedModel, z_mm: np.ndarray | None, energy_MeV: float | None,
    thickness_mm: float | None, num_threads: int | None, batch_size: int,
) -> tuple[LoadedModel, np.ndarray]:
    """Load/check ``model`` for an estimator named ``owner``; returns (model, plane depths (P,) mm).

    Refuses (:class:`ModelError`) a model for another energy, depth grid or thickness, and
    ``batch_size`` or ``num_threads`` below 1.  The depths are ``z_mm`` when given (equal to
    the model's within 1 um), else the model's.
    """
    loaded = ensure_loaded(model, expect_energy_MeV=energy_MeV, expect_z_mm=z_mm, expect_thickness_mm=thickness_mm)
    if int(batch_size) < 1:
        raise ModelError(f"{owner}.batch_size: must be >= 1, got {batch_size}")
    if num_threads is not None and int(num_threads) < 1:
        raise ModelError(f"{owner}.num_threads: must be >= 1, got {num_threads}")
    return loaded, np.asarray(loaded.z_mm if z_mm is None else z_mm, dtype=np.float64)


@contextmanager
def torch_threads(num_threads: int | None) -> Iterator[None]:
    """Run the block with ``num_threads`` torch CPU threads (None: leave torch's setting), restored afterwards."""
    old = torch.get_num_threads()
    if num_threads is not None:
        torch.set_num_threads(num_threads)
    try:
        yield
    finally:
        if num_threads is not None:
            torch.set_num_threads(old)


class PPNNEstimator:
    """Proton path from a trained PPNN.

    Parameters
    ----------
    model : path or LoadedModel
        A model directory (see :mod:`ppnn.nn.modelio`) or an already loaded model.
    z_mm : array (P,), optional
        Plane depths (mm) of the tracks to reconstruct; a model for other planes is
        refused with :class:`ModelError`. Default: the model's planes.
    energy_MeV : float, optional
        Beam energy of the tracks; a model trained at another energy is refused.
    thickness_mm : float, optional
        Phantom thickness of the tracks; a model for another thickness is refused.
    num_threads : int, optional
        torch CPU threads used during :meth:`predict` (restored afterwards).
        Default: leave torch's setting.
    batch_size : int
        Protons per forward pass (bounds the temporary memory: about
        ``batch_size * P * 4`` bytes).
    """

    name = "ppnn"

    def __init__(
        self,
        model: str | os.PathLike | LoadedModel,
        z_mm: np.ndarray | None = None,
        *,
        energy_MeV: float | None = None,
        thickness_mm: float | None = None,
        num_threads: int | None = None,
        batch_size: int = 16_384,
    ) -> None:
        self.model, self.z_mm = loaded_for_estimator("PPNNEstimator", model, z_mm, energy_MeV, thickness_mm,
                                                     num_threads, batch_size)
        if (self.model.meta.get("architecture") or {}).get("type") == "ppnn-plus":
            raise ModelError(f"model {self.model.path.name} is a PPNN+ model: use method ppnn-plus")
        self.num_threads = num_threads
        self.batch_size = int(batch_size)
        if (self.model.meta.get("training_data") or {}).get("inputs") == "measured":
            self.inputs = "measured"  # trained on a scanner's measurement: the pipeline feeds it that

    def predict(
        self,
        x_in_mm: np.ndarray,
        theta_in_rad: np.ndarray,
        x_out_mm: np.ndarray,
        theta_out_rad: np.ndarray,
        *,
        out: np.ndarray | None = None,
    ) -> np.ndarray:
        """Positions at every plane.

        Parameters
        ----------
        x_in_mm, theta_in_rad, x_out_mm, theta_out_rad : array (N,)
            Entry/exit position (mm) and projected angle (rad) of one projection.
        out : numpy.ndarray (N, P), optional
            Preallocated float32 or float64 output, filled in place.

        Returns
        -------
        numpy.ndarray (N, P)
            x in mm at ``z_mm``; column 0 is ``x_in_mm``, column P-1 is ``x_out_mm``
            (float32 unless ``out`` is given).
        """
        x_in, th_in, x_out, th_out = check_inputs(x_in_mm, theta_in_rad, x_out_mm, theta_out_rad)
        n = x_in.shape[0]
        out = prepare_out(out, n, len(self.z_mm), np.dtype(np.float32))
        out[:, 0] = x_in
        out[:, -1] = x_out
        if n == 0:
            return out

        net = self.model.net
        features = self.model.features
        with torch_threads(self.num_threads), torch.inference_mode():
            for s in range(0, n, self.batch_size):
                e = min(n, s + self.batch_size)
                f = feature_matrix(features, x_in[s:e], th_in[s:e], x_out[s:e], th_out[s:e])  # (B, F) f32
                # (B, P-2) mm from x_in; .float() is a no-op in float32 (bf16 under autocast)
                offsets = net.predict(torch.from_numpy(f)).float().numpy()
                np.add(offsets, x_in[s:e, None], out=out[s:e, 1:-1], casting="unsafe")
        return out

    def metadata(self) -> dict:
        """JSON-able description: method, model id, training provenance, validation loss."""
        return {"method": self.name, "n_planes": len(self.z_mm), **self.model.provenance()}
