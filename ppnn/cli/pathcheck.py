"""Checks of the paths a command is given, run at the top of each command's ``run``.

Every check either returns the path (as :class:`pathlib.Path`) or raises
:class:`ppnn.core.errors.PPNNError` with one line that names the option, the
path and the problem; ``ppnn.cli.main`` prints it as ``ppnn <command>: error:
...`` and exits with status 2.  The checks only read (``stat``, ``open`` for
reading, ``os.access``): they create, truncate and rename nothing, so a command
that stops here leaves the disk exactly as it was.

* :func:`input_file` - an existing, readable regular file, optionally of a kind
  (``"hdf5"``, ``"trackset"``, ``"json"``, ``"root"``);
* :func:`input_dir` - an existing directory;
* :func:`model_dir` - a PPNN model directory (``meta.json`` and weights);
* :func:`output_file` - a file name that can be written atomically (its folder
  exists or can be created, is a folder, and is writable);
* :func:`output_dir` - a folder that exists or can be created;
* :func:`model_or_shipped` - the ``--model`` given, checked, or else the shipped
  model that fits the track set (:func:`ppnn.nn.shipped.select_shipped_model`),
  named in one line on stderr.

Readability is tested by opening the file and reading its first bytes, not by
``os.access``: a process running as root with ``CAP_DAC_OVERRIDE`` reads a
``chmod 000`` file, and one without it does not; only the attempt tells.
"""

from __future__ import annotations

import errno
import json
import os
import stat
import sys
from pathlib import Path

from ppnn.core.errors import PPNNError

__all__ = [
    "HDF5_SIGNATURE",
    "ROOT_SIGNATURE",
    "one_line",
    "input_file",
    "input_dir",
    "model_dir",
    "output_file",
    "output_dir",
    "model_or_shipped",
]

#: first 8 bytes of an HDF5 file without a user block (HDF5 File Format Specification, "Superblock")
HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"
#: first 4 bytes of a ROOT file (ROOT reference guide, "ROOT file format": the file header starts with "root")
ROOT_SIGNATURE = b"root"
#: a JSON input larger than this is not a coefficient or benchmark file (bytes)
_MAX_JSON_BYTES = 64 << 20
_KINDS = (None, "hdf5", "trackset", "json", "root")


def one_line(text: object) -> str:
    """``str(text)`` with every run of whitespace (newlines included) collapsed to one space."""
    return " ".join(str(text).split())


def _where(path: Path, option: str | None) -> str:
    return f"{option} {path}" if option else str(path)


def _stat(path: Path, option: str | None, what: str) -> os.stat_result | None:
    """``os.stat`` of ``path``; None when it does not exist; raises for a path through a file."""
    try:
        return path.stat()
    except FileNotFoundError:
        return None
    except NotADirectoryError:
        raise PPNNError(f"{_where(path, option)}: no such {what} "
                        f"({_file_ancestor(path)} is a file, not a directory)") from None
    except PermissionError:
        raise PPNNError(f"{_where(path, option)}: permission denied (a folder on the way is not searchable)") from None
    except OSError as exc:
        raise PPNNError(f"{_where(path, option)}: cannot stat: {one_line(exc.strerror or exc)}") from None


def _file_ancestor(path: Path) -> Path:
    """The first ancestor of ``path`` that exists and is not a directory (the one blocking it)."""
    for a in reversed(path.parents):
        if a.exists() and not a.is_dir():
            return a
    return path.parent


def _read_head(path: Path, option: str | None, n: int) -> bytes:
    try:
        with open(path, "rb") as fh:
            return fh.read(n)
    except PermissionError:
        raise PPNNError(f"{_where(path, option)}: permission denied (file not readable)") from None
    except OSError as exc:
        raise PPNNError(f"{_where(path, option)}: cannot read: {one_line(exc.strerror or exc)}") from None


