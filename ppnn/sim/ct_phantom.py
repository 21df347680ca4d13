"""Any CT image as a phantom: a DICOM slice (a file, or the middle slice of a series folder) in air.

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

Errors (:class:`PhysicsConfigError`, one line naming the file): not a DICOM file, not a
CT (``Modality`` other than CT), no pixel data or a multi-frame image, a folder without
CT slices.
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
from ppnn.sim.label_map import ImagePrimitive, LabelImage

__all__ = ["CTImage", "CTSliceData", "read_ct_slice", "hu_label_image", "is_dicom_source", "MAX_IMAGE_MATERIALS",
           "TISSUE_HU"]

#: at most this many materials per CT image (the transport stores material indices as uint8)
MAX_IMAGE_MATERIALS = 240
#: CT numbers above this count as tissue for the border check
TISSUE_HU = -500.0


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


def read_ct_slice(path: str | Path) -> CTSliceData:
    """Read a CT slice (a file, or the middle slice of a series folder) as HU; errors: see the module."""
    p = Path(path)
    if not p.exists():
        raise PhysicsConfigError(f"CT phantom {p}: no such file or folder")
    f = _series_file(p) if p.is_dir() else p
    d = _read(f)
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
    border = np.concatenate([hu[0], hu[-1], hu[:, 0], hu[:, -1]])
    note = ""
    if (border > TISSUE_HU).any():
        frac = float((border > TISSUE_HU).mean())
        note = (f"CT phantom {f.name}: tissue reaches the image border ({100 * frac:.0f} % of the border pixels "
                f"above {TISSUE_HU:g} HU): the crop is placed as it is, air beyond it")
    sha = hashlib.sha256(f.read_bytes()).hexdigest()
    return CTSliceData(hu, (row_mm, col_mm), str(f), sha, note)


def hu_label_image(hu: np.ndarray, pixel_mm: tuple[float, float], center_mm: tuple[float, float],
                   density_step_g_cm3: float = 0.01) -> LabelImage:
    """Materials and densities of the CT numbers ``hu`` (rows along z, columns along x), centred on ``center_mm``."""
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
    rows, cols = hu.shape
    dz, dx = pixel_mm
    origin = (center_mm[0] - cols * dx / 2, center_mm[1] - rows * dz / 2)
    return LabelImage(names, inverse.reshape(hu.shape).astype(np.int16), origin, (dx, dz))


@lru_cache(maxsize=8)
def _slice(path: str) -> CTSliceData:
    """The slice of ``path``, read once (the crop note goes to stderr then)."""
    ct = read_ct_slice(path)
    if ct.crop_note:
        print(ct.crop_note, file=sys.stderr)
    return ct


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
