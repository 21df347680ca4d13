"""PPNN+ on segments: a learned path for any object, on a depth grid normalised to the segment.

Inside a hull (:mod:`ppnn.imaging.hull`) each proton crosses its own length of matter, from
its hull entry point ``(z_a, x_a, theta_a)`` to its hull exit point ``(z_b, x_b, theta_b)``
(mm, rad; ``L = z_b - z_a``).  This network reads, per projection ("own": x with theta or y
with phi, "other": the other one), the measurement on the segment and returns, at the
normalised depths ``t_k = k / (K + 1)``, k = 1..K (:data:`SEGMENT_GRID_POINTS` = K), a
correction to the most likely path of the same segment and a standard deviation::

    x(t_k) = x_MLP(t_k) + scale_mm * mu_scale_k * mu_k(u)
    sigma(t_k) = scale_mm * exp(s_k(u)) * sigma_scale_k

``x_MLP`` is the Schulte et al. 2008 MLP in water of the segment's length (computed by the
caller: :mod:`ppnn.reco.ppnn_segment`); ``scale_mm = theta0 L`` with ``theta0`` Highland's
angle (PDG 2022 eq. 34.15) for the measured water-equivalent path length W at the entry
energy, a normalisation only.  The inputs (:data:`SEGMENT_FEATURES`, :func:`segment_features`)
are the own projection's deviation from the entry line and deflection, the other projection's
(mirror-signed: the sign of its deflection is taken out), L, W / L (the segment's mean
water-equivalent density: what the water MLP does not know) and the entry energy.  With zero
heads the network is the MLP.  Training: :mod:`ppnn.nn.segment_training`.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from safetensors.numpy import load_file, save_file
from torch import nn

from ppnn.core.constants import HIGHLAND_E0_MeV, HIGHLAND_LOG
from ppnn.core.errors import ModelError
from ppnn.io.atomic import atomic_dir
from ppnn.nn.network_config import SEGMENT_ARCH_TYPE
from ppnn.nn.plus import build_trunk, init_trunk, trunk_forward
from ppnn.physics.materials import get_material
from ppnn.physics.scattering import pv_MeV

__all__ = [
    "SEGMENT_ARCH_TYPE",
    "SEGMENT_FEATURES",
    "SEGMENT_GRID_POINTS",
    "SegmentNetConfig",
    "SegmentNet",
    "segment_grid",
    "segment_scale_mm",
    "segment_features",
    "save_segment_model",
    "load_segment_model",
]

#: the network inputs, in order (before standardisation)
SEGMENT_FEATURES: tuple[str, ...] = ("dev_own/scale", "defl_own/theta0", "dev_other/scale", "defl_other/theta0",
                                     "length_mm/250", "wepl/length", "energy_in_MeV/200")
#: interior points of the normalised depth grid (t_k = k / (K + 1))
SEGMENT_GRID_POINTS = 49
_LOG_SIGMA = (-9.0, 6.0)
_BUFFERS = ("in_mean", "in_std", "mu_scale", "sigma_scale")


def segment_grid(n_points: int = SEGMENT_GRID_POINTS) -> np.ndarray:
    """(K,) normalised interior depths ``t_k = k / (K + 1)``, k = 1..K."""
    return np.arange(1, n_points + 1, dtype=np.float64) / (n_points + 1)


def segment_scale_mm(length_mm: np.ndarray, wepl_mm: np.ndarray, energy_in_MeV: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(theta0 (rad), theta0 * L (mm))`` per proton: Highland's angle for W of water at the entry energy.

    A normalisation of the network's inputs and outputs only (not a physics estimate);
    W is clipped to [1 mm, L * 3] so that the scale stays positive and finite.
    """
    x0_mm = get_material("G4_WATER").X0_mm
    length = np.asarray(length_mm, dtype=np.float64)
    w = np.clip(np.asarray(wepl_mm, dtype=np.float64), 1.0, None)
    w = np.minimum(w, 3.0 * np.maximum(length, 1.0))
    t = w / x0_mm
    theta0 = HIGHLAND_E0_MeV / pv_MeV(np.asarray(energy_in_MeV, dtype=np.float64)) * np.sqrt(t) * (
        1.0 + HIGHLAND_LOG * np.log(t))
    theta0 = np.maximum(theta0, 1e-6)
    return theta0, theta0 * np.maximum(length, 1e-3)


