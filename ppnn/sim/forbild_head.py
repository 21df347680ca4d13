"""The 2-D FORBILD head as a voxel-phantom primitive (skull, brain, ventricles, eyes, air cavities, in air).

The head is rasterised by ODL's ``odl.phantom.forbild`` (the FORBILD definition of
Lauritsch and Bruder, www.imp.uni-erlangen.de/phantoms/head; the analytic description
RTKConsortium/Forbild ships as ``HeadPhantom.pha``) on its own square of 256 mm
(``[-128, 128]`` mm on both axes), point-sampled at pixel centres, as densities in g/cm3.
The densities map to materials:

=====================  ==================  =====================================
FORBILD density        region              material
=====================  ==================  =====================================
0                      air (outside, the   ``G4_AIR``
                       ear's air cells,
                       sinuses)
1.045 .. 1.06          CSF, brain, blood,  ``G4_BRAIN_ICRP`` at the density
                       eyes, the contrast  (``G4_BRAIN_ICRP@1.0500``, ...)
                       spheres
1.8                    bone (skull, ear)   ``G4_BONE_CORTICAL_ICRP`` at 1.8 g/cm3
=====================  ==================  =====================================

The composition is ICRP brain for every soft region (CSF included: the FORBILD head
defines densities, not compositions) and cortical bone for the skull, each at the
phantom's own density.  ODL's first axis is the phantom's x (left-right), its second
the phantom's y (posterior-anterior, nose at +y); here FORBILD x -> object x and
FORBILD y -> object z (downstream), centred on ``center_mm``.  Any other density value
-> :class:`PhysicsConfigError`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ppnn.core.errors import PhysicsConfigError
from ppnn.physics.materials import density_material_name
from ppnn.sim.label_map import ImagePrimitive, LabelImage

__all__ = ["ForbildHead", "FORBILD_SIZE_MM", "forbild_material", "forbild_density_image", "FORBILD_DENSITIES"]

#: side of the square on which the FORBILD head is defined (25.6 cm), mm
FORBILD_SIZE_MM = 256.0
_SOFT = (1.045, 1.06)  # CSF .. eyes, g/cm3
_BONE = 1.8
#: the densities of the FORBILD definition (ODL's table), g/cm3: air, CSF, small less dense
#: sphere, brain, small more dense sphere, blood, eyes, bone
FORBILD_DENSITIES = (0.0, 1.045, 1.0475, 1.05, 1.0525, 1.055, 1.06, 1.8)


def forbild_material(density_g_cm3: float) -> str | None:
    """Material name of a FORBILD density (g/cm3); None for a value the definition does not use."""
    d = round(float(density_g_cm3), 4)
    if d == 0.0:
        return "G4_AIR"
    if d == _BONE:
        return density_material_name("G4_BONE_CORTICAL_ICRP", _BONE)
    if _SOFT[0] <= d <= _SOFT[1]:
        return density_material_name("G4_BRAIN_ICRP", d)
    return None


@lru_cache(maxsize=4)
def forbild_density_image(n_pixels: int, ear: bool) -> np.ndarray:
    """FORBILD densities (g/cm3) on ``n_pixels`` x ``n_pixels`` pixels over 256 mm, indexed [y, x]."""
    try:
        import odl  # noqa: PLC0415 - optional and slow (about 20 s): only for this phantom
    except ImportError:  # pragma: no cover - requirements.txt installs it
        raise PhysicsConfigError("the FORBILD head needs the 'odl' package (pip install odl)") from None
    half = FORBILD_SIZE_MM / 2
    space = odl.uniform_discr([-half, -half], [half, half], [n_pixels, n_pixels])
    el = odl.phantom.forbild(space, resolution=False, ear=ear, value_type="density", scale="mm")
    a = np.asarray(el.data if hasattr(el, "data") else el, dtype=np.float64)
    return np.ascontiguousarray(a.T)  # [x, y] -> [y, x]: rows along the object's z


@dataclass(frozen=True)
class ForbildHead(ImagePrimitive):
    """The 2-D FORBILD head centred on ``center_mm`` (x, z), sampled on ``pixel_mm`` pixels.

    ``ear``: the ear-like structure (bone and air cells) on the right.  Outside the head
    (density 0 outside the skin) the pixels are air and belong to the image, so the
    primitive fills its 256 mm square; lay it on an air background.
    """

    center_mm: tuple[float, float] = (0.0, 128.0)
    pixel_mm: float = 0.5
    ear: bool = True
    label: str = "head"

    def __post_init__(self) -> None:
        c = tuple(float(v) for v in self.center_mm)
        if len(c) != 2 or not all(math.isfinite(v) for v in c):
            raise PhysicsConfigError(f"ForbildHead.center_mm must be (x, z) in mm, got {self.center_mm!r}")
        object.__setattr__(self, "center_mm", c)
        p = float(self.pixel_mm)
        if not (0.05 <= p <= 4.0):
            raise PhysicsConfigError(f"ForbildHead.pixel_mm must lie in [0.05, 4] mm, got {self.pixel_mm!r}")
        n = FORBILD_SIZE_MM / p
        if abs(n - round(n)) > 1e-9:
            raise PhysicsConfigError(f"ForbildHead.pixel_mm must divide 256 mm, got {self.pixel_mm!r}")
        object.__setattr__(self, "pixel_mm", p)
        if not isinstance(self.ear, bool):
            raise PhysicsConfigError(f"ForbildHead.ear must be true or false, got {self.ear!r}")

    @property
    def materials(self) -> tuple[str, ...]:
        """One material per density of :data:`FORBILD_DENSITIES` (known without rasterising)."""
        return tuple(forbild_material(d) for d in FORBILD_DENSITIES)  # type: ignore[misc]

    def image(self) -> LabelImage:
        """The label image (ODL rasterises once per pixel size and ear flag)."""
        return _forbild_image(self.center_mm, self.pixel_mm, self.ear)


@lru_cache(maxsize=4)
def _forbild_image(center_mm: tuple[float, float], pixel_mm: float, ear: bool) -> LabelImage:
    dens = forbild_density_image(int(round(FORBILD_SIZE_MM / pixel_mm)), ear)
    table = np.array(FORBILD_DENSITIES)
    k = np.abs(dens[..., None] - table).argmin(axis=-1)
    off = np.abs(table[k] - dens) > 1e-6
    if off.any():
        raise PhysicsConfigError(f"FORBILD head: density values {sorted(set(dens[off].tolist()))[:5]} "
                                 "have no material mapping")
    labels = k.astype(np.int16)  # every pixel of the square is part of the image (air included)
    half = FORBILD_SIZE_MM / 2
    names = tuple(str(forbild_material(d)) for d in FORBILD_DENSITIES)
    return LabelImage(names, labels, (center_mm[0] - half, center_mm[1] - half), (pixel_mm, pixel_mm))
