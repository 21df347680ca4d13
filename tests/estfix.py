"""Shared inputs of the estimator tests: seeded entry/exit measurements and a random PPNN."""

from __future__ import annotations

import numpy as np
import torch

from ppnn.sim.synthetic import measurement_args, synthetic_measurements
from ppnn.nn.network import PPNN, PPNNConfig

__all__ = ["Z", "measurements", "args_of", "random_ppnn"]

Z = np.linspace(0.0, 200.0, 201)  # the study's planes, mm


def measurements(n: int = 3000, seed: int = 7) -> dict[str, np.ndarray]:
    """Entry/exit measurements (N,) with the spreads of 200 MeV protons after 200 mm water."""
    return synthetic_measurements(n, seed=seed)


def args_of(d: dict[str, np.ndarray], rows=slice(None)) -> tuple[np.ndarray, ...]:
    """``(x_in_mm, theta_in_rad, x_out_mm, theta_out_rad)`` of a measurement dict."""
    return measurement_args(d, rows)


def random_ppnn(seed: int = 3) -> PPNN:
    """A PPNN of the study's shape with random weights *and biases*, so that ReLU
    boundaries cross the data domain everywhere (harder for the piecewise form
    than zero-bias initialisation, whose boundaries all meet at the origin)."""
    g = torch.Generator().manual_seed(seed)
    m = PPNN(PPNNConfig(), generator=g).eval()
    with torch.no_grad():
        for layer in m.layers:
            layer.bias.copy_(0.5 * torch.randn(layer.bias.shape, generator=g))
    m.set_normalisation(torch.tensor([0.1, 0.0]), torch.tensor([3.6, 0.0385]),
                        torch.linspace(0.0, 1.0, 199), torch.full((199,), 2.0))
    return m
