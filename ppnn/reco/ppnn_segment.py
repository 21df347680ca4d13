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

Positions (N, P) float64 at the planes ``z_mm`` (or into a caller's float32/float64 buffer); sigmas
(N, P) float64 (0 in air and at the hull points).  Units: mm, rad, MeV.

Evaluation (``engine``): ``"fused"`` (default, :class:`FusedSegment`) runs the network with its
constants folded in, in cache-sized batches, one worker per thread
(:class:`ppnn.reco.ppnn_plus_fused.FoldedTrunk`), and adds each batch's correction onto the
baseline at the planes (and writes its sigmas) in a compiled kernel while the batch is in cache;
``"torch"`` is the reference (:meth:`ppnn.nn.segment_net.SegmentNet.predict`, then
:func:`grid_to_planes`).  They agree to float32 rounding of the network (``tests/test_segment_fused.py``).
"""

from __future__ import annotations

import functools
import math
import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import torch
from numba import njit

from ppnn.core.errors import ModelError, PPNNError
from ppnn.nn.plus import LOG_SIGMA_RANGE
from ppnn.nn.segment_net import SEGMENT_FEATURES, SegmentNet, load_segment_model, segment_features
from ppnn.reco.base import check_inputs, check_z, prepare_out
from ppnn.reco.csp import csda_range_water_mm
from ppnn.reco.ppnn_estimator import torch_threads
from ppnn.reco.mlp_coefficients import MLPCoefficients, csda_inv_beta2p2_MeV2, fit_mlp_coefficients
from ppnn.reco.ppnn_plus_fused import flops_per_sample, fold_trunk, run_parts
from ppnn.reco.segments import segment_paths

__all__ = ["MAX_RANGE_FRACTION", "SEGMENT_ENGINES", "DEFAULT_SEGMENT_BATCH", "segment_coefficients", "measured_wepl_mm",
           "grid_to_planes", "FusedSegment", "SegmentCorrection", "SegmentEstimator"]

#: the longest segment of a model: this fraction of the beam's CSDA range in water (mm of depth)
MAX_RANGE_FRACTION = 0.97
#: the evaluations of the network (see the module docstring)
SEGMENT_ENGINES: tuple[str, ...] = ("fused", "torch")
#: samples per batch and worker of the fused evaluation
DEFAULT_SEGMENT_BATCH = 1024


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


@njit(inline="always")
def _end_rows(z, za, inv, kp1, j_from, j_to, step, first):  # pragma: no cover - compiled
    """The end of one end interval of the grid: walking from plane ``j_from`` by ``step`` (+1 from the
    segment's first plane inside, -1 from its last plus one) up to ``j_to`` at most, the first plane
    (+1) or one past the last plane (-1) whose grid position is no longer in the interval."""
    j = j_from
    while j != j_to:
        jj = j if step > 0 else j - 1
        pos = (z[jj] - za) * inv * kp1
        if (first and pos >= 1.0) or (not first and pos < kp1 - 1):
            break
        j += step
    return j


@njit(cache=True, nogil=True, error_model="numpy")
def _add_grid_rows(head, k, z, z_a, length, scale, out, sigma_out, r0):  # pragma: no cover - compiled
    """Rows ``r0 + i`` (i < len(head)): ``out[r] += scale * g(head[i, :k])`` and, when ``sigma_out``
    has rows, ``sigma_out[r] = scale * g(head[i, k:2k])`` at the planes ``z`` (increasing), where ``g``
    is :func:`grid_to_planes` at ``t = (z - z_a) / length`` (0 outside (0, 1)).  The same interpolation
    up to rounding (``t`` from the reciprocal of the length, ``w^1.5`` as ``w sqrt(w)``); only the
    planes inside the segment are visited, the two end intervals (the depth^1.5 fall to 0) apart
    from the linear middle, which vectorises."""
    m = head.shape[0]
    with_sigma = sigma_out.shape[0] > 0
    kp1 = k + 1
    ext = np.zeros(k + 2)      # the grid with its zero ends: ext[q] at t = q / (k + 1)
    ext_s = np.zeros(k + 2)
    for i in range(m):
        r = r0 + i
        za = z_a[r]
        lc = max(length[r], 1e-9)
        inv = 1.0 / lc
        sc = scale[r]
        j0 = np.searchsorted(z, za, side="right")                 # first plane beyond z_a
        j1 = max(j0, np.searchsorted(z, za + lc, side="left"))    # first plane at or beyond z_b
        for q in range(k):
            ext[q + 1] = head[i, q]
            if with_sigma:
                ext_s[q + 1] = head[i, k + q]
        if with_sigma:
            sigma_out[r, :j0] = 0.0
            sigma_out[r, j1:] = 0.0
        ja = _end_rows(z, za, inv, kp1, j0, j1, 1, True)
        jb = _end_rows(z, za, inv, kp1, j1, ja, -1, False)
        for j in range(j0, ja):    # first interval: value x (distance / interval)^1.5
            pos = (z[j] - za) * inv * kp1
            w = pos * math.sqrt(pos) if pos > 0.0 else 0.0
            out[r, j] += sc * (ext[1] * w)
            if with_sigma:
                sigma_out[r, j] = sc * (ext_s[1] * w)
        for j in range(jb, j1):    # last interval
            v = kp1 - (z[j] - za) * inv * kp1
            w = v * math.sqrt(v) if v > 0.0 else 0.0
            out[r, j] += sc * (ext[k] * w)
            if with_sigma:
                sigma_out[r, j] = sc * (ext_s[k] * w)
        if with_sigma:
            for j in range(ja, jb):
                pos = (z[j] - za) * inv * kp1
                q = min(int(pos), k - 1)
                w = pos - q
                out[r, j] += sc * (ext[q] * (1.0 - w) + ext[q + 1] * w)
                sigma_out[r, j] = sc * (ext_s[q] * (1.0 - w) + ext_s[q + 1] * w)
        else:
            for j in range(ja, jb):
                pos = (z[j] - za) * inv * kp1
                q = min(int(pos), k - 1)
                w = pos - q
                out[r, j] += sc * (ext[q] * (1.0 - w) + ext[q + 1] * w)


class FusedSegment:
    """The segment network's correction and sigma at the planes, fused (``engine="fused"``).

    The network's constants are folded in (:func:`ppnn.reco.ppnn_plus_fused.fold_trunk`: the input
    normalisation into the first layer, ``mu_scale`` into the mean head, both heads one product);
    each batch's outputs are interpolated onto the planes by a compiled kernel in the same worker.

    Parameters
    ----------
    net : SegmentNet (read once)
    z_mm : (P,) plane depths, mm
    batch_size : samples per batch and worker
    """

    def __init__(self, net: SegmentNet, z_mm: np.ndarray, *, batch_size: int = DEFAULT_SEGMENT_BATCH) -> None:
        if not isinstance(net, SegmentNet):
            raise PPNNError(f"FusedSegment: expected a SegmentNet, got {type(net).__name__}")
        self.z_mm = check_z(z_mm)
        self.n_outputs = int(net.config.n_outputs)
        self.flops_per_sample = flops_per_sample(net, sigma=True)
        self.flops_per_sample_paths = flops_per_sample(net, sigma=False)
        self.trunk = fold_trunk(net, columns=range(len(SEGMENT_FEATURES)), n_features=len(SEGMENT_FEATURES),
                                mu_scale=net.mu_scale, batch_size=batch_size)
        self._sigma_scale = net.sigma_scale.detach().to(torch.float32).clone()

    def _outputs(self, head: torch.Tensor, sigma: bool) -> np.ndarray:
        """The batch's (m, K) corrections (and (m, K) sigmas after them), units of ``scale_mm``."""
        if sigma:
            lo, hi = LOG_SIGMA_RANGE
            head[:, self.n_outputs:].clamp_(lo, hi).exp_().mul_(self._sigma_scale)
        return head.numpy()

    def _sigma_arg(self, sigma: np.ndarray | None, out: np.ndarray) -> np.ndarray:
        return np.empty((0, out.shape[1]), out.dtype) if sigma is None else sigma

    def add(self, feats: np.ndarray, scale: np.ndarray, z_a: np.ndarray, length: np.ndarray, out: np.ndarray,
            sigma: np.ndarray | None = None, *, workers: int = 1) -> None:
        """``out`` (N, P) += ``scale`` x the correction at the planes; ``sigma`` (N, P) = ``scale`` x the
        sigma there (0 outside the segments; None: the sigma head is skipped).

        ``feats`` (N, 7) raw features (:func:`ppnn.nn.segment_net.segment_features`), ``scale``,
        ``z_a``, ``length`` (N,) float64 mm; ``workers`` threads (:func:`ppnn.reco.ppnn_plus_fused.run_parts`).
        """
        feats = np.ascontiguousarray(feats, dtype=np.float32)
        k, z, sig = self.n_outputs, self.z_mm, self._sigma_arg(sigma, out)

        def epilogue(s: int, e: int, x: torch.Tensor, head: torch.Tensor) -> None:
            _add_grid_rows(self._outputs(head, sigma is not None), k, z, z_a, length, scale, out, sig, s)

        self.trunk.run(feats, epilogue, sigma=sigma is not None, workers=workers)

    def network(self, feats: np.ndarray, *, sigma: bool, workers: int = 1,
                head_out: np.ndarray | None = None) -> None:
        """The network step alone (the benchmark's breakdown): the batches' outputs, kept in
        ``head_out`` (N, 2K) or (N, K) float32 when given, else dropped."""
        feats = np.ascontiguousarray(feats, dtype=np.float32)

        def epilogue(s: int, e: int, x: torch.Tensor, head: torch.Tensor) -> None:
            h = self._outputs(head, sigma)
            if head_out is not None:
                head_out[s:e] = h

        self.trunk.run(feats, epilogue, sigma=sigma, workers=workers)

    def interpolate(self, head: np.ndarray, scale: np.ndarray, z_a: np.ndarray, length: np.ndarray, out: np.ndarray,
                    sigma: np.ndarray | None = None, *, workers: int = 1) -> None:
        """The interpolation step alone (the benchmark's breakdown): as :meth:`add` from the network's
        outputs ``head`` (N, 2K) (or (N, K) without ``sigma``) of :meth:`network`."""
        k, z, sig = self.n_outputs, self.z_mm, self._sigma_arg(sigma, out)
        run_parts(head.shape[0], workers,
                  lambda rows: _add_grid_rows(head[rows], k, z, z_a, length, scale, out, sig, rows.start))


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
    num_threads : threads during prediction (None: torch's setting): workers of one thread each for
        ``engine="fused"``, torch intra-op threads for ``"torch"``
    engine : :data:`SEGMENT_ENGINES` (see the module docstring)
    batch_size : samples per batch and worker of the fused evaluation
    """

    name = "ppnn-plus"
    predicts_sigma = True
    track_fields = ("energy_out_MeV",)

    def __init__(self, model: str | os.PathLike | tuple[SegmentNet, dict], z_mm: np.ndarray, *, energy_MeV: float,
                 num_threads: int | None = None, engine: str = "fused", batch_size: int = DEFAULT_SEGMENT_BATCH,
                 **_ignored: object) -> None:
        if engine not in SEGMENT_ENGINES:
            raise PPNNError(f"ppnn-plus segments: engine must be one of {', '.join(SEGMENT_ENGINES)}, got {engine!r}")
        self.correction = SegmentCorrection(model)
        self.correction.check_energy(energy_MeV)
        self.z_mm = check_z(z_mm)
        self.energy_MeV = float(energy_MeV)
        self.num_threads = num_threads
        self.engine = engine
        self.coefficients = segment_coefficients(self.energy_MeV)
        self.fused = FusedSegment(self.correction.net, self.z_mm, batch_size=batch_size) if engine == "fused" else None

    def segment_inputs(self, own: tuple[np.ndarray, ...], other: tuple[np.ndarray, ...], energy_out_MeV: np.ndarray,
                       z_a_mm: np.ndarray, z_b_mm: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(z_a, z_b, features, scale)``: (N,) float64 mm, (N, 7) float32 network inputs and (N,) float64
        ``scale_mm`` of the segments (arguments as :meth:`segment`); :class:`PPNNError` for a segment
        longer than the baseline's depth range."""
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
        wepl = measured_wepl_mm(np.float64(self.energy_MeV), energy_out_MeV)  # R(E_in) once: one beam energy
        feats, scale = segment_features(dev, defl, dev_o, defl_o, length, wepl, e_in)
        return z_a, z_b, feats, scale

    @property
    def workers(self) -> int:
        """Threads of the fused evaluation (``num_threads``, else torch's setting)."""
        return int(self.num_threads) if self.num_threads is not None else torch.get_num_threads()

    def segment(self, own: tuple[np.ndarray, ...], other: tuple[np.ndarray, ...], energy_out_MeV: np.ndarray,
                z_a_mm: np.ndarray, z_b_mm: np.ndarray, *, with_sigma: bool = False, out: np.ndarray | None = None,
                sigma_out: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
        """Positions (N, P) and, ``with_sigma`` (or ``sigma_out`` given), sigmas (N, P) (mm) of the own projection.

        ``own``/``other``: ``(pos_in_mm, ang_in_rad, pos_out_mm, ang_out_rad)`` (N,) each at the
        entrance and exit planes; ``z_a_mm``/``z_b_mm`` (N,): the segments.  ``out``/``sigma_out``:
        optional preallocated (N, P) float32 or float64 buffers (default new float64 arrays; a float32
        ``out`` holds the float32 baseline plus the correction: within one float32 rounding of the
        float64 result).
        """
        z = self.z_mm
        z_a, z_b, feats, scale = self.segment_inputs(own, other, energy_out_MeV, z_a_mm, z_b_mm)
        length = z_b - z_a
        base = segment_paths("mlp", z, *own, z_a, z_b, coefficients=self.coefficients, out=out)
        sigma = None
        if with_sigma or sigma_out is not None:
            sigma = prepare_out(sigma_out, z_a.size, z.size, np.dtype(np.float64))
        if self.fused is not None:
            self.fused.add(feats, scale, z_a, length, base, sigma, workers=self.workers)
            return base, sigma
        with torch_threads(self.num_threads):
            corr, sig = self.correction.net.predict(feats)
        t = (z[None, :] - z_a[:, None]) / np.maximum(length, 1e-9)[:, None]
        base += scale[:, None] * grid_to_planes(corr.astype(np.float64), t)
        if sigma is not None:
            sigma[...] = scale[:, None] * grid_to_planes(sig.astype(np.float64), t)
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
                "engine": self.engine, "energy_MeV": self.energy_MeV, "baseline": self.coefficients.source,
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
