"""Uploads: size limit, content sniffing, validation, atomic never-overwriting saves.

Every ingest function stages the upload in a hidden temporary file (or folder)
inside the destination folder, validates it with the library reader, and only
then gives it its name in one atomic step (a hard link of the complete file, a
rename of the complete model folder): an existing file or model is never
replaced (a name clash gets a ``-1``, ``-2`` ... suffix), a reader never sees a
half-written upload, and a rejected upload leaves nothing behind.
Errors are :class:`UploadError` (a :class:`ppnn.core.errors.PPNNError`) whose message
names the file, the field and what was expected.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import struct
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from ppnn.core.errors import ModelError, PPNNError, TrackSetError
from ppnn.io.atomic import atomic_dir
from ppnn.io.gate import import_gate_phasespace
from ppnn.io.trackset import read_trackset
from ppnn.nn.modelio import load_model

__all__ = [
    "HDF5_SIGNATURE",
    "ROOT_SIGNATURE",
    "UploadError",
    "MAX_CT_UPLOAD_BYTES",
    "check_upload",
    "phantom_upload_dir",
    "ingest_ct_phantom",
    "ingest_gate_root",
    "ingest_model",
    "ingest_trackset",
    "link_unique",
    "safe_stem",
    "sniff_kind",
]

#: HDF5 format signature (HDF5 File Format Specification v3, "Format Signature")
HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"
#: ROOT file header magic (ROOT "TFile" format: the file begins with "root")
ROOT_SIGNATURE = b"root"

_TRACKSET_SUFFIXES = (".h5", ".hdf5")
_ROOT_SUFFIXES = (".root",)
_DICOM_SUFFIXES = (".dcm",)
#: most bytes of an uploaded DICOM CT slice (a 512 x 512 slice of 16 bits is 0.5 MB)
MAX_CT_UPLOAD_BYTES = 20 * 2**20


class UploadError(PPNNError):
    """An uploaded file was refused; the message says which field and what was expected."""


def safe_stem(name: str, default: str = "upload") -> str:
    """A file-system-safe stem of a user-given file name (no folders, no dots first)."""
    stem = Path(str(name).replace("\\", "/")).name
    for suffix in (*_TRACKSET_SUFFIXES, *_ROOT_SUFFIXES, ".safetensors", ".json"):
        if stem.lower().endswith(suffix):
            stem = stem[: -len(suffix)]
            break
    stem = re.sub(r"[^A-Za-z0-9_.-]+", "_", stem).strip("._-")
    return stem[:80] or default


def check_upload(name: str, size_bytes: int, *, allowed_suffixes: Sequence[str], max_bytes: int) -> None:
    """Refuse an upload by name or size before reading it.

    Raises
    ------
    UploadError
        Suffix not allowed, empty file, or larger than ``max_bytes``.
    """
    lower = str(name).lower()
    if not any(lower.endswith(s) for s in allowed_suffixes):
        raise UploadError(f"file {name!r}: expected a name ending in {', '.join(allowed_suffixes)}")
    if size_bytes <= 0:
        raise UploadError(f"file {name!r}: the file is empty (0 bytes)")
    if size_bytes > max_bytes:
        raise UploadError(
            f"file {name!r}: {size_bytes / 2**20:.1f} MB is over the upload limit of "
            f"{max_bytes / 2**20:.0f} MB (set PPNN_APP_MAX_UPLOAD_MB to change it)"
        )


def sniff_kind(head: bytes) -> str:
    """``'hdf5'``, ``'root'``, ``'safetensors'`` or ``'unknown'`` from the first bytes."""
    if head.startswith(HDF5_SIGNATURE):
        return "hdf5"
    if head.startswith(ROOT_SIGNATURE):
        return "root"
    if len(head) >= 10 and head[8:9] == b"{":
        return "safetensors"
    return "unknown"


def _describe_head(head: bytes) -> str:
    return repr(head[:8])


def link_unique(src: Path, dest_dir: Path, stem: str, suffix: str) -> Path:
    """Hard-link ``src`` to ``dest_dir/stem{suffix}`` (or ``stem-1{suffix}`` ...) and drop ``src``.

    ``os.link`` fails if the target exists, so no existing file is ever replaced,
    even when two sessions save the same name at once.
    """
    for i in range(10_000):
        target = dest_dir / (f"{stem}{suffix}" if i == 0 else f"{stem}-{i}{suffix}")
        try:
            os.link(src, target)
        except FileExistsError:
            continue
        os.unlink(src)
        return target
    raise UploadError(f"file {stem}{suffix}: no free name in {dest_dir}")


def _stage_bytes(data: bytes, dest_dir: Path, suffix: str) -> Path:
    dest_dir.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".upload-", suffix=suffix + ".part", dir=dest_dir)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return Path(tmp)


def ingest_trackset(
    name: str,
    data: bytes,
    dest_dir: Path,
    *,
    max_bytes: int,
    validate: Callable[[Path], Any] = read_trackset,
) -> Path:
    """Validate an uploaded track-set HDF5 file and save it under a fresh name.

    Parameters
    ----------
    name : str
        File name given by the user (only used for the stem and messages).
    data : bytes
        File content.
    dest_dir : Path
        Track-set folder.
    max_bytes : int
        Size limit.
    validate : callable
        ``validate(path)`` raising :class:`TrackSetError` on a bad file
        (default: :func:`ppnn.io.trackset.read_trackset`).

    Returns
    -------
    Path
        The saved file.

    Raises
    ------
    UploadError, TrackSetError
        With a message naming the field; nothing is left on disk.
    """
    check_upload(name, len(data), allowed_suffixes=_TRACKSET_SUFFIXES, max_bytes=max_bytes)
    kind = sniff_kind(data[:16])
    if kind != "hdf5":
        raise UploadError(
            f"file {name!r}: expected an HDF5 track set (signature {HDF5_SIGNATURE!r}), "
            f"found {_describe_head(data)}"
            + (" - this is a ROOT file: upload it as GATE ROOT" if kind == "root" else "")
        )
    tmp = _stage_bytes(data, dest_dir, ".h5")
    try:
        try:
            validate(tmp)
        except PPNNError as exc:
            raise TrackSetError(f"file {name!r}: {exc}") from None
        except (OSError, KeyError, ValueError, TypeError) as exc:  # h5py errors on corrupt content
            raise TrackSetError(f"file {name!r}: not a readable track set ({type(exc).__name__}: {exc})") from None
        return link_unique(tmp, dest_dir, safe_stem(name), ".h5")
    finally:
        tmp.unlink(missing_ok=True)


def phantom_upload_dir() -> Path:
    """Where the Imaging page keeps uploaded DICOM CT slices: a folder of this user's under the
    system's temporary folder (one sub-folder per file content)."""
    return Path(tempfile.gettempdir()) / f"ppnn-app-phantoms-{os.getuid()}"


