"""The PPNN models shipped with the package (``ppnn/models``) and THE rule that picks one for a track set.

The CLI (``reconstruct --method ppnn``, ``evaluate`` without ``--model``, ``report``),
the reproduction table and the app's sidebar default all call :func:`select_shipped_model`,
so the choice is the same everywhere.  Only ``meta.json`` is read (no torch, no weights): the chosen
model is validated in full when it is loaded (:func:`ppnn.nn.modelio.load_model`).
"""

from __future__ import annotations

import json
import os
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from ppnn.core.errors import ModelError, PPNNError
from ppnn.nn.compatibility import THICKNESS_ATOL_MM, energy_matches, model_mismatches
from ppnn.nn.network_config import SEGMENT_ARCH_TYPE
from ppnn.nn.modelio import LEGACY_WEIGHTS_FILE, META_FILE, WEIGHTS_FILE, read_meta
from ppnn.sim.datasets import dataset_config
from ppnn.sim.transport import plane_depths_mm

__all__ = [
    "SHIPPED_MODELS_DIR",
    "ARCHS",
    "PAIRINGS",
    "STUDY_PHYSICS",
    "select_dataset_model",
    "list_shipped_models",
    "select_shipped_model",
    "segment_model_dir",
    "is_segment_model",
    "physics_class",
    "phantom_key",
    "describe_shipped_model",
    "scanner_name",
]

#: the models that come with the package: its package data ``ppnn/models`` (read-only; trained models go elsewhere)
SHIPPED_MODELS_DIR: Path = Path(str(resources.files("ppnn").joinpath("models")))

#: ``arch`` values: "ppnn" = any PPNN, this project's linear-baseline form preferred;
#: "ppnn-study" = only the study's network form (no linear baseline, the ``-study`` models);
#: "ppnn-plus" = only PPNN+ models (ppnn.nn.plus, ``architecture.type = "ppnn-plus"``), which
#: the two PPNN values never pick
ARCHS: tuple[str, ...] = ("ppnn", "ppnn-study", "ppnn-plus")

#: ``pairing`` values of :func:`select_shipped_model`: "matched" = a model of the track set's
#: physics; "study" = the study's pairing, a model of :data:`STUDY_PHYSICS` for every set
PAIRINGS: tuple[str, ...] = ("matched", "study")
#: the physics of the network the study evaluates on every set (QGSP_BIC: full physics)
STUDY_PHYSICS = "full"



def physics_class(physics: str) -> str:
    """``"em"`` for an electromagnetic-only track set, else ``"full"``.

    Only the label ``"em"`` (any case, surrounding blanks ignored) means EM-only;
    everything else - ``"full"``, GATE imports such as ``"gate:QGSP_BIC"``, free
    text - is treated as full physics, which is what a measured or fully
    simulated set contains.
    """
    return "em" if str(physics).strip().lower() == "em" else "full"


def phantom_key(phantom: dict | None) -> tuple:
    """Comparable form of a phantom description: its slabs ``((material, thickness_mm), ...)``.

    Falls back to ``("name", <name>)`` when the description has no slab list.
    Thicknesses are rounded to 1 um.
    """
    if not isinstance(phantom, dict):
        return ("unknown",)
    slabs = phantom.get("slabs")
    if isinstance(slabs, list) and slabs:
        try:
            return tuple((str(s["material"]), round(float(s["thickness_mm"]) / THICKNESS_ATOL_MM)) for s in slabs)
        except (KeyError, TypeError, ValueError):
            pass
    return ("name", str(phantom.get("name")))


def _is_water(phantom: dict | None) -> bool:
    key = phantom_key(phantom)
    return bool(key) and all(isinstance(s, tuple) and s[0] == "G4_WATER" for s in key)


