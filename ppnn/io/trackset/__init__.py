"""Track sets: the true proton paths at the scoring planes, in memory and on disk (HDF5).

A track set holds, for N protons that reached the exit plane, the transverse
positions at P scoring planes (index 0 the entrance plane ``z = 0``, index P-1
the exit plane), the projected angles ``atan(dx/dz)``, ``atan(dy/dz)`` at
entrance and exit, the kinetic energies at entrance and exit and a nuclear
interaction code.  The file format is documented in ``docs/format.md``.

Units: mm, MeV, rad.  Every dataset on disk carries a ``units`` attribute.

Writes are atomic: a temporary file in the target directory, then
:func:`os.replace`.  Reading validates structure, shapes, dtypes, units,
finiteness and ranges, and raises :class:`ppnn.core.errors.TrackSetError` naming the
problem.  :func:`open_trackset` reads lazily by chunks so that a summary of a
10^6-track file never holds the whole file in memory.

Modules: :mod:`.schema` (codes, field names, units), :mod:`.meta` (metadata),
:mod:`.validation` (array checks), :mod:`.memory` (:class:`TrackSet`),
:mod:`.writer`, :mod:`.reader`, :mod:`.summary`.  This package re-exports their
public names.
"""

from __future__ import annotations

from ppnn.core.errors import TrackSetError  # also importable from here (not part of __all__)
from ppnn.io.trackset.memory import TrackSet, concat_tracksets, tracks_from_arrays
from ppnn.io.trackset.meta import TrackSetMeta, require_interior_truth
from ppnn.io.trackset.reader import TrackSetReader, open_trackset, read_trackset
from ppnn.io.trackset.schema import (
    FORMAT_NAME,
    FORMAT_VERSION,
    NUCLEAR_CODES,
    NUCLEAR_ELASTIC,
    NUCLEAR_NONE,
    NUCLEAR_NONELASTIC,
    OPTIONAL_TRACK_FIELDS,
    PER_TRACK_FIELDS,
    TRACK_FIELDS,
    UNITS,
)
from ppnn.io.trackset.summary import summarize_trackset
from ppnn.io.trackset.writer import TrackSetWriter, write_trackset

__all__ = [
    "NUCLEAR_NONE",
    "NUCLEAR_ELASTIC",
    "NUCLEAR_NONELASTIC",
    "NUCLEAR_CODES",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "PER_TRACK_FIELDS",
    "TRACK_FIELDS",
    "OPTIONAL_TRACK_FIELDS",
    "UNITS",
    "TrackSetMeta",
    "TrackSet",
    "TrackSetWriter",
    "TrackSetReader",
    "write_trackset",
    "read_trackset",
    "open_trackset",
    "summarize_trackset",
    "concat_tracksets",
    "tracks_from_arrays",
    "require_interior_truth",
]
