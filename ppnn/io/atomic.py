"""Atomic writes: build a file or folder under a temporary name next to its target, then rename.

Every writer of the package goes through here, so a failure (an exception, a
full disk, a killed process) never leaves a half-written file under the final
name, and an existing file is replaced only once the new one is complete:

* :class:`PendingFile` - a temporary file in the target's directory that
  :meth:`~PendingFile.commit` flushes to disk (``fsync``), gives the target's
  permissions (those of the file it replaces, else ``0o666`` minus the umask)
  and renames onto the target (``os.replace``, atomic on POSIX); for writers
  that live longer than a ``with`` block (:class:`ppnn.io.trackset.TrackSetWriter`).
* :func:`atomic_path` - the same as a context manager yielding the temporary
  path (for libraries that open files by name: h5py, safetensors);
* :func:`atomic_write` - a context manager yielding an open file object;
  :func:`write_text_atomic`, :func:`write_json_atomic` - one-call forms;
* :func:`atomic_dir` - a temporary folder renamed onto the target folder
  (an existing folder is swapped out and removed only after the rename).

The temporary names start with ``.<target name>.`` and are removed on failure.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

__all__ = [
    "PendingFile",
    "atomic_path",
    "atomic_write",
    "write_text_atomic",
    "write_json_atomic",
    "atomic_dir",
]


def _default_mode(path: Path, default: int = 0o666) -> int:
    """Permissions for the final file: the replaced file's, else ``default`` minus the umask."""
    try:
        return path.stat().st_mode & 0o777
    except OSError:
        umask = os.umask(0)
        os.umask(umask)
        return default & ~umask


def _fsync_path(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(path: Path) -> None:
    """Make a rename in ``path`` durable (best effort: some file systems refuse directory fsync)."""
    try:
        _fsync_path(path)
    except OSError:
        pass


class PendingFile:
    """A temporary file next to ``path``; :meth:`commit` renames it onto ``path``.

    Parameters
    ----------
    path : path-like
        The final file.  Its folder is created if missing.
    suffix : str
        Suffix of the temporary name (``.<name>.<random><suffix>``).

    Raises
    ------
    OSError
        When the folder cannot be created or written.
    """

    def __init__(self, path: str | os.PathLike, *, suffix: str = ".tmp") -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=suffix, dir=self.path.parent)
        os.close(fd)
        self.tmp = Path(tmp)
        self.done = False

    def commit(self) -> Path:
        """fsync the temporary file, give it the final permissions, rename it onto ``path``."""
        if self.done:
            return self.path
        _fsync_path(self.tmp)
        os.chmod(self.tmp, _default_mode(self.path))  # mkstemp makes 0o600 files
        os.replace(self.tmp, self.path)
        _fsync_dir(self.path.parent)
        self.done = True
        return self.path

    def discard(self) -> None:
        """Remove the temporary file; ``path`` is left as it was."""
        self.done = True
        self.tmp.unlink(missing_ok=True)


@contextmanager
def atomic_path(path: str | os.PathLike, *, suffix: str = ".tmp") -> Iterator[Path]:
    """Yield a temporary path next to ``path``; renamed onto ``path`` when the block succeeds.

    The temporary file exists (empty) when the block starts; an exception in the
    block removes it and leaves ``path`` untouched.
    """
    pending = PendingFile(path, suffix=suffix)
    try:
        yield pending.tmp
        pending.commit()
    except BaseException:
        pending.discard()
        raise


@contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "w", *, encoding: str | None = "utf-8") -> Iterator[IO[Any]]:
    """Yield an open file (``mode`` ``"w"`` or ``"wb"``) whose content replaces ``path`` on success."""
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_write: mode must be 'w' or 'wb', got {mode!r}")
    with atomic_path(path) as tmp, open(tmp, mode, encoding=None if "b" in mode else encoding) as fh:
        yield fh


def write_text_atomic(path: str | os.PathLike, text: str, *, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically; returns ``Path(path)``."""
    with atomic_write(path, encoding=encoding) as fh:
        fh.write(text)
    return Path(path)


def write_json_atomic(path: str | os.PathLike, obj: Any, *, indent: int | None = 1, **dump_kw: Any) -> Path:
    """Write ``obj`` as JSON (and a final newline) to ``path`` atomically; returns ``Path(path)``.

    ``dump_kw`` goes to :func:`json.dump` (``allow_nan``, ``default``, ...).
    """
    with atomic_write(path) as fh:
        json.dump(obj, fh, indent=indent, **dump_kw)
        fh.write("\n")
    return Path(path)


@contextmanager
def atomic_dir(path: str | os.PathLike, *, replace: bool = False, mode: int = 0o755,
               file_mode: int = 0o644) -> Iterator[Path]:
    """Yield a temporary folder next to ``path``; renamed onto ``path`` when the block succeeds.

    Parameters
    ----------
    path : path-like
        The final folder.
    replace : bool
        Replace an existing ``path`` (moved aside, renamed over, then removed).
        Without it an existing ``path`` raises :class:`FileExistsError` at the end.
    mode, file_mode : int
        Permissions of the folder and of the files written into it (``mkdtemp``
        makes private folders; a model folder is shared data).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.tmp-", dir=path.parent))
    try:
        os.chmod(tmp, mode)
        yield tmp
        for f in tmp.iterdir():
            if f.is_file():
                os.chmod(f, file_mode)
                _fsync_path(f)
        if path.exists():
            if not replace:
                raise FileExistsError(f"{path} exists")
            backup = Path(tempfile.mkdtemp(prefix=f".{path.name}.old-", dir=path.parent))
            os.rmdir(backup)
            os.replace(path, backup)
            os.replace(tmp, path)
            shutil.rmtree(backup)
        else:
            os.replace(tmp, path)
        _fsync_dir(path.parent)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
