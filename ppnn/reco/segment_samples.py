"""Training and test samples of the segment path (:mod:`ppnn.reco.ppnn_segment`) from the Monte Carlo.

Each object of a family (:mod:`ppnn.sim.random_objects`) is simulated by the slab transport
(1 mm planes, the validated step); its hull points are its faces (z = 0 and L, where a hull
would cut it in air: the lines in air are straight).  Per track and projection: the inputs of
:func:`ppnn.nn.segment_net.segment_features` (the exit energy gives the WEPL), the true
position at ``t_k L`` (linear interpolation between the 1 mm planes), the segment MLP at the
same depths (:func:`ppnn.reco.ppnn_segment.segment_coefficients`), and the target
``(x_true - x_MLP) / scale_mm``.  Samples are ordered projection-major: all x samples, then
all y samples (``b * n_tracks + t``), as the trainer's split by track expects.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ppnn.core.errors import PPNNError
from ppnn.nn.segment_net import segment_features, segment_grid
from ppnn.reco.ppnn_segment import measured_wepl_mm, segment_coefficients
from ppnn.reco.segments import segment_paths
from ppnn.sim.random_objects import ObjectFamily, RandomObject, random_objects
from ppnn.sim.transport import simulate
from ppnn.sim.transport_config import SimulationConfig

__all__ = ["SegmentSamples", "object_samples", "family_samples"]


@dataclass
class SegmentSamples:
    """Samples (S = 2 n_tracks): ``features`` (S, 7) float32, ``targets`` (S, K) float32,
    ``scale_mm`` (S,), ``mlp_error_mm`` (S, K) float32 (MLP minus truth), ``energy_MeV``,
    ``length_mm``, ``wepl_mm`` (S,), ``nuclear`` (S,) int8, ``object_index`` (S,) int32."""

    features: np.ndarray
    targets: np.ndarray
    scale_mm: np.ndarray
    mlp_error_mm: np.ndarray
    energy_MeV: np.ndarray
    length_mm: np.ndarray
    wepl_mm: np.ndarray
    nuclear: np.ndarray
    object_index: np.ndarray

    @property
    def n_tracks(self) -> int:
        """Tracks (half the samples)."""
        return self.features.shape[0] // 2


def _at_depths(x_mm: np.ndarray, z_mm: np.ndarray, depths_mm: np.ndarray) -> np.ndarray:
    """(n, K) positions at ``depths_mm`` by linear interpolation between the planes ``z_mm``."""
    j = np.clip(np.searchsorted(z_mm, depths_mm, side="right") - 1, 0, z_mm.size - 2)
    w = (depths_mm - z_mm[j]) / (z_mm[j + 1] - z_mm[j])
    return x_mm[:, j] * (1.0 - w) + x_mm[:, j + 1] * w


def object_samples(obj: RandomObject, *, physics: str, n_protons: int, index: int = 0) -> dict[str, np.ndarray]:
    """The x and y samples of one object's tracks (dict of arrays, x block then y block)."""
    ts = simulate(SimulationConfig(obj.phantom, obj.energy_MeV, physics, int(n_protons), obj.seed))
    z = np.asarray(ts.z_mm, dtype=np.float64)
    length = float(z[-1] - z[0])
    t = segment_grid()
    depths = z[0] + t * length
    grid = np.concatenate([[z[0]], depths, [z[-1]]])
    n = ts.x_mm.shape[0]
    e_in = np.full(n, obj.energy_MeV)
    wepl = measured_wepl_mm(e_in, ts.energy_out_MeV)
    za, zb = np.full(n, z[0]), np.full(n, z[-1])
    coeffs = segment_coefficients(obj.energy_MeV)
    proj = {}
    for axis, ang in (("x", "theta"), ("y", "phi")):
        pos = np.asarray(getattr(ts, f"{axis}_mm"), dtype=np.float64)
        a_in = np.asarray(getattr(ts, f"{ang}_in_rad"), dtype=np.float64)
        a_out = np.asarray(getattr(ts, f"{ang}_out_rad"), dtype=np.float64)
        meas = (pos[:, 0], a_in, pos[:, -1], a_out)
        mlp = segment_paths("mlp", grid, *meas, za, zb, coefficients=coeffs)[:, 1:-1]
        dev = pos[:, -1] - pos[:, 0] - np.tan(a_in) * length
        proj[axis] = (dev, a_out - a_in, mlp, _at_depths(pos, z, depths))
    out: dict[str, list[np.ndarray]] = {k: [] for k in ("features", "targets", "scale_mm", "mlp_error_mm")}
    for own, other in (("x", "y"), ("y", "x")):
        dev, defl, mlp, truth = proj[own]
        f, scale = segment_features(dev, defl, proj[other][0], proj[other][1], np.full(n, length), wepl, e_in)
        out["features"].append(f)
        out["targets"].append(((truth - mlp) / scale[:, None]).astype(np.float32))
        out["scale_mm"].append(scale)
        out["mlp_error_mm"].append((mlp - truth).astype(np.float32))
    res = {k: np.concatenate(v) for k, v in out.items()}
    res |= {"energy_MeV": np.full(2 * n, obj.energy_MeV), "length_mm": np.full(2 * n, length),
            "wepl_mm": np.r_[wepl, wepl], "nuclear": np.r_[ts.nuclear, ts.nuclear].astype(np.int8),
            "object_index": np.full(2 * n, index, dtype=np.int32)}
    return res


def family_samples(family: ObjectFamily, *, progress: Callable[[int, int], None] | None = None) -> SegmentSamples:
    """The samples of every object of ``family`` (projection-major over all tracks)."""
    parts = []
    objects = random_objects(family)
    for i, obj in enumerate(objects):
        parts.append(object_samples(obj, physics=family.physics, n_protons=family.protons_per_object, index=i))
        if progress is not None:
            progress(i + 1, len(objects))
    if not parts:
        raise PPNNError("segment samples: the family has no object")
    halves = {k: ([p[k][: p[k].shape[0] // 2] for p in parts], [p[k][p[k].shape[0] // 2:] for p in parts])
              for k in parts[0]}
    cat = {k: np.concatenate(xs + ys) for k, (xs, ys) in halves.items()}
    return SegmentSamples(**cat)
