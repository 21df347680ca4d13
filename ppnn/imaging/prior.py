"""The WEPL a first-pass image expects along each proton's path (the prior of the likelihood policy).

A per-proton likelihood in place of fixed per-bin cuts (as particleCT's PriorFilter does): the
WEPL that a first image predicts along the proton's estimated path, against the measured WEPL.
The residual has the object's structure within a detector bin taken out, so a robust cut on it
(:func:`ppnn.imaging.policies.policy_info` ``prior-likelihood``) separates nuclear and
large-straggling outliers from protons that merely crossed an edge.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from ppnn.core.errors import PPNNError
from ppnn.sim.voxel_phantom import beam_to_object

__all__ = ["wepl_through_image"]


def wepl_through_image(xs_mm: np.ndarray, t_planes_mm: np.ndarray, image: np.ndarray, x_centres_mm: np.ndarray,
                       z_centres_mm: np.ndarray, angle_rad: float, center_mm: tuple[float, float],
                       background_rsp: float) -> np.ndarray:
    """(m,) WEPL (mm) of the RSP ``image`` along each path: the trapezoid rule over the depth planes.

    ``xs_mm`` (m, P): beam-frame lateral positions at the depths ``t_planes_mm`` (P,) of the projection
    at ``angle_rad`` (the object rotated about ``center_mm``, :func:`ppnn.sim.voxel_phantom.beam_to_object`);
    ``image`` (nz, nx) RSP on the pixel centres ``z_centres_mm``, ``x_centres_mm`` (equally spaced),
    bilinear; outside it ``background_rsp``.  Raises :class:`PPNNError` on mismatched shapes.
    """
    xs = np.asarray(xs_mm, dtype=np.float64)
    t = np.asarray(t_planes_mm, dtype=np.float64)
    img = np.asarray(image, dtype=np.float64)
    if xs.ndim != 2 or xs.shape[1] != t.size or t.size < 2:
        raise PPNNError(f"wepl_through_image: positions {xs.shape} do not match {t.size} depth planes")
    if img.shape != (np.size(z_centres_mm), np.size(x_centres_mm)):
        raise PPNNError(f"wepl_through_image: image {img.shape} does not match its pixel centres")
    X, Z = beam_to_object(xs, np.broadcast_to(t, xs.shape), angle_rad, center_mm)
    cols = (X - x_centres_mm[0]) / (x_centres_mm[1] - x_centres_mm[0])
    rows = (Z - z_centres_mm[0]) / (z_centres_mm[1] - z_centres_mm[0])
    v = ndimage.map_coordinates(img, [rows.ravel(), cols.ravel()], order=1, mode="constant", cval=np.nan)
    v = np.where(np.isfinite(v), v, background_rsp).reshape(xs.shape)
    return np.sum(0.5 * (v[:, 1:] + v[:, :-1]) * np.diff(t), axis=1)
