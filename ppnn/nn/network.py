"""The Proton Path Neural Network (PPNN) of Ackernley, Casse and Cristoforetti.

A small fully connected network: the inputs are the differences between exit and
entry measurements of one transverse projection, ``dx = x_out - x_in`` (mm) and
``dtheta = theta_out - theta_in`` (rad); four dense layers of 24, 48, 96 and
P - 2 = 199 nodes with a ReLU after each of the first three (study, section
"Proton Path Neural Network"). The outputs are the P - 2 interior points of the
path as offsets from the entry point, ``x(z_k) - x_in`` in mm (the study's beam
enters at x_in = 0, so these are its "points"; with the offset the network is
translation invariant, as its inputs are).  x (with theta) and y (with phi) are
two samples of the same network.

Normalisation is part of the module: ``in_mean``/``in_std`` (per input feature)
and ``out_mean``/``out_std`` (per output, mm) are buffers saved with the weights;
``forward`` works in normalised units (what training optimises), ``predict``
maps raw features to offsets in mm.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from ppnn.core.errors import ModelError
from ppnn.nn.network_config import FEATURES, PPNNConfig  # torch-free: read by the loaders and the numba kernels

__all__ = ["FEATURES", "PPNNConfig", "PPNN", "count_parameters", "feature_matrix"]

class PPNN(nn.Module):
    """Dense network (features) -> (interior offsets), normalisation as buffers."""

    def __init__(self, config: PPNNConfig, *, generator: torch.Generator | None = None) -> None:
        super().__init__()
        self.config = config
        widths = (config.n_inputs, *config.hidden, config.n_outputs)
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in zip(widths[:-1], widths[1:]))
        self.register_buffer("in_mean", torch.zeros(config.n_inputs))
        self.register_buffer("in_std", torch.ones(config.n_inputs))
        self.register_buffer("out_mean", torch.zeros(config.n_outputs))
        self.register_buffer("out_std", torch.ones(config.n_outputs))
        if config.linear_baseline:
            self.register_buffer("out_linear", torch.zeros(config.n_inputs, config.n_outputs))
        self.reset_parameters(generator)

    @torch.no_grad()
    def reset_parameters(self, generator: torch.Generator | None = None) -> None:
        """He (Kaiming) uniform weights before each ReLU, Glorot uniform for the linear
        output layer, zero biases; seeded through ``generator`` (no global RNG state)."""
        for i, layer in enumerate(self.layers):
            if i < len(self.layers) - 1:
                nn.init.kaiming_uniform_(layer.weight, nonlinearity="relu", generator=generator)
            else:
                nn.init.xavier_uniform_(layer.weight, generator=generator)
            nn.init.zeros_(layer.bias)

    @torch.no_grad()
    def set_normalisation(
        self, in_mean: torch.Tensor, in_std: torch.Tensor, out_mean: torch.Tensor, out_std: torch.Tensor
    ) -> None:
        """Set the input (per feature) and output (per plane, mm) mean and std."""
        for name, value in (("in_mean", in_mean), ("in_std", in_std), ("out_mean", out_mean), ("out_std", out_std)):
            buf = getattr(self, name)
            value = torch.as_tensor(value, dtype=buf.dtype)
            if value.shape != buf.shape:
                raise ModelError(f"normalisation {name}: expected shape {tuple(buf.shape)}, got {tuple(value.shape)}")
            if name.endswith("std") and not bool((value > 0).all()):
                raise ModelError(f"normalisation {name}: every entry must be > 0")
            buf.copy_(value)

    @torch.no_grad()
    def set_linear_baseline(self, out_linear: torch.Tensor) -> None:
        """Set the (n_inputs, n_outputs) linear map (mm per normalised input unit)."""
        if not self.config.linear_baseline:
            raise ModelError("set_linear_baseline: this PPNN was built with linear_baseline=False")
        value = torch.as_tensor(out_linear, dtype=self.out_linear.dtype)
        if value.shape != self.out_linear.shape:
            raise ModelError(f"out_linear: expected shape {tuple(self.out_linear.shape)}, got {tuple(value.shape)}")
        self.out_linear.copy_(value)

    def forward(self, u: torch.Tensor) -> torch.Tensor:
        """Normalised features (B, n_inputs) -> normalised offsets (B, n_outputs)."""
        for layer in self.layers[:-1]:
            u = torch.relu(layer(u))  # (B, hidden_i)
        return self.layers[-1](u)  # (B, n_outputs)

    @torch.no_grad()
    def predict(self, features: torch.Tensor) -> torch.Tensor:
        """Raw features (B, n_inputs) in mm / rad -> offsets x(z_k) - x_in (B, n_outputs) in mm."""
        u = (features - self.in_mean) / self.in_std  # (B, n_inputs)
        y = self(u) * self.out_std + self.out_mean  # (B, n_outputs)
        if self.config.linear_baseline:
            y = torch.addmm(y, u, self.out_linear)  # + (B, n_inputs) @ (n_inputs, n_outputs)
        return y


def count_parameters(net: nn.Module) -> int:
    """Number of trainable parameters (weights and biases, normalisation excluded)."""
    return sum(p.numel() for p in net.parameters() if p.requires_grad)


def feature_matrix(
    features: tuple[str, ...],
    x_in_mm,
    theta_in_rad,
    x_out_mm,
    theta_out_rad,
    *,
    out=None,
):
    """Build the network input (N, n_features) float32 from measurements (N,).

    Parameters
    ----------
    features : tuple of str
        Names from :data:`FEATURES`: ``dx = x_out - x_in`` (mm), ``dtheta =
        theta_out - theta_in`` (rad), ``theta_in``, ``theta_out`` (rad).
    x_in_mm, theta_in_rad, x_out_mm, theta_out_rad : array_like (N,)
        Entry/exit position (mm) and projected angle (rad) of one transverse projection.
    out : numpy.ndarray (N, n_features) float32, optional
        Preallocated output.
    """
    n = len(x_in_mm)
    if out is None:
        out = np.empty((n, len(features)), dtype=np.float32)
    for j, name in enumerate(features):
        if name == "dx":
            np.subtract(x_out_mm, x_in_mm, out=out[:, j], casting="same_kind")
        elif name == "dtheta":
            np.subtract(theta_out_rad, theta_in_rad, out=out[:, j], casting="same_kind")
        elif name == "theta_in":
            out[:, j] = theta_in_rad
        elif name == "theta_out":
            out[:, j] = theta_out_rad
        else:
            raise ModelError(f"unknown PPNN feature {name!r}; expected one of {list(FEATURES)}")
    return out