def scanner_name(scanner: Any) -> str | None:
    """The scanner a track set was measured with or a model was trained for, as a name; None = ideal.

    ``scanner`` is a name, a scanner's JSON dict (``TrackSetMeta.extra["scanner"]``) or None;
    ``"ideal"`` and a description without a name count as the ideal scanner (None).
    """
    if isinstance(scanner, dict):
        scanner = scanner.get("name")
    name = None if scanner is None else str(scanner).strip()
    return None if not name or name == "ideal" else name


def _phantom_name(phantom: dict | None) -> str:
    return str(phantom.get("name", "unnamed")) if isinstance(phantom, dict) else "unknown"


def _summary(path: Path, meta: dict) -> dict[str, Any]:
    z = np.asarray(meta["z_mm"], dtype=np.float64)
    arch = meta.get("architecture") or {}
    linear = bool(arch.get("linear_baseline", False))
    validation = meta.get("validation") or {}
    return {
        "name": path.name,
        "path": path,
        "model_id": meta.get("model_id"),
        "energy_MeV": float(meta["energy_MeV"]),
        "physics": str(meta["physics"]),
        "phantom": meta.get("phantom"),
        "n_planes": int(z.size),
        "z_first_mm": float(z[0]) if z.size else None,
        "z_last_mm": float(z[-1]) if z.size else None,
        "plane_spacing_mm": meta.get("plane_spacing_mm"),
        "linear_baseline": linear,
        "arch": "ppnn-plus" if arch.get("type") == "ppnn-plus" else ("ppnn" if linear else "ppnn-study"),
        "features": list(arch.get("features", [])),
        "validation_rmse_mm": validation.get("rmse_mm"),
        # trained on what this scanner measures (scripts/train_scanner_ppnn.py); None: ideal data
        "scanner": scanner_name((meta.get("training_data") or {}).get("scanner")),
        "created_utc": meta.get("created_utc"),
        "z_mm": z,
    }


def list_shipped_models(models_dir: Path | None = None) -> list[dict]:
    """Summaries of the usable models in ``models_dir`` (default :data:`SHIPPED_MODELS_DIR`).

    A usable model is a sub-directory with a valid ``meta.json`` (as
    :func:`ppnn.nn.modelio.read_meta` checks it) and a weights file; other entries
    (``TRAINING_LOG.md``, half-written ``.tmp`` folders, broken models) are left out.

    Returns
    -------
    list of dict, sorted by name, each with: ``name``, ``path`` (Path), ``model_id``,
    ``energy_MeV`` (MeV), ``physics``, ``phantom`` (dict), ``n_planes``, ``z_first_mm``,
    ``z_last_mm``, ``plane_spacing_mm`` (mm), ``linear_baseline`` (bool), ``arch``
    (``"ppnn"`` with the linear baseline, ``"ppnn-study"`` without, ``"ppnn-plus"`` for a PPNN+), ``features``,
    ``validation_rmse_mm`` (mm or None), ``scanner`` (the scanner whose measurement the model
    was trained on, None for ideal data), ``created_utc`` and ``z_mm`` ((P,) array, mm).
    An empty list when the folder does not exist.
    """
    root = Path(SHIPPED_MODELS_DIR if models_dir is None else models_dir)
    if not root.is_dir():
        return []
    out = []
    for d in sorted(root.iterdir()):
        if not d.is_dir() or d.name.startswith(".") or not (d / META_FILE).is_file():
            continue
        if not ((d / WEIGHTS_FILE).is_file() or (d / LEGACY_WEIGHTS_FILE).is_file()):
            continue
        try:
            out.append(_summary(d, read_meta(d)))
        except (PPNNError, OSError, KeyError, TypeError, ValueError):
            continue
    return out


def segment_model_dir(models_dir: Path | None = None, energy_MeV: float | None = None) -> Path | None:
    """The segment model (:mod:`ppnn.nn.segment_net`: a learned path for any object) in ``models_dir``
    whose energy range holds ``energy_MeV`` (None: any); None when there is none (first by name)."""
    root = Path(SHIPPED_MODELS_DIR if models_dir is None else models_dir)
    if not root.is_dir():
        return None
    for d in sorted(root.iterdir()):
        meta = _segment_meta(d)
        if meta is None:
            continue
        lo, hi = (float(v) for v in meta.get("energy_range_MeV", (0.0, 0.0)))
        if energy_MeV is None or lo - 1e-6 <= float(energy_MeV) <= hi + 1e-6:
            return d
    return None


