"""PPNN+: a path network that reads the whole measurement and predicts its own uncertainty.

The study's PPNN sees one projection's ``dx`` and ``dtheta``.  PPNN+ reads, for the
projection it reconstructs ("own", x with theta or y with phi) and the other one,
the entry and exit directions, the lateral displacement, and the exit energy, and
returns per interior depth the offset from the entry point *and* a standard
deviation.  x and y are two samples of one network (own = x, other = y and the
reverse), as in the study.

Inputs (:data:`PLUS_FEATURES`, raw units mm, rad, MeV), per sample:

* own projection: ``d_own = x_out - x_in`` (mm), ``ang_in_own = theta_in``,
  ``ang_out_own = theta_out`` (rad);
* other projection: ``d_other = y_out - y_in`` (mm), ``ang_in_other = phi_in``,
  ``ang_out_other = phi_out`` (rad), all three multiplied by the sign ``s`` of
  ``phi_out - phi_in`` (``s = +1`` at 0);
* ``energy_out`` (MeV).

What physics guarantees is built in, not learned:

* **translation invariance** in the entry position: no input depends on ``x_in`` or
  ``y_in``, and the outputs are offsets ``x(z_k) - x_in``;
* **mirror symmetry of the other projection** (a phantom of slabs is symmetric under
  y -> -y, which leaves the x path unchanged): the sign canonicalisation above makes
  the network exactly even in the other projection's inputs (``(d, a, b) -> -(d, a, b)``
  maps to the same canonical input), and continuous across ``phi_out = phi_in``;
* **the linear (Gaussian multiple-scattering) part** as a fixed baseline: the offset is
  ``baseline + learned correction`` with ``baseline = own @ base_op`` and ``base_op``
  (3, P-2) mm per (mm, rad, rad) either the least-squares linear map fitted on the
  training split (``baseline="linear"``) or the MLP operator of Schulte et al. 2008
  (``baseline="mlp"``: the rows of :func:`ppnn.reco.mlp.mlp_operator` for theta_in,
  x_out and theta_out at the interior planes, computed by the caller - the nn layer
  sits below ppnn.reco - and stored with the weights).  For the MLP the rows of x_in
  and x_out sum to 1, so ``x_in * M0 + x_out * M2 - x_in = dx * M2``: the MLP is
  exactly such a baseline (checked in the tests).

Outputs (normalised; :meth:`PPNNPlus.predict` maps them to mm)::

    offset_mm = own @ base_op + out_mean + out_std * mu_scale * mu(u)
    sigma_mm  = out_std * exp(s(u)) * sigma_scale

``u = (features - in_mean) / in_std``; ``mu`` and ``s`` are two linear heads on one
dense ReLU trunk; ``out_mean``/``out_std`` (P-2,) are the training split's mean and
standard deviation of the residual ``offset - baseline``; ``mu_scale`` and
``sigma_scale`` (P-2,) are per-depth factors fitted after training on the validation
split (1 when not fitted; see :mod:`ppnn.nn.plus_training`): the least-squares
shrinkage of the learned correction in [0, 1] (so that no depth is worse than the
baseline on the validation split) and the sigma calibration.  The mean is trained with the MSE (what the RMSE
measures), the standard deviation with the Gaussian negative log-likelihood of the
residual with the mean held fixed (``mu`` detached): a proper scoring rule for the
variance, minimised by ``sigma^2 = E[(offset - mu)^2 | inputs]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from ppnn.core.errors import ModelError
from ppnn.nn.training import PLUS_BASELINES as BASELINES
from ppnn.nn.training import PLUS_HIDDEN

__all__ = [
    "PLUS_FEATURES",
    "BASELINES",
    "PLUS_HIDDEN",
    "ARCH_TYPE",
    "LOG_SIGMA_RANGE",
    "PPNNPlusConfig",
    "PPNNPlus",
    "plus_features",
    "mlp_baseline_operator",
    "is_plus_architecture",
]

#: the inputs, in order (raw units: mm, rad, rad, mm, rad, rad, MeV)
PLUS_FEATURES: tuple[str, ...] = (
    "d_own", "ang_in_own", "ang_out_own", "d_other", "ang_in_other", "ang_out_other", "energy_out",
)
#: ``meta.json`` ``architecture.type`` of a PPNN+ model
ARCH_TYPE = "ppnn-plus"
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
        """Input feature names, in order (:data:`PLUS_FEATURES`)."""
        return PLUS_FEATURES

    @property
    def n_inputs(self) -> int:
        """Number of input features (7)."""
        return len(PLUS_FEATURES)

    def to_json_dict(self) -> dict:
        """JSON-able description (``meta.json`` ``architecture``)."""
        return {
            "type": ARCH_TYPE,
            "features": list(PLUS_FEATURES),
            "hidden": list(self.hidden),
            "n_outputs": int(self.n_outputs),
            "baseline": self.baseline,
            "heads": ["mu (offset correction)", "log sigma"],
            "activation": "relu after every trunk layer, none after the heads",
            "outputs": "offset_mm = own @ base_op + out_mean + out_std * mu_scale * mu; "
                       "sigma_mm = out_std * exp(clamp(s)) * sigma_scale",
        }

    @classmethod
    def from_json_dict(cls, d: dict) -> PPNNPlusConfig:
        """Inverse of :meth:`to_json_dict`; raises :class:`ModelError` on a bad entry."""
        if not is_plus_architecture(d):
            raise ModelError(f"meta.json architecture: not a {ARCH_TYPE} model")
        if list(d.get("features", [])) != list(PLUS_FEATURES):
            raise ModelError(f"meta.json architecture: features {d.get('features')} are not {list(PLUS_FEATURES)}")
        try:
            return cls(hidden=tuple(d["hidden"]), n_outputs=int(d["n_outputs"]), baseline=str(d["baseline"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise ModelError(f"meta.json architecture: missing or invalid field ({exc!r})") from None


class PPNNPlus(nn.Module):
    """Dense trunk -> (offset correction, log sigma) heads, with baseline and normalisation buffers."""

    def __init__(self, config: PPNNPlusConfig, *, generator: torch.Generator | None = None) -> None:
        super().__init__()
        self.config = config
        widths = (config.n_inputs, *config.hidden)
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in zip(widths[:-1], widths[1:]))
        self.head_mu = nn.Linear(widths[-1], config.n_outputs)
        self.head_s = nn.Linear(widths[-1], config.n_outputs)
        n_out = config.n_outputs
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
        for layer in self.layers:
            nn.init.kaiming_uniform_(layer.weight, nonlinearity="relu", generator=generator)
            nn.init.zeros_(layer.bias)
        for head in (self.head_mu, self.head_s):
            nn.init.zeros_(head.weight)
            nn.init.zeros_(head.bias)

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
        """Normalised features (B, 7) -> normalised (mu, log-sigma) (B, n_outputs) each."""
        h = u
        for layer in self.layers:
            h = torch.relu(layer(h))  # (B, hidden_i)
        return self.head_mu(h), self.head_s(h)  # (B, O), (B, O)

    def baseline(self, features: torch.Tensor) -> torch.Tensor:
        """The fixed linear part (B, n_outputs) in mm from raw features (B, 7)."""
        return features[:, :3] @ self.base_op  # (B, 3) @ (3, O)

    @torch.no_grad()
    def predict(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Raw features (B, 7) (mm, rad, MeV) -> (offsets ``x(z_k) - x_in``, sigma), each (B, O) in mm."""
        u = (features - self.in_mean) / self.in_std  # (B, 7)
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
    out: np.ndarray | None = None,
) -> np.ndarray:
    """The PPNN+ input (N, 7) float32 of :data:`PLUS_FEATURES` from one projection's measurements.

    Parameters
    ----------
    pos_in_mm, ang_in_rad, pos_out_mm, ang_out_rad : (N,)
        Entry/exit position (mm) and projected angle (rad) of the projection reconstructed.
    other_in_mm, other_ang_in_rad, other_out_mm, other_ang_out_rad : (N,)
        The same of the other projection.
    energy_out_MeV : (N,)
        Exit (residual) energy, MeV.
    out : (N, 7) float32, optional
        Preallocated output.
    """
    n = np.shape(pos_in_mm)[0]
    if out is None:
        out = np.empty((n, len(PLUS_FEATURES)), dtype=np.float32)
    np.subtract(pos_out_mm, pos_in_mm, out=out[:, 0], casting="same_kind")
    out[:, 1] = ang_in_rad
    out[:, 2] = ang_out_rad
    da = np.asarray(other_ang_out_rad, dtype=np.float64) - np.asarray(other_ang_in_rad, dtype=np.float64)
    sign = np.where(da < 0, -1.0, 1.0)
    out[:, 3] = sign * (np.asarray(other_out_mm, dtype=np.float64) - np.asarray(other_in_mm, dtype=np.float64))
    out[:, 4] = sign * np.asarray(other_ang_in_rad, dtype=np.float64)
    out[:, 5] = sign * np.asarray(other_ang_out_rad, dtype=np.float64)
    out[:, 6] = energy_out_MeV
    return out


