"""Estimator inputs from what a scanner measures (the ``*_meas`` track-set fields).

A track set simulated with a non-ideal scanner (:mod:`ppnn.sim.scanner`) holds the
true path at every plane and, as optional fields, the scanner's measurement: the
tracker lines extrapolated to the phantom faces and the energy reading corrected
to the exit face.  :func:`measured_inputs` turns a block of such fields into the
inputs every estimator's ``predict`` takes (``x_in_mm``, ``theta_in_rad``, ...,
``energy_in_MeV``, ``energy_out_MeV``), so that any method - ``slp`` and ``mlp`` fed
with tracker-extrapolated positions, ``csp``, ``ppnn``, and the methods built for
measured data (``mlp-tracker``, ``mlp-energy``, ``csp-opt``, whose ``inputs`` is
``"measured"``) - runs on what the scanner saw while the truth stays in ``x_mm``.

A track set without measured fields (ideal scanner, GATE import) gives its true
surface values: the measurement of an ideal scanner.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from ppnn.core.errors import PPNNError
from ppnn.sim.scanner import Scanner, entry_energy_MeV, scanner_from_dict

__all__ = ["MEASURED_INPUT_MAP", "MEASURED_READ_FIELDS", "measured_inputs", "has_measurement",
           "scanner_of", "entry_energy_of"]

#: estimator input -> measured field
MEASURED_INPUT_MAP: dict[str, str] = {
    "x_in_mm": "x_in_meas_mm",
    "y_in_mm": "y_in_meas_mm",
    "theta_in_rad": "theta_in_meas_rad",
    "phi_in_rad": "phi_in_meas_rad",
    "x_out_mm": "x_out_meas_mm",
    "y_out_mm": "y_out_meas_mm",
    "theta_out_rad": "theta_out_meas_rad",
    "phi_out_rad": "phi_out_meas_rad",
    "energy_out_MeV": "energy_out_meas_MeV",
}
#: the optional fields to read from a file for :func:`measured_inputs`
MEASURED_READ_FIELDS: tuple[str, ...] = tuple(MEASURED_INPUT_MAP.values())


def has_measurement(fields: Any) -> bool:
    """True when ``fields`` (a dict, TrackSet or reader) holds every measured input."""
    if isinstance(fields, Mapping):
        return all(fields.get(k) is not None for k in MEASURED_READ_FIELDS)
    if hasattr(fields, "optional_fields") and not callable(fields.optional_fields):  # a TrackSetReader
        return all(k in fields.optional_fields for k in MEASURED_READ_FIELDS)
    return all(getattr(fields, k, None) is not None for k in MEASURED_READ_FIELDS)


def scanner_of(meta: Any) -> Scanner | None:
    """The scanner recorded in a track set's metadata (``extra["scanner"]``), or None."""
    d = getattr(meta, "extra", {}).get("scanner")
    return None if d is None else scanner_from_dict(d)


def entry_energy_of(meta: Any) -> float:
    """Estimated entry energy (MeV): the beam energy less the mean upstream tracker loss."""
    sc = scanner_of(meta)
    return float(meta.energy_MeV) if sc is None else entry_energy_MeV(sc, float(meta.energy_MeV))


def measured_inputs(fields: Any, *, energy_in_MeV: float | None = None) -> dict[str, np.ndarray]:
    """Estimator inputs of a block of tracks from the scanner's measurement.

    Parameters
    ----------
    fields : mapping or TrackSet
        The block: the measured fields (:data:`MEASURED_READ_FIELDS`) when present,
        else the true ones (``x_mm``/``y_mm`` (N, P) endpoint columns, angles, energies).
    energy_in_MeV : float, optional
        Entry energy of every track (the scanner measures none), MeV; default: the
        true ``energy_in_MeV`` when the block has no measurement, else required.

    Returns
    -------
    dict
        (N,) ``x_in_mm``, ``x_out_mm``, ``y_in_mm``, ``y_out_mm`` (mm), the four angles (rad),
        ``energy_in_MeV`` and ``energy_out_MeV`` (MeV), float32/float64 as stored.
    """
    get = fields.get if isinstance(fields, Mapping) else (lambda k, d=None: getattr(fields, k, d))
    if has_measurement(fields):
        out = {k: np.asarray(get(v)) for k, v in MEASURED_INPUT_MAP.items()}
        n = out["x_in_mm"].shape[0]
        if energy_in_MeV is None:
            raise PPNNError("measured inputs: energy_in_MeV (the estimated entry energy) is required")
        out["energy_in_MeV"] = np.full(n, float(energy_in_MeV), dtype=np.float64)
        return out
    x, y = get("x_mm"), get("y_mm")
    if x is None or y is None:
        raise PPNNError("measured inputs: the block has neither measured fields nor x_mm/y_mm")
    out = {"x_in_mm": np.ascontiguousarray(x[:, 0]), "x_out_mm": np.ascontiguousarray(x[:, -1]),
           "y_in_mm": np.ascontiguousarray(y[:, 0]), "y_out_mm": np.ascontiguousarray(y[:, -1])}
    for k in ("theta_in_rad", "theta_out_rad", "phi_in_rad", "phi_out_rad", "energy_out_MeV"):
        out[k] = np.asarray(get(k))
    n = out["x_in_mm"].shape[0]
    e_in = get("energy_in_MeV")
    out["energy_in_MeV"] = (np.full(n, float(energy_in_MeV)) if energy_in_MeV is not None
                            else np.asarray(e_in))
    return out
