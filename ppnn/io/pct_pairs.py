"""RTKConsortium/PCT's proton pair files, read and written with ITK.

A pair file (PCT's ``pctpairprotons``) holds the protons of one run, i.e. one
projection, as a MetaImage (``pairs0000.mhd`` with its ``pairs0000.raw``) of pixel
type ``itk.Vector[itk.F, 3]`` and dimension 2: N rows (one per proton) of
:data:`PAIR_COLUMNS` = 5 vectors, a (N, 5, 3) float32 array in numpy:

====== ======================================================================
column vector
====== ======================================================================
0      entrance position (u, v, w), mm
1      exit position (u, v, w), mm
2      entrance direction (unit vector)
3      exit direction (unit vector)
4      (E_in in MeV or 0, E_out in MeV or WEPL in mm, TrackID)
====== ======================================================================

The beam runs along +w (GATE's z); u and v are the transverse coordinates (our x
and y); w is the world position of the tracker plane, the same for every row of a
file. A file whose E_in column is 0 everywhere carries WEPL instead of energies.
Units: mm, MeV (as PCT and GATE).
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from ppnn.core.errors import TrackSetError

__all__ = [
    "PAIR_COLUMNS",
    "PairFileError",
    "directions_from_angles",
    "angles_from_directions",
    "run_of_file",
    "read_pair_file",
    "write_pair_file",
    "carries_wepl",
]

#: vectors per row of a pair file: position in, position out, direction in, direction out, measurements
PAIR_COLUMNS = 5


class PairFileError(TrackSetError):
    """A pair file that is not what PCT writes (one line naming the file and the problem)."""


def directions_from_angles(theta_rad: np.ndarray, phi_rad: np.ndarray) -> np.ndarray:
    """Unit direction vectors (N, 3) float64 of projected angles ``theta = atan(du/dw)``, ``phi = atan(dv/dw)``."""
    t = np.tan(np.asarray(theta_rad, dtype=np.float64))
    p = np.tan(np.asarray(phi_rad, dtype=np.float64))
    d = np.stack([t, p, np.ones_like(t)], axis=-1)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def angles_from_directions(d: np.ndarray, where: str = "") -> tuple[np.ndarray, np.ndarray]:
    """Projected angles ``(theta, phi)`` in rad (float64) of direction vectors ``d`` (N, 3), any norm.

    Raises :class:`PairFileError` when a direction does not point downstream (w component <= 0)."""
    d = np.asarray(d, dtype=np.float64)
    bad = np.flatnonzero(~(d[:, 2] > 0))
    if bad.size:
        raise PairFileError(f"{where}row {int(bad[0])}: direction {d[bad[0]].tolist()} does not point along +w "
                            "(the beam axis of a pair file)")
    return np.arctan(d[:, 0] / d[:, 2]), np.arctan(d[:, 1] / d[:, 2])


def run_of_file(path: str | os.PathLike) -> int:
    """The run number of a pair file from the digits that end its name (``pairs0007.mhd`` -> 7).

    Raises :class:`PairFileError` when the name ends without digits."""
    m = re.search(r"(\d+)$", Path(path).stem)
    if m is None:
        raise PairFileError(f"{path}: cannot tell the run from the name (PCT names them pairs0000.mhd, pairs0001.mhd, ...)")
    return int(m.group(1))


def carries_wepl(pairs: np.ndarray) -> bool:
    """True when the file's measurement column holds (0, WEPL) rather than (E_in, E_out)."""
    return bool(pairs.shape[0] > 0 and np.all(pairs[:, 4, 0] == 0))


@contextlib.contextmanager
def _stderr_captured() -> Iterator[list[str]]:
    """Collect what C++ code (ITK's MetaIO) writes to file descriptor 2 while the block runs; the
    yielded list holds those lines afterwards, so a refusal is one line of ours quoting ITK's reason."""
    lines: list[str] = []
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield lines
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            lines += tmp.read().decode("utf-8", "replace").splitlines()


def read_pair_file(path: str | os.PathLike) -> np.ndarray:
    """The (N, 5, 3) float32 array of one pair file.

    Raises :class:`PairFileError` (one line) for a file ITK cannot read, a pixel type other than a
    3-vector of float, another dimension, a column count other than 5, or non-finite values."""
    import itk

    where = f"{path}: "
    with _stderr_captured() as said:
        try:
            image = itk.imread(str(path))
        except (RuntimeError, OSError):
            image = None
    if image is None:
        why = next((s.strip() for s in said if s.strip()), "")
        raise PairFileError(f"{where}ITK cannot read it as a MetaImage" + (f" ({why[:160]})" if why else ""))
    pixel, dim = itk.template(image)[1]
    if dim != 2 or "Vector" not in str(pixel) or itk.template(pixel)[1] != (itk.F, 3):
        raise PairFileError(f"{where}pixel type {pixel} in {dim} dimensions; a pair file is "
                            "itk.Image[itk.Vector[itk.F, 3], 2]")
    arr = np.array(itk.array_view_from_image(image), dtype=np.float32)
    if arr.ndim != 3 or arr.shape[1:] != (PAIR_COLUMNS, 3):
        raise PairFileError(f"{where}{arr.shape[1] if arr.ndim == 3 else '?'} columns; a pair file has "
                            f"{PAIR_COLUMNS} (position in, position out, direction in, direction out, measurements)")
    bad = np.flatnonzero(~np.isfinite(arr).all(axis=(1, 2)))
    if bad.size:
        raise PairFileError(f"{where}row {int(bad[0])} holds a NaN or infinite value")
    return arr


def write_pair_file(path: str | os.PathLike, pairs: np.ndarray) -> Path:
    """Write ``pairs`` (N, 5, 3) as a MetaImage pair file; returns its path.

    ``path`` ends in ``.mhd`` (header and a ``.raw`` beside it) or ``.mha`` (one file). Both
    are written into a temporary folder beside the target and then renamed into place (the
    data file first), so an interrupted write leaves no half file under the final name."""
    import itk

    path = Path(path)
    a = np.ascontiguousarray(pairs, dtype=np.float32)
    if a.ndim != 3 or a.shape[1:] != (PAIR_COLUMNS, 3):
        raise PairFileError(f"{path}: pairs must have shape (N, {PAIR_COLUMNS}, 3), got {a.shape}")
    image = itk.GetImageFromArray(a, ttype=itk.Image[itk.Vector[itk.F, 3], 2])
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    try:
        itk.imwrite(image, str(tmp / path.name))
        for part in sorted(tmp.iterdir(), key=lambda p: p.suffix in (".mhd", ".mha")):
            os.replace(part, path.parent / part.name)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return path
