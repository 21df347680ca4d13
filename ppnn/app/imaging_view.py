"""The Imaging page's computations and figures (no Streamlit): radiographs and CT slices of the
voxel phantoms along each estimator's paths, their figures, tables and file exports.

Thin layer over :mod:`ppnn.imaging` (simulation, binning, reconstruction, figures of merit) and
:mod:`ppnn.analysis.imaging_figures` (plotly figures); :mod:`ppnn.app.cached` wraps these functions in
bounded caches keyed on the widget values, and ``pages/12_Imaging.py`` only draws.
"""

from __future__ import annotations

import tempfile
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ppnn.analysis import imaging_figures as ai
from ppnn.analysis.figure_views import FigureView
from ppnn.core.errors import PPNNError
from ppnn.imaging.ct import CTConfig, make_ct_multi, write_ct
from ppnn.imaging.fom import ct_radial_esf, radiograph_edge_esf, write_mha
from ppnn.imaging.path_models import TRUE_PATH
from ppnn.imaging.radiograph import Radiograph, RadiographConfig, make_radiograph_multi, write_radiograph
from ppnn.reco.registry import ESTIMATORS
from ppnn.sim.voxel_phantom import Box, Cylinder, VoxelPhantom, load_phantom

__all__ = [
    "PHANTOMS",
    "PHANTOMS_BY_MODE",
    "MODES",
    "MODE_LABELS",
    "IMAGING_METHODS",
    "IMAGING_LABELS",
    "EXPORT_FORMATS",
    "radiograph_config",
    "ct_config",
    "run_imaging",
    "image_axes",
    "images_view",
    "profile_view",
    "mtf_view",
    "rsp_view",
    "export_bytes",
]

#: the page's modes: a radiograph, a CT slice (both here) and a CT volume (:mod:`ppnn.app.volume_view`)
MODES: tuple[str, ...] = ("radiograph", "ct", "volume")
MODE_LABELS: dict[str, str] = {"radiograph": "radiograph", "ct": "CT slice", "volume": "CT volume"}
#: phantoms offered per mode (ppnn/sim/phantoms/*.toml), the mode's own phantoms first: the bar
#: patterns are radiograph objects, the sensitometry and rod phantoms CT objects
PHANTOMS_BY_MODE: dict[str, tuple[str, ...]] = {
    "radiograph": ("resolution_d100", "resolution_d50", "resolution_d150", "ctp404", "ctp404-air", "spiral-rods"),
    "ct": ("ctp404", "ctp404-air", "spiral-rods", "resolution_d50", "resolution_d100", "resolution_d150"),
}
PHANTOMS_BY_MODE["volume"] = PHANTOMS_BY_MODE["ct"]
#: every phantom the page offers
PHANTOMS: tuple[str, ...] = tuple(dict.fromkeys(p for ps in PHANTOMS_BY_MODE.values() for p in ps))
#: methods offered: the registry's SLP, CSP, MLP, PPNN and the Monte Carlo path
IMAGING_METHODS: tuple[str, ...] = tuple(m for m in ("slp", "csp", "mlp", "ppnn") if m in ESTIMATORS) + (TRUE_PATH,)
IMAGING_LABELS: dict[str, str] = {"slp": "SLP", "csp": "CSP", "mlp": "MLP", "ppnn": "PPNN", TRUE_PATH: "true path"}
EXPORT_FORMATS: tuple[str, ...] = ("h5", "mha")

#: CT pixel (detector bin and image pixel) of the page, mm (the CLI default)
CT_PIXEL_MM = 1.0
#: insert whose radial edge gives the CT MTF (the bone insert of docs/imaging.md)
CT_MTF_MATERIAL = "G4_BONE_CORTICAL_ICRP"

Result = dict[str, Any]


def radiograph_config(phantom: str, depth_mm: float, protons: int, seed: int) -> RadiographConfig:
    """The page's radiograph: 0.5 mm pixels over the phantom's features, the field 10 mm high (y)."""
    ph = load_phantom(phantom)
    field_x = (-40.0, 70.0) if phantom.startswith("resolution") else tuple(float(v) for v in ph.x_range_mm)
    return RadiographConfig(ph, depth_mm=float(depth_mm), n_protons=int(protons), seed=int(seed),
                            field_x_mm=field_x, field_y_mm=(-5.0, 5.0))


