"""The Imaging page's computations and figures (no Streamlit): radiographs and CT slices of the
voxel phantoms along each estimator's paths, their figures, tables and file exports.

Thin layer over :mod:`ppnn.imaging` (simulation, binning, reconstruction, figures of merit) and
:mod:`ppnn.analysis.imaging_figures` (plotly figures); :mod:`ppnn.app.cached` wraps these functions in
bounded caches keyed on the widget values, and ``pages/12_Imaging.py`` only draws.
"""

from __future__ import annotations

import tempfile
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ppnn.analysis import imaging_figures as ai
from ppnn.analysis.figure_views import FigureView
from ppnn.core.errors import PPNNError
from ppnn.imaging.ct import CTConfig, make_ct_multi, write_ct
from ppnn.imaging.fom import ct_radial_esf, radiograph_edge_esf, write_mha
from ppnn.imaging.hull import HULL_METHODS, HULL_MODES, Hull
from ppnn.imaging.path_models import TRUE_PATH, PathModel, path_model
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
    "HULL_BY_MODE",
    "PHANTOM_ENERGY_MeV",
    "CT_FIELD_HALF_MM",
    "uploaded_label",
    "uploaded_phantoms",
    "phantom_slug",
    "method_paths",
    "usable_methods",
    "hull_outline",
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
    "radiograph": ("resolution_d100", "resolution_d50", "resolution_d150", "ctp404", "ctp404-air", "spiral-rods",
                   "forbild-head"),
    "ct": ("ctp404", "ctp404-air", "spiral-rods", "forbild-head", "resolution_d50", "resolution_d100",
           "resolution_d150"),
}
#: a volume: the 3-D phantoms first (the CTP404 module's height in air), then the slices' (invariant in y)
PHANTOMS_BY_MODE["volume"] = ("ctp404-3d", "spiral-rods-3d", "forbild-head-3d", *PHANTOMS_BY_MODE["ct"])
#: every phantom the page offers
PHANTOMS: tuple[str, ...] = tuple(dict.fromkeys(p for ps in PHANTOMS_BY_MODE.values() for p in ps))
#: methods offered: the registry's SLP, CSP, MLP, PPNN and the Monte Carlo path
IMAGING_METHODS: tuple[str, ...] = tuple(m for m in ("slp", "csp", "mlp", "ppnn", "ppnn-plus") if m in ESTIMATORS) + (
    TRUE_PATH,)
IMAGING_LABELS: dict[str, str] = {"slp": "SLP", "csp": "CSP", "mlp": "MLP", "ppnn": "PPNN", "ppnn-plus": "PPNN+",
                                  TRUE_PATH: "true path"}
EXPORT_FORMATS: tuple[str, ...] = ("h5", "mha")
#: the object's hull offered per mode (:mod:`ppnn.imaging.hull`): carving needs a CT slice's projections (a
#: volume takes the known hull, extruded along y: :mod:`ppnn.imaging.volume`)
HULL_BY_MODE: dict[str, tuple[str, ...]] = {"radiograph": ("none", "known"), "ct": HULL_MODES,
                                            "volume": ("none", "known")}
#: beam energy per phantom, MeV (default 200): 200 MeV protons stop in the FORBILD head's 240 mm long axis
PHANTOM_ENERGY_MeV: dict[str, float] = {"forbild-head": 230.0, "forbild-head-3d": 230.0}
#: the CT's field (and reconstructed square) spans at least +-this around the axis, mm (the CLI default),
#: or the phantom's whole x range where that is wider (spiral-rods: 110 mm, forbild-head: 128 mm)
CT_FIELD_HALF_MM = 80.0

#: CT pixel (detector bin and image pixel) of the page, mm (the CLI default)
CT_PIXEL_MM = 1.0
#: insert whose radial edge gives the CT MTF (the bone insert of docs/imaging.md)
CT_MTF_MATERIAL = "G4_BONE_CORTICAL_ICRP"

Result = dict[str, Any]