def ingest_ct_phantom(name: str, data: bytes, dest_root: Path, *, max_bytes: int = MAX_CT_UPLOAD_BYTES,
                      validate: Callable[[str], Any] | None = None) -> Path:
    """Validate an uploaded DICOM CT slice as a phantom and save it; returns the ``.dcm`` path to give
    :func:`ppnn.sim.voxel_phantom.load_phantom` (the loader of ``--phantom FILE.dcm``).

    The file is written into a hidden folder next to ``dest_root/<sha256[:16]>-<stem>/``, read by
    ``validate`` (default ``load_phantom``: DICOM, Modality CT, one 2-D slice, PixelSpacing) and the
    complete folder renamed into place (:func:`ppnn.io.atomic.atomic_dir`); the same content uploaded
    again returns the saved file.  A wrong name, size or content -> :class:`UploadError` (one line
    naming the file); nothing is left on disk.
    """
    check_upload(name, len(data), allowed_suffixes=_DICOM_SUFFIXES, max_bytes=max_bytes)
    if validate is None:
        from ppnn.sim.voxel_phantom import load_phantom as validate  # noqa: PLC0415 - pydicom only when used
    stem = safe_stem(str(name)[: -len(".dcm")], default="ct-slice")  # check_upload: it ends in .dcm
    target = Path(dest_root) / f"{hashlib.sha256(data).hexdigest()[:16]}-{stem}"
    final = target / f"{stem}.dcm"
    if final.is_file():
        return final
    try:
        with atomic_dir(target) as stage:
            staged = stage / final.name
            staged.write_bytes(data)
            try:
                validate(str(staged))
            except PPNNError as exc:
                raise UploadError(str(exc).replace(str(staged), repr(str(name)))) from None
    except FileExistsError:  # another session saved the same file meanwhile
        if not final.is_file():
            raise UploadError(f"file {name!r}: {target} exists and is not this upload") from None
    return final


