"""Static export of figures (PNG, SVG, PDF via kaleido + system chromium) and tables (CSV).

Names are consistent: ``<figure-id>.png|svg|pdf`` for the figure and
``<figure-id>.csv`` for its table (extra tables ``<figure-id>-<name>.csv``).
Files are written atomically (temporary file in the same folder, then
``os.replace``).  One kaleido server is started for many exports
(:func:`export_server`: the start-up is paid once, not per file); MathJax is off
(the figures use plain-text labels), so nothing is fetched from the network.
kaleido finds ``chromium`` on PATH or via ``BROWSER_PATH``; install it with
``apt-get install -y chromium``.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import shutil
import threading
import warnings
import zipfile
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd
import plotly.graph_objects as go

from ppnn.core.errors import PPNNError
from ppnn.io.atomic import atomic_write

__all__ = [
    "IMAGE_FORMATS",
    "FigureExport",
    "export_server",
    "figure_bytes",
    "export_figure",
    "export_all",
    "zip_files",
    "zip_bytes",
    "check_export_available",
]

IMAGE_FORMATS = ("png", "svg", "pdf")
_ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


@dataclass
class FigureExport:
    """A figure with its tables, to export under ``figure_id``.

    ``tables`` maps a suffix to a frame: ``""`` -> ``<id>.csv``, ``"summary"`` ->
    ``<id>-summary.csv``.
    """

    figure_id: str
    figure: go.Figure
    tables: dict[str, pd.DataFrame] = field(default_factory=dict)


def _check_id(figure_id: str) -> None:
    if not _ID_RE.match(figure_id):
        raise PPNNError(f"figure id {figure_id!r} must match {_ID_RE.pattern} (used as a file name)")


def check_export_available() -> str | None:
    """``None`` when static export can work here, else a message saying why not."""
    try:
        import kaleido  # noqa: F401
    except ImportError:
        return "kaleido is not installed (pip install kaleido)"
    if not (os.environ.get("BROWSER_PATH") or shutil.which("chromium") or shutil.which("chromium-browser")
            or shutil.which("google-chrome")):
        return "no chromium found (apt-get install -y chromium, or set BROWSER_PATH)"
    return None


#: open export_server blocks (the outermost starts and stops the one kaleido server)
_SERVER_DEPTH = 0
_SERVER_LOCK = threading.Lock()


@contextlib.contextmanager
def export_server() -> Iterator[None]:
    """Start one kaleido server (no MathJax) for the exports in the block, then stop it.

    Nested blocks share it: only the outermost starts and stops it (a long-lived block,
    such as the app's, keeps it running for every later export).
    """
    import kaleido

    global _SERVER_DEPTH
    msg = check_export_available()
    if msg:
        raise PPNNError(f"static export unavailable: {msg}")
    with _SERVER_LOCK:
        if _SERVER_DEPTH == 0:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                kaleido.start_sync_server(n=1, mathjax=False, silence_warnings=True)
        _SERVER_DEPTH += 1
    try:
        yield
    finally:
        with _SERVER_LOCK:
            _SERVER_DEPTH -= 1
            if _SERVER_DEPTH == 0:
                with contextlib.suppress(Exception):
                    kaleido.stop_sync_server(silence_warnings=True)


def figure_bytes(fig: go.Figure, fmt: str, *, scale: float = 2.0) -> bytes:
    """The figure as PNG/SVG/PDF bytes (``scale`` applies to PNG)."""
    if fmt not in IMAGE_FORMATS:
        raise PPNNError(f"format must be one of {IMAGE_FORMATS}, got {fmt!r}")
    with warnings.catch_warnings():
        # plotly passes kaleido options that a running server ignores: harmless
        warnings.filterwarnings("ignore", message="The kopts argument is ignored", category=UserWarning)
        return fig.to_image(format=fmt, scale=scale if fmt == "png" else 1.0)


def _atomic_write(path: Path, data: bytes) -> None:
    with atomic_write(path, "wb") as fh:
        fh.write(data)


def _table_name(figure_id: str, suffix: str) -> str:
    return f"{figure_id}.csv" if not suffix else f"{figure_id}-{suffix}.csv"


def export_figure(
    item: FigureExport,
    out_dir: str | os.PathLike,
    *,
    formats: Sequence[str] = IMAGE_FORMATS,
    scale: float = 2.0,
) -> list[Path]:
    """Write ``<id>.<fmt>`` for each format and ``<id>[-suffix].csv`` per table.

    Returns the written paths.  Call inside :func:`export_server` for speed.
    """
    _check_id(item.figure_id)
    out = Path(out_dir)
    written = []
    for suffix, df in item.tables.items():
        p = out / _table_name(item.figure_id, suffix)
        _atomic_write(p, df.to_csv(index=False).encode())
        written.append(p)
    for fmt in formats:
        p = out / f"{item.figure_id}.{fmt}"
        _atomic_write(p, figure_bytes(item.figure, fmt, scale=scale))
        written.append(p)
    return written


def export_all(items: Iterable[FigureExport], out_dir: str | os.PathLike, *,
               formats: Sequence[str] = IMAGE_FORMATS, scale: float = 2.0,
               zip_name: str | None = None) -> list[Path]:
    """Export several figures with one kaleido server; optionally zip them.

    When ``formats`` is empty only the CSV tables are written (no browser needed).
    """
    items = list(items)
    written: list[Path] = []
    ctx = export_server() if formats else contextlib.nullcontext()
    with ctx:
        for it in items:
            written.extend(export_figure(it, out_dir, formats=formats, scale=scale))
    if zip_name:
        written.append(zip_files(written, Path(out_dir) / zip_name))
    return written


def zip_files(paths: Iterable[str | os.PathLike], zip_path: str | os.PathLike) -> Path:
    """Zip ``paths`` (flat, by file name) into ``zip_path`` atomically."""
    zp = Path(zip_path)
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for p in paths:
            p = Path(p)
            zf.write(p, arcname=p.name)
    _atomic_write(zp, buf.getvalue())
    return zp


def zip_bytes(items: Iterable[FigureExport], *, formats: Sequence[str] = IMAGE_FORMATS, scale: float = 2.0,
              tables_only: bool = False) -> bytes:
    """An in-memory zip of several figures and their tables (for a download button)."""
    buf = io.BytesIO()
    items = list(items)
    ctx = export_server() if (formats and not tables_only) else contextlib.nullcontext()
    with ctx, zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for it in items:
            _check_id(it.figure_id)
            for suffix, df in it.tables.items():
                zf.writestr(_table_name(it.figure_id, suffix), df.to_csv(index=False))
            if not tables_only:
                for fmt in formats:
                    zf.writestr(f"{it.figure_id}.{fmt}", figure_bytes(it.figure, fmt, scale=scale))
    return buf.getvalue()

