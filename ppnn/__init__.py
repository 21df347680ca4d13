"""PPNN Studio: proton path reconstruction for proton CT.

A library first: a fast condensed-history Monte Carlo of protons through slab
phantoms, a documented HDF5 track-set format with GATE/ROOT import, path
estimators (SLP, CSP, MLP after Schulte 2008, PPNN after Ackernley et al.),
analysis functions returning plotly figures, and benchmarks.

Units everywhere: mm, MeV, rad (the CLHEP convention used by Geant4 and GATE).
"""

__all__ = ["__version__"]

__version__ = "0.1.0"