def ct_config(phantom: str, protons: int, angles: int, seed: int) -> CTConfig:
    """The page's CT: ``angles`` projections over 360 degrees, :data:`CT_PIXEL_MM` pixels."""
    return CTConfig(load_phantom(phantom), n_protons=int(protons), n_angles=int(angles), seed=int(seed),
                    pixel_mm=CT_PIXEL_MM)


def run_imaging(mode: str, phantom: str, methods: Sequence[str], protons: int, depth_mm: float, angles: int,
                seed: int, progress: Callable[[int, int], None] | None = None) -> Result:
    """One simulation binned along each of ``methods``: ``{"mode", "phantom", "images": method -> result}``.

    Radiograph: :func:`ppnn.imaging.radiograph.make_radiograph_multi`; CT:
    :func:`ppnn.imaging.ct.make_ct_multi` (a volume: :func:`ppnn.app.volume_view.run_volume`).  Unknown
    mode, phantom or method -> :class:`PPNNError`.
    """
    if mode not in ("radiograph", "ct"):
        raise PPNNError(f"imaging mode: expected radiograph or ct (a volume: volume_view.run_volume), found {mode!r}")
    methods = [m for m in IMAGING_METHODS if m in methods]
    if not methods:
        raise PPNNError("pick at least one path estimator")
    if mode == "radiograph":
        cfg = radiograph_config(phantom, depth_mm, protons, seed)
        images: Mapping[str, Any] = make_radiograph_multi(cfg, methods, progress=progress or False)
    else:
        cfg = ct_config(phantom, protons, angles, seed)
        images = make_ct_multi(cfg, methods, progress=progress or False)
    return {"mode": mode, "phantom": phantom, "images": dict(images)}


def image_axes(result: Result) -> tuple[np.ndarray, np.ndarray, str, str]:
    """(columns (nx,), rows (ny,), row-axis name, value label) of the result's images (pixel centres, mm)."""
    first = next(iter(result["images"].values()))
    if isinstance(first, Radiograph):
        xe, ye = first.x_edges_mm, first.y_edges_mm
        return 0.5 * (xe[1:] + xe[:-1]), 0.5 * (ye[1:] + ye[:-1]), "y", "WEPL (mm)"
    return first.x_centres_mm, first.z_centres_mm, "z", "RSP"


def _images(result: Result) -> tuple[dict[str, np.ndarray], np.ndarray]:
    imgs = result["images"]
    if result["mode"] == "radiograph":
        return {m: r.wepl_mm for m, r in imgs.items()}, next(iter(imgs.values())).wepl_true_mm
    return {m: c.rsp for m, c in imgs.items()}, next(iter(imgs.values())).rsp_true


def _tidy(images: Mapping[str, np.ndarray], cols: np.ndarray, rows: np.ndarray, row_name: str) -> pd.DataFrame:
    rr, cc = np.meshgrid(rows, cols, indexing="ij")
    return pd.concat([pd.DataFrame({"method": k, "x_mm": cc.ravel(), f"{row_name}_mm": rr.ravel(),
                                    "value": np.asarray(v, dtype=float).ravel()}) for k, v in images.items()],
                     ignore_index=True)


def images_view(result: Result, *, difference: bool = False) -> FigureView:
    """The images side by side on one colour scale (truth first), or image - truth."""
    images, truth = _images(result)
    cols, rows, row_name, label = image_axes(result)
    what = "CT slice (RSP)" if result["mode"] == "ct" else "radiograph (WEPL)"
    title = (f"{result['phantom']}: {what} minus the truth" if difference else f"{result['phantom']}: {what}")
    fig = ai.images_figure(images, cols, rows, truth=truth, difference=difference, title=title,
                           colorbar_title=("Δ " if difference else "") + label)
    fig.update_yaxes(title_text=f"{row_name} (mm)", row=1, col=1)
    shown = {k: v - truth for k, v in images.items()} if difference else {"truth": truth, **images}
    return FigureView(fig, _tidy(shown, cols, rows, row_name))


def profile_view(result: Result, at_mm: float) -> FigureView:
    """Values along the image row at ``at_mm`` (y for radiographs, z for CT), truth included."""
    images, truth = _images(result)
    cols, rows, row_name, label = image_axes(result)
    df = ai.profile_table({"truth": truth, **images}, cols, rows, axis="x", at_mm=float(at_mm))
    i = int(np.argmin(np.abs(rows - float(at_mm))))
    fig = ai.profile_figure(df, value_label=label, title=f"Profile along x at {row_name} = {rows[i]:.2f} mm")
    return FigureView(fig, df)


