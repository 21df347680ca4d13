"""``ppnn-pwl``: the PPNN evaluated exactly as a piecewise-affine map of (dx, dtheta), numba.

A ReLU network of two inputs is piecewise affine in them; the tables that map a track
to its region and the region's affine map are built by :func:`ppnn.nn.pwl.region_tables`
and read by :func:`ppnn.nn.pwl.pwl_kernel`, one compiled pass over the tracks.  Tracks
outside the grid or in no candidate region get the exact dense pass (the forward pass of
:class:`ppnn.reco.ppnn_fused.FusedPPNN`) in the same kernel.  Units: positions mm, angles
rad.  Shapes: inputs (N,), outputs (N, P).
"""

from __future__ import annotations

import numpy as np

from ppnn.core.parallel import check_io, dynamic_schedule
from ppnn.nn.pwl import pwl_kernel, region_tables
from ppnn.reco.ppnn_fused import FusedPPNN

__all__ = ["PiecewiseLinearPPNN"]


class PiecewiseLinearPPNN:
    """Exact piecewise-affine evaluation of a 2-input ReLU PPNN (:func:`ppnn.nn.pwl.region_tables`).

    Parameters
    ----------
    net : ppnn.nn.network.PPNN (or a model read without torch, see :func:`ppnn.nn.pwl.network_arrays`)
        with exactly two input features.
    features : tuple of str (e.g. ``("dx", "dtheta")``).
    z_mm : (P,) plane depths, mm.
    grid : int
        Cells per axis of the coarse grid over the input domain.
    subgrid : int
        Sub-cells per axis in each coarse cell that a region boundary crosses.
    half_width_sigma : float
        Domain: ``in_mean +- half_width_sigma * in_std`` of each feature (the
        network's stored normalisation); tracks outside use the exact fallback.
    block_points : int
        Grid points evaluated per block at construction (bounds its memory).

    Notes
    -----
    Activation patterns are identified by a 64-bit hash of their bits (a collision
    between two of the few thousand patterns has probability ~1e-12).  Patterns
    at grid corners are evaluated in float64; a float32 track on the far side of a
    boundary within rounding of a corner gets the neighbouring region's map, which
    agrees there (the network is continuous).
    """

    name = "ppnn-pwl"
    #: names of the look-up tables (attributes; :meth:`tables`, :meth:`from_tables`)
    TABLE_ARRAYS: tuple[str, ...] = ("_lo", "_inv_h", "_table", "_sub", "_tests", "_maps")

    def __init__(self, net, features, z_mm, *, grid: int = 256, subgrid: int = 8,
                 half_width_sigma: float = 5.0, block_points: int = 65_536) -> None:
        self.features = tuple(features)
        if len(self.features) != 2:
            raise ValueError(f"PiecewiseLinearPPNN: needs exactly 2 input features, got {self.features}")
        if grid < 1 or subgrid < 1:
            raise ValueError(f"PiecewiseLinearPPNN: grid and subgrid must be >= 1, got {grid}, {subgrid}")
        self._fused = FusedPPNN(net, features, z_mm)
        self.z_mm = self._fused.z_mm
        self.grid, self.subgrid = int(grid), int(subgrid)
        t = region_tables(net, grid=self.grid, subgrid=self.subgrid, half_width_sigma=half_width_sigma,
                          block_points=block_points)
        self._set_tables({f"_{k}": t[k] for k in ("lo", "inv_h", "table", "sub", "tests", "maps")},
                         t["n_regions"], t["n_mixed_cells"], t["domain"])

    @classmethod
    def from_tables(cls, net, features, z_mm, tables: dict[str, np.ndarray], *, grid: int, subgrid: int,
                    n_regions: int, n_mixed_cells: int) -> PiecewiseLinearPPNN:
        """The estimator of tables saved from :meth:`tables` (e.g. memory-mapped ``.npy`` files).

        ``tables``: ``{name: array}`` for every name of :data:`TABLE_ARRAYS`; ``net``,
        ``features`` and ``z_mm`` as for the constructor (the dense fallback is rebuilt).
        """
        est = cls.__new__(cls)
        est.features = tuple(features)
        est._fused = FusedPPNN(net, features, z_mm)
        est.z_mm = est._fused.z_mm
        est.grid, est.subgrid = int(grid), int(subgrid)
        est._set_tables({k: np.ascontiguousarray(tables[k]) for k in cls.TABLE_ARRAYS}, n_regions, n_mixed_cells)
        return est

    def tables(self) -> dict[str, np.ndarray]:
        """``{name: array}`` of the look-up tables (:data:`TABLE_ARRAYS`), for :meth:`from_tables`."""
        return {k: getattr(self, k) for k in self.TABLE_ARRAYS}

    def _set_tables(self, tables: dict[str, np.ndarray], n_regions: int, n_mixed_cells: int,
                    domain: list[tuple[float, float]] | None = None) -> None:
        """Keep the tables; ``domain`` [(lo, hi)] per feature (default: from ``_lo``, ``_inv_h`` and the grid)."""
        for k in self.TABLE_ARRAYS:
            setattr(self, k, tables[k])
        self.n_regions, self.n_mixed_cells = int(n_regions), int(n_mixed_cells)
        if domain is None:
            hi = self._lo + self.grid / self._inv_h
            domain = [(float(a), float(b)) for a, b in zip(self._lo, hi)]
        self.domain = domain
        self.last_fallback_fraction = float("nan")

    def predict(self, x_in_mm, theta_in_rad, x_out_mm, theta_out_rad, *, out=None) -> np.ndarray:
        """(N,) inputs -> (N, P) positions in mm (endpoints = measured).

        Sets :attr:`last_fallback_fraction` (tracks evaluated by the dense fallback).
        """
        arrays, out = check_io((x_in_mm, theta_in_rad, x_out_mm, theta_out_rad), out, self.z_mm.size)
        arrays = [a.astype(np.float32, copy=False) for a in arrays]
        n = out.shape[0]
        if n:
            fu = self._fused
            with dynamic_schedule():
                n_dense = pwl_kernel(fu.ws, fu.bs, fu.lw, fu.lb, fu.codes, self._lo, self._inv_h, self.grid,
                                     self.subgrid, self._table, self._sub, self._tests, self._maps, *arrays, out)
            self.last_fallback_fraction = n_dense / n
        return out

    def metadata(self) -> dict:
        """Method name, grid, number of regions and the last fallback fraction."""
        return {"method": self.name, "grid": self.grid, "subgrid": self.subgrid,
                "domain": self.domain, "n_regions": self.n_regions,
                "n_mixed_cells": self.n_mixed_cells,
                "last_fallback_fraction": self.last_fallback_fraction,
                "table_bytes": int(sum(getattr(self, k).nbytes for k in self.TABLE_ARRAYS))}