def uploaded_label(phantom: str) -> str:
    """How the page names a phantom: a shipped name as it is, an uploaded DICOM file (a path) as
    ``uploaded: NAME``."""
    return f"uploaded: {Path(phantom).name}" if phantom.lower().endswith(".dcm") else phantom


def uploaded_phantoms(mode: str, uploads: Iterable[tuple[bool, str]]) -> tuple[str, ...]:
    """The saved DICOM files among the page's uploads ((ok, path or message) each), once each, in upload
    order: phantoms of a radiograph or a CT slice (a volume's slices of one y-invariant slice are all alike)."""
    if mode == "volume":
        return ()
    return tuple(dict.fromkeys(p for ok, p in uploads if ok))


def phantom_slug(phantom: str) -> str:
    """A file-name part for a phantom: its name, or ``uploaded-STEM`` for an uploaded DICOM file."""
    return f"uploaded-{Path(phantom).stem}" if phantom.lower().endswith(".dcm") else phantom


def method_paths(cfg: RadiographConfig | CTConfig, methods: Sequence[str]) -> tuple[dict[str, PathModel], dict[str, str]]:
    """(method -> its :class:`~ppnn.imaging.path_models.PathModel`, method -> why it is left out) for ``cfg``.

    The path models are those the library builds for ``cfg`` (``path_model`` on the CT's planes of
    ``plane_mm`` over the phantom, or the radiograph's simulation planes), to pass as ``paths=``.  Left out,
    with a one-line reason: with a hull, a method without a path model on a hull segment (the study's
    PPNN, :data:`ppnn.imaging.hull.HULL_METHODS`; ppnn-plus has one: the learned path for any object); any method whose path model the library refuses for
    this geometry (an MLP fitted over 200 mm for the 220 mm spiral-rods, no shipped PPNN for its planes).
    The true path needs none (the library's own)."""
    L = cfg.phantom.thickness_mm
    z = (np.linspace(0.0, L, int(round(L / cfg.plane_mm)) + 1) if isinstance(cfg, CTConfig)
         else cfg.simulation().z_mm)
    paths, left_out = {}, {}
    for m in methods:
        if cfg.hull != "none" and m not in HULL_METHODS:
            left_out[m] = f"no path model on a hull segment (hull none shows {IMAGING_LABELS.get(m, m)})"
        elif m != TRUE_PATH:
            try:
                paths[m] = path_model(m, z, energy_MeV=cfg.energy_MeV, thickness_mm=L, physics=cfg.physics,
                                      model=cfg.model, scanner=cfg.scanner, in_air=cfg.hull != "none")
            except PPNNError as exc:
                left_out[m] = str(exc)
    return paths, left_out


def radiograph_config(phantom: str, depth_mm: float, protons: int, seed: int, hull: str = "none") -> RadiographConfig:
    """The page's radiograph: 0.5 mm pixels over the phantom's features, the field 10 mm high (y);
    ``hull`` none or known (:class:`~ppnn.imaging.radiograph.RadiographConfig`)."""
    ph = load_phantom(phantom)
    field_x = (-40.0, 70.0) if phantom.startswith("resolution") else tuple(float(v) for v in ph.x_range_mm)
    return RadiographConfig(ph, depth_mm=float(depth_mm), n_protons=int(protons), seed=int(seed),
                            field_x_mm=field_x, field_y_mm=(-5.0, 5.0), hull=hull,
                            energy_MeV=PHANTOM_ENERGY_MeV.get(phantom, 200.0))


def ct_config(phantom: str, protons: int, angles: int, seed: int, hull: str = "none") -> CTConfig:
    """The page's CT: ``angles`` projections over 360 degrees, :data:`CT_PIXEL_MM` pixels, the field
    +-:data:`CT_FIELD_HALF_MM` or the phantom's x range; ``hull`` none, known or carve."""
    ph = load_phantom(phantom)
    half = max(CT_FIELD_HALF_MM, 0.5 * float(ph.x_range_mm[1] - ph.x_range_mm[0]))
    return CTConfig(ph, n_protons=int(protons), n_angles=int(angles), seed=int(seed), pixel_mm=CT_PIXEL_MM,
                    field_half_mm=half, hull=hull, energy_MeV=PHANTOM_ENERGY_MeV.get(phantom, 200.0))


