"""PPNN+ on segments (method ``ppnn-plus`` for any object): the learned path of any length, with its sigma.

The network (:mod:`ppnn.nn.segment_net`) corrects the most likely path of the proton's own
segment ``[z_a, z_b]`` (mm; inside the object's hull, or the whole box for a track set with
no hull) on a depth grid normalised to it.  Per projection (own = x with theta, or y with
phi):

1. the hull points: ``x_a = x_in + tan(theta_in) (z_a - z_0)``, ``x_b = x_out - tan(theta_out)
   (z_P - z_b)`` (straight lines in air);
2. the baseline: the MLP of the segment (:func:`ppnn.reco.segments.segment_paths`, kind
   ``mlp``) with the water coefficients of :func:`segment_coefficients` (the MLP fitted to the
   CSDA 1/(beta^2 p^2) of water at the beam energy, over the model's depth range);
3. the inputs: deviation and deflection of both projections on the segment, ``L = z_b - z_a``,
   the measured WEPL ``W = R(E_in) - R(E_out)`` (CSDA range in water) and ``E_in``;
4. the correction and sigma at ``t_k = k / (K + 1)``, interpolated at each plane's
   ``t = (z - z_a) / L`` (:func:`grid_to_planes`: linear, falling as depth^1.5 to 0 at the hull
   points); 0 outside the segment (the air lines).

Positions (N, P) float64 at the planes ``z_mm``; sigmas (N, P) float64 (0 in air and at the hull
points).  Units: mm, rad, MeV.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from ppnn.core.errors import ModelError, PPNNError
from ppnn.nn.segment_net import SegmentNet, load_segment_model, segment_features
from ppnn.reco.base import check_inputs, check_z, prepare_out
from ppnn.reco.csp import csda_range_water_mm
from ppnn.reco.ppnn_estimator import torch_threads
from ppnn.reco.mlp_coefficients import MLPCoefficients, csda_inv_beta2p2_MeV2, fit_mlp_coefficients
from ppnn.reco.segments import segment_paths

__all__ = ["MAX_RANGE_FRACTION", "segment_coefficients", "measured_wepl_mm", "grid_to_planes", "SegmentCorrection",
           "SegmentEstimator"]

#: the longest segment of a model: this fraction of the beam's CSDA range in water (mm of depth)
MAX_RANGE_FRACTION = 0.97


@functools.lru_cache(maxsize=16)
def segment_coefficients(energy_MeV: float) -> MLPCoefficients:
    """The baseline MLP's water coefficients at ``energy_MeV``: fitted (5 mm steps) to the CSDA
    1/(beta^2 p^2) of water from 0 to :data:`MAX_RANGE_FRACTION` of the CSDA range (mm)."""
    r, _ = csda_range_water_mm(np.array([float(energy_MeV)]))
    z = np.arange(0.0, MAX_RANGE_FRACTION * float(r[0]), 1.0)
    return fit_mlp_coefficients(z, csda_inv_beta2p2_MeV2(z, float(energy_MeV)), 5.0, energy_MeV=float(energy_MeV),
                                source="fit to 1/(beta^2 p^2) of the CSDA energy in water, 0 to 0.97 R")


def measured_wepl_mm(energy_in_MeV: np.ndarray, energy_out_MeV: np.ndarray) -> np.ndarray:
    """``R(E_in) - R(E_out)`` (N,) mm: the water-equivalent path length from the energy loss (CSDA)."""
    r_in, _ = csda_range_water_mm(np.asarray(energy_in_MeV, dtype=np.float64))
    r_out, _ = csda_range_water_mm(np.clip(np.asarray(energy_out_MeV, dtype=np.float64), 0.0, None))
    return np.maximum(r_in - r_out, 0.0)


def grid_to_planes(values: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Grid values (N, K) at ``t_k = k/(K+1)`` onto per-proton normalised depths ``t`` (N, P): linear
    between grid points; in the two end intervals the value falls to 0 at the hull point as
    ``(distance / interval)^1.5`` (a lateral displacement from a fixed point grows as depth^1.5 in
    multiple scattering); 0 where ``t`` is outside (0, 1)."""
    n, k = values.shape
    ext = np.zeros((n, k + 2), dtype=np.float64)
    ext[:, 1:-1] = values
    pos = np.clip(t, 0.0, 1.0) * (k + 1)
    i = np.minimum(np.floor(pos).astype(np.int64), k)
    w = pos - i
    w = np.where(i == 0, w ** 1.5, np.where(i == k, 1.0 - (1.0 - w) ** 1.5, w))
    lo = np.take_along_axis(ext, i, axis=1)
    hi = np.take_along_axis(ext, i + 1, axis=1)
    out = lo * (1.0 - w) + hi * w
    out[(t <= 0.0) | (t >= 1.0)] = 0.0
    return out