def ingest_gate_root(
    name: str,
    data: bytes,
    dest_dir: Path,
    *,
    max_bytes: int,
    energy_MeV: float | None = None,
    importer: Callable[..., Any] | None = None,
) -> Path:
    """Convert an uploaded GATE phase-space ROOT file to a track set and save it.

    ``importer(root_paths, out_path, energy_MeV=...)`` defaults to
    :func:`ppnn.io.gate.import_gate_phasespace`. Returns the saved ``.h5`` path.
    """
    check_upload(name, len(data), allowed_suffixes=_ROOT_SUFFIXES, max_bytes=max_bytes)
    if sniff_kind(data[:16]) != "root":
        raise UploadError(
            f"file {name!r}: expected a ROOT file (header {ROOT_SIGNATURE!r}), found {_describe_head(data)}"
        )
    if importer is None:
        importer = import_gate_phasespace
    dest_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=".upload-", dir=dest_dir) as tmpdir:
        root_path = Path(tmpdir) / "input.root"
        root_path.write_bytes(data)
        out_tmp = Path(tmpdir) / "out.h5"
        try:
            importer([root_path], out_tmp, energy_MeV=energy_MeV)
        except PPNNError as exc:
            raise TrackSetError(f"file {name!r}: {exc}") from None
        except (OSError, KeyError, ValueError, TypeError) as exc:
            raise TrackSetError(f"file {name!r}: not a readable GATE phase space ({type(exc).__name__}: {exc})") from None
        if not out_tmp.exists():
            raise TrackSetError(f"file {name!r}: the GATE import wrote no track set")
        return link_unique(out_tmp, dest_dir, "gate-" + safe_stem(name), ".h5")


def _check_safetensors(name: str, data: bytes) -> dict:
    """Parse a safetensors header (8-byte little-endian length + JSON) without torch."""
    if len(data) < 10:
        raise UploadError(f"file {name!r}: expected a safetensors file, found only {len(data)} bytes")
    (n,) = struct.unpack("<Q", data[:8])
    if n <= 0 or 8 + n > len(data):
        raise UploadError(f"file {name!r}: safetensors header length {n} does not fit the file ({len(data)} bytes)")
    try:
        header = json.loads(data[8 : 8 + n])
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise UploadError(f"file {name!r}: safetensors header is not JSON ({exc})") from None
    if not isinstance(header, dict) or not any(k != "__metadata__" for k in header):
        raise UploadError(f"file {name!r}: safetensors header lists no tensors")
    return header


def ingest_model(
    files: Sequence[tuple[str, bytes]],
    dest_dir: Path,
    *,
    max_bytes: int,
    validate: Callable[[Path], Any] | None = None,
) -> Path:
    """Save an uploaded PPNN model (``*.safetensors`` + ``meta.json``) as a new model folder.

    Parameters
    ----------
    files : sequence of (name, bytes)
        Exactly one ``.safetensors`` and one ``.json`` file.
    dest_dir : Path
        Model folder root (``data/models``).
    validate : callable, optional
        ``validate(model_dir)`` raising :class:`ModelError`
        (default: :func:`ppnn.nn.modelio.load_model`). Compatibility with a data set
        (energy, planes) is checked separately, see
        :func:`ppnn.app.discovery.model_compatibility`.

    Returns
    -------
    Path
        The new model folder (``model.safetensors`` + ``meta.json``).
    """
    weights = [(n, d) for n, d in files if n.lower().endswith(".safetensors")]
    metas = [(n, d) for n, d in files if n.lower().endswith(".json")]
    if len(weights) != 1 or len(metas) != 1 or len(files) != 2:
        raise UploadError(
            "model upload: expected exactly two files, one '*.safetensors' (weights) and one "
            f"'meta.json' (metadata); found {[n for n, _ in files]}"
        )
    (w_name, w_data), (m_name, m_data) = weights[0], metas[0]
    for n, d in (weights[0], metas[0]):
        check_upload(n, len(d), allowed_suffixes=(".safetensors", ".json"), max_bytes=max_bytes)
    _check_safetensors(w_name, w_data)
    try:
        meta = json.loads(m_data)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise UploadError(f"file {m_name!r}: expected JSON metadata, found invalid JSON ({exc})") from None
    if not isinstance(meta, dict):
        raise UploadError(f"file {m_name!r}: expected a JSON object, found {type(meta).__name__}")
    for field in ("energy_MeV", "z_mm"):
        if field not in meta:
            raise UploadError(f"file {m_name!r}: metadata field {field!r} is missing")
    if validate is None:
        validate = load_model
    stem = safe_stem(str(meta.get("name") or w_name), default="uploaded-model")
    dest_dir.mkdir(parents=True, exist_ok=True)
    for i in range(10_000):
        target = dest_dir / (stem if i == 0 else f"{stem}-{i}")
        if target.exists():
            continue
        try:
            # the complete, validated folder gets its name in one rename (ppnn.io.atomic.atomic_dir)
            with atomic_dir(target) as stage:
                (stage / "model.safetensors").write_bytes(w_data)
                (stage / "meta.json").write_bytes(m_data)
                try:
                    validate(stage)
                except PPNNError as exc:
                    raise ModelError(f"model {w_name!r}: {exc}") from None
                except (OSError, KeyError, ValueError, TypeError, RuntimeError) as exc:
                    raise ModelError(f"model {w_name!r}: could not be loaded ({type(exc).__name__}: {exc})") from None
        except FileExistsError:  # another session took the name meanwhile: the next one
            continue
        return target
    raise UploadError(f"model {w_name!r}: no free folder name in {dest_dir}")
