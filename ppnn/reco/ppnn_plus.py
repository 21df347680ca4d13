"""PPNN+ path estimator (method ``ppnn-plus``): both projections, the exit energy, and a sigma.

Unlike the per-projection estimators (:class:`ppnn.reco.base.PathEstimator`), PPNN+
reads the whole measurement of a proton: the x path depends on the y projection's
entry/exit and on the exit energy (:mod:`ppnn.nn.plus`).  So the estimator works on
both projections at once:

* :meth:`PPNNPlusEstimator.predict_xy` - ``(x_pred, y_pred)`` (N, P) in mm from a
  block of track fields (what :func:`ppnn.reco.pipeline.predict_xy` and the
  evaluation call for an estimator that has it);
* :meth:`PPNNPlusEstimator.predict_xy_sigma` - the same plus the predicted standard
  deviations ``(x_sigma, y_sigma)`` (N, P-2) in mm at the interior planes (the paths
  file's ``x_sigma_mm``, ``y_sigma_mm``);
* :meth:`PPNNPlusEstimator.predict` - one projection with the other one and the exit
  energy as keyword arguments (the :class:`PathEstimator` signature plus context).

Inference runs in float32 under ``torch.inference_mode``: by default the folded,
cache-batched evaluation of :mod:`ppnn.reco.ppnn_plus_fused` (``engine="fused"``, the
same outputs as the torch reference to float32 rounding, < 1e-5 mm), or the network's
own :meth:`~ppnn.nn.plus.PPNNPlus.predict` in batches (``engine="torch"``, the
reference).  :meth:`PPNNPlusEstimator.predict_xy` skips the sigma head.  The endpoint
columns are the measured entry and exit positions.  Units: mm, rad, MeV.
"""

from __future__ import annotations

import os
from collections.abc import Mapping

import numpy as np
import torch

from ppnn.core.errors import ModelError, PPNNError
from ppnn.nn.modelio import LoadedModel
from ppnn.nn.plus import PPNNPlusConfig, plus_features
from ppnn.reco.ppnn_plus_fused import DEFAULT_FUSED_BATCH, FusedPlus
from ppnn.reco.base import check_inputs, prepare_out
from ppnn.reco.ppnn_estimator import loaded_for_estimator, torch_threads

__all__ = ["PPNNPlusEstimator", "TRACK_FIELDS", "ENGINES"]

#: evaluations of the network: the fused fast form (default) and the torch reference
ENGINES: tuple[str, ...] = ("fused", "torch")

#: the track fields PPNN+ reads besides the positions and angles of both projections
TRACK_FIELDS: tuple[str, ...] = ("energy_out_MeV",)


def _measurement(fields: Mapping[str, np.ndarray]) -> tuple[np.ndarray, ...]:
    """``(x_in, x_out, y_in, y_out, theta_in, theta_out, phi_in, phi_out, energy_out)`` of a block
    of tracks (mm, rad, MeV); one line naming the missing fields otherwise."""
    missing = [f for f in ("theta_in_rad", "theta_out_rad", "phi_in_rad", "phi_out_rad", *TRACK_FIELDS)
               if f not in fields]
    if missing:
        raise PPNNError(f"ppnn-plus: needs the track fields {missing}")
    xi, xo = _ends(fields, "x")
    yi, yo = _ends(fields, "y")
    return (xi, xo, yi, yo, fields["theta_in_rad"], fields["theta_out_rad"], fields["phi_in_rad"],
            fields["phi_out_rad"], fields["energy_out_MeV"])


def _ends(fields: Mapping[str, np.ndarray], axis: str) -> tuple[np.ndarray, np.ndarray]:
    if f"{axis}_in_mm" in fields:
        return np.asarray(fields[f"{axis}_in_mm"]), np.asarray(fields[f"{axis}_out_mm"])
    try:
        a = fields[f"{axis}_mm"]
    except KeyError:
        raise PPNNError(f"ppnn-plus: needs {axis}_mm (N, P) or {axis}_in_mm/{axis}_out_mm") from None
    return np.ascontiguousarray(a[:, 0]), np.ascontiguousarray(a[:, -1])


