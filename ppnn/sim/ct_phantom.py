"""Any CT image as a phantom: a DICOM slice (a file, or the middle slice of a series folder), or a whole
DICOM series as a 3-D phantom (:class:`CTSeries`), in air.

The CT numbers (HU = stored value x RescaleSlope + RescaleIntercept) become materials
and densities by Schneider et al. 2000 (:mod:`ppnn.physics.schneider2000`): each pixel
takes the composition of its HU interval (``SCHNEIDER2000_<NAME>``) at its own density,
quantised to ``density_step_g_cm3`` (0.01 g/cm3; doubled until the image holds at most
:data:`MAX_IMAGE_MATERIALS` materials) and named ``SCHNEIDER2000_<NAME>@<DENSITY>``
(:func:`ppnn.physics.materials.material_at_density`).

Geometry: image columns run along the object's x, rows along its z (downstream: the
beam at angle 0 enters at the image's first row), pixels ``PixelSpacing`` (row spacing
along z, column spacing along x), the image centred on ``center_mm``.  Outside the image
lies the phantom's background (air).  A crop whose tissue (HU > -500) reaches the image
border is placed as it is: :func:`read_ct_slice` reports it (``ct_slice.crop_note``) and
:class:`CTImage` prints that one line on stderr when it first reads the file.

A series (:func:`read_ct_series`, :class:`CTSeries`): the folder's CT slices sorted by their
position along the slice normal (``ImagePositionPatient`` projected on the normal of
``ImageOrientationPatient``, axial when absent), the slice spacing from those positions (equal
gaps within 1e-3 of the mean gap, or 1 um); the slices stack along the object's y (the rotation
axis: a patient lying along the couch), image rows along z and columns along x as for a slice;
every slice's own rescale; one material table (:func:`hu_materials`) over the whole series.

Errors (:class:`PhysicsConfigError`, one line naming the file): not a DICOM file, not a
CT (``Modality`` other than CT), no pixel data or a multi-frame image, a folder without
CT slices; for a series also fewer than 2 slices, a slice without ``ImagePositionPatient``,
two slices at one position, unequal gaps, or slices of different size or pixel spacing.
"""

from __future__ import annotations

import hashlib
import math
import sys
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from ppnn.core.errors import PhysicsConfigError
from ppnn.physics import schneider2000
from ppnn.physics.materials import density_material_name
from ppnn.sim.label_map import ImagePrimitive, LabelImage, LabelVolume

__all__ = ["CTImage", "CTSliceData", "read_ct_slice", "hu_label_image", "is_dicom_source", "MAX_IMAGE_MATERIALS",
           "TISSUE_HU", "hu_materials", "CTSeries", "CTSeriesData", "read_ct_series", "SPACING_TOLERANCE"]

#: at most this many materials per CT image (the transport stores material indices as uint8)
MAX_IMAGE_MATERIALS = 240
#: CT numbers above this count as tissue for the border check
TISSUE_HU = -500.0
#: a series' gaps may differ from their mean by this fraction (or 1 um, whichever is larger)
SPACING_TOLERANCE = 1e-3


@dataclass(frozen=True, eq=False)
class CTSliceData:
    """One CT slice: ``hu`` (rows, cols) float64, ``pixel_mm`` (row spacing = along z, column
    spacing = along x), ``source`` (the file read), ``sha256`` of its bytes, ``crop_note`` (a
    sentence when tissue reaches the border, else "")."""

    hu: np.ndarray
    pixel_mm: tuple[float, float]
    source: str
    sha256: str
    crop_note: str


def is_dicom_source(name: str) -> bool:
    """True for a name that :class:`CTImage` reads: a ``.dcm``/``.dicom``/``.ima`` file or a folder."""
    p = Path(name)
    return p.suffix.lower() in (".dcm", ".dicom", ".ima") or p.is_dir()


def _read(path: Path):
    import pydicom  # noqa: PLC0415 - only for CT phantoms
    from pydicom.errors import InvalidDicomError  # noqa: PLC0415

    try:
        return pydicom.dcmread(path)
    except InvalidDicomError:
        raise PhysicsConfigError(f"CT phantom {path}: not a DICOM file") from None
    except OSError as exc:
        raise PhysicsConfigError(f"CT phantom {path}: {exc.strerror or exc}") from None
    except Exception as exc:  # noqa: BLE001 - pydicom raises many kinds on a broken file
        raise PhysicsConfigError(f"CT phantom {path}: unreadable DICOM ({type(exc).__name__}: {exc})") from None


