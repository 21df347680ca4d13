"""PPNN+: a path network that reads the whole measurement and predicts its own uncertainty.

For the projection it reconstructs ("own": x with theta, or y with phi) and the other
one, PPNN+ reads the entry and exit positions and directions and the exit energy
(:func:`plus_features`: :data:`PLUS_FEATURES`, mm, rad, MeV) and returns, per interior
depth, the offset from the entry point and a standard deviation (mm).  x and y are two
samples of one network, as in the study's PPNN.  Translation invariance, small-angle
rotation invariance and the mirror symmetry of the other projection are built into the
features; the linear (Gaussian multiple-scattering) part is a fixed baseline
``base_op`` (3, P-2): the MLP of Schulte et al. 2008 (:func:`mlp_baseline_operator`)
or a least-squares fit.  Outputs (:meth:`PPNNPlus.predict`)::

    offset_mm = base_in @ base_op + out_mean + out_std * mu_scale * mu(u)
    sigma_mm  = out_std * exp(s(u)) * sigma_scale

with ``mu`` and ``s`` two linear heads on one dense ReLU trunk.  The features, the
invariances, the loss and the fitted scales are described in ``docs/ppnn_plus.md``;
training is :mod:`ppnn.nn.plus_training`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from ppnn.core.errors import ModelError

__all__ = [
    "PLUS_FEATURES",
    "NET_INPUTS",
    "BASELINES",
    "PLUS_HIDDEN",
    "ARCH_TYPE",
    "LOG_SIGMA_RANGE",
    "PPNNPlusConfig",
    "PPNNPlus",
    "plus_features",
    "mlp_baseline_operator",
    "is_plus_architecture",
    "build_trunk",
    "init_trunk",
    "trunk_forward",
]

#: the features, in order (raw units: mm, rad, rad, mm, rad, MeV); the baseline reads the first three
PLUS_FEATURES: tuple[str, ...] = ("dev_own", "ang_in_own", "defl_own", "dev_other", "defl_other", "energy_out")
#: the feature columns the network reads (all but ang_in_own: small-angle rotation invariance)
NET_INPUTS: tuple[int, ...] = (0, 2, 3, 4, 5)
#: ``meta.json`` ``architecture.type`` of a PPNN+ model
ARCH_TYPE = "ppnn-plus"
#: the fixed linear part of a PPNN+: the MLP operator ("mlp") or a least-squares fit ("linear")
BASELINES: tuple[str, ...] = ("linear", "mlp")
#: trunk widths of a PPNN+ (``TrainConfig.from_recipe(arch="ppnn-plus")`` unless ``hidden`` is given)
PLUS_HIDDEN: tuple[int, ...] = (64, 128, 128)
#: the log-sigma head is clamped to this range (normalised units) before exp
LOG_SIGMA_RANGE: tuple[float, float] = (-9.0, 6.0)


def is_plus_architecture(arch: dict) -> bool:
    """Whether a ``meta.json`` ``architecture`` entry describes a PPNN+."""
    return isinstance(arch, dict) and arch.get("type") == ARCH_TYPE


@dataclass(frozen=True)
class PPNNPlusConfig:
    """Architecture of a PPNN+.

    Parameters
    ----------
    hidden : tuple of int
        Widths of the trunk's dense layers (each followed by a ReLU).
    n_outputs : int
        Interior planes predicted, P - 2 (201 planes at 1 mm -> 199).
    baseline : {"linear", "mlp"}
        Where the fixed linear part ``base_op`` came from (both are stored as the
        same (3, n_outputs) tensor; the name is provenance).
    """

    hidden: tuple[int, ...] = PLUS_HIDDEN
    n_outputs: int = 199
    baseline: str = "mlp"

    def __post_init__(self) -> None:
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        if not self.hidden or any(h < 1 for h in self.hidden):
            raise ModelError(f"PPNNPlusConfig.hidden: at least one width >= 1 needed, got {list(self.hidden)}")
        if int(self.n_outputs) < 1:
            raise ModelError(f"PPNNPlusConfig.n_outputs: must be >= 1, got {self.n_outputs}")
        if self.baseline not in BASELINES:
            raise ModelError(f"PPNNPlusConfig.baseline: expected one of {list(BASELINES)}, got {self.baseline!r}")

    @property
    def features(self) -> tuple[str, ...]:
        """Feature names, in order (:data:`PLUS_FEATURES`)."""
        return PLUS_FEATURES

    @property
    def n_inputs(self) -> int:
        """Number of network inputs (5, :data:`NET_INPUTS`)."""
        return len(NET_INPUTS)

    def to_json_dict(self) -> dict:
        """JSON-able description (``meta.json`` ``architecture``)."""
        return {
            "type": ARCH_TYPE,
            "features": list(PLUS_FEATURES),
            "net_inputs": [PLUS_FEATURES[i] for i in NET_INPUTS],
            "baseline_inputs": list(PLUS_FEATURES[:3]),
            "hidden": list(self.hidden),
            "n_outputs": int(self.n_outputs),
            "baseline": self.baseline,
            "heads": ["mu (offset correction)", "log sigma"],
            "activation": "relu after every trunk layer, none after the heads",
            "outputs": "offset_mm = features[:3] @ base_op + out_mean + out_std * mu_scale * mu; "
                       "sigma_mm = out_std * exp(clamp(s)) * sigma_scale",
        }

    @classmethod
    def from_json_dict(cls, d: dict) -> PPNNPlusConfig:
        """Inverse of :meth:`to_json_dict`; raises :class:`ModelError` on a bad entry."""
        if not is_plus_architecture(d):
            raise ModelError(f"meta.json architecture: not a {ARCH_TYPE} model")
        if list(d.get("features", [])) != list(PLUS_FEATURES) or list(d.get("net_inputs", [])) != [
                PLUS_FEATURES[i] for i in NET_INPUTS]:
            raise ModelError(f"meta.json architecture: features {d.get('features')} / net_inputs "
                             f"{d.get('net_inputs')} are not those of this PPNN+ ({list(PLUS_FEATURES)})")
        try:
            return cls(hidden=tuple(d["hidden"]), n_outputs=int(d["n_outputs"]), baseline=str(d["baseline"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise ModelError(f"meta.json architecture: missing or invalid field ({exc!r})") from None


def build_trunk(module: nn.Module, n_inputs: int, hidden: tuple[int, ...], n_outputs: int) -> None:
    """Give ``module`` the dense ReLU trunk ``layers`` (``n_inputs`` -> ``hidden``) and the two linear heads
    ``head_mu`` and ``head_s`` (-> ``n_outputs`` each) of a path-and-sigma network."""
    widths = (n_inputs, *hidden)
    module.layers = nn.ModuleList(nn.Linear(a, b) for a, b in zip(widths[:-1], widths[1:]))
    module.head_mu = nn.Linear(widths[-1], n_outputs)
    module.head_s = nn.Linear(widths[-1], n_outputs)


@torch.no_grad()
def init_trunk(module: nn.Module, generator: torch.Generator | None = None) -> None:
    """He-uniform trunk weights, zero heads and biases (seeded through ``generator``)."""
    for layer in module.layers:
        nn.init.kaiming_uniform_(layer.weight, nonlinearity="relu", generator=generator)
        nn.init.zeros_(layer.bias)
    for head in (module.head_mu, module.head_s):
        nn.init.zeros_(head.weight)
        nn.init.zeros_(head.bias)


def trunk_forward(module: nn.Module, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(head_mu(h), head_s(h))`` (B, O) each of the trunk's output ``h`` for inputs ``u`` (B, F)."""
    h = u
    for layer in module.layers:
        h = torch.relu(layer(h))  # (B, hidden_i)
    return module.head_mu(h), module.head_s(h)


