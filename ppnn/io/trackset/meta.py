"""Track-set metadata (:class:`TrackSetMeta`) and the check that a set holds true interior paths.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ppnn.core.errors import TrackSetError
from ppnn.io.trackset.schema import FORMAT_NAME

__all__ = [
    "TrackSetMeta",
    "require_interior_truth",
]


@dataclass(frozen=True)
class TrackSetMeta:
    """Provenance of a track set (stored as HDF5 file attributes).

    Parameters
    ----------
    phantom : dict
        JSON-able description, e.g. ``{"name": "water", "slabs": [{"material":
        "G4_WATER", "thickness_mm": 200.0}]}``.
    energy_MeV : float > 0
        Beam kinetic energy, MeV.
    physics : str
        ``"em"``, ``"full"`` or free text for imports (``"gate:QGSP_BIC"``).
    seed : int or None
        Seed of the random process that made the tracks (None: unknown).
    protons_simulated : int >= 0
        Primaries started (tracks kept <= this).
    software_version : str
        ``ppnn.__version__`` of the writer.
    source : str
        ``"ppnn-simulator"``, ``"gate-import"``, ``"synthetic"``, ...
    extra : dict
        JSON-able free metadata (beam, timing, nuclear statistics, ...).
    interior_truth : bool
        True: ``x_mm``/``y_mm`` at the interior planes are the true path (simulations,
        GATE runs with planes through the phantom).  False: only the entrance and exit
        planes are measurements and nothing is known in between (a two-plane GATE
        scan); figures that compare paths with the truth refuse such a set.
    """

    phantom: dict
    energy_MeV: float
    physics: str
    seed: int | None
    protons_simulated: int
    software_version: str
    source: str = "ppnn-simulator"
    extra: dict = field(default_factory=dict)
    interior_truth: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.phantom, Mapping):
            raise TrackSetError(f"TrackSetMeta.phantom must be a dict, got {type(self.phantom).__name__}")
        try:
            e = float(self.energy_MeV)
        except (TypeError, ValueError):
            raise TrackSetError(f"TrackSetMeta.energy_MeV must be a number, got {self.energy_MeV!r}") from None
        if not (math.isfinite(e) and e > 0):
            raise TrackSetError(f"TrackSetMeta.energy_MeV must be finite and > 0 MeV, got {self.energy_MeV!r}")
        object.__setattr__(self, "energy_MeV", e)
        if not isinstance(self.physics, str):
            raise TrackSetError(f"TrackSetMeta.physics must be a str, got {self.physics!r}")
        if self.seed is not None:
            if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)):
                raise TrackSetError(f"TrackSetMeta.seed must be an int or None, got {self.seed!r}")
            object.__setattr__(self, "seed", int(self.seed))
        ps = self.protons_simulated
        if isinstance(ps, bool) or not isinstance(ps, (int, np.integer)) or ps < 0:
            raise TrackSetError(f"TrackSetMeta.protons_simulated must be an int >= 0, got {ps!r}")
        object.__setattr__(self, "protons_simulated", int(ps))
        for name in ("software_version", "source"):
            if not isinstance(getattr(self, name), str):
                raise TrackSetError(f"TrackSetMeta.{name} must be a str, got {getattr(self, name)!r}")
        if not isinstance(self.extra, Mapping):
            raise TrackSetError(f"TrackSetMeta.extra must be a dict, got {type(self.extra).__name__}")
        for name in ("phantom", "extra"):
            try:
                json.dumps(getattr(self, name), allow_nan=False)
            except (TypeError, ValueError) as exc:
                raise TrackSetError(f"TrackSetMeta.{name} must be JSON-serialisable: {exc}") from None
        object.__setattr__(self, "phantom", dict(self.phantom))
        object.__setattr__(self, "extra", dict(self.extra))
        if not isinstance(self.interior_truth, (bool, np.bool_)):
            raise TrackSetError(f"TrackSetMeta.interior_truth must be a bool, got {self.interior_truth!r}")
        object.__setattr__(self, "interior_truth", bool(self.interior_truth))

    def to_attrs(self, format_version: int | None = None) -> dict[str, Any]:
        """HDF5 file attributes (seed omitted when None; ``interior_truth`` only when False).

        ``format_version`` defaults to the lowest version these metadata need (2 when
        ``interior_truth`` is False, else 1); a writer storing optional fields passes 2.
        """
        needed = 1 if self.interior_truth else 2
        version = needed if format_version is None else max(int(format_version), needed)
        attrs: dict[str, Any] = {
            "format": FORMAT_NAME,
            "format_version": np.int64(version),
            "phantom": json.dumps(self.phantom, sort_keys=True),
            "energy_MeV": np.float64(self.energy_MeV),
            "physics": self.physics,
            "protons_simulated": np.int64(self.protons_simulated),
            "software_version": self.software_version,
            "source": self.source,
            "extra": json.dumps(self.extra, sort_keys=True),
        }
        if not self.interior_truth:
            attrs["interior_truth"] = np.int8(0)
        if self.seed is not None:
            attrs["seed"] = np.int64(self.seed)
        return attrs

    @classmethod
    def from_attrs(cls, attrs: Mapping[str, Any], path: str | os.PathLike = "") -> TrackSetMeta:
        """Rebuild from HDF5 file attributes; raises :class:`TrackSetError` naming a bad one."""
        where = f"{path}: " if path else ""

        def get(name: str) -> Any:
            if name not in attrs:
                raise TrackSetError(f"{where}file attribute {name!r} is missing")
            v = attrs[name]
            return v.decode() if isinstance(v, bytes) else v

        def get_json(name: str) -> dict:
            try:
                v = json.loads(get(name))
            except (TypeError, ValueError) as exc:
                raise TrackSetError(f"{where}file attribute {name!r} is not valid JSON: {exc}") from None
            if not isinstance(v, dict):
                raise TrackSetError(f"{where}file attribute {name!r} must be a JSON object")
            return v

        seed = attrs.get("seed")
        try:
            return cls(
                phantom=get_json("phantom"),
                energy_MeV=float(get("energy_MeV")),
                physics=str(get("physics")),
                seed=None if seed is None else int(seed),
                protons_simulated=int(get("protons_simulated")),
                software_version=str(get("software_version")),
                source=str(attrs.get("source", "unknown")),
                extra=get_json("extra") if "extra" in attrs else {},
                interior_truth=bool(int(attrs.get("interior_truth", 1))),  # absent (version 1): True
            )
        except TrackSetError as exc:
            msg = str(exc)
            raise TrackSetError(msg if msg.startswith(where) else where + msg) from None
        except (TypeError, ValueError) as exc:
            raise TrackSetError(f"{where}bad file attribute: {exc}") from None


def require_interior_truth(source: Any, what: str) -> None:
    """Raise a one-line :class:`TrackSetError` when ``source`` has no true interior path.

    Parameters
    ----------
    source : TrackSet, TrackSetReader or TrackSetMeta
        The track set (its ``meta.interior_truth`` is read; a path is named if known).
    what : str
        What needs the truth, e.g. ``"evaluate (RMSE against the true path)"``.
    """
    meta = source if isinstance(source, TrackSetMeta) else getattr(source, "meta", None)
    if meta is None or meta.interior_truth:
        return
    where = f"{source.path}: " if getattr(source, "path", None) is not None else ""
    raise TrackSetError(
        f"{where}{what} needs the true path between the planes, but this track set "
        f"({meta.source}) holds only entrance and exit measurements; reconstruct it on a depth "
        f"grid instead (python -m ppnn reconstruct --depth-step-mm D)"
    )