def _series_file(folder: Path) -> Path:
    """The middle CT slice (by ImagePositionPatient z, else InstanceNumber) of a folder's files."""
    import pydicom  # noqa: PLC0415

    slices = []
    for f in sorted(p for p in folder.iterdir() if p.is_file()):
        try:
            d = pydicom.dcmread(f, stop_before_pixels=True)
        except Exception:  # noqa: BLE001 - skip what is not DICOM
            continue
        if str(d.get("Modality", "")) == "CT":
            pos = d.get("ImagePositionPatient")
            key = float(pos[2]) if pos is not None and len(pos) == 3 else float(d.get("InstanceNumber", 0) or 0)
            slices.append((key, f))
    if not slices:
        raise PhysicsConfigError(f"CT phantom {folder}: the folder holds no DICOM CT slice")
    slices.sort()
    return slices[len(slices) // 2][1]


def _slice_hu(f: Path, d) -> tuple[np.ndarray, tuple[float, float]]:
    """HU (rows, cols) and PixelSpacing (row, column spacing), mm, of the CT dataset ``d`` read from ``f``."""
    modality = str(d.get("Modality", ""))
    if modality != "CT":
        raise PhysicsConfigError(f"CT phantom {f}: not a CT image (Modality {modality or 'missing'})")
    if "PixelData" not in d:
        raise PhysicsConfigError(f"CT phantom {f}: no pixel data")
    try:
        raw = d.pixel_array
    except Exception as exc:  # noqa: BLE001
        raise PhysicsConfigError(f"CT phantom {f}: pixel data unreadable ({type(exc).__name__})") from None
    if raw.ndim != 2:
        raise PhysicsConfigError(f"CT phantom {f}: a {raw.ndim}-D image (one 2-D slice per file expected)")
    hu = raw.astype(np.float64) * float(d.get("RescaleSlope", 1) or 1) + float(d.get("RescaleIntercept", 0) or 0)
    sp = d.get("PixelSpacing")
    try:
        row_mm, col_mm = float(sp[0]), float(sp[1])
    except (TypeError, ValueError, IndexError):
        raise PhysicsConfigError(f"CT phantom {f}: no valid PixelSpacing") from None
    if not (row_mm > 0 and col_mm > 0 and math.isfinite(row_mm * col_mm)):
        raise PhysicsConfigError(f"CT phantom {f}: PixelSpacing must be > 0 mm, got {list(sp)}")
    return hu, (row_mm, col_mm)


def _crop_note(border: np.ndarray, name: str) -> str:
    """The crop sentence when tissue (HU above :data:`TISSUE_HU`) lies on the ``border`` pixels, else ""."""
    if not (border > TISSUE_HU).any():
        return ""
    frac = float((border > TISSUE_HU).mean())
    return (f"CT phantom {name}: tissue reaches the image border ({100 * frac:.0f} % of the border pixels "
            f"above {TISSUE_HU:g} HU): the crop is placed as it is, air beyond it")


def read_ct_slice(path: str | Path) -> CTSliceData:
    """Read a CT slice (a file, or the middle slice of a series folder) as HU; errors: see the module."""
    p = Path(path)
    if not p.exists():
        raise PhysicsConfigError(f"CT phantom {p}: no such file or folder")
    f = _series_file(p) if p.is_dir() else p
    hu, pixel = _slice_hu(f, _read(f))
    note = _crop_note(np.concatenate([hu[0], hu[-1], hu[:, 0], hu[:, -1]]), f.name)
    sha = hashlib.sha256(f.read_bytes()).hexdigest()
    return CTSliceData(hu, pixel, str(f), sha, note)


def hu_materials(hu: np.ndarray, density_step_g_cm3: float = 0.01) -> tuple[tuple[str, ...], np.ndarray]:
    """Materials of the CT numbers ``hu`` (any shape): (names, labels of ``hu``'s shape, int16) by Schneider
    2000 (module docstring: the interval's composition at the quantised density, at most
    :data:`MAX_IMAGE_MATERIALS` names)."""
    interval = schneider2000.hu_to_interval(hu)
    rho = schneider2000.hu_to_density_g_cm3(hu)
    step = float(density_step_g_cm3)
    while True:
        q = np.maximum(np.round(rho / step), 1).astype(np.int64)  # density in steps (>= one step)
        key = interval * 1_000_000 + q
        uniq, inverse = np.unique(key, return_inverse=True)
        if uniq.size <= MAX_IMAGE_MATERIALS:
            break
        step *= 2
    names = tuple(density_material_name(schneider2000.interval_material_name(int(k // 1_000_000)),
                                        (k % 1_000_000) * step) for k in uniq)
    return names, inverse.reshape(hu.shape).astype(np.int16)


def hu_label_image(hu: np.ndarray, pixel_mm: tuple[float, float], center_mm: tuple[float, float],
                   density_step_g_cm3: float = 0.01) -> LabelImage:
    """Materials and densities of the CT numbers ``hu`` (rows along z, columns along x), centred on ``center_mm``."""
    names, labels = hu_materials(hu, density_step_g_cm3)
    rows, cols = hu.shape
    dz, dx = pixel_mm
    origin = (center_mm[0] - cols * dx / 2, center_mm[1] - rows * dz / 2)
    return LabelImage(names, labels, origin, (dx, dz))


def _noted(ct):
    """``ct`` (a slice's or a series' data) after its crop note, if any, went to stderr."""
    if ct.crop_note:
        print(ct.crop_note, file=sys.stderr)
    return ct


@lru_cache(maxsize=8)
def _slice(path: str) -> CTSliceData:
    """The slice of ``path``, read once (the crop note goes to stderr then)."""
    return _noted(read_ct_slice(path))


@lru_cache(maxsize=8)
def _image(path: str, center_mm: tuple[float, float], density_step: float) -> LabelImage:
    ct = _slice(path)
    return hu_label_image(ct.hu, ct.pixel_mm, center_mm, density_step)


@dataclass(frozen=True)
class CTImage(ImagePrimitive):
    """A DICOM CT slice (``path``: a file or a series folder) centred on ``center_mm`` (x, z)."""

    path: str
    center_mm: tuple[float, float] = (0.0, 0.0)
    density_step_g_cm3: float = 0.01
    label: str = "ct"

    def __post_init__(self) -> None:
        if not isinstance(self.path, str) or not self.path:
            raise PhysicsConfigError(f"CTImage.path must be a file or folder name, got {self.path!r}")
        c = tuple(float(v) for v in self.center_mm)
        if len(c) != 2 or not all(math.isfinite(v) for v in c):
            raise PhysicsConfigError(f"CTImage.center_mm must be (x, z) in mm, got {self.center_mm!r}")
        object.__setattr__(self, "center_mm", c)
        s = float(self.density_step_g_cm3)
        if not (0.0005 <= s <= 0.5):
            raise PhysicsConfigError(f"CTImage.density_step_g_cm3 must lie in [0.0005, 0.5], got {s!r}")
        object.__setattr__(self, "density_step_g_cm3", s)

    def image(self) -> LabelImage:
        """The label image (the file is read once)."""
        return _image(self.path, self.center_mm, self.density_step_g_cm3)

    def slice_data(self) -> CTSliceData:
        """The slice read (HU, pixel size, file, its SHA-256, the crop note)."""
        return _slice(self.path)


@dataclass(frozen=True, eq=False)
class CTSeriesData:
    """A CT series: ``hu`` (rows, slices, cols) float64 - indexed (z, y, x) as the phantom's grid -,
    ``pixel_mm`` (dx, dy, dz): column spacing, slice spacing (from the positions), row spacing;
    ``source`` (the folder), ``files`` (the slices in order), ``sha256`` of their bytes in order,
    ``positions_mm`` (n_slices,) along the slice normal, ``crop_note`` (as a slice's)."""

    hu: np.ndarray
    pixel_mm: tuple[float, float, float]
    source: str
    files: tuple[str, ...]
    sha256: str
    positions_mm: np.ndarray
    crop_note: str


def _slice_position(f: Path, d) -> float:
    """Position (mm) of a slice along its normal: ImagePositionPatient . (row x column direction cosines)."""
    pos = d.get("ImagePositionPatient")
    if pos is None or len(pos) != 3:
        raise PhysicsConfigError(f"CT series {f}: no ImagePositionPatient (a series needs each slice's position)")
    ori = d.get("ImageOrientationPatient")
    o = np.array([1.0, 0.0, 0.0, 0.0, 1.0, 0.0]) if ori is None or len(ori) != 6 else np.array([float(a) for a in ori])
    return float(np.dot(np.array([float(a) for a in pos]), np.cross(o[:3], o[3:])))


def read_ct_series(folder: str | Path) -> CTSeriesData:
    """Read a folder's CT slices as one series (module docstring); errors: one line naming the problem."""
    p = Path(folder)
    if not p.is_dir():
        raise PhysicsConfigError(f"CT series {p}: not a folder (a series is a folder of DICOM CT slices)")
    import pydicom  # noqa: PLC0415 - only for CT phantoms

    found = []
    for f in sorted(q for q in p.iterdir() if q.is_file()):
        try:
            d = pydicom.dcmread(f, stop_before_pixels=True)
        except Exception:  # noqa: BLE001 - skip what is not DICOM
            continue
        if str(d.get("Modality", "")) == "CT":
            found.append((_slice_position(f, d), f))
    if len(found) < 2:
        raise PhysicsConfigError(f"CT series {p}: {len(found)} CT slice(s); a 3-D phantom needs a series of at least 2 "
                                 "(one slice: give the file, or the folder for its middle slice)")
    found.sort(key=lambda t: t[0])
    pos = np.array([t[0] for t in found])
    gaps = np.diff(pos)
    mean = float(gaps.mean())
    if gaps.min() <= 0 or np.abs(gaps - mean).max() > max(SPACING_TOLERANCE * mean, 1e-3):
        raise PhysicsConfigError(f"CT series {p}: inconsistent slice spacing (gaps {gaps.min():g} to {gaps.max():g} mm "
                                 "between the ImagePositionPatient of sorted slices)")
    slices, pixel, digest = [], None, hashlib.sha256()
    for _pos, f in found:
        hu, px = _slice_hu(f, _read(f))
        if pixel is None:
            pixel = (hu.shape, px)
        elif (hu.shape, px) != pixel:
            raise PhysicsConfigError(f"CT series {p}: slice {f.name} is {hu.shape[1]} x {hu.shape[0]} pixels of "
                                     f"{px[1]:g} x {px[0]:g} mm, the first {pixel[0][1]} x {pixel[0][0]} of "
                                     f"{pixel[1][1]:g} x {pixel[1][0]:g} mm")
        slices.append(hu)
        digest.update(f.read_bytes())
    hu3 = np.stack(slices, axis=1)  # (rows, slices, cols)
    border = np.concatenate([hu3[0].ravel(), hu3[-1].ravel(), hu3[:, :, 0].ravel(), hu3[:, :, -1].ravel()])
    (row_mm, col_mm) = pixel[1]
    return CTSeriesData(hu3, (col_mm, mean, row_mm), str(p), tuple(str(f) for _pos, f in found), digest.hexdigest(),
                        pos, _crop_note(border, p.name))


@lru_cache(maxsize=4)
def _series(path: str) -> CTSeriesData:
    """The series of ``path``, read once (the crop note goes to stderr then)."""
    return _noted(read_ct_series(path))


@lru_cache(maxsize=4)
def _series_volume(path: str, center_mm: tuple[float, float, float], density_step: float) -> LabelVolume:
    ct = _series(path)
    names, labels = hu_materials(ct.hu, density_step)
    nz, ny, nx = labels.shape
    d = ct.pixel_mm
    origin = tuple(c - n * s / 2 for c, n, s in zip(center_mm, (nx, ny, nz), d))
    return LabelVolume(names, labels, origin, d)  # type: ignore[arg-type]


@dataclass(frozen=True)
class CTSeries(ImagePrimitive):
    """A DICOM CT series (``path``: a folder) centred on ``center_mm`` (x, y, z): a 3-D image primitive."""

    path: str
    center_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    density_step_g_cm3: float = 0.01
    label: str = "ct"

    def __post_init__(self) -> None:
        if not isinstance(self.path, str) or not self.path:
            raise PhysicsConfigError(f"CTSeries.path must be a folder name, got {self.path!r}")
        c = tuple(float(v) for v in self.center_mm)
        if len(c) != 3 or not all(math.isfinite(v) for v in c):
            raise PhysicsConfigError(f"CTSeries.center_mm must be (x, y, z) in mm, got {self.center_mm!r}")
        object.__setattr__(self, "center_mm", c)
        CTImage(self.path, (0.0, 0.0), self.density_step_g_cm3)  # the same step check
        object.__setattr__(self, "density_step_g_cm3", float(self.density_step_g_cm3))

    def image(self) -> LabelVolume:
        """The label volume (the series is read once)."""
        return _series_volume(self.path, self.center_mm, self.density_step_g_cm3)

    def series_data(self) -> CTSeriesData:
        """The series read (HU, voxel size, files, their SHA-256, the crop note)."""
        return _series(self.path)
