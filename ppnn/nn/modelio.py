"""PPNN model files: a directory with ``model.safetensors`` and ``meta.json``.

Layout of a model directory (the shipped ones: ``ppnn/models/<name>/``)::

    model.safetensors   weights, biases and normalisation buffers (float32, safetensors)
    meta.json           architecture, normalisation, geometry (z_mm), energy, phantom,
                        physics, training-data provenance, recipe, wall time,
                        validation loss, software version, sha256 of the weights
    history.json        per-epoch losses (optional, written by training)

Weights are never unpickled: ``model.safetensors`` is parsed by the safetensors
library (a file that starts like a pickle or a ``torch.save`` zip is refused
before any parsing).  A legacy ``model.pt`` state dict is accepted only when no
``model.safetensors`` exists, and is read with ``torch.load(weights_only=True)``,
which refuses any pickle that references code.  See ``docs/ppnn.md``.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ppnn import __version__
from ppnn.core.errors import ModelError
from ppnn.core.jsonable import to_jsonable
from ppnn.io.atomic import atomic_dir
from ppnn.nn.compatibility import Z_ATOL_MM, model_mismatches

# torch (slow and large to import) is imported inside the functions that need
# weights: read_meta, read_history and the shipped-model choice (ppnn.nn.shipped) run without it
# (the app's model list, the CLI's checks).

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "WEIGHTS_FILE",
    "LEGACY_WEIGHTS_FILE",
    "META_FILE",
    "HISTORY_FILE",
    "REQUIRED_META_FIELDS",
    "LoadedModel",
    "save_model",
    "load_model",
    "read_meta",
    "read_history",
    "ensure_loaded",
]

FORMAT = "ppnn-model"
FORMAT_VERSION = 1
WEIGHTS_FILE = "model.safetensors"
LEGACY_WEIGHTS_FILE = "model.pt"
META_FILE = "meta.json"
HISTORY_FILE = "history.json"

#: fields ``meta.json`` must have (checked by :func:`load_model`)
REQUIRED_META_FIELDS: tuple[str, ...] = (
    "format",
    "format_version",
    "model_id",
    "architecture",
    "normalisation",
    "target",
    "z_mm",
    "energy_MeV",
    "phantom",
    "physics",
    "weights_sha256",
)

_TARGET = "offset_from_entry_mm"  # outputs are x(z_k) - x_in at the interior planes, mm


@dataclass(frozen=True, eq=False)
class LoadedModel:
    """A validated PPNN model ready for inference (read-only; do not mutate).

    Attributes
    ----------
    meta : dict
        The parsed ``meta.json``.
    z_mm : numpy.ndarray (P,) float64
        Plane depths the model predicts at (entrance and exit included), mm.
    path : pathlib.Path
        The model directory.
    state : dict
        Name -> float32 numpy array (read-only): the network's tensors as stored in
        ``model.safetensors`` (names and shapes of the torch module's ``state_dict``).
    config : PPNNConfig or PPNNPlusConfig
        The architecture (``meta.json`` ``architecture``).
    net : torch.nn.Module
        The torch module (:class:`ppnn.nn.network.PPNN` or :class:`ppnn.nn.plus.PPNNPlus`,
        eval mode, no gradients), built from ``state`` on first use: a PPNN's default
        inference (:mod:`ppnn.nn.pwl`, numba) reads ``state`` and never imports torch.
    """

    meta: dict
    z_mm: np.ndarray
    path: Path | None
    state: Mapping[str, np.ndarray]
    config: Any

    @functools.cached_property
    def net(self) -> Any:
        """The torch module of :attr:`state` (imports torch; built once)."""
        return _torch_net(self.config, self.state)

    @classmethod
    def from_net(cls, net: Any, *, meta: dict, z_mm: np.ndarray, path: Path | None) -> LoadedModel:
        """A LoadedModel around an existing torch module (a freshly trained or test network):
        ``state`` is a float32 copy of its tensors and ``net`` is the module itself."""
        state = {k: _read_only(v.detach().to("cpu").float().numpy().copy()) for k, v in net.state_dict().items()}
        model = cls(meta=meta, z_mm=np.asarray(z_mm, dtype=np.float64), path=path, state=state, config=net.config)
        model.__dict__["net"] = net  # functools.cached_property's slot: the given module, not a rebuilt one
        return model

    @property
    def model_id(self) -> str:
        """Name plus the first 12 hex digits of the weights' sha256."""
        return str(self.meta["model_id"])

    @property
    def energy_MeV(self) -> float:
        """Beam energy of the training data, MeV."""
        return float(self.meta["energy_MeV"])

    @property
    def features(self) -> tuple[str, ...]:
        """Input feature names, in order."""
        return tuple(self.config.features)

    def provenance(self) -> dict:
        """What an estimator built on this model records about it (JSON-able): id, folder,
        weights hash, energy (MeV), phantom, physics, architecture, training data and recipe,
        validation figures, software version."""
        m = self.meta
        return {
            "model_id": self.model_id,
            "model_dir": str(self.path),
            "weights_sha256": m.get("weights_sha256"),
            "energy_MeV": m.get("energy_MeV"),
            "phantom": m.get("phantom"),
            "physics": m.get("physics"),
            "architecture": m.get("architecture"),
            "training_data": m.get("training_data", {}),
            "training": m.get("training", {}),
            "validation": m.get("validation", {}),
            "software_version": m.get("software_version"),
        }


# --------------------------------------------------------------------------- helpers


def _read_only(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def _torch_net(config: Any, state: Mapping[str, np.ndarray]) -> Any:
    """The torch module of ``config`` with the tensors ``state`` (eval mode, no gradients)."""
    import torch

    from ppnn.nn.network_config import PPNNConfig

    if isinstance(config, PPNNConfig):
        from ppnn.nn.network import PPNN as net_class
    else:  # a PPNNPlusConfig (load_model accepts no other architecture)
        from ppnn.nn.plus import PPNNPlus as net_class
    net = net_class(config)
    net.load_state_dict({k: torch.from_numpy(np.array(v, dtype=np.float32)) for k, v in state.items()})
    net.eval()
    for p in net.parameters():
        p.requires_grad_(False)
    return net


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _describe_planes(z: np.ndarray) -> str:
    if len(z) < 2:
        return f"{len(z)} planes"
    dz = np.diff(z)
    spacing = f"{dz[0]:g} mm spacing" if np.allclose(dz, dz[0], atol=Z_ATOL_MM) else "non-uniform spacing"
    return f"{len(z)} planes from {z[0]:g} to {z[-1]:g} mm ({spacing})"


def _plane_spacing(z: np.ndarray) -> float | None:
    dz = np.diff(z)
    return float(dz[0]) if len(dz) and np.allclose(dz, dz[0], atol=Z_ATOL_MM) else None


# --------------------------------------------------------------------------- save
def save_model(
    out_dir: str | os.PathLike,
    net: Any,
    *,
    z_mm: np.ndarray,
    energy_MeV: float,
    phantom: dict | None,
    physics: str,
    training_data: dict | None = None,
    training: dict | None = None,
    validation: dict | None = None,
    history: list[dict] | None = None,
    overwrite: bool = False,
) -> Path:
    """Write a model directory atomically (built in a sibling temp dir, then renamed).

    Parameters
    ----------
    out_dir : path
        Target directory, e.g. ``data/models/ppnn-water200-full``; its name is the model name.
    net : PPNN
        The trained network (normalisation buffers set).
    z_mm : array (P,)
        Plane depths (mm) of the training tracks; P - 2 must equal ``net.config.n_outputs``.
    energy_MeV : float
        Beam energy of the training tracks.
    phantom : dict or None
        Phantom description (``Phantom.to_json_dict()``).
    physics : str
        Physics of the training tracks ("em", "full", "gate:QGSP_BIC", ...).
    training_data, training, validation : dict, optional
        Provenance (file, seed, track counts), recipe/wall time, validation losses.
    history : list of dict, optional
        Per-epoch losses, written to ``history.json``.
    overwrite : bool
        Replace an existing model directory (one with ``meta.json``, or empty).

    Returns
    -------
    pathlib.Path
        ``out_dir``.
    """
    import torch  # see the note at the top
    from safetensors.torch import save_file  # imports torch

    out_dir = Path(out_dir)
    z = np.asarray(z_mm, dtype=np.float64)
    if z.ndim != 1 or len(z) - 2 != net.config.n_outputs:
        raise ModelError(
            f"save_model: z_mm has {z.size} planes but the network predicts "
            f"{net.config.n_outputs} interior planes (expected {net.config.n_outputs + 2})"
        )
    if out_dir.exists():
        if not out_dir.is_dir():
            raise ModelError(f"save_model: {out_dir} exists and is not a directory")
        contents = list(out_dir.iterdir())
        if contents and not (out_dir / META_FILE).exists():
            raise ModelError(f"save_model: {out_dir} is a non-empty directory without {META_FILE}; refusing to replace it")
        if contents and not overwrite:
            raise ModelError(f"save_model: model {out_dir} already exists (pass overwrite=True / --overwrite)")
    state = {k: v.detach().to("cpu", torch.float32).contiguous() for k, v in net.state_dict().items()}
    for k, v in state.items():
        if not bool(torch.isfinite(v).all()):
            raise ModelError(f"save_model: tensor {k!r} has NaN or inf values; not saving")

    # built in a sibling temporary folder, renamed over the target when complete (ppnn.io.atomic)
    with atomic_dir(out_dir, replace=True) as tmp:
        save_file(state, str(tmp / WEIGHTS_FILE), metadata={"format": FORMAT})
        sha = _sha256(tmp / WEIGHTS_FILE)
        cfg = net.config
        meta = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "name": out_dir.name,
            "model_id": f"{out_dir.name}-{sha[:12]}",
            "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "software_version": __version__,
            "torch_version": torch.__version__,
            "architecture": cfg.to_json_dict(),
            "n_parameters": int(sum(p.numel() for p in net.parameters())),
            "normalisation": {
                "inputs": "u = (features - in_mean) / in_std, per feature",
                "outputs": "offset_mm = out * out_std + out_mean, per interior plane",
                "tensors": ["in_mean", "in_std", "out_mean", "out_std"],
                "in_mean": state["in_mean"].tolist(),
                "in_std": state["in_std"].tolist(),
                "statistics_from": "training split",
            },
            "target": _TARGET,
            "target_doc": "outputs are x(z_k) - x_in at interior planes k = 1..P-2, mm; "
            "predict adds x_in back and sets the endpoints to the measured x_in, x_out",
            "z_mm": z.tolist(),
            "n_planes": int(len(z)),
            "plane_spacing_mm": _plane_spacing(z),
            "thickness_mm": float(z[-1] - z[0]),
            "energy_MeV": float(energy_MeV),
            "phantom": phantom,
            "physics": str(physics),
            "training_data": training_data or {},
            "training": training or {},
            "validation": validation or {},
            "weights_file": WEIGHTS_FILE,
            "weights_sha256": sha,
        }
        with open(tmp / META_FILE, "w") as f:
            json.dump(to_jsonable(meta), f, indent=1, allow_nan=False)
        if history is not None:
            with open(tmp / HISTORY_FILE, "w") as f:
                json.dump(to_jsonable(history), f, indent=1, allow_nan=False)
    return out_dir


# --------------------------------------------------------------------------- load
def read_meta(model_dir: str | os.PathLike) -> dict:
    """Parse and check ``meta.json`` of a model directory (no weights are read)."""
    model_dir = Path(model_dir)
    if not model_dir.exists():
        raise ModelError(f"model directory {model_dir} does not exist")
    if not model_dir.is_dir():
        raise ModelError(f"model path {model_dir} is not a directory (expected a directory with {WEIGHTS_FILE} and {META_FILE})")
    meta_path = model_dir / META_FILE
    if not meta_path.is_file():
        raise ModelError(f"model {model_dir}: {META_FILE} is missing")
    try:
        with open(meta_path) as f:
            meta = json.load(f)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ModelError(f"model {model_dir}: {META_FILE} is not valid JSON ({exc})") from None
    if not isinstance(meta, dict):
        raise ModelError(f"model {model_dir}: {META_FILE} must hold a JSON object")
    missing = [k for k in REQUIRED_META_FIELDS if k not in meta]
    if missing:
        raise ModelError(f"model {model_dir}: {META_FILE} lacks required field(s) {missing}")
    if meta["format"] != FORMAT:
        raise ModelError(f"model {model_dir}: {META_FILE} format is {meta['format']!r}, expected {FORMAT!r}")
    if meta["format_version"] != FORMAT_VERSION:
        raise ModelError(
            f"model {model_dir}: format_version {meta['format_version']!r} is not supported (this ppnn reads {FORMAT_VERSION})"
        )
    if meta["target"] != _TARGET:
        raise ModelError(f"model {model_dir}: target {meta['target']!r} is not supported (expected {_TARGET!r})")
    return meta


def read_history(model_dir: str | os.PathLike) -> list[dict]:
    """The per-epoch training history of a model directory: ``history.json`` as written by
    :func:`save_model` (a list of ``{"epoch", "train_loss", "val_loss", ...}``; losses in the
    trainer's units, ``*_mse_mm2`` in mm^2, ``time_s`` in s).

    Raises
    ------
    ModelError
        When the file is missing, is not JSON, or is not a list of per-epoch objects with
        ``epoch`` and ``train_loss``.
    """
    path = Path(model_dir) / HISTORY_FILE
    if not path.is_file():
        raise ModelError(f"model {Path(model_dir)}: no training history ({HISTORY_FILE} is missing)")
    try:
        rows = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ModelError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(rows, list) or not all(isinstance(r, dict) and "epoch" in r and "train_loss" in r
                                             for r in rows):
        raise ModelError(f"{path}: expected a list of per-epoch objects with 'epoch' and 'train_loss'")
    return rows


def _sniff_pickle(path: Path) -> str | None:
    """Name the pickle-like format of ``path`` or None (the file is only inspected)."""
    size = path.stat().st_size
    with open(path, "rb") as f:
        head = f.read(2)
        f.seek(max(size - 1, 0))
        tail = f.read(1)
    if head == b"PK":
        return "a zip archive (torch.save format, which holds a pickle)"
    # every pickle ends with the STOP opcode "."; protocol >= 2 starts with PROTO (0x80, 2..5),
    # protocols 0/1 typically start with MARK "(", GLOBAL "c", EMPTY_LIST "]" or EMPTY_DICT "}"
    if tail == b"." and ((head[:1] == b"\x80" and head[1:2] in (b"\x02", b"\x03", b"\x04", b"\x05"))
                         or head[:1] in (b"(", b"c", b"]", b"}")):
        return "a Python pickle"
    return None


def _read_safetensors(path: Path, model_dir: Path) -> dict:
    from safetensors import SafetensorError
    from safetensors.numpy import load_file  # numpy arrays: no torch import

    size = path.stat().st_size
    with open(path, "rb") as f:
        head = f.read(9)
    n_header = int.from_bytes(head[:8], "little") if len(head) >= 8 else -1
    if len(head) < 9 or n_header <= 0 or n_header > size - 8 or head[8:9] != b"{":
        kind = _sniff_pickle(path)
        if kind is not None:
            raise ModelError(
                f"model {model_dir}: {WEIGHTS_FILE} is {kind}, not safetensors; refusing to load it "
                "(pickles can execute code). Convert the weights with safetensors.torch.save_file."
            )
        raise ModelError(f"model {model_dir}: {WEIGHTS_FILE} is corrupt or truncated (no valid safetensors header)")
    try:
        return load_file(str(path))
    except (SafetensorError, OSError, ValueError, RuntimeError, TypeError) as exc:
        raise ModelError(f"model {model_dir}: {WEIGHTS_FILE} is corrupt ({exc})") from None


def _read_legacy_pt(path: Path, model_dir: Path) -> dict:
    import torch

    try:
        obj = torch.load(str(path), map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any refusal of the restricted unpickler
        raise ModelError(
            f"model {model_dir}: {LEGACY_WEIGHTS_FILE} refused: it is not a plain tensor state dict "
            f"(weights_only load failed: {type(exc).__name__}); pickles that reference code are never loaded"
        ) from None
    if not isinstance(obj, dict) or not all(isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in obj.items()):
        raise ModelError(f"model {model_dir}: {LEGACY_WEIGHTS_FILE} must hold a dict of name -> tensor")
    return {k: (v.detach().float() if v.is_floating_point() else v.detach()).cpu().numpy() for k, v in obj.items()}


def _check_expectations(
    meta: dict,
    z: np.ndarray,
    model_dir: Path,
    expect_energy_MeV: float | None,
    expect_z_mm: np.ndarray | None,
    expect_thickness_mm: float | None,
) -> None:
    """Raise ``ModelError`` on the first :func:`ppnn.nn.compatibility.model_mismatches` of the model."""
    ez = None if expect_z_mm is None else np.asarray(expect_z_mm, dtype=np.float64).ravel()
    e_model = None if expect_energy_MeV is None else float(meta["energy_MeV"])
    found = model_mismatches(model_energy_MeV=e_model, model_z_mm=z, energy_MeV=expect_energy_MeV, z_mm=ez,
                             thickness_mm=expect_thickness_mm)
    if not found:
        return
    m = found[0]
    if m.kind == "energy":
        raise ModelError(
            f"model {model_dir.name} was trained on {m.model:g} MeV protons, but the tracks are "
            f"{m.data:g} MeV: use a model trained at {m.data:g} MeV"
        )
    if m.kind == "thickness":
        raise ModelError(
            f"model {model_dir.name} was trained for a {m.model:g} mm thick phantom, "
            f"but the tracks cross {m.data:g} mm"
        )
    differ = ("plane count differs" if m.kind == "plane_count"
              else f"plane depths differ by up to {m.max_dz_mm:g} mm")
    raise ModelError(f"model {model_dir.name} predicts at {_describe_planes(z)}, but the tracks have "
                     f"{_describe_planes(ez)}: {differ}")


def load_model(
    model_dir: str | os.PathLike,
    *,
    expect_energy_MeV: float | None = None,
    expect_z_mm: np.ndarray | None = None,
    expect_thickness_mm: float | None = None,
) -> LoadedModel:
    """Load and validate a PPNN model directory.

    Parameters
    ----------
    model_dir : path
        Directory written by :func:`save_model`.
    expect_energy_MeV : float, optional
        Beam energy of the tracks to reconstruct; a model for another energy is refused.
    expect_z_mm : array (P,), optional
        Plane depths (mm) of the tracks; another plane count or depth is refused.
    expect_thickness_mm : float, optional
        Phantom thickness (mm) of the tracks; another thickness is refused.

    Raises
    ------
    ModelError
        Missing/corrupt files, a pickle, missing meta fields, tensors that do not match
        the architecture or the weights hash, NaN/inf weights, or a failed expectation.
    """
    from ppnn.nn.network_config import PPNNConfig, tensor_shapes

    model_dir = Path(model_dir)
    meta = read_meta(model_dir)
    try:
        z = np.asarray(meta["z_mm"], dtype=np.float64)
        float(meta["energy_MeV"])
    except (TypeError, ValueError):
        raise ModelError(f"model {model_dir}: meta.json z_mm / energy_MeV are not numbers") from None
    if z.ndim != 1 or len(z) < 3 or not np.all(np.diff(z) > 0):
        raise ModelError(f"model {model_dir}: meta.json z_mm must be >= 3 increasing depths in mm")
    arch = meta["architecture"]
    if isinstance(arch, dict) and arch.get("type") == "ppnn-plus":
        # PPNN+ (ppnn.nn.plus, torch): imported only for such a model; its module gives the shapes
        from ppnn.nn.plus import PPNNPlus, PPNNPlusConfig

        config: Any = PPNNPlusConfig.from_json_dict(arch)
        expected = {k: tuple(v.shape) for k, v in PPNNPlus(config).state_dict().items()}
    else:
        config = PPNNConfig.from_json_dict(arch)
        expected = tensor_shapes(config)
    if config.n_outputs != len(z) - 2:
        raise ModelError(
            f"model {model_dir}: architecture n_outputs = {config.n_outputs} does not match "
            f"z_mm ({len(z)} planes -> {len(z) - 2} interior points)"
        )
    _check_expectations(meta, z, model_dir, expect_energy_MeV, expect_z_mm, expect_thickness_mm)

    weights = model_dir / WEIGHTS_FILE
    legacy = model_dir / LEGACY_WEIGHTS_FILE
    if weights.is_file():
        sha = _sha256(weights)
        if sha != meta["weights_sha256"]:
            # sniff first so that a pickle gets the pickle message, not a hash message
            _read_safetensors(weights, model_dir)
            raise ModelError(
                f"model {model_dir}: {WEIGHTS_FILE} does not match meta.json (sha256 {sha[:12]} != "
                f"{str(meta['weights_sha256'])[:12]}): the files are from different models or corrupt"
            )
        state = _read_safetensors(weights, model_dir)
    elif legacy.is_file():
        state = _read_legacy_pt(legacy, model_dir)
    else:
        raise ModelError(f"model {model_dir}: {WEIGHTS_FILE} is missing")

    missing = sorted(set(expected) - set(state))
    extra = sorted(set(state) - set(expected))
    if missing or extra:
        raise ModelError(f"model {model_dir}: tensors do not match the architecture (missing {missing}, unexpected {extra})")
    for k, shape in expected.items():
        if tuple(state[k].shape) != shape:
            raise ModelError(
                f"model {model_dir}: tensor {k!r} has shape {tuple(state[k].shape)}, "
                f"meta.json architecture needs {shape}"
            )
        if state[k].dtype.kind != "f" or not bool(np.isfinite(state[k]).all()):
            raise ModelError(f"model {model_dir}: tensor {k!r} has NaN/inf or non-float values")
    if not bool((state["in_std"] > 0).all()) or not bool((state["out_std"] > 0).all()):
        raise ModelError(f"model {model_dir}: normalisation std tensors must be > 0")
    state = {k: _read_only(np.ascontiguousarray(v, dtype=np.float32)) for k, v in state.items()}
    return LoadedModel(meta=meta, z_mm=z, path=model_dir, state=state, config=config)


def ensure_loaded(
    model: str | os.PathLike | LoadedModel,
    *,
    expect_energy_MeV: float | None = None,
    expect_z_mm: np.ndarray | None = None,
    expect_thickness_mm: float | None = None,
) -> LoadedModel:
    """A model directory loaded by :func:`load_model`, or a :class:`LoadedModel` checked
    against the same expectations (without reading files again).

    Raises
    ------
    ModelError
        As :func:`load_model`; also for an argument that is neither a path nor a LoadedModel.
    """
    if isinstance(model, LoadedModel):
        _check_expectations(model.meta, model.z_mm, model.path, expect_energy_MeV, expect_z_mm,
                            expect_thickness_mm)
        return model
    if isinstance(model, (str, os.PathLike)):
        return load_model(model, expect_energy_MeV=expect_energy_MeV, expect_z_mm=expect_z_mm,
                          expect_thickness_mm=expect_thickness_mm)
    raise ModelError(f"model: expected a model directory or a LoadedModel, got {type(model).__name__}")