def select_shipped_model(*, energy_MeV: float, z_mm: np.ndarray, phantom: dict, physics: str,
                         models_dir: Path | None = None, arch: str = "ppnn", scanner: Any = None,
                         pairing: str = "matched", in_air: bool = False) -> Path:
    """The shipped model for a track set; THE rule for the CLI and the app (see :func:`_select_study_model`).

    For ``arch="ppnn-plus"`` the segment model (:func:`segment_model_dir`, a learned path for any
    object) is taken for an object in air (``in_air``: paths on hull segments) and wherever no
    study-geometry PPNN+ fits (another water thickness, another energy); the message of the
    study rule is kept when there is no segment model for the energy either.
    """
    if arch == "ppnn-plus" and in_air:
        seg = segment_model_dir(models_dir, energy_MeV)
        if seg is None:
            raise ModelError(f"no shipped segment model (a learned path for objects in air) at {float(energy_MeV):g} MeV")
        return seg
    try:
        return _select_study_model(energy_MeV=energy_MeV, z_mm=z_mm, phantom=phantom, physics=physics,
                                   models_dir=models_dir, arch=arch, scanner=scanner, pairing=pairing)
    except ModelError:
        seg = segment_model_dir(models_dir, energy_MeV) if arch == "ppnn-plus" else None
        if seg is None:
            raise
        return seg


