"""The one estimator registry: method name -> constructor and metadata.

Every part that builds a path estimator by name - the command line
(``reconstruct``, ``evaluate``, ``report``, ``bench``), the app, the chunked
pipeline (:mod:`ppnn.reco.pipeline`) and the benchmark - calls
:func:`make_estimator` (or :func:`estimator_for_tracks`, which adds the MLP
calibration policy for a track set).  :data:`ESTIMATORS` says what each method
needs (:class:`EstimatorInfo`):

* ``slp`` - straight line; needs nothing but the planes.
* ``csp`` - cubic spline (Collins-Fekete 2015); needs the beam energy (R0) and
  takes per-track energies (WEPL), which the pipeline and the evaluation pass.
* ``mlp``, ``mlp-reference`` - most likely path (Schulte 2008); need the beam
  energy (built-in coefficients) or coefficients; ``mlp`` is the fast operator
  form of ``mlp-reference``.
* ``ppnn`` - the network, evaluated exactly as a piecewise-affine map
  (:mod:`ppnn.reco.ppnn_exact`: ``ppnn-pwl`` with its tables cached on disk; 7.6e-6 mm
  from torch); needs a model (the beam energy, when given, is checked against the model's).
* ``ppnn-torch`` - the same network in torch float32: the reference and the training path.
* ``ppnn-plus`` - PPNN+ (:mod:`ppnn.reco.ppnn_plus`): both projections and the exit
  energy in, paths and per-depth sigmas out; needs a PPNN+ model; reads both
  projections at once (``predict_xy``), which the pipeline and the evaluation use.
* fast variants, same paths as the method they name: ``mlp-numba`` (of
  ``mlp-reference``), ``ppnn``, ``ppnn-pwl`` (uncached, grid options) and ``ppnn-fused``
  (of ``ppnn-torch``).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from ppnn.core.errors import PPNNError
from ppnn.nn.modelio import LoadedModel, ensure_loaded
from ppnn.nn.shipped import is_segment_model
from ppnn.reco.base import PathEstimator
from ppnn.reco.csp import CSPEstimator
from ppnn.reco.mlp import MLPEstimator
from ppnn.reco.mlp_coefficients import MLPCoefficients, builtin_coefficients, coefficients_for
from ppnn.reco.mlp_numba import FastMLPEstimator
from ppnn.reco.mlp_reference import MLPReferenceEstimator
from ppnn.reco.ppnn_fused import FusedPPNN
from ppnn.reco.ppnn_pwl import PiecewiseLinearPPNN
from ppnn.reco.ppnn_exact import exact_ppnn
from ppnn.reco import scanner_methods as _scan
from ppnn.reco.slp import SLPEstimator

__all__ = [
    "EstimatorInfo",
    "ESTIMATORS",
    "STUDY_METHODS",
    "make_estimator",
    "estimator_for_tracks",
]

#: the study's four methods and the reference MLP, in the order of its figures
STUDY_METHODS: tuple[str, ...] = ("slp", "csp", "mlp", "mlp-reference", "ppnn")


@dataclass(frozen=True)
class _Request:
    """What a constructor gets (validated by :func:`make_estimator`)."""

    z_mm: np.ndarray
    energy_MeV: float | None
    model: LoadedModel | None
    mlp_coefficients: MLPCoefficients | None
    dtype: np.dtype
    options: Mapping[str, Any]


@dataclass(frozen=True)
class EstimatorInfo:
    """One entry of the registry.

    Attributes
    ----------
    name : str
        Method name (``--method``), also the estimator's ``name``.
    description : str
        One line for help texts and tables.
    build : callable(_Request) -> PathEstimator
        The constructor.
    needs_energy : bool
        The beam energy (MeV) is required (MLP coefficients, CSP's R0).
    needs_model : bool
        A PPNN model (directory or :class:`~ppnn.nn.modelio.LoadedModel`) is required.
    accepts_track_energies : bool
        ``predict`` takes per-track ``energy_in_MeV=``, ``energy_out_MeV=`` (MeV).
    uses_mlp_coefficients : bool
        Built from MLP coefficients (the calibration policy of :func:`estimator_for_tracks`).
    both_projections : bool
        ``predict_xy(fields)`` reads x and y (and the exit energy) at once (PPNN+); the
        pipeline calls it, a one-projection ``predict`` benchmark cannot time it.
    fast_variant_of : str or None
        The method whose paths this one reproduces, faster (None for the originals).
    """

    name: str
    description: str
    build: Callable[[_Request], Any]
    needs_energy: bool = False
    needs_model: bool = False
    accepts_track_energies: bool = False
    uses_mlp_coefficients: bool = False
    both_projections: bool = False
    fast_variant_of: str | None = None


def _coefficients(req: _Request) -> MLPCoefficients:
    return req.mlp_coefficients if req.mlp_coefficients is not None else builtin_coefficients(req.energy_MeV)


def _ppnn_torch(req: _Request) -> PathEstimator:
    # torch (slow to import) is loaded only when a
    # PPNN estimator is built: the registry serves `ppnn reconstruct --method mlp` and the
    # app's SLP/CSP/MLP figures without it (tests/test_reco_registry.py checks this).
    from ppnn.reco.ppnn_estimator import PPNNEstimator

    est = PPNNEstimator(req.model, req.z_mm, **req.options)
    est.name = "ppnn-torch"  # the registry's name for the reference (method ppnn is the exact fast form)
    return est


def _ppnn(req: _Request) -> PathEstimator:
    # the default inference: exact piecewise-affine form, tables cached on disk (ppnn.reco.ppnn_exact)
    return exact_ppnn(req.model, req.z_mm, **req.options)


def _ppnn_plus(req: _Request) -> PathEstimator:
    # torch is loaded only when a PPNN+ is built (as for _ppnn above)
    from ppnn.reco.ppnn_plus import PPNNPlusEstimator
    from ppnn.reco.ppnn_segment import SegmentEstimator

    if is_segment_model(req.model):
        if req.z_mm is None or req.energy_MeV is None:
            raise PPNNError("ppnn-plus with a segment model needs the plane depths and the beam energy")
        return SegmentEstimator(req.model, req.z_mm, energy_MeV=req.energy_MeV,
                                num_threads=req.options.get("num_threads"))
    return PPNNPlusEstimator(req.model, req.z_mm, **req.options)


_ENTRIES: tuple[EstimatorInfo, ...] = (
    EstimatorInfo("slp", "straight line from entry to exit position",
                  lambda r: SLPEstimator(r.z_mm, **r.options)),
    EstimatorInfo("csp", "cubic spline path, Collins-Fekete et al. 2015 Lambda factors",
                  lambda r: CSPEstimator(r.z_mm, r.energy_MeV, **r.options),
                  needs_energy=True, accepts_track_energies=True),
    EstimatorInfo("mlp", "most likely path (Schulte 2008), fast 4 x P operator",
                  lambda r: MLPEstimator(r.z_mm, _coefficients(r), dtype=r.dtype, **r.options),
                  needs_energy=True, uses_mlp_coefficients=True, fast_variant_of="mlp-reference"),
    EstimatorInfo("mlp-reference", "most likely path (Schulte 2008), per-depth reference evaluation",
                  lambda r: MLPReferenceEstimator(r.z_mm, _coefficients(r)),
                  needs_energy=True, uses_mlp_coefficients=True),
    EstimatorInfo("ppnn", "proton path neural network (Ackernley et al.), exact piecewise-affine evaluation",
                  _ppnn, needs_model=True, fast_variant_of="ppnn-torch"),
    EstimatorInfo("ppnn-torch", "proton path neural network (Ackernley et al.), torch float32 (reference)",
                  _ppnn_torch, needs_model=True),
    EstimatorInfo("ppnn-plus", "PPNN+: both projections and the exit energy, path and per-depth sigma, torch",
                  _ppnn_plus, needs_model=True, both_projections=True),
    EstimatorInfo("mlp-numba", "the mlp operator as a numba parallel kernel, float64 sums stored as float32",
                  lambda r: FastMLPEstimator(r.z_mm, _coefficients(r)),
                  needs_energy=True, uses_mlp_coefficients=True, fast_variant_of="mlp-reference"),
    EstimatorInfo("ppnn-pwl", "the PPNN evaluated exactly as a piecewise-affine map of (dx, dtheta), numba",
                  lambda r: PiecewiseLinearPPNN(r.model, r.model.features, r.z_mm, **r.options),
                  needs_model=True, fast_variant_of="ppnn-torch"),
    EstimatorInfo("ppnn-fused", "the PPNN forward pass fused per track, numba float32",
                  lambda r: FusedPPNN(r.model, r.model.features, r.z_mm),
                  needs_model=True, fast_variant_of="ppnn-torch"),
    # for a scanner's measured data (ppnn.reco.scanner_methods; inputs: ppnn.reco.measured)
    EstimatorInfo("mlp-tracker", _scan.DESCRIPTIONS["mlp-tracker"], _scan.build_mlp_tracker,
                  needs_energy=True, uses_mlp_coefficients=True),
    EstimatorInfo("mlp-energy", _scan.DESCRIPTIONS["mlp-energy"], _scan.build_mlp_energy,
                  needs_energy=True, accepts_track_energies=True),
    EstimatorInfo("csp-opt", _scan.DESCRIPTIONS["csp-opt"], _scan.build_csp_opt,
                  needs_energy=True, accepts_track_energies=True),
    EstimatorInfo("slp-meas", _scan.DESCRIPTIONS["slp-meas"], _scan.build_slp_meas),
    EstimatorInfo("mlp-meas", _scan.DESCRIPTIONS["mlp-meas"], _scan.build_mlp_meas,
                  needs_energy=True, uses_mlp_coefficients=True),
)

#: method name -> :class:`EstimatorInfo`
ESTIMATORS: dict[str, EstimatorInfo] = {e.name: e for e in _ENTRIES}


def make_estimator(method: str, z_mm: np.ndarray, *, energy_MeV: float | None = None,
                   model: str | os.PathLike | LoadedModel | None = None,
                   mlp_coefficients: MLPCoefficients | None = None,
                   dtype: Any = np.float64, **options: Any) -> PathEstimator:
    """Build the estimator ``method`` for plane depths ``z_mm`` (P,) in mm.

    Parameters
    ----------
    method : str
        A key of :data:`ESTIMATORS`.
    z_mm : (P,) array
        Plane depths in mm, entrance and exit included.
    energy_MeV : float, optional
        Beam kinetic energy (MeV); required where ``needs_energy``; checked
        against a PPNN model's training energy when given.
    model : path, LoadedModel or None
        PPNN model for the ``ppnn*`` methods (loaded and checked against
        ``z_mm`` and ``energy_MeV``).
    mlp_coefficients : MLPCoefficients, optional
        For the MLP methods; default the built-in water set for ``energy_MeV``
        (200 or 230 MeV).
    dtype : float32 or float64
        Default output dtype of ``mlp`` (when ``predict`` gets no ``out``).
    **options
        Passed to the estimator's constructor (e.g. ``batch_size`` of ``ppnn``,
        ``grid``/``subgrid`` of ``ppnn-pwl``, ``backend`` of ``csp``).

    Raises
    ------
    PPNNError
        Unknown method, a missing energy or model (and the estimators' own checks).
    """
    info = ESTIMATORS.get(method)
    if info is None:
        raise PPNNError(f"method: expected one of {', '.join(ESTIMATORS)}, got {method!r}")
    z = np.asarray(z_mm, dtype=np.float64)
    if info.needs_energy and energy_MeV is None:
        raise PPNNError(f"method {method}: energy_MeV (the beam energy) is required")
    loaded = None
    if info.needs_model:
        if model is None:
            raise PPNNError(f"method {method}: a model directory is required (--model DIR)")
        # a segment model (a learned path for any object) is loaded by its estimator
        loaded = model if is_segment_model(model) else ensure_loaded(model, expect_energy_MeV=energy_MeV,
                                                                          expect_z_mm=z)
    req = _Request(z_mm=z, energy_MeV=None if energy_MeV is None else float(energy_MeV), model=loaded,
                   mlp_coefficients=mlp_coefficients, dtype=np.dtype(dtype), options=options)
    return info.build(req)


def estimator_for_tracks(method: str, tracks: Any, *, model: str | os.PathLike | LoadedModel | None = None,
                         mlp_coeffs: str | os.PathLike | None = None, log_factor: bool = True,
                         dtype: Any = np.float64, **options: Any) -> tuple[PathEstimator, str | None]:
    """The estimator ``method`` for a track set, with the MLP calibration policy.

    Parameters
    ----------
    tracks : TrackSet, TrackSetReader or any object with ``z_mm`` (P,), ``meta``
        (``energy_MeV``, ``phantom``) and ``mean_inv_beta2p2_MeV2`` (P,) or None.
    model : path or LoadedModel, optional
        PPNN model (``ppnn*`` methods).
    mlp_coeffs : path, optional
        MLP coefficients JSON (``calibrate-mlp``); else
        :func:`ppnn.reco.mlp_coefficients.coefficients_for` (built-in water set
        for 200/230 MeV, or a fit to a water track set's own 1/(beta^2 p^2)).
    log_factor : bool
        MLP with Schulte's (1 + 0.038 ln(L/X0))^2 factor.
    dtype, **options
        As :func:`make_estimator`.

    Returns
    -------
    (estimator, note)
        ``note`` says which calibration rule applied (None for non-MLP methods).
    """
    info = ESTIMATORS.get(method)
    if info is None:
        raise PPNNError(f"method: expected one of {', '.join(ESTIMATORS)}, got {method!r}")
    meta = tracks.meta
    coeffs, note = None, None
    if info.uses_mlp_coefficients:
        coeffs, note = coefficients_for(meta.energy_MeV, phantom=meta.phantom, z_mm=tracks.z_mm,
                                        mean_inv_beta2p2_MeV2=tracks.mean_inv_beta2p2_MeV2,
                                        path=None if mlp_coeffs is None else str(mlp_coeffs),
                                        log_factor=log_factor)
    est = make_estimator(method, tracks.z_mm, energy_MeV=meta.energy_MeV, model=model,
                         mlp_coefficients=coeffs, dtype=dtype, **options)
    return est, note