class PPNNPlusEstimator:
    """Proton path and its per-depth uncertainty from a trained PPNN+.

    Parameters
    ----------
    model : path or LoadedModel
        A PPNN+ model directory (``architecture.type = "ppnn-plus"``) or a loaded one.
    z_mm : (P,) array, optional
        Plane depths (mm) of the tracks; a model for other planes is refused.
    energy_MeV : float, optional
        Beam energy of the tracks; a model trained at another energy is refused.
    thickness_mm : float, optional
        Phantom thickness of the tracks; a model for another thickness is refused.
    num_threads : int, optional
        CPU threads during prediction (restored afterwards; default torch's setting): torch
        intra-op threads for ``engine="torch"``, workers of one thread each for ``"fused"``.
    batch_size : int, optional
        Samples (projections) per forward pass (default 32 768 for ``"torch"``, 1024 per
        worker for ``"fused"``); memory about ``batch_size * P * 16`` bytes.
    engine : {"fused", "torch"}
        The fused evaluation (:class:`ppnn.reco.ppnn_plus_fused.FusedPlus`) or the torch
        reference (:meth:`ppnn.nn.plus.PPNNPlus.predict`).
    """

    name = "ppnn-plus"
    #: per-depth standard deviations come with the paths (predict_xy_sigma)
    predicts_sigma = True
    #: the pipeline passes these fields as well (fields_for)
    track_fields = TRACK_FIELDS

    def __init__(
        self,
        model: str | os.PathLike | LoadedModel,
        z_mm: np.ndarray | None = None,
        *,
        energy_MeV: float | None = None,
        thickness_mm: float | None = None,
        num_threads: int | None = None,
        batch_size: int | None = None,
        engine: str = "fused",
    ) -> None:
        if engine not in ENGINES:
            raise PPNNError(f"PPNNPlusEstimator: engine must be one of {list(ENGINES)}, got {engine!r}")
        if batch_size is None:
            batch_size = DEFAULT_FUSED_BATCH if engine == "fused" else 32_768
        self.model, self.z_mm = loaded_for_estimator("PPNNPlusEstimator", model, z_mm, energy_MeV, thickness_mm,
                                                     num_threads, batch_size)
        if not isinstance(self.model.config, PPNNPlusConfig):
            raise ModelError(f"model {self.model.path.name} is a study PPNN, not a PPNN+: use method ppnn")
        self.num_threads = num_threads
        self.batch_size = int(batch_size)
        self.engine = engine
        if (self.model.meta.get("training_data") or {}).get("inputs") == "measured":
            self.inputs = "measured"  # trained on a scanner's measurement: the pipeline feeds it that
        self._fused = FusedPlus(self.model.net, batch_size=self.batch_size) if engine == "fused" else None

    # ------------------------------------------------------------------ core
    def _run(self, feats: np.ndarray, pos_in: np.ndarray, out: np.ndarray, sigma: np.ndarray | None) -> None:
        """Forward pass of (M, 6) features into out[:, 1:-1] (+ pos_in) and sigma (M, P-2)."""
        if self._fused is not None:
            workers = self.num_threads if self.num_threads is not None else torch.get_num_threads()
            self._fused.run(feats, pos_in, out[:, 1:-1], sigma, workers=workers)
            return
        net = self.model.net
        with torch_threads(self.num_threads), torch.inference_mode():
            for s in range(0, feats.shape[0], self.batch_size):
                e = min(feats.shape[0], s + self.batch_size)
                off, sig = net.predict(torch.from_numpy(feats[s:e]))  # (B, P-2) mm each
                np.add(off.numpy(), pos_in[s:e, None], out=out[s:e, 1:-1], casting="unsafe")
                if sigma is not None:
                    sigma[s:e] = sig.numpy()

    def predict(
        self,
        x_in_mm: np.ndarray,
        theta_in_rad: np.ndarray,
        x_out_mm: np.ndarray,
        theta_out_rad: np.ndarray,
        *,
        other_in_mm: np.ndarray,
        other_ang_in_rad: np.ndarray,
        other_out_mm: np.ndarray,
        other_ang_out_rad: np.ndarray,
        energy_out_MeV: np.ndarray,
        out: np.ndarray | None = None,
        sigma_out: np.ndarray | None = None,
    ) -> np.ndarray:
        """One projection's path (N, P) in mm, given the other projection and the exit energy.

        Parameters
        ----------
        x_in_mm, theta_in_rad, x_out_mm, theta_out_rad : (N,)
            The projection to reconstruct (mm, rad).
        other_in_mm, other_ang_in_rad, other_out_mm, other_ang_out_rad : (N,)
            The other projection (mm, rad).
        energy_out_MeV : (N,)
            Exit energy, MeV.
        out : (N, P) float32/float64, optional
            Preallocated positions.
        sigma_out : (N, P-2) float32/float64, optional
            Filled with the predicted standard deviation (mm) at the interior planes.
        """
        arrays = check_inputs(x_in_mm, theta_in_rad, x_out_mm, theta_out_rad, other_in_mm, other_ang_in_rad,
                              other_out_mm, other_ang_out_rad, energy_out_MeV,
                              names=("x_in_mm", "theta_in_rad", "x_out_mm", "theta_out_rad", "other_in_mm",
                                     "other_ang_in_rad", "other_out_mm", "other_ang_out_rad", "energy_out_MeV"))
        n = arrays[0].shape[0]
        p = len(self.z_mm)
        out = prepare_out(out, n, p, np.dtype(np.float32))
        if sigma_out is not None:
            prepare_out(sigma_out, n, p - 2, np.dtype(np.float32))
        out[:, 0] = arrays[0]
        out[:, -1] = arrays[2]
        if n:
            self._run(plus_features(*arrays, length_mm=float(self.z_mm[-1] - self.z_mm[0])), arrays[0], out,
                      sigma_out)
        return out

    def predict_xy_sigma(
        self,
        fields: Mapping[str, np.ndarray],
        *,
        out_x: np.ndarray | None = None,
        out_y: np.ndarray | None = None,
        out_sx: np.ndarray | None = None,
        out_sy: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Paths and sigmas of both projections of a block of tracks.

        Parameters
        ----------
        fields : dict
            ``x_mm``, ``y_mm`` (N, P) (only the endpoint columns are read) or
            ``x_in_mm``/``x_out_mm``/``y_in_mm``/``y_out_mm`` (N,); the angles
            ``theta_in_rad``, ``theta_out_rad``, ``phi_in_rad``, ``phi_out_rad`` (N,)
            and ``energy_out_MeV`` (N,).
        out_x, out_y : (N, P), optional; out_sx, out_sy : (N, P-2), optional
            Preallocated outputs.

        Returns
        -------
        (x_pred, y_pred, x_sigma, y_sigma) : (N, P), (N, P), (N, P-2), (N, P-2), mm
        """
        xi, xo, yi, yo, th_in, th_out, ph_in, ph_out, e_out = _measurement(fields)
        n = np.shape(xi)[0]
        p = len(self.z_mm)
        if out_sx is None:
            out_sx = np.empty((n, p - 2), dtype=np.float32)
        if out_sy is None:
            out_sy = np.empty((n, p - 2), dtype=np.float32)
        px = self.predict(xi, th_in, xo, th_out, other_in_mm=yi, other_ang_in_rad=ph_in, other_out_mm=yo,
                          other_ang_out_rad=ph_out, energy_out_MeV=e_out, out=out_x, sigma_out=out_sx)
        py = self.predict(yi, ph_in, yo, ph_out, other_in_mm=xi, other_ang_in_rad=th_in, other_out_mm=xo,
                          other_ang_out_rad=th_out, energy_out_MeV=e_out, out=out_y, sigma_out=out_sy)
        return px, py, out_sx, out_sy

    def predict_xy(
        self,
        fields: Mapping[str, np.ndarray],
        *,
        out_x: np.ndarray | None = None,
        out_y: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(x_pred, y_pred)`` (N, P) in mm of a block of tracks (fields as :meth:`predict_xy_sigma`;
        the sigma head is not evaluated by the fused engine)."""
        if self._fused is None:
            px, py, _, _ = self.predict_xy_sigma(fields, out_x=out_x, out_y=out_y)
            return px, py
        xi, xo, yi, yo, th_in, th_out, ph_in, ph_out, e_out = _measurement(fields)
        px = self.predict(xi, th_in, xo, th_out, other_in_mm=yi, other_ang_in_rad=ph_in, other_out_mm=yo,
                          other_ang_out_rad=ph_out, energy_out_MeV=e_out, out=out_x)
        py = self.predict(yi, ph_in, yo, ph_out, other_in_mm=xi, other_ang_in_rad=th_in, other_out_mm=xo,
                          other_ang_out_rad=th_out, energy_out_MeV=e_out, out=out_y)
        return px, py

    def metadata(self) -> dict:
        """JSON-able description: method, model id, training provenance, validation figures."""
        return {"method": self.name, "n_planes": len(self.z_mm), **self.model.provenance(), "engine": self.engine,
                "sigma": "per-depth standard deviation at the interior planes (x_sigma_mm, y_sigma_mm), mm"}
