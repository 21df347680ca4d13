"""The track-set file schema: nuclear codes, format name and version, field names and units.

Constants only; see ``docs/format.md`` for the file layout.
"""

from __future__ import annotations

import numpy as np


__all__ = [
    "NUCLEAR_NONE",
    "NUCLEAR_ELASTIC",
    "NUCLEAR_NONELASTIC",
    "NUCLEAR_CODES",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "ANGLE_FIELDS",
    "ENERGY_FIELDS",
    "TRACK_FIELDS",
    "PER_TRACK_FIELDS",
    "OPTIONAL_TRACK_FIELDS",
    "OPTIONAL_2D_FIELDS",
    "UNITS",
]

NUCLEAR_NONE = 0  #: no nuclear interaction on the track
NUCLEAR_ELASTIC = 1  #: only nuclear elastic events (p-O elastic, p-p elastic): same proton
NUCLEAR_NONELASTIC = 2  #: a non-elastic event happened: the exiting proton is a secondary
#: code -> name, as written in summaries
NUCLEAR_CODES: dict[int, str] = {
    NUCLEAR_NONE: "none",
    NUCLEAR_ELASTIC: "elastic",
    NUCLEAR_NONELASTIC: "nonelastic",
}

FORMAT_NAME = "ppnn-trackset"  #: value of the file attribute ``format``
#: newest value of the file attribute ``format_version``.  1: the original layout; 2: adds
#: the optional per-track datasets :data:`OPTIONAL_TRACK_FIELDS` and the file attribute
#: ``interior_truth``.  Writers record the lowest version a file needs (a file using
#: nothing of version 2 is written as version 1); readers accept 1..FORMAT_VERSION.
FORMAT_VERSION = 2

#: per-track (N,) float32 fields
_SCALAR_FIELDS = (
    "theta_in_rad",
    "theta_out_rad",
    "phi_in_rad",
    "phi_out_rad",
    "energy_in_MeV",
    "energy_out_MeV",
)
ANGLE_FIELDS = _SCALAR_FIELDS[:4]
ENERGY_FIELDS = _SCALAR_FIELDS[4:]
#: every per-track field, in file order: (N, P) positions, (N,) scalars, (N,) nuclear code
TRACK_FIELDS: tuple[str, ...] = ("x_mm", "y_mm", *_SCALAR_FIELDS, "nuclear")
#: the (N,) fields (everything but the positions)
PER_TRACK_FIELDS: tuple[str, ...] = (*_SCALAR_FIELDS, "nuclear")
#: optional (N,) fields (format version 2): name -> (dtype on disk, ``units``).  Absent
#: from a file means unknown; a writer stores them when every appended chunk has them.
OPTIONAL_TRACK_FIELDS: dict[str, tuple[type, str]] = {
    "run_id": (np.int32, "1"),  # GATE RunID: the run (projection) the track belongs to
    "event_id": (np.int64, "1"),  # GATE EventID within its run
    "angle_rad": (np.float32, "rad"),  # projection angle of the track's run
    # what a scanner measures (ppnn.sim.scanner; docs/scanner.md): tracker lines extrapolated
    # to the entrance (z = 0) and exit faces, the energy detector reading, and that reading
    # corrected to the exit face by the mean loss in the downstream planes
    "x_in_meas_mm": (np.float32, "mm"),
    "y_in_meas_mm": (np.float32, "mm"),
    "theta_in_meas_rad": (np.float32, "rad"),
    "phi_in_meas_rad": (np.float32, "rad"),
    "x_out_meas_mm": (np.float32, "mm"),
    "y_out_meas_mm": (np.float32, "mm"),
    "theta_out_meas_rad": (np.float32, "rad"),
    "phi_out_meas_rad": (np.float32, "rad"),
    "energy_meas_MeV": (np.float32, "MeV"),
    "energy_out_meas_MeV": (np.float32, "MeV"),
    # (N, K) tracker hits in beam order (K planes: meta.extra["scanner_plane_z_mm"])
    "x_hits_mm": (np.float32, "mm"),
    "y_hits_mm": (np.float32, "mm"),
}
#: the optional fields of shape (N, K) rather than (N,)
OPTIONAL_2D_FIELDS = frozenset({"x_hits_mm", "y_hits_mm"})

#: dataset -> value of its ``units`` attribute
UNITS: dict[str, str] = {
    "z_mm": "mm",
    "x_mm": "mm",
    "y_mm": "mm",
    "theta_in_rad": "rad",
    "theta_out_rad": "rad",
    "phi_in_rad": "rad",
    "phi_out_rad": "rad",
    "energy_in_MeV": "MeV",
    "energy_out_MeV": "MeV",
    "nuclear": "1",
    "mean_inv_beta2p2_MeV2": "MeV^-2",
    **{k: u for k, (_, u) in OPTIONAL_TRACK_FIELDS.items()},
}