class SegmentCorrection:
    """The network of a segment model and its provenance (``meta.json``)."""

    def __init__(self, model: str | os.PathLike | tuple[SegmentNet, dict]) -> None:
        if isinstance(model, tuple):
            self.net, self.meta = model
            self.path = None
        else:
            self.path = Path(model)
            self.net, self.meta = load_segment_model(self.path)
        rng = self.meta.get("energy_range_MeV", [150.0, 250.0])
        self.energy_range_MeV = (float(rng[0]), float(rng[1]))

    def check_energy(self, energy_MeV: float) -> None:
        """Refuse a beam energy outside the training range (one line)."""
        lo, hi = self.energy_range_MeV
        if not lo - 1e-6 <= float(energy_MeV) <= hi + 1e-6:
            raise ModelError(f"segment model {self.name}: trained for {lo:g}-{hi:g} MeV, not {float(energy_MeV):g} MeV")

    @property
    def name(self) -> str:
        """The model's folder name."""
        return self.path.name if self.path is not None else str(self.meta.get("name", "segment-model"))


class SegmentEstimator:
    """The learned path of any segment (see the module docstring); the PPNN+ estimator interface.

    Parameters
    ----------
    model : a segment model folder, or ``(net, meta)``
    z_mm : (P,) plane depths, mm (entrance first, exit last)
    energy_MeV : beam (entry) energy, MeV, within the model's training range
    num_threads : torch CPU threads during prediction (None: torch's setting)
    """

    name = "ppnn-plus"
    predicts_sigma = True
    track_fields = ("energy_out_MeV",)

    def __init__(self, model: str | os.PathLike | tuple[SegmentNet, dict], z_mm: np.ndarray, *, energy_MeV: float,
                 num_threads: int | None = None, **_ignored: object) -> None:
        self.correction = SegmentCorrection(model)
        self.correction.check_energy(energy_MeV)
        self.z_mm = check_z(z_mm)
        self.energy_MeV = float(energy_MeV)
        self.num_threads = num_threads
        self.coefficients = segment_coefficients(self.energy_MeV)

    def segment(self, own: tuple[np.ndarray, ...], other: tuple[np.ndarray, ...], energy_out_MeV: np.ndarray,
                z_a_mm: np.ndarray, z_b_mm: np.ndarray, *, with_sigma: bool = False
                ) -> tuple[np.ndarray, np.ndarray | None]:
        """Positions (N, P) and, ``with_sigma``, sigmas (N, P) (mm) of the own projection.

        ``own``/``other``: ``(pos_in_mm, ang_in_rad, pos_out_mm, ang_out_rad)`` (N,) each at the
        entrance and exit planes; ``z_a_mm``/``z_b_mm`` (N,): the segments.
        """
        z = self.z_mm
        z_a, z_b = np.asarray(z_a_mm, np.float64), np.asarray(z_b_mm, np.float64)
        length = z_b - z_a
        if length.size and float(np.max(length)) > self.coefficients.depth_range_mm[1] + 1e-6:
            raise PPNNError(f"ppnn-plus segments: a segment of {float(np.max(length)):.1f} mm is longer than the "
                            f"{self.coefficients.depth_range_mm[1]:.1f} mm a {self.energy_MeV:g} MeV proton crosses")

        def on_segment(pos_in, ang_in, pos_out, ang_out):
            t_in, t_out = np.tan(np.asarray(ang_in, np.float64)), np.tan(np.asarray(ang_out, np.float64))
            a = np.asarray(pos_in, np.float64) + t_in * (z_a - z[0])
            b = np.asarray(pos_out, np.float64) - t_out * (z[-1] - z_b)
            return b - a - t_in * length, np.asarray(ang_out, np.float64) - np.asarray(ang_in, np.float64)

        dev, defl = on_segment(*own)
        dev_o, defl_o = on_segment(*other)
        e_in = np.full(length.shape, self.energy_MeV)
        feats, scale = segment_features(dev, defl, dev_o, defl_o, length, measured_wepl_mm(e_in, energy_out_MeV),
                                        e_in)
        base = segment_paths("mlp", z, *own, z_a, z_b, coefficients=self.coefficients)
        with torch_threads(self.num_threads):
            corr, sig = self.correction.net.predict(feats)
        t = (z[None, :] - z_a[:, None]) / np.maximum(length, 1e-9)[:, None]
        base += scale[:, None] * grid_to_planes(corr.astype(np.float64), t)
        sigma = scale[:, None] * grid_to_planes(sig.astype(np.float64), t) if with_sigma else None
        return base, sigma

    def predict(self, x_in_mm, theta_in_rad, x_out_mm, theta_out_rad, *, other_in_mm, other_ang_in_rad,
                other_out_mm, other_ang_out_rad, energy_out_MeV, out: np.ndarray | None = None,
                sigma_out: np.ndarray | None = None) -> np.ndarray:
        """One projection's path (N, P) over the whole box (the segment from the first to the last
        plane), as :meth:`ppnn.reco.ppnn_plus.PPNNPlusEstimator.predict`; ``sigma_out`` (N, P-2)."""
        arrays = check_inputs(x_in_mm, theta_in_rad, x_out_mm, theta_out_rad, other_in_mm, other_ang_in_rad,
                              other_out_mm, other_ang_out_rad, energy_out_MeV,
                              names=("x_in_mm", "theta_in_rad", "x_out_mm", "theta_out_rad", "other_in_mm",
                                     "other_ang_in_rad", "other_out_mm", "other_ang_out_rad", "energy_out_MeV"))
        n, p = arrays[0].shape[0], self.z_mm.size
        out = prepare_out(out, n, p, np.dtype(np.float32))
        if sigma_out is not None:
            prepare_out(sigma_out, n, p - 2, np.dtype(np.float32))
        if n:
            za, zb = np.full(n, self.z_mm[0]), np.full(n, self.z_mm[-1])
            pos, sig = self.segment(arrays[:4], arrays[4:8], arrays[8], za, zb, with_sigma=sigma_out is not None)
            out[...] = pos
            if sigma_out is not None:
                sigma_out[...] = sig[:, 1:-1]
        return out

    def predict_xy_sigma(self, fields: Mapping[str, np.ndarray], **outs: np.ndarray | None
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(x, y, x_sigma, y_sigma)``: (N, P), (N, P), (N, P-2), (N, P-2) mm of a block of tracks."""
        x, y = _xy(fields)
        n, p = x[0].shape[0], self.z_mm.size
        sx = outs.get("out_sx") if outs.get("out_sx") is not None else np.empty((n, p - 2), np.float32)
        sy = outs.get("out_sy") if outs.get("out_sy") is not None else np.empty((n, p - 2), np.float32)
        e = np.asarray(fields["energy_out_MeV"])
        px = self.predict(*x, other_in_mm=y[0], other_ang_in_rad=y[1], other_out_mm=y[2], other_ang_out_rad=y[3],
                          energy_out_MeV=e, out=outs.get("out_x"), sigma_out=sx)
        py = self.predict(*y, other_in_mm=x[0], other_ang_in_rad=x[1], other_out_mm=x[2], other_ang_out_rad=x[3],
                          energy_out_MeV=e, out=outs.get("out_y"), sigma_out=sy)
        return px, py, sx, sy

    def predict_xy(self, fields: Mapping[str, np.ndarray], *, out_x: np.ndarray | None = None,
                   out_y: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``(x, y)`` (N, P) mm of a block of tracks."""
        px, py, _, _ = self.predict_xy_sigma(fields, out_x=out_x, out_y=out_y)
        return px, py

    def metadata(self) -> dict:
        """JSON-able description."""
        return {"method": self.name, "model": self.correction.name, "form": "segment (any object)",
                "energy_MeV": self.energy_MeV, "baseline": self.coefficients.source,
                "training": self.correction.meta.get("training", {})}


def _xy(fields: Mapping[str, np.ndarray]) -> tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]]:
    def ends(axis: str) -> tuple[np.ndarray, np.ndarray]:
        if f"{axis}_in_mm" in fields:
            return np.asarray(fields[f"{axis}_in_mm"]), np.asarray(fields[f"{axis}_out_mm"])
        a = fields[f"{axis}_mm"]
        return np.ascontiguousarray(a[:, 0]), np.ascontiguousarray(a[:, -1])

    missing = [k for k in ("theta_in_rad", "theta_out_rad", "phi_in_rad", "phi_out_rad", "energy_out_MeV")
               if k not in fields]
    if missing:
        raise PPNNError(f"ppnn-plus: needs the track fields {missing}")
    (xi, xo), (yi, yo) = ends("x"), ends("y")
    return ((xi, fields["theta_in_rad"], xo, fields["theta_out_rad"]),
            (yi, fields["phi_in_rad"], yo, fields["phi_out_rad"]))