class PPNNPlus(nn.Module):
    """Dense trunk -> (offset correction, log sigma) heads, with baseline and normalisation buffers."""

    def __init__(self, config: PPNNPlusConfig, *, generator: torch.Generator | None = None) -> None:
        super().__init__()
        self.config = config
        build_trunk(self, config.n_inputs, config.hidden, config.n_outputs)
        n_out = config.n_outputs
        self.register_buffer("net_inputs", torch.tensor(NET_INPUTS, dtype=torch.int64), persistent=False)
        self.register_buffer("in_mean", torch.zeros(config.n_inputs))
        self.register_buffer("in_std", torch.ones(config.n_inputs))
        self.register_buffer("base_op", torch.zeros(3, n_out))
        self.register_buffer("out_mean", torch.zeros(n_out))
        self.register_buffer("out_std", torch.ones(n_out))
        self.register_buffer("mu_scale", torch.ones(n_out))
        self.register_buffer("sigma_scale", torch.ones(n_out))
        self.reset_parameters(generator)

    @torch.no_grad()
    def reset_parameters(self, generator: torch.Generator | None = None) -> None:
        """He-uniform trunk weights, zero heads and biases (seeded through ``generator``).

        Zero heads start the network at the baseline with ``sigma = out_std``.
        """
        init_trunk(self, generator)

    @torch.no_grad()
    def set_buffers(self, **values: torch.Tensor | np.ndarray) -> None:
        """Set any of ``in_mean, in_std, base_op, out_mean, out_std, mu_scale, sigma_scale`` (shapes
        checked; stds and ``sigma_scale`` must be > 0, ``mu_scale`` in [0, 1])."""
        for name, value in values.items():
            if name not in ("in_mean", "in_std", "base_op", "out_mean", "out_std", "mu_scale", "sigma_scale"):
                raise ModelError(f"PPNNPlus.set_buffers: unknown buffer {name!r}")
            buf = getattr(self, name)
            v = torch.as_tensor(np.asarray(value) if not torch.is_tensor(value) else value, dtype=buf.dtype)
            if tuple(v.shape) != tuple(buf.shape):
                raise ModelError(f"PPNNPlus.{name}: expected shape {tuple(buf.shape)}, got {tuple(v.shape)}")
            if not bool(torch.isfinite(v).all()):
                raise ModelError(f"PPNNPlus.{name}: NaN or inf values")
            if name in ("in_std", "out_std", "sigma_scale") and not bool((v > 0).all()):
                raise ModelError(f"PPNNPlus.{name}: every entry must be > 0")
            if name == "mu_scale" and not bool(((v >= 0) & (v <= 1)).all()):
                raise ModelError("PPNNPlus.mu_scale: every entry must be in [0, 1]")
            buf.copy_(v)

    def forward(self, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Normalised network inputs (B, 5) -> normalised (mu, log-sigma) (B, n_outputs) each."""
        return trunk_forward(self, u)

    def baseline(self, features: torch.Tensor) -> torch.Tensor:
        """The fixed linear part (B, n_outputs) in mm from raw features (B, 6)."""
        return features[:, :3] @ self.base_op  # (B, 3) @ (3, O)

    @torch.no_grad()
    def predict(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Raw features (B, 6) (mm, rad, MeV) -> (offsets ``x(z_k) - x_in``, sigma), each (B, O) in mm."""
        u = (features.index_select(1, self.net_inputs) - self.in_mean) / self.in_std  # (B, 5)
        mu, s = self(u)
        offset = torch.addmm(torch.addcmul(self.out_mean, mu, self.out_std * self.mu_scale), features[:, :3],
                             self.base_op)
        sigma = torch.exp(s.clamp(*LOG_SIGMA_RANGE)) * (self.out_std * self.sigma_scale)
        return offset, sigma


def plus_features(
    pos_in_mm: np.ndarray,
    ang_in_rad: np.ndarray,
    pos_out_mm: np.ndarray,
    ang_out_rad: np.ndarray,
    other_in_mm: np.ndarray,
    other_ang_in_rad: np.ndarray,
    other_out_mm: np.ndarray,
    other_ang_out_rad: np.ndarray,
    energy_out_MeV: np.ndarray,
    *,
    length_mm: float,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """The PPNN+ features (N, 6) float32 of :data:`PLUS_FEATURES` from one projection's measurements.

    Parameters
    ----------
    pos_in_mm, ang_in_rad, pos_out_mm, ang_out_rad : (N,)
        Entry/exit position (mm) and projected angle (rad) of the projection reconstructed.
    other_in_mm, other_ang_in_rad, other_out_mm, other_ang_out_rad : (N,)
        The same of the other projection.
    energy_out_MeV : (N,)
        Exit (residual) energy, MeV.
    length_mm : float > 0
        ``z_out - z_in``, the distance between the entry and exit planes, mm.
    out : (N, 6) float32, optional
        Preallocated output.
    """
    if not float(length_mm) > 0:
        raise ModelError(f"plus_features: length_mm must be > 0, got {length_mm!r}")
    n = np.shape(pos_in_mm)[0]
    if out is None:
        out = np.empty((n, len(PLUS_FEATURES)), dtype=np.float32)
    f64 = lambda a: np.asarray(a, dtype=np.float64)  # noqa: E731 - differences in float64, stored float32
    t_in = f64(ang_in_rad)
    out[:, 0] = f64(pos_out_mm) - f64(pos_in_mm) - t_in * length_mm
    out[:, 1] = t_in
    out[:, 2] = f64(ang_out_rad) - t_in
    o_in = f64(other_ang_in_rad)
    defl = f64(other_ang_out_rad) - o_in
    sign = np.where(defl < 0, -1.0, 1.0)
    out[:, 3] = sign * (f64(other_out_mm) - f64(other_in_mm) - o_in * length_mm)
    out[:, 4] = sign * defl
    out[:, 5] = energy_out_MeV
    return out


def mlp_baseline_operator(operator: np.ndarray, z_mm: np.ndarray, *, atol: float = 1e-9) -> np.ndarray:
    """The (3, P-2) baseline of a (4, P) MLP operator in PPNN+'s coordinates (dev, theta_in, defl).

    ``operator[:, j]`` maps ``(x_in, theta_in, x_out, theta_out)`` to ``x(z_j)``
    (:func:`ppnn.reco.mlp.mlp_operator`).  With ``dx = dev + theta_in L`` and
    ``theta_out = defl + theta_in`` the offset from the entry point is
    ``x_in (M0 + M2 - 1) + dev M2 + theta_in (M1 + L M2 + M3) + defl M3``.  Translation
    invariance (``M0 + M2 = 1``) is checked to ``atol``; the entry-angle row
    ``M1 + L M2 + M3`` equals ``z_j - z_in`` for the MLP (rotation invariance; tested).

    Parameters
    ----------
    operator : (4, P) float
    z_mm : (P,) plane depths, mm (L = z_mm[-1] - z_mm[0])
    """
    op = np.asarray(operator, dtype=np.float64)
    z = np.asarray(z_mm, dtype=np.float64)
    if op.ndim != 2 or op.shape[0] != 4 or op.shape[1] < 3 or z.shape != (op.shape[1],):
        raise ModelError(f"MLP operator: expected shape (4, P) with P >= 3 and z_mm (P,), got {op.shape}, {z.shape}")
    inner = op[:, 1:-1]
    drift = float(np.max(np.abs(inner[0] + inner[2] - 1.0)))
    if drift > atol:
        raise ModelError(f"MLP operator is not translation invariant (x_in + x_out rows differ from 1 by {drift:g})")
    length = z[-1] - z[0]
    return np.stack([inner[2], inner[1] + length * inner[2] + inner[3], inner[3]])
