"""The Imaging page's CT volume (no Streamlit): a small RTK volume of a voxel phantom along each chosen
estimator's paths, its three orthogonal slices through a cursor, and its MetaImage file.

Thin layer over :func:`ppnn.imaging.volume.make_volume_multi` (the function behind ``ppnn ct --volume``:
one simulated scan binned along every method, RTK FDK on a parallel or a cone beam) and
:mod:`ppnn.analysis.volume_figures`; :mod:`ppnn.app.cached` keeps the results in the imaging store
keyed on the widget values, and ``pages/12_Imaging.py`` only draws.
"""

from __future__ import annotations

import dataclasses
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ppnn.analysis import volume_figures as vf
from ppnn.analysis.figure_views import FigureView
from ppnn.analysis.style import method_label
from ppnn.app.imaging_view import HULL_BY_MODE, IMAGING_LABELS, IMAGING_METHODS, ct_config, usable_methods
from ppnn.core.errors import PPNNError
from ppnn.imaging.volume import BINNINGS, CTVolume, VolumeConfig, centred_rows_mm, make_volume_multi, write_volume_mha

__all__ = [
    "VOLUME_VOXEL_MM",
    "VOLUME_PROTONS",
    "VOLUME_ANGLES",
    "VOLUME_SLICES",
    "VOLUME_BEAMS",
    "VOLUME_BINNINGS",
    "VOLUME_SOURCE_DISTANCE_MM",
    "TRUTH",
    "volume_config",
    "run_volume",
    "volume_axes",
    "cursor_sliders",
    "cursor_of",
    "slices_views",
    "export_images",
    "export_label",
    "mha_bytes",
    "volume_caption",
]

#: voxel edge of the page's volumes, mm (x, y and z): 41 x n x 41 voxels over the +-80 mm field
VOLUME_VOXEL_MM = 4.0
#: (min, max, step) of the page's sliders: protons over all angles and slices, angles over 360 degrees,
#: slices (rows in y); each slider's default is the page's (``ppnn.app.state``)
VOLUME_PROTONS: tuple[int, int, int] = (1_000, 2_000_000, 1_000)
VOLUME_ANGLES: tuple[int, int, int] = (2, 180, 1)
VOLUME_SLICES: tuple[int, int, int] = (1, 32, 1)
#: the page's beams: parallel, or a cone from a point source :data:`VOLUME_SOURCE_DISTANCE_MM` upstream
VOLUME_BEAMS: tuple[str, ...] = ("parallel", "cone")
#: the page's binnings (:data:`ppnn.imaging.volume.BINNINGS`): at the axis plane, or at every depth plane
VOLUME_BINNINGS: tuple[str, ...] = BINNINGS
#: the cone's source distance from the rotation axis, mm: RTKConsortium/PCT's default scanner
#: (``gate/protonct.py``: focus at -1000 mm)
VOLUME_SOURCE_DISTANCE_MM = 1000.0
#: name of the true RSP map among the images shown and exported
TRUTH = "truth"
#: SART passes of the page's volumes (the CLI's default is 8; the page shows the FDK)
_SART_ITERATIONS = 2

Result = dict[str, Any]


def volume_config(phantom: str, protons: int, angles: int, slices: int, seed: int, *, beam: str = "parallel",
                  binning: str = "axis", hull: str = "none") -> VolumeConfig:
    """The page's volume: the page's CT (:func:`ppnn.app.imaging_view.ct_config`: its field, energy and
    ``hull``, none or known) with :data:`VOLUME_VOXEL_MM` voxels, ``slices`` rows centred on the phantom,
    ``angles`` projections over 360 degrees, ``protons`` over all of them, a ``beam`` of
    :data:`VOLUME_BEAMS` and a ``binning`` of :data:`VOLUME_BINNINGS` (a value outside the sliders'
    ranges, an unknown beam or a hull the volume cannot take -> :class:`PPNNError`)."""
    if beam not in VOLUME_BEAMS:
        raise PPNNError(f"CT volume beam: expected one of {', '.join(VOLUME_BEAMS)}, found {beam!r}")
    for name, value, (lo, hi, _step) in (("protons", protons, VOLUME_PROTONS), ("angles", angles, VOLUME_ANGLES),
                                         ("slices", slices, VOLUME_SLICES)):
        if not lo <= int(value) <= hi:
            raise PPNNError(f"CT volume {name}: expected {lo} to {hi}, found {value}")
    if hull not in HULL_BY_MODE["volume"]:
        raise PPNNError(f"CT volume hull: expected one of {', '.join(HULL_BY_MODE['volume'])}, found {hull!r}")
    ct = dataclasses.replace(ct_config(phantom, protons, angles, seed, hull=hull), pixel_mm=VOLUME_VOXEL_MM,
                             sart_iterations=_SART_ITERATIONS)
    return VolumeConfig(ct, y_range_mm=centred_rows_mm(ct.phantom, VOLUME_VOXEL_MM, int(slices)), binning=binning,
                        source_distance_mm=VOLUME_SOURCE_DISTANCE_MM if beam == "cone" else None)