def _select_study_model(*, energy_MeV: float, z_mm: np.ndarray, phantom: dict, physics: str,
                        models_dir: Path | None = None, arch: str = "ppnn", scanner: Any = None,
                        pairing: str = "matched") -> Path:
    """The study-geometry model for a track set.

    A model fits when

    1. its beam energy equals ``energy_MeV`` (within 0.1 %);
    2. its plane grid equals ``z_mm`` (same number of planes, depths within 1 um);
    3. its phantom equals ``phantom`` (same slabs: materials and thicknesses).  When
       no model of that phantom exists, a model trained on water is used instead -
       the study applies its water-trained 230 MeV network to the slab phantom, and
       so do we (:func:`describe_shipped_model` says so);
    4. its physics is ``"em"`` for an EM-only set (``physics_class(physics) == "em"``)
       and ``"full"`` for every other set (full physics, GATE imports); under
       ``pairing="study"`` it is ``"full"`` for every set (the study's pairing: its
       QGSP_BIC-trained network is evaluated on the EM set too, see :data:`PAIRINGS`);
    5. its scanner: for a track set of a non-ideal scanner (``scanner``, e.g. ``"silicon-strip"``)
       a model trained on that scanner's measurement is taken when one fits, else a model
       trained on ideal data (the study's situation; :func:`describe_shipped_model` says so);
       a set of the ideal scanner never gets a scanner-trained model.

    Among the fitting models, ``arch="ppnn"`` prefers this project's linear-baseline
    form (the models without ``-study``, ``architecture.linear_baseline`` true: lower
    validation loss, see ``ppnn/models/TRAINING_LOG.md``) and takes a study-form model
    only when no linear-baseline model fits; ``arch="ppnn-study"`` takes only the
    study's form (the ``-study`` models).  Ties are broken by name.

    Parameters
    ----------
    energy_MeV : beam kinetic energy of the track set, MeV
    z_mm : (P,) plane depths of the track set, mm
    phantom : the track set's phantom description (``TrackSetMeta.phantom``)
    physics : the track set's physics label (``TrackSetMeta.physics``)
    models_dir : folder of model directories (default :data:`SHIPPED_MODELS_DIR`)
    arch : ``"ppnn"``, ``"ppnn-study"`` or ``"ppnn-plus"`` (see above; PPNN+ models are chosen
        only with ``"ppnn-plus"`` and by the same criteria)
    scanner : the track set's scanner (name or ``TrackSetMeta.extra["scanner"]`` dict); None or
        ``"ideal"``: the ideal scanner
    pairing : ``"matched"`` (the model's physics is the set's) or ``"study"`` (full physics
        for every set, as the report and the reproduction table evaluate)

    Returns
    -------
    Path of the chosen model directory.

    Raises
    ------
    ModelError
        No model fits; the message names the first criterion no model meets and what
        the folder offers.
    """
    if arch not in ARCHS:
        raise ModelError(f"arch must be one of {', '.join(ARCHS)}, got {arch!r}")
    if pairing not in PAIRINGS:
        raise ModelError(f"pairing must be one of {', '.join(PAIRINGS)}, got {pairing!r}")
    root = Path(SHIPPED_MODELS_DIR if models_dir is None else models_dir)
    z = np.asarray(z_mm, dtype=np.float64).ravel()
    energy = float(energy_MeV)
    want_physics = physics_class(STUDY_PHYSICS if pairing == "study" else physics)
    models = [m for m in list_shipped_models(root) if (m["arch"] == "ppnn-plus") == (arch == "ppnn-plus")]
    what = (f"{energy:g} MeV, {z.size} planes {z[0]:g}-{z[-1]:g} mm, phantom {_phantom_name(phantom)}, "
            f"{want_physics} physics" if z.size else f"{energy:g} MeV")
    if not models:
        raise ModelError(f"no shipped PPNN model for {what}: {root} holds no model directories")

    def avail(key) -> str:
        return ", ".join(sorted({key(m) for m in models}))

    c = [m for m in models if energy_matches(m["energy_MeV"], energy)]
    if not c:
        raise ModelError(f"no shipped PPNN model for {what}: no model at {energy:g} MeV "
                         f"(shipped: {avail(lambda m: format(m['energy_MeV'], 'g') + ' MeV')}); "
                         f"train one (ppnn train) or pass --model")
    c = [m for m in c if not model_mismatches(model_energy_MeV=None, model_z_mm=m["z_mm"], z_mm=z)]
    if not c:
        raise ModelError(f"no shipped PPNN model for {what}: no {energy:g} MeV model has this plane grid "
                         f"(shipped grids: {avail(_grid)}); train one (ppnn train) or pass --model")
    key = phantom_key(phantom)
    same = [m for m in c if phantom_key(m["phantom"]) == key]
    c = same or [m for m in c if _is_water(m["phantom"])]
    if not c:
        raise ModelError(f"no shipped PPNN model for {what}: no {energy:g} MeV model for phantom "
                         f"{_phantom_name(phantom)} nor for water; train one (ppnn train) or pass --model")
    c2 = [m for m in c if physics_class(m["physics"]) == want_physics]
    if not c2:
        raise ModelError(f"no shipped PPNN model for {what}: the {energy:g} MeV models are "
                         f"{_avail_of(c, 'physics')} physics only; train one (ppnn train) or pass --model")
    want_scanner = scanner_name(scanner)
    c2 = ([m for m in c2 if m["scanner"] == want_scanner] if want_scanner is not None else []) or \
        [m for m in c2 if m["scanner"] is None]
    if not c2:
        raise ModelError(f"no shipped PPNN model for {what} trained on ideal data; train one (ppnn train) "
                         f"or pass --model")
    if arch == "ppnn-study":
        c3 = [m for m in c2 if not m["linear_baseline"]]
        if not c3:
            raise ModelError(f"no shipped PPNN model for {what} in the study's form (no linear baseline); "
                             f"use arch 'ppnn' or pass --model")
    else:
        c3 = [m for m in c2 if m["linear_baseline"]] or c2
    return sorted(c3, key=lambda m: m["name"])[0]["path"]