def input_file(path: str | os.PathLike, *, option: str | None = None, kind: str | None = None) -> Path:
    """Check an input file: exists, is a regular file, is readable, and is of ``kind``.

    Parameters
    ----------
    path : the file
    option : the command-line option that gave it (``"--tracks"``), named in the message
    kind : None (any readable file), ``"hdf5"`` (HDF5 signature), ``"trackset"`` (a valid
        ``ppnn-trackset`` HDF5 file: structure, attributes, shapes and units, via
        :func:`ppnn.io.trackset.open_trackset`), ``"json"`` (parses as JSON) or
        ``"root"`` (ROOT signature)

    Returns
    -------
    Path

    Raises
    ------
    PPNNError
        One line naming the option, the path and the problem.
    """
    if kind not in _KINDS:
        raise ValueError(f"input_file: kind must be one of {_KINDS}, got {kind!r}")
    p = Path(path)
    where = _where(p, option)
    st = _stat(p, option, "file")
    if st is None:
        raise PPNNError(f"{where}: no such file")
    if stat.S_ISDIR(st.st_mode):
        raise PPNNError(f"{where}: is a directory, expected a file")
    if not stat.S_ISREG(st.st_mode):
        raise PPNNError(f"{where}: not a regular file")
    head = _read_head(p, option, 20)
    if kind in ("hdf5", "trackset"):
        if head[:8] != HDF5_SIGNATURE:
            raise PPNNError(f"{where}: not an HDF5 file (no HDF5 signature at byte 0)"
                            + (" - expected a ppnn track-set file" if kind == "trackset" else ""))
        if kind == "trackset":
            _check_trackset(p, where, option)
    elif kind == "root":
        if head[:4] != ROOT_SIGNATURE:
            raise PPNNError(f"{where}: not a ROOT file (does not start with 'root')")
        end = _root_end(head)
        if end is None or st.st_size < end:
            raise PPNNError(f"{where}: truncated ROOT file ({st.st_size} bytes, its header says "
                            f"{'at least 20' if end is None else end})")
    elif kind == "json":
        if st.st_size > _MAX_JSON_BYTES:
            raise PPNNError(f"{where}: {st.st_size} bytes is too large for a JSON input")
        try:
            json.loads(p.read_text(encoding="utf-8"))
        except UnicodeDecodeError:
            raise PPNNError(f"{where}: not a JSON file (not UTF-8 text)") from None
        except json.JSONDecodeError as exc:
            raise PPNNError(f"{where}: not valid JSON ({exc.msg} at line {exc.lineno} column {exc.colno})") from None
    return p


def _root_end(head: bytes) -> int | None:
    """fEND of a ROOT file header: the byte just past the last record (None: header too short).

    ROOT's TFile header (ROOT reference guide, class TFile, "Format of the file header"):
    bytes 0-3 "root", 4-7 fVersion, 8-11 fBEGIN, then fEND as a 4-byte big-endian
    integer, or 8 bytes when fVersion >= 1000000 (large files).
    """
    if len(head) < 16:
        return None
    version = int.from_bytes(head[4:8], "big")
    if version >= 1_000_000:
        return int.from_bytes(head[12:20], "big") if len(head) >= 20 else None
    return int.from_bytes(head[12:16], "big")


def _check_trackset(p: Path, where: str, option: str | None) -> None:
    # module-level import would load h5py for every command, --help included
    from ppnn.io.trackset import open_trackset

    try:
        with open_trackset(p):
            pass
    except PPNNError as exc:
        msg = one_line(exc)
        if "not a readable HDF5" in msg:  # h5py could not open it although the signature is there
            raise PPNNError(f"{where}: truncated or corrupt HDF5 file (h5py cannot open it)") from None
        raise PPNNError(f"{option} {msg}" if option and msg.startswith(str(p)) else
                        msg if msg.startswith(str(p)) else f"{where}: {msg}") from None
    except OSError as exc:  # h5py errors are OSError subclasses
        raise PPNNError(f"{where}: truncated or corrupt HDF5 file ({one_line(exc)})") from None


def input_dir(path: str | os.PathLike, *, option: str | None = None, missing_ok: bool = False) -> Path:
    """Check that ``path`` is an existing, readable directory; returns it as a Path.

    With ``missing_ok`` a path that does not exist passes (for optional inputs such as
    the report's model folder, whose absence only skips figures); a file, or a path
    through a file, is still refused.
    """
    p = Path(path)
    where = _where(p, option)
    st = _stat(p, option, "directory")
    if st is None:
        if missing_ok:
            return p
        raise PPNNError(f"{where}: no such directory")
    if not stat.S_ISDIR(st.st_mode):
        raise PPNNError(f"{where}: is a file, expected a directory")
    try:
        os.listdir(p)
    except PermissionError:
        raise PPNNError(f"{where}: permission denied (directory not readable)") from None
    return p


def model_dir(path: str | os.PathLike, *, option: str | None = "--model") -> Path:
    """Check a PPNN model directory: a directory whose ``meta.json`` is valid and whose weights exist.

    The weights themselves (hash, tensors, geometry) are checked when the model is
    loaded (:func:`ppnn.nn.modelio.load_model`), which needs torch.
    """
    # modelio is light (numpy, json); imported here so that --help does not load ppnn.nn
    from ppnn.nn.modelio import LEGACY_WEIGHTS_FILE, META_FILE, WEIGHTS_FILE, read_meta

    p = input_dir(path, option=option)
    where = _where(p, option)
    if not (p / META_FILE).is_file():
        raise PPNNError(f"{where}: not a PPNN model directory ({META_FILE} is missing)")
    input_file(p / META_FILE, option=option, kind="json")
    try:
        read_meta(p)
    except PPNNError as exc:
        raise PPNNError(f"{where}: {one_line(exc)}") from None
    weights = p / WEIGHTS_FILE
    if not weights.is_file() and not (p / LEGACY_WEIGHTS_FILE).is_file():
        raise PPNNError(f"{where}: not a usable PPNN model directory ({WEIGHTS_FILE} is missing)")
    if weights.is_file():
        _read_head(weights, option, 8)
    return p