def segment_features(dev_own_mm: np.ndarray, defl_own_rad: np.ndarray, dev_other_mm: np.ndarray,
                     defl_other_rad: np.ndarray, length_mm: np.ndarray, wepl_mm: np.ndarray,
                     energy_in_MeV: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Raw network inputs (N, 7) float32 (:data:`SEGMENT_FEATURES`) and ``scale_mm`` (N,) float64.

    ``dev`` is ``x_b - x_a - tan(theta_a) L`` (mm), ``defl`` is ``theta_b - theta_a`` (rad), per
    projection; the other projection's pair is multiplied by the sign of its deflection.
    """
    theta0, scale = segment_scale_mm(length_mm, wepl_mm, energy_in_MeV)
    n = theta0.size
    out = np.empty((n, len(SEGMENT_FEATURES)), dtype=np.float32)
    d_oth = np.asarray(defl_other_rad, dtype=np.float64)
    sign = np.where(d_oth < 0, -1.0, 1.0)
    length = np.asarray(length_mm, dtype=np.float64)
    out[:, 0] = np.asarray(dev_own_mm, dtype=np.float64) / scale
    out[:, 1] = np.asarray(defl_own_rad, dtype=np.float64) / theta0
    out[:, 2] = sign * np.asarray(dev_other_mm, dtype=np.float64) / scale
    out[:, 3] = sign * d_oth / theta0
    out[:, 4] = length / 250.0
    out[:, 5] = np.asarray(wepl_mm, dtype=np.float64) / np.maximum(length, 1e-3)
    out[:, 6] = np.asarray(energy_in_MeV, dtype=np.float64) / 200.0
    return out, scale


@dataclass(frozen=True)
class SegmentNetConfig:
    """Architecture: trunk widths (dense + ReLU) and the grid points K."""

    hidden: tuple[int, ...] = (64, 128, 128)
    n_outputs: int = SEGMENT_GRID_POINTS

    def __post_init__(self) -> None:
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        if not self.hidden or any(h < 1 for h in self.hidden):
            raise ModelError(f"SegmentNetConfig.hidden: at least one width >= 1 needed, got {list(self.hidden)}")
        if int(self.n_outputs) < 1:
            raise ModelError(f"SegmentNetConfig.n_outputs: must be >= 1, got {self.n_outputs}")

    def to_json_dict(self) -> dict:
        """``meta.json`` ``architecture``."""
        return {"type": SEGMENT_ARCH_TYPE, "features": list(SEGMENT_FEATURES), "hidden": list(self.hidden),
                "n_outputs": int(self.n_outputs), "grid": "t_k = k / (K + 1), k = 1..K",
                "outputs": "x = x_MLP + scale_mm * mu_scale * mu; sigma = scale_mm * exp(clamp(s)) * sigma_scale"}

    @classmethod
    def from_json_dict(cls, d: dict) -> SegmentNetConfig:
        """Inverse of :meth:`to_json_dict`; :class:`ModelError` on another architecture."""
        if not isinstance(d, dict) or d.get("type") != SEGMENT_ARCH_TYPE:
            raise ModelError(f"meta.json architecture: not a {SEGMENT_ARCH_TYPE} model")
        if list(d.get("features", [])) != list(SEGMENT_FEATURES):
            raise ModelError(f"meta.json architecture: features {d.get('features')} are not {list(SEGMENT_FEATURES)}")
        try:
            return cls(hidden=tuple(d["hidden"]), n_outputs=int(d["n_outputs"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise ModelError(f"meta.json architecture: missing or invalid field ({exc!r})") from None


class SegmentNet(nn.Module):
    """Dense ReLU trunk -> (correction mu, log sigma) heads on the K grid points."""

    def __init__(self, config: SegmentNetConfig, *, generator: torch.Generator | None = None) -> None:
        super().__init__()
        self.config = config
        build_trunk(self, len(SEGMENT_FEATURES), config.hidden, config.n_outputs)
        k = config.n_outputs
        for name, size in zip(_BUFFERS, (len(SEGMENT_FEATURES), len(SEGMENT_FEATURES), k, k)):
            self.register_buffer(name, torch.zeros(size) if name == "in_mean" else torch.ones(size))
        init_trunk(self, generator)

    def forward(self, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Standardised inputs (B, 7) -> (mu, log sigma), (B, K) each (units of ``scale_mm``)."""
        return trunk_forward(self, u)

    @torch.no_grad()
    def predict(self, features: np.ndarray, batch: int = 262_144) -> tuple[np.ndarray, np.ndarray]:
        """Raw features (N, 7) -> (correction, sigma) (N, K) float32 in units of ``scale_mm``."""
        n = features.shape[0]
        k = self.config.n_outputs
        corr, sig = np.empty((n, k), np.float32), np.empty((n, k), np.float32)
        for s in range(0, n, batch):
            u = (torch.from_numpy(np.ascontiguousarray(features[s:s + batch], dtype=np.float32)) - self.in_mean) / self.in_std
            mu, ls = self(u)
            corr[s:s + batch] = (mu * self.mu_scale).numpy()
            sig[s:s + batch] = (torch.exp(ls.clamp(*_LOG_SIGMA)) * self.sigma_scale).numpy()
        return corr, sig


def save_segment_model(out_dir: str | Path, net: SegmentNet, meta: dict, *, overwrite: bool = False) -> Path:
    """Write ``model.safetensors`` and ``meta.json`` (the architecture added) atomically."""
    out = Path(out_dir)
    if out.exists() and not overwrite:
        raise ModelError(f"{out}: exists (pass overwrite)")
    state = {k: v.detach().cpu().numpy().astype(np.float32) for k, v in net.state_dict().items()}
    with atomic_dir(out, replace=overwrite) as tmp:
        save_file(state, str(tmp / "model.safetensors"))
        full = {"architecture": net.config.to_json_dict(), **meta}
        (tmp / "meta.json").write_text(json.dumps(full, indent=1, allow_nan=False) + "\n", encoding="utf-8")
    return out


def load_segment_model(model_dir: str | Path) -> tuple[SegmentNet, dict]:
    """Read a segment model (safetensors, JSON: nothing unpickled); :class:`ModelError` in one line."""
    d = Path(model_dir)
    try:
        meta = json.loads((d / "meta.json").read_text(encoding="utf-8"))
        state = load_file(str(d / "model.safetensors"))
    except Exception as exc:  # noqa: BLE001 - safetensors raises its own error type for a broken header
        raise ModelError(f"{d}: not a readable segment model ({type(exc).__name__}: {str(exc)[:120]})") from None
    net = SegmentNet(SegmentNetConfig.from_json_dict(meta.get("architecture", {})))
    try:
        net.load_state_dict({k: torch.from_numpy(np.array(v)) for k, v in state.items()})
    except RuntimeError as exc:
        raise ModelError(f"{d}: weights do not match the architecture ({str(exc).splitlines()[0]})") from None
    if not all(math.isfinite(float(v)) for t in net.state_dict().values() for v in t.flatten()[:1]):
        raise ModelError(f"{d}: NaN weights")
    return net.eval(), meta