def _edge_x_mm(phantom: VoxelPhantom) -> float | None:
    """x of the straight edge of a resolution phantom (the right face of its box labelled ``edge``)."""
    for p in phantom.labelled("edge"):
        if isinstance(p, Box):
            return float(p.center_mm[0] + 0.5 * p.size_mm[0])
    return None


def mtf_view(result: Result) -> FigureView:
    """The edge MTF per method with notes (MTF10, methods left out), or figure and table None and
    the note saying why (the phantom has no edge, too few protons at it).

    Radiograph: the fine x profile across the Al edge; CT: the radial edge of the cortical-bone insert.
    A method whose edge is too noisy or empty is left out and named in the notes.
    """
    imgs = result["images"]
    first = next(iter(imgs.values()))
    esfs, notes = {}, []
    if isinstance(first, Radiograph):
        ph = load_phantom(result["phantom"])
        edge = _edge_x_mm(ph)
        if edge is None:
            return FigureView(None, None, note=f"{result['phantom']} has no straight edge: no radiograph MTF")
        for m, r in imgs.items():
            esfs[m] = radiograph_edge_esf(r.profile_x_mm, r.profile_wepl_mm, edge, 8.0)
        where = f"Al edge at x = {edge:g} mm"
    else:
        ph = load_phantom(result["phantom"])
        ins = next((p for p in ph.labelled("insert:") if isinstance(p, Cylinder) and p.material == CT_MTF_MATERIAL),
                   None)
        if ins is None:
            return FigureView(None, None, note=f"{result['phantom']} has no cortical-bone insert: no CT MTF")
        for m, c in imgs.items():
            esfs[m] = ct_radial_esf(c.rsp, c.x_centres_mm, c.z_centres_mm, (ins.center_mm[0], ins.center_mm[2]),
                                    r_max_mm=2 * ins.radius_mm, bin_mm=0.1)
        where = "radial edge of the cortical-bone insert"
    ok = {}
    for m, (x, e) in esfs.items():
        if np.isfinite(e).sum() >= 8:
            ok[m] = (x, e)
        else:
            notes.append(f"{IMAGING_LABELS.get(m, m)}: too few protons at the edge for an MTF")
    if not ok:
        return FigureView(None, None, note="; ".join(notes) or "no MTF")
    df, m10 = ai.mtf_table(ok)
    fig = ai.mtf_figure(df, m10, title=f"MTF ({where})")
    notes.append("MTF10: " + ", ".join(f"{IMAGING_LABELS.get(k, k)} {v:.2f} lp/cm" for k, v in m10.items()))
    return FigureView(fig, df, note="; ".join(notes))


def rsp_view(result: Result) -> FigureView:
    """The RSP per insert and method (CT of a phantom with inserts); figure and table None otherwise."""
    if result["mode"] != "ct":
        return FigureView(None, None)
    ph = load_phantom(result["phantom"])
    if not ph.labelled("insert:"):
        return FigureView(None, None)
    slices = {m: (c.rsp, c.rsp_true, c.x_centres_mm, c.z_centres_mm) for m, c in result["images"].items()}
    df = ai.rsp_table(slices, ph)
    return FigureView(ai.rsp_figure(df, title="RSP error per insert (ROI: 60 % of the insert radius)"), df)


def export_bytes(result: Result, method: str, fmt: str) -> bytes:
    """One method's image as the library writes it: HDF5 (``write_radiograph`` / ``write_ct``) or
    MetaImage ``.mha`` (``write_mha``: the WEPL or RSP image with its pixel size and origin)."""
    if fmt not in EXPORT_FORMATS:
        raise PPNNError(f"export format: expected one of {EXPORT_FORMATS}, found {fmt!r}")
    item = result["images"].get(method)
    if item is None:
        raise PPNNError(f"export: no image of method {method!r}")
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / f"image.{fmt}"
        if fmt == "h5":
            (write_radiograph if isinstance(item, Radiograph) else write_ct)(path, item)
        elif isinstance(item, Radiograph):
            xe, ye = item.x_edges_mm, item.y_edges_mm
            write_mha(path, item.wepl_mm, (item.pixel_mm, item.pixel_mm),
                      (0.5 * (ye[0] + ye[1]), 0.5 * (xe[0] + xe[1])))
        else:  # a CTSlice
            write_mha(path, item.rsp, (item.pixel_mm, item.pixel_mm),
                      (float(item.z_centres_mm[0]), float(item.x_centres_mm[0])))
        return path.read_bytes()
