"""Image primitives of the voxel phantoms: maps of materials, 2-D on the x-z plane (invariant along y) or 3-D.

An image primitive (the FORBILD head of :mod:`ppnn.sim.forbild_head`, a CT image of
:mod:`ppnn.sim.ct_phantom`) describes its object by a label image instead of a formula:
``labels`` (nz, nx) int16 indexes ``materials``; -1 marks pixels that are not part of
the object (there the primitives painted before it, or the background, remain).  Pixel
(0, 0) has its lower corner at ``origin_mm`` (x0, z0) in the object frame; pixels are
``pixel_mm`` (dx, dz) wide.  Points are looked up by nearest pixel; points outside the
image are not part of the object.  A 3-D image (:class:`LabelVolume`: a CT series of
:mod:`ppnn.sim.ct_series`) adds the y axis: ``labels`` (nz, ny, nx), origin and pixel
(x, y, z).  A primitive may also compute its labels itself (the 3-D FORBILD head of
:mod:`ppnn.sim.forbild_head3d`, from its shapes): it overrides :meth:`ImagePrimitive.grid_labels`
and :meth:`ImagePrimitive.contains`.

:class:`ImagePrimitive` is the interface :func:`ppnn.sim.voxel_phantom.rasterise` paints
(:meth:`ImagePrimitive.grid_labels` on the grid's voxel centres); :class:`LabelImage` and
:class:`LabelVolume` are the computed images it returns.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["LabelImage", "LabelVolume", "ImagePrimitive", "OUTSIDE"]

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

    def labels_at(self, x_mm: np.ndarray, y_mm: np.ndarray, z_mm: np.ndarray) -> np.ndarray:
        """:meth:`label_at` at (x, z), whatever ``y_mm`` (the image is invariant along y); the shape of x and z."""
        return self.label_at(x_mm, z_mm)

    def grid_labels(self, x_mm: np.ndarray, y_mm: np.ndarray, z_mm: np.ndarray) -> np.ndarray:
        """(nz, 1, nx) labels at the voxel centres ``x_mm`` (nx,), ``z_mm`` (nz,) of a grid (any y)."""
        return self.label_at(np.asarray(x_mm)[None, :], np.asarray(z_mm)[:, None])[:, None, :]


@dataclass(frozen=True, eq=False)
class LabelVolume:
    """A computed 3-D label image (a CT series).

    Attributes
    ----------
    materials : tuple of str
    labels : (nz, ny, nx) int16
        Index into ``materials``; :data:`OUTSIDE` (-1) where the object is absent.
    origin_mm : (x0, y0, z0)
        Lower corner of voxel (0, 0, 0), object frame, mm.
    pixel_mm : (dx, dy, dz)
        Voxel size, mm.
    """

    materials: tuple[str, ...]
    labels: np.ndarray
    origin_mm: tuple[float, float, float]
    pixel_mm: tuple[float, float, float]

    def _index(self, a_mm: np.ndarray, axis: int) -> np.ndarray:
        return np.floor((np.asarray(a_mm, dtype=np.float64) - self.origin_mm[axis]) / self.pixel_mm[axis]).astype(np.int64)

    def labels_at(self, x_mm: np.ndarray, y_mm: np.ndarray, z_mm: np.ndarray) -> np.ndarray:
        """Label (int16) of the nearest voxel at object-frame points (broadcast), -1 outside the image."""
        nz, ny, nx = self.labels.shape
        i, k, j = np.broadcast_arrays(self._index(z_mm, 2), self._index(y_mm, 1), self._index(x_mm, 0))
        ok = (i >= 0) & (i < nz) & (k >= 0) & (k < ny) & (j >= 0) & (j < nx)
        out = np.full(i.shape, OUTSIDE, dtype=np.int16)
        out[ok] = self.labels[i[ok], k[ok], j[ok]]
        return out

    def grid_labels(self, x_mm: np.ndarray, y_mm: np.ndarray, z_mm: np.ndarray) -> np.ndarray:
        """(nz, ny, nx) labels at the voxel centres ``x_mm`` (nx,), ``y_mm`` (ny,), ``z_mm`` (nz,) of a grid."""
        return self.labels_at(np.asarray(x_mm)[None, None, :], np.asarray(y_mm)[None, :, None],
                              np.asarray(z_mm)[:, None, None])

    @property
    def extent_mm(self) -> tuple[float, float, float, float, float, float]:
        """(x_low, x_high, y_low, y_high, z_low, z_high) of the image, mm."""
        nz, ny, nx = self.labels.shape
        (x0, y0, z0), (dx, dy, dz) = self.origin_mm, self.pixel_mm
        return x0, x0 + nx * dx, y0, y0 + ny * dy, z0, z0 + nz * dz


class ImagePrimitive:
    """Interface of the image primitives: ``materials``, ``image()``, ``grid_labels`` and ``contains``.

    Subclasses are frozen dataclasses whose fields describe the source (parameters, a
    file path); :meth:`image` computes (and caches) the :class:`LabelImage` (or :class:`LabelVolume`).
    """

    label: str

    def image(self) -> LabelImage | LabelVolume:  # pragma: no cover - interface
        """The label image (computed once)."""
        raise NotImplementedError

    def grid_labels(self, x_mm: np.ndarray, y_mm: np.ndarray, z_mm: np.ndarray) -> np.ndarray:
        """Labels at the voxel centres of a grid (1-D axes ``x_mm`` (nx,), ``y_mm`` (ny,), ``z_mm`` (nz,), mm):
        (nz, ny, nx), or (nz, 1, nx) for an image invariant along y; -1 where the object is absent."""
        return self.image().grid_labels(x_mm, y_mm, z_mm)

    @property
    def materials(self) -> tuple[str, ...]:
        """Materials of the image, in label order."""
        return self.image().materials

    def contains(self, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Boolean mask of the points that are part of the object."""
        lab = self.image().labels_at(x, y, z)
        return np.broadcast_to(lab >= 0, np.broadcast(x, y, z).shape)
