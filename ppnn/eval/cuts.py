"""Sigma cuts on exit energy and projected angle differences.

The study (and common pCT practice, Schulte et al. 2008) removes tracks whose
exit energy, dtheta = theta_out - theta_in or dphi = phi_out - phi_in lies more
than k sigma from the centre of its distribution; mu and sigma come from a
Gaussian fit to the *core* of each distribution, so the nuclear and
single-scattering tails do not inflate sigma.

A track's *sigma score* is ``max_v |v - mu_v| / sigma_v`` over the three
variables; the ``k``-sigma cut keeps exactly the tracks with score <= k.  The fit
is the project's one Gaussian fit, :mod:`ppnn.core.gaussian`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from ppnn.core.errors import PPNNError
from ppnn.core.gaussian import GaussianFit, fit_core_gaussian

__all__ = ["CUT_VARIABLES", "cut_label", "cut_deviations", "SigmaCut"]

#: the three cut variables
CUT_VARIABLES: tuple[str, ...] = ("energy_out_MeV", "dtheta_rad", "dphi_rad")


def cut_label(k: float | None) -> str:
    """``"no cut"`` or ``"2 sigma"`` (plain text, export-safe)."""
    if k is None or k != k:
        return "no cut"
    return f"{float(k):g} sigma"


def cut_deviations(src: Any) -> dict[str, np.ndarray]:
    """The cut variables (N,) float64 of a TrackSet or a dict: ``energy_out_MeV`` (MeV),
    ``dtheta_rad = theta_out - theta_in`` and ``dphi_rad = phi_out - phi_in`` (rad)."""
    get = (lambda k: src[k]) if isinstance(src, Mapping) else (lambda k: getattr(src, k))
    try:
        return {
            "energy_out_MeV": np.asarray(get("energy_out_MeV"), dtype=np.float64),
            "dtheta_rad": np.asarray(get("theta_out_rad"), dtype=np.float64)
            - np.asarray(get("theta_in_rad"), dtype=np.float64),
            "dphi_rad": np.asarray(get("phi_out_rad"), dtype=np.float64)
            - np.asarray(get("phi_in_rad"), dtype=np.float64),
        }
    except (KeyError, AttributeError) as exc:
        raise PPNNError(f"sigma cut: missing field {exc} (need energy_out_MeV and the angles)") from None


@dataclass(frozen=True)
class SigmaCut:
    """Core Gaussian fits of the cut variables; ``score`` and ``mask(k)`` from them.

    Attributes
    ----------
    fits : {variable: GaussianFit}
        One fit per name of :data:`CUT_VARIABLES` (or a subset).
    """

    fits: dict[str, GaussianFit]

    def __post_init__(self) -> None:
        if not self.fits:
            raise PPNNError("SigmaCut: no fits given")
        unknown = [v for v in self.fits if v not in CUT_VARIABLES]
        if unknown:
            raise PPNNError(f"SigmaCut: unknown variables {unknown}; expected some of {list(CUT_VARIABLES)}")

    @classmethod
    def fit(cls, deviations: Mapping[str, np.ndarray], *, window_sigma: float = 2.5) -> SigmaCut:
        """Fit the core Gaussian of each cut variable (MeV, rad, rad), each (N,)."""
        missing = [v for v in CUT_VARIABLES if v not in deviations]
        if missing:
            raise PPNNError(f"SigmaCut.fit: missing variables {missing}")
        return cls({v: fit_core_gaussian(deviations[v], window_sigma=window_sigma) for v in CUT_VARIABLES})

    @classmethod
    def fit_tracks(cls, src: Any, **kw: Any) -> SigmaCut:
        """Fit from a TrackSet or a dict with ``energy_out_MeV`` and the four angles."""
        return cls.fit(cut_deviations(src), **kw)

    def score(self, deviations: Mapping[str, np.ndarray]) -> np.ndarray:
        """``max_v |v - mu_v| / sigma_v`` per track, float32 (N,); a non-finite variable gives inf."""
        score = None
        for v, f in self.fits.items():
            s = np.abs(np.asarray(deviations[v], dtype=np.float64) - float(f.mu)) / float(f.sigma)
            s = np.where(np.isfinite(s), s, np.inf)
            score = s if score is None else np.maximum(score, s)
        return score.astype(np.float32)

    def mask(self, k: float | None, deviations: Mapping[str, np.ndarray]) -> np.ndarray:
        """Bool (N,): the tracks the ``k``-sigma cut keeps (``score <= k``); ``k=None`` keeps all."""
        if k is None:
            return np.ones(np.asarray(next(iter(deviations.values()))).shape[0], dtype=bool)
        if not k > 0:
            raise PPNNError(f"cut k: expected a positive number of sigmas or None, got {k}")
        return self.score(deviations) <= k

    def to_json_dict(self) -> dict[str, Any]:
        """JSON-able dict of the fits."""
        return {k: f.to_json_dict() for k, f in self.fits.items()}