def run_volume(phantom: str, methods: Sequence[str], protons: int, angles: int, slices: int, seed: int,
               progress: Callable[[int, int], None] | None = None, *, beam: str = "parallel",
               binning: str = "axis", hull: str = "none") -> Result:
    """One simulated scan reconstructed along each of ``methods`` that works for it: ``{"phantom", "hull",
    "volumes": method -> CTVolume, "left_out": method -> why}`` (:func:`ppnn.imaging.volume.make_volume_multi`;
    ``beam``, ``binning``, ``hull``: :func:`volume_config`; left out as the slice's page does:
    :func:`ppnn.app.imaging_view.usable_methods`).  No method, or none that works -> :class:`PPNNError`."""
    methods = [m for m in IMAGING_METHODS if m in methods]
    if not methods:
        raise PPNNError("pick at least one path estimator")
    cfg = volume_config(phantom, protons, angles, slices, seed, beam=beam, binning=binning, hull=hull)
    paths, run, left_out = usable_methods(cfg.ct, methods)  # the path models built once, for the scan too
    return {"phantom": phantom, "hull": hull,
            "volumes": make_volume_multi(cfg, run, progress=progress or False, paths=paths), "left_out": left_out}


def _first(result: Result) -> CTVolume:
    return next(iter(result["volumes"].values()))


def volume_axes(result: Result) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Voxel centres (x, y, z), mm, of the result's volumes (all on one grid)."""
    v = _first(result)
    return v.x_centres_mm, v.y_centres_mm, v.z_centres_mm


def cursor_sliders(result: Result) -> list[tuple[str, float, float, float, float]]:
    """Per axis x, y, z: (axis, first centre, last centre, voxel edge, middle centre), mm: the cursor's sliders."""
    d = float(_first(result).pixel_mm)
    return [(a, float(c[0]), float(c[-1]), d, float(c[c.size // 2])) for a, c in zip("xyz", volume_axes(result))]


def cursor_of(result: Result, at_mm: tuple[float, float, float]) -> tuple[int, int, int]:
    """Voxel index (ix, iy, iz) nearest the position ``at_mm`` = (x, y, z), mm."""
    return tuple(vf.cursor_index(c, a) for c, a in zip(volume_axes(result), at_mm))  # type: ignore[return-value]


def slices_views(result: Result, cursor: tuple[int, int, int]) -> dict[str, FigureView]:
    """``{"slices", "error"}``: the truth and each method's FDK volume through ``cursor`` (one colour
    range per volume), and each method minus the truth (a symmetric range per method)."""
    vols = result["volumes"]
    truth = _first(result).rsp_true
    x, y, z = volume_axes(result)
    d = _first(result).pixel_mm
    shown = {TRUTH: truth, **{m: v.rsp for m, v in vols.items()}}
    diff = {m: v.rsp - truth for m, v in vols.items()}
    name = result["phantom"]
    return {
        "slices": FigureView(vf.volume_slices_figure(shown, x, y, z, cursor, voxel_mm=d,
                                                     title=f"{name}: CT volume (RSP, RTK FDK)"),
                             vf.volume_slices_table(shown, x, y, z, cursor)),
        "error": FigureView(vf.volume_slices_figure(diff, x, y, z, cursor, voxel_mm=d, symmetric=True,
                                                    colorbar_title="Δ RSP", title=f"{name}: volume minus the truth"),
                            vf.volume_slices_table(diff, x, y, z, cursor)),
    }  # fmt: skip


def export_images(result: Result) -> list[str]:
    """What :func:`mha_bytes` writes: each method's FDK volume, its SART (``<method>-sart``), the truth."""
    return [*result["volumes"], *(f"{m}-sart" for m in result["volumes"]), TRUTH]


def export_label(image: str) -> str:
    """Display name of an image of :func:`export_images` (``MLP``, ``MLP (SART)``, ``truth``)."""
    if image.endswith("-sart"):
        return f"{IMAGING_LABELS.get(image.removesuffix('-sart'), image)} (SART)"
    return IMAGING_LABELS.get(image, image)


def mha_bytes(result: Result, image: str) -> bytes:
    """One volume of :func:`export_images` as the CLI writes it (``ppnn ct --volume --mha``:
    :func:`ppnn.imaging.volume.write_volume_mha`, spacing the voxel edge, origin the first voxel's centre
    (x, y, z), mm); an unknown image -> :class:`PPNNError`."""
    if image not in export_images(result):
        raise PPNNError(f"export: no volume {image!r} (one of {', '.join(export_images(result))})")
    if image == TRUTH:
        vol, which = _first(result), "rsp_true"
    elif image.endswith("-sart"):
        vol, which = result["volumes"][image.removesuffix("-sart")], "rsp_sart"
    else:
        vol, which = result["volumes"][image], "rsp"
    with tempfile.TemporaryDirectory() as d:
        path = write_volume_mha(Path(d) / "volume.mha", vol, which)
        return path.read_bytes()


def volume_caption(result: Result) -> str:
    """One line: voxels, beam, binning, hull (and the protons that missed it), angles, protons kept per
    method, times."""
    v = _first(result)
    nz, ny, nx = v.rsp.shape
    cfg = v.meta["config"]
    ct = cfg["ct"]
    dist = cfg.get("source_distance_mm")
    beam = "parallel beam" if dist is None else f"cone beam (source {dist:g} mm from the axis)"
    kept = ", ".join(f"{method_label(m)} {w.meta['protons_kept']:,}" for m, w in result["volumes"].items())
    hull = ct.get("hull", "none")
    if hull != "none":
        hull = f"{hull} ({v.meta.get('protons_missing_hull', 0):,} protons missed it)"
    return (f"{nx} x {ny} x {nz} voxels of {v.pixel_mm:g} mm, {beam}, binning {cfg.get('binning', 'axis')}, "
            f"hull {hull}, {ct['n_angles']} angles, "
            f"{v.meta['protons_simulated']:,} protons simulated ({v.meta['protons_exited']:,} exited; kept: {kept}), "
            f"seed {v.meta['seed']}, {v.meta['wall_time_s']:.1f} s")