def usable_methods(cfg: RadiographConfig | CTConfig, methods: Sequence[str]
                   ) -> tuple[dict[str, PathModel], list[str], dict[str, str]]:
    """(path models, the methods that run, method -> why it is left out) of ``methods`` for ``cfg``
    (:func:`method_paths`); none left to run -> :class:`PPNNError` naming each one's reason."""
    paths, left_out = method_paths(cfg, methods)
    run = [m for m in methods if m not in left_out]
    if not run:
        raise PPNNError("no chosen path estimator works here: " + "; ".join(
            f"{IMAGING_LABELS.get(m, m)}: {why}" for m, why in left_out.items()))
    return paths, run, left_out


def run_imaging(mode: str, phantom: str, methods: Sequence[str], protons: int, depth_mm: float, angles: int,
                seed: int, progress: Callable[[int, int], None] | None = None, hull: str = "none") -> Result:
    """One simulation binned along each of ``methods``: ``{"mode", "phantom", "hull", "images": method ->
    result, "left_out": method -> reason}``.

    Radiograph: :func:`ppnn.imaging.radiograph.make_radiograph_multi`; CT:
    :func:`ppnn.imaging.ct.make_ct_multi` (a volume: :func:`ppnn.app.volume_view.run_volume`); ``hull``:
    the configs' ``hull``.  The methods the library cannot run here are left out with their reason
    (:func:`method_paths`).  Unknown mode or phantom, a phantom not in air with a hull, or no method
    left -> :class:`PPNNError`.
    """
    if mode not in ("radiograph", "ct"):
        raise PPNNError(f"imaging mode: expected radiograph or ct (a volume: volume_view.run_volume), found {mode!r}")
    methods = [m for m in IMAGING_METHODS if m in methods]
    if not methods:
        raise PPNNError("pick at least one path estimator")
    cfg = (radiograph_config(phantom, depth_mm, protons, seed, hull) if mode == "radiograph"
           else ct_config(phantom, protons, angles, seed, hull))
    paths, run, left_out = usable_methods(cfg, methods)
    make = make_radiograph_multi if mode == "radiograph" else make_ct_multi
    images: Mapping[str, Any] = make(cfg, run, progress=progress or False, paths=paths)
    return {"mode": mode, "phantom": phantom, "hull": hull, "images": dict(images), "left_out": left_out}


def hull_outline(result: Result) -> tuple[np.ndarray, np.ndarray] | None:
    """The hull of a result's images in the images' mm coordinates (x, row), or None without a hull.

    CT (rows z, the object frame of :meth:`ppnn.imaging.hull.Hull.outline_mm`): the closed outline;
    radiograph (rows y, the beam at angle 0): the hull's shadow, two lines at its smallest and largest x
    over the image's rows (NaN between them: two pieces)."""
    meta = next(iter(result["images"].values())).meta
    if "hull" not in meta:
        return None
    pts = Hull.from_json_dict(meta["hull"]).outline_mm()
    if result["mode"] == "ct":
        return pts[:, 0], pts[:, 1]
    _cols, rows, _name, _label = image_axes(result)
    lo, hi = float(pts[:, 0].min()), float(pts[:, 0].max())
    half = 0.5 * float(rows[1] - rows[0]) if rows.size > 1 else 0.5
    r0, r1 = float(rows.min()) - half, float(rows.max()) + half  # the image's edges
    return np.array([lo, lo, np.nan, hi, hi]), np.array([r0, r1, np.nan, r0, r1])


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
    name = uploaded_label(result["phantom"])
    title = f"{name}: {what} minus the truth" if difference else f"{name}: {what}"
    fig = ai.images_figure(images, cols, rows, truth=truth, difference=difference, title=title,
                           colorbar_title=("Δ " if difference else "") + label)
    fig.update_yaxes(title_text=f"{row_name} (mm)", row=1, col=1)
    outline = hull_outline(result)
    if outline is not None:
        ai.add_outline(fig, *outline, name=f"hull ({result['hull']})")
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