def mlp_baseline_operator(operator: np.ndarray, *, atol: float = 1e-9) -> np.ndarray:
    """The (3, P-2) baseline of a (4, P) MLP operator: rows theta_in, x_out, theta_out, interior columns.

    ``operator[:, j]`` maps ``(x_in, theta_in, x_out, theta_out)`` to ``x(z_j)``
    (:func:`ppnn.reco.mlp.mlp_operator`).  The offset from the entry point is
    ``x_in (M0 + M2 - 1) + theta_in M1 + dx M2 + theta_out M3``; translation
    invariance (``M0 + M2 = 1``) is checked to ``atol``, so the offset is exactly
    ``(dx, theta_in, theta_out) @ [M2; M1; M3]``.
    """
    op = np.asarray(operator, dtype=np.float64)
    if op.ndim != 2 or op.shape[0] != 4 or op.shape[1] < 3:
        raise ModelError(f"MLP operator: expected shape (4, P) with P >= 3, got {op.shape}")
    inner = op[:, 1:-1]
    drift = float(np.max(np.abs(inner[0] + inner[2] - 1.0)))
    if drift > atol:
        raise ModelError(f"MLP operator is not translation invariant (x_in + x_out rows differ from 1 by {drift:g})")
    return np.stack([inner[2], inner[1], inner[3]])