def _writable_folder(folder: Path, target: Path, option: str | None) -> None:
    """The nearest existing ancestor of ``folder`` (itself included) must be a writable directory."""
    where = _where(target, option)
    a = folder
    while True:
        try:
            st = a.stat()
            break
        except FileNotFoundError:
            if a.parent == a:
                raise PPNNError(f"{where}: no existing folder on the path") from None
            a = a.parent
        except NotADirectoryError:
            raise PPNNError(f"{where}: {_file_ancestor(a)} is a file, not a directory") from None
        except PermissionError:
            raise PPNNError(f"{where}: permission denied (a folder on the way is not searchable)") from None
    if not stat.S_ISDIR(st.st_mode):
        raise PPNNError(f"{where}: {a} is a file, not a directory")
    if not os.access(a, os.W_OK | os.X_OK, effective_ids=os.access in os.supports_effective_ids):
        raise PPNNError(f"{where}: cannot write in {a} (permission denied or read-only)")


def output_file(path: str | os.PathLike, *, option: str | None = None) -> Path:
    """Check an output file name before any work: not a directory, its folder writable.

    The folder may not exist yet (the command creates it); its nearest existing
    ancestor must be a writable directory.  An existing file is allowed: commands
    replace it atomically (temporary file, then rename) only on success.
    """
    p = Path(path)
    where = _where(p, option)
    st = _stat_out(p, option)
    if st is not None and stat.S_ISDIR(st.st_mode):
        raise PPNNError(f"{where}: is a directory, expected a file name")
    if st is not None and not stat.S_ISREG(st.st_mode):
        raise PPNNError(f"{where}: exists and is not a regular file")
    _writable_folder(p.parent, p, option)
    return p


def output_dir(path: str | os.PathLike, *, option: str | None = None) -> Path:
    """Check an output folder: an existing directory, or creatable (nearest ancestor writable)."""
    p = Path(path)
    where = _where(p, option)
    st = _stat_out(p, option)
    if st is not None and not stat.S_ISDIR(st.st_mode):
        raise PPNNError(f"{where}: is a file, expected a directory")
    _writable_folder(p, p, option)
    return p


def _stat_out(p: Path, option: str | None) -> os.stat_result | None:
    try:
        return p.stat()
    except FileNotFoundError:
        return None
    except OSError as exc:
        if exc.errno == errno.ENOTDIR:
            raise PPNNError(f"{_where(p, option)}: {_file_ancestor(p)} is a file, not a directory") from None
        if exc.errno == errno.EACCES:
            raise PPNNError(f"{_where(p, option)}: permission denied (a folder on the way is not searchable)") from None
        raise PPNNError(f"{_where(p, option)}: cannot stat: {one_line(exc.strerror or exc)}") from None


def model_or_shipped(model: str | os.PathLike | None, tracks: str | os.PathLike, *, command: str,
                     option: str = "--model", arch: str = "ppnn") -> Path:
    """``model`` checked by :func:`model_dir`, or the shipped model that fits ``tracks``.

    Without ``model``, the track set's metadata (energy, plane depths, phantom,
    physics) goes to :func:`ppnn.nn.shipped.select_shipped_model`, and the choice is
    printed as one line on stderr (``ppnn <command>: using shipped model ...``).
    ``tracks`` must already have been checked by :func:`input_file`.  ``arch`` is the
    model family (``"ppnn"``; ``"ppnn-plus"`` for ``--method ppnn-plus``).

    Raises
    ------
    PPNNError
        The given directory is not a model, or no shipped model fits (the
        :class:`ppnn.core.errors.ModelError` names what did not match).
    """
    if model is not None:
        return model_dir(model, option=option)
    # ppnn.io / ppnn.nn load h5py; imported here so that --help stays light
    from ppnn.io.trackset import open_trackset
    from ppnn.nn.shipped import describe_shipped_model, select_shipped_model

    with open_trackset(tracks) as r:
        z, meta = r.z_mm, r.meta
    scanner = (getattr(meta, "extra", None) or {}).get("scanner")  # None: the ideal scanner
    chosen = select_shipped_model(energy_MeV=meta.energy_MeV, z_mm=z, phantom=meta.phantom,
                                  physics=meta.physics, arch=arch, scanner=scanner)
    print(f"ppnn {command}: using shipped model "
          f"{describe_shipped_model(chosen, phantom=meta.phantom, scanner=scanner)}", file=sys.stderr)
    return chosen
