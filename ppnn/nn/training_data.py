"""Training samples of the PPNN and PPNN+: :class:`TrainingData`, its readers and the split by track.

x (with theta) and y (with phi) of every track are two samples of one network, as
in the study; the train/validation split (:func:`split_tracks`) is made by *track*,
so the x and y samples of a track are on the same side.  Positions mm, angles rad,
energies MeV.
"""

from __future__ import annotations

import os
from pathlib import Path
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ppnn.core.errors import PPNNError, TrackSetError
from ppnn.io.trackset import open_trackset, require_interior_truth

__all__ = ["TrainingData", "training_data_from_arrays", "training_data_from_trackset", "load_training_data",
           "split_tracks"]


@dataclass(frozen=True)
class TrainingData:
    """Training samples: one per track and projection (x samples then y samples).

    Attributes
    ----------
    z_mm : (P,) float64 plane depths, mm
    pos_in_mm, ang_in_rad, pos_out_mm, ang_out_rad : (S,) float32 entry/exit position
        (mm) and projected angle (rad) of each sample
    offsets_mm : (S, P-2) float32 target x(z_k) - x_in at the interior planes, mm
    n_tracks : int
        Tracks; S = n_projections * n_tracks and sample s belongs to track s % n_tracks.
    energy_MeV, phantom, physics : provenance of the tracks
    provenance : dict
        JSON-able: file, seed, source, protons_simulated, ...
    energy_out_MeV : (n_tracks,) float32 or None
        Exit energy per track, MeV (an input of PPNN+; None when not read).
    """

    z_mm: np.ndarray
    pos_in_mm: np.ndarray
    ang_in_rad: np.ndarray
    pos_out_mm: np.ndarray
    ang_out_rad: np.ndarray
    offsets_mm: np.ndarray
    n_tracks: int
    energy_MeV: float
    phantom: dict | None = None
    physics: str = "unknown"
    provenance: dict = field(default_factory=dict)
    energy_out_MeV: np.ndarray | None = None

    def __post_init__(self) -> None:
        s = self.offsets_mm.shape[0]
        if self.offsets_mm.ndim != 2 or self.offsets_mm.shape[1] != len(self.z_mm) - 2:
            raise PPNNError(
                f"TrainingData.offsets_mm: expected shape (S, {len(self.z_mm) - 2}), got {self.offsets_mm.shape}"
            )
        for name in ("pos_in_mm", "ang_in_rad", "pos_out_mm", "ang_out_rad"):
            if getattr(self, name).shape != (s,):
                raise PPNNError(f"TrainingData.{name}: expected shape ({s},), got {getattr(self, name).shape}")
        if self.n_tracks < 1 or s % self.n_tracks:
            raise PPNNError(f"TrainingData.n_tracks: {self.n_tracks} does not divide the {s} samples")
        if self.energy_out_MeV is not None and np.shape(self.energy_out_MeV) != (self.n_tracks,):
            raise PPNNError(f"TrainingData.energy_out_MeV: expected shape ({self.n_tracks},), "
                            f"got {np.shape(self.energy_out_MeV)}")

    @property
    def n_samples(self) -> int:
        """S, the number of samples."""
        return int(self.offsets_mm.shape[0])


def training_data_from_arrays(
    z_mm: np.ndarray,
    x_mm: np.ndarray,
    theta_in_rad: np.ndarray,
    theta_out_rad: np.ndarray,
    y_mm: np.ndarray | None = None,
    phi_in_rad: np.ndarray | None = None,
    phi_out_rad: np.ndarray | None = None,
    *,
    energy_MeV: float,
    phantom: dict | None = None,
    physics: str = "unknown",
    provenance: dict | None = None,
    energy_out_MeV: np.ndarray | None = None,
) -> TrainingData:
    """Samples from track arrays: x (N, P) with theta (N,), and optionally y with phi
    (and the exit energies (N,) MeV, for PPNN+)."""
    z = np.asarray(z_mm, dtype=np.float64)
    blocks = [(x_mm, theta_in_rad, theta_out_rad)]
    if y_mm is not None:
        if phi_in_rad is None or phi_out_rad is None:
            raise PPNNError("training_data_from_arrays: y_mm needs phi_in_rad and phi_out_rad")
        blocks.append((y_mm, phi_in_rad, phi_out_rad))
    n = np.asarray(x_mm).shape[0]
    p = len(z)
    for pos, a_in, a_out in blocks:
        if np.shape(pos) != (n, p):
            raise PPNNError(f"training_data_from_arrays: positions must have shape ({n}, {p}), got {np.shape(pos)}")
        if np.shape(a_in) != (n,) or np.shape(a_out) != (n,):
            raise PPNNError(f"training_data_from_arrays: angles must have shape ({n},)")
    s = n * len(blocks)
    offsets = np.empty((s, p - 2), dtype=np.float32)
    pin, ain, pout, aout = (np.empty(s, dtype=np.float32) for _ in range(4))
    for b, (pos, a_in, a_out) in enumerate(blocks):
        pos = np.asarray(pos)
        sl = slice(b * n, (b + 1) * n)
        np.subtract(pos[:, 1:-1], pos[:, :1], out=offsets[sl], casting="same_kind")
        pin[sl], pout[sl], ain[sl], aout[sl] = pos[:, 0], pos[:, -1], a_in, a_out
    for name, a in (("positions", offsets), ("angles", ain), ("angles", aout)):
        if not np.all(np.isfinite(a)):
            raise PPNNError(f"training_data_from_arrays: {name} contain NaN or inf")
    return TrainingData(
        z_mm=z, pos_in_mm=pin, ang_in_rad=ain, pos_out_mm=pout, ang_out_rad=aout, offsets_mm=offsets,
        n_tracks=n, energy_MeV=float(energy_MeV), phantom=phantom, physics=str(physics),
        provenance=dict(provenance or {}),
        energy_out_MeV=None if energy_out_MeV is None else np.asarray(energy_out_MeV, dtype=np.float32),
    )