def select_dataset_model(name: str, *, models_dir: Path | None = None, arch: str = "ppnn",
                         pairing: str = "study") -> Path:
    """:func:`select_shipped_model` for default data set ``name`` (:mod:`ppnn.sim.datasets`).

    From the data set's configuration (energy, plane grid, phantom, physics), so the set
    need not be simulated; the choice equals that for the simulated set's metadata.

    Raises
    ------
    PPNNError
        Unknown data set name; ``ModelError`` when no model fits.
    """
    config = dataset_config(name)
    return select_shipped_model(energy_MeV=config.energy_MeV,
                                z_mm=plane_depths_mm(config.phantom.thickness_mm, config.plane_spacing_mm),
                                phantom=config.phantom.to_json_dict(), physics=config.physics,
                                models_dir=models_dir, arch=arch, pairing=pairing)


def _avail_of(models: list[dict], field: str) -> str:
    """Comma-separated distinct values of ``field`` over ``models`` (for messages)."""
    return ", ".join(sorted({str(m[field]) for m in models}))


def _grid(m: dict) -> str:
    return f"{m['n_planes']} planes {m['z_first_mm']:g}-{m['z_last_mm']:g} mm"


def describe_shipped_model(model_dir: str | os.PathLike, *, phantom: dict | None = None,
                           scanner: Any = None) -> str:
    """One line naming a model and what it was trained on, e.g. for ``using shipped model ...``.

    With ``phantom`` (the track set's) it adds a note when the model was trained on
    another phantom (the water fallback of :func:`select_shipped_model`); with ``scanner``
    (the track set's, a name or dict) a note when the model was trained for another scanner.
    """
    d = Path(model_dir)
    seg = _segment_description(d)
    if seg is not None:
        return seg
    m = _summary(d, read_meta(d))
    form = ("PPNN+" if m["arch"] == "ppnn-plus" else
            "linear-baseline form" if m["linear_baseline"] else "study form")
    text = (f"{m['name']} ({m['energy_MeV']:g} MeV, {m['physics']} physics, phantom "
            f"{_phantom_name(m['phantom'])}, {m['n_planes']} planes, {form})")
    if phantom is not None and phantom_key(phantom) != phantom_key(m["phantom"]):
        text += (f"; trained on {_phantom_name(m['phantom'])}, applied to phantom {_phantom_name(phantom)} "
                 f"as the study does (no shipped model for that phantom)")
    if m["scanner"] is not None:
        text += f"; trained on the measurement of scanner {m['scanner']}"
    want = scanner_name(scanner)
    if want is not None and want != m["scanner"]:
        text += (f"; the track set's scanner is {want}: this model was trained on "
                 f"{'ideal data' if m['scanner'] is None else m['scanner']}")
    return text


def _segment_description(d: Path) -> str | None:
    """The line of :func:`describe_shipped_model` for a segment model (None: not one)."""
    meta = _segment_meta(d)
    if meta is None:
        return None
    lo, hi = meta.get("energy_range_MeV", ["?", "?"])
    fam = (meta.get("training_data") or {}).get("family") or {}
    return (f"{d.name} (PPNN+ on segments: a learned path for any object, {lo:g}-{hi:g} MeV, "
            f"{meta.get('physics', '?')} physics, trained on {fam.get('n_objects', '?')} random objects; "
            f"the MLP of each proton's segment plus a learned correction)")


def _segment_meta(d: Path) -> dict | None:
    """The ``meta.json`` of a segment model folder; None for anything else."""
    try:
        meta = json.loads((Path(d) / META_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(meta, dict) or (meta.get("architecture") or {}).get("type") != SEGMENT_ARCH_TYPE:
        return None
    return meta


def is_segment_model(model: Any) -> bool:
    """Whether ``model`` is the path of a segment model folder (a learned path for any object)."""
    return isinstance(model, (str, os.PathLike)) and _segment_meta(Path(model)) is not None
