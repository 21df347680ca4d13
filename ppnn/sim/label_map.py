"""Image primitives of the voxel phantoms: a 2-D map of materials on the x-z plane, invariant along y.

An image primitive (the FORBILD head of :mod:`ppnn.sim.forbild_head`, a CT image of
:mod:`ppnn.sim.ct_phantom`) describes its object by a label image instead of a formula:
``labels`` (nz, nx) int16 indexes ``materials``; -1 marks pixels that are not part of
the object (there the primitives painted before it, or the background, remain).  Pixel
(0, 0) has its lower corner at ``origin_mm`` (x0, z0) in the object frame; pixels are
``pixel_mm`` (dx, dz) wide.  Points are looked up by nearest pixel; points outside the
image are not part of the object.

:class:`ImagePrimitive` is the interface :func:`ppnn.sim.voxel_phantom.rasterise` paints;
:class:`LabelImage` is the computed image it returns.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["LabelImage", "ImagePrimitive", "OUTSIDE"]

#: label of a pixel that is not part of the object
OUTSIDE = -1


@dataclass(frozen=True, eq=False)
class LabelImage:
    """A computed label image.

    Attributes
    ----------
    materials : tuple of str
        Material names (``ppnn.physics.materials.get_material`` names, ``BASE@DENSITY`` included).
    labels : (nz, nx) int16
        Index into ``materials``; :data:`OUTSIDE` (-1) where the object is absent.
    origin_mm : (x0, z0)
        Lower corner of pixel (0, 0), object frame, mm.
    pixel_mm : (dx, dz)
        Pixel size, mm.
    """

    materials: tuple[str, ...]
    labels: np.ndarray
    origin_mm: tuple[float, float]
    pixel_mm: tuple[float, float]

    def label_at(self, x_mm: np.ndarray, z_mm: np.ndarray) -> np.ndarray:
        """Label (int16) of the nearest pixel at object-frame points (broadcast), -1 outside the image."""
        nz, nx = self.labels.shape
        i = np.floor((np.asarray(z_mm, dtype=np.float64) - self.origin_mm[1]) / self.pixel_mm[1]).astype(np.int64)
        j = np.floor((np.asarray(x_mm, dtype=np.float64) - self.origin_mm[0]) / self.pixel_mm[0]).astype(np.int64)
        i, j = np.broadcast_arrays(i, j)
        ok = (i >= 0) & (i < nz) & (j >= 0) & (j < nx)
        out = np.full(i.shape, OUTSIDE, dtype=np.int16)
        out[ok] = self.labels[i[ok], j[ok]]
        return out

    @property
    def extent_mm(self) -> tuple[float, float, float, float]:
        """(x_low, x_high, z_low, z_high) of the image, mm."""
        nz, nx = self.labels.shape
        x0, z0 = self.origin_mm
        return x0, x0 + nx * self.pixel_mm[0], z0, z0 + nz * self.pixel_mm[1]


class ImagePrimitive:
    """Interface of the image primitives: ``materials``, ``image()`` and ``contains``.

    Subclasses are frozen dataclasses whose fields describe the source (parameters, a
    file path); :meth:`image` computes (and caches) the :class:`LabelImage`.
    """

    label: str

    def image(self) -> LabelImage:  # pragma: no cover - interface
        """The label image (computed once)."""
        raise NotImplementedError

    @property
    def materials(self) -> tuple[str, ...]:
        """Materials of the image, in label order."""
        return self.image().materials

    def contains(self, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Boolean mask of the points that are part of the object (any y)."""
        lab = self.image().label_at(x, z)
        return np.broadcast_to(lab >= 0, np.broadcast(x, y, z).shape)