def _meta_provenance(meta: Any) -> dict:
    return {
        "seed": getattr(meta, "seed", None),
        "protons_simulated": getattr(meta, "protons_simulated", None),
        "source": getattr(meta, "source", None),
        "software_version": getattr(meta, "software_version", None),
    }


def training_data_from_trackset(ts: Any, *, file: str | None = None) -> TrainingData:
    """Samples (x and y) from a :class:`ppnn.io.trackset.TrackSet`."""
    return training_data_from_arrays(
        ts.z_mm, ts.x_mm, ts.theta_in_rad, ts.theta_out_rad, ts.y_mm, ts.phi_in_rad, ts.phi_out_rad,
        energy_MeV=ts.meta.energy_MeV, phantom=ts.meta.phantom, physics=ts.meta.physics,
        provenance={"file": file, "n_tracks": int(ts.x_mm.shape[0]), **_meta_provenance(ts.meta)},
        energy_out_MeV=getattr(ts, "energy_out_MeV", None),
    )


def load_training_data(
    path: str | os.PathLike, *, max_tracks: int | None = None, chunk_size: int = 100_000
) -> TrainingData:
    """Samples from a track-set HDF5 file, read in chunks (memory O(samples) + O(chunk)).

    The first ``max_tracks`` tracks are used (all by default).
    """
    path = Path(path)
    if not path.exists():
        raise TrackSetError(f"track-set file {path} does not exist")
    fields = ["x_mm", "y_mm", "theta_in_rad", "theta_out_rad", "phi_in_rad", "phi_out_rad", "energy_out_MeV"]
    with open_trackset(path) as reader:
        require_interior_truth(reader, "training (the true path is the target)")  # a two-plane scan: one line
        z = np.asarray(reader.z_mm, dtype=np.float64)
        n_all = int(reader.n_tracks)
        n = n_all if max_tracks is None else min(n_all, int(max_tracks))
        if n < 2:
            raise TrackSetError(f"{path}: {n} track(s); at least 2 are needed to train")
        p = len(z)
        offsets = np.empty((2 * n, p - 2), dtype=np.float32)
        pin, ain, pout, aout = (np.empty(2 * n, dtype=np.float32) for _ in range(4))
        e_out = np.empty(n, dtype=np.float32)
        start = 0
        for chunk in reader.iter_chunks(chunk_size=chunk_size, fields=fields):
            if start >= n:
                break
            m = min(len(chunk["x_mm"]), n - start)
            e_out[start : start + m] = chunk["energy_out_MeV"][:m]
            for b, (pk, ik, ok) in enumerate(
                (("x_mm", "theta_in_rad", "theta_out_rad"), ("y_mm", "phi_in_rad", "phi_out_rad"))
            ):
                pos = np.asarray(chunk[pk][:m])
                sl = slice(b * n + start, b * n + start + m)
                np.subtract(pos[:, 1:-1], pos[:, :1], out=offsets[sl], casting="same_kind")
                pin[sl], pout[sl] = pos[:, 0], pos[:, -1]
                ain[sl], aout[sl] = chunk[ik][:m], chunk[ok][:m]
            start += m
        if start != n:
            raise TrackSetError(f"{path}: expected {n} tracks from the reader, got {start}")
        meta = reader.meta
    prov = {"file": str(path), "n_tracks": n, "n_tracks_in_file": n_all, **_meta_provenance(meta)}
    return TrainingData(
        z_mm=z, pos_in_mm=pin, ang_in_rad=ain, pos_out_mm=pout, ang_out_rad=aout, offsets_mm=offsets,
        n_tracks=n, energy_MeV=float(meta.energy_MeV), phantom=meta.phantom, physics=str(meta.physics),
        provenance=prov, energy_out_MeV=e_out,
    )


def split_tracks(n_tracks: int, n_proj: int, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray, int, int]:
    """Sample indices (train, val) and track counts of the seeded split by track.

    Tracks ``0..n_tracks-1`` are permuted with ``numpy.random.default_rng(seed)``; the
    first ``round(val_fraction * n_tracks)`` are validation tracks.  Sample ``s`` of
    projection ``b`` of track ``t`` is ``b * n_tracks + t``.
    """
    perm = np.random.default_rng(seed).permutation(n_tracks)
    n_val = max(1, min(n_tracks - 1, int(round(val_fraction * n_tracks))))
    val_t, train_t = np.sort(perm[:n_val]), np.sort(perm[n_val:])
    block = n_tracks * np.arange(n_proj)[:, None]
    return (train_t[None, :] + block).ravel(), (val_t[None, :] + block).ravel(), len(train_t), n_val
