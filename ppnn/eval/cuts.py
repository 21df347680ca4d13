"""Sigma cuts on exit energy and projected angle differences.

The study (and common pCT practice, Schulte et al. 2008) removes tracks whose
exit energy, dtheta = theta_out - theta_in or dphi = phi_out - phi_in lies more
than k sigma from the centre of its distribution; mu and sigma come from a
Gaussian fit to the *core* of each distribution, so the nuclear and
single-scattering tails do not inflate sigma.

The fit is the project's one Gaussian fit, :mod:`ppnn.core.gaussian`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ppnn.core.errors import PPNNError
from ppnn.core.gaussian import GaussianFit, fit_core_gaussian

__all__ = ["GaussianFit", "fit_core_gaussian", "SigmaCut", "sigma_cut_mask", "CUT_VARIABLES", "cut_label"]

#: the three cut variables
CUT_VARIABLES: tuple[str, ...] = ("energy_out_MeV", "dtheta_rad", "dphi_rad")


def cut_label(k: float | None) -> str:
    """``"no cut"`` or ``"2 sigma"`` (plain text, export-safe)."""
    if k is None or k != k:
        return "no cut"
    return f"{float(k):g} sigma"


def _cut_arrays(src: Any) -> dict[str, np.ndarray]:
    get = (lambda k: src[k]) if isinstance(src, dict) else (lambda k: getattr(src, k))
    try:
        return {
            "energy_out_MeV": np.asarray(get("energy_out_MeV"), dtype=np.float64),
            "dtheta_rad": np.asarray(get("theta_out_rad"), dtype=np.float64)
            - np.asarray(get("theta_in_rad"), dtype=np.float64),
            "dphi_rad": np.asarray(get("phi_out_rad"), dtype=np.float64)
            - np.asarray(get("phi_in_rad"), dtype=np.float64),
        }
    except (KeyError, AttributeError) as exc:
        raise PPNNError(f"sigma cut: missing field {exc} (need energy_out_MeV and the angles)") from exc


@dataclass(frozen=True)
class SigmaCut:
    """Core Gaussian fits of exit energy, dtheta and dphi; ``mask(k)`` keeps |v - mu| <= k sigma."""

    fits: dict[str, GaussianFit]

    @classmethod
    def fit(cls, energy_out_MeV: np.ndarray, dtheta_rad: np.ndarray, dphi_rad: np.ndarray, *,
            window_sigma: float = 2.5) -> "SigmaCut":
        """Fit the three distributions (MeV, rad, rad), each (N,)."""
        arrays = {"energy_out_MeV": energy_out_MeV, "dtheta_rad": dtheta_rad, "dphi_rad": dphi_rad}
        return cls({k: fit_core_gaussian(v, window_sigma=window_sigma) for k, v in arrays.items()})

    @classmethod
    def fit_tracks(cls, src: Any, **kw: Any) -> "SigmaCut":
        """Fit from a TrackSet or a dict with energy_out_MeV and the four angles."""
        a = _cut_arrays(src)
        return cls.fit(a["energy_out_MeV"], a["dtheta_rad"], a["dphi_rad"], **kw)

    def mask(self, k: float | None, energy_out_MeV: np.ndarray, dtheta_rad: np.ndarray,
             dphi_rad: np.ndarray) -> np.ndarray:
        """Bool (N,): all three within k sigma of mu; ``k=None`` keeps every track."""
        n = np.asarray(energy_out_MeV).shape[0]
        if k is None:
            return np.ones(n, dtype=bool)
        if not k > 0:
            raise PPNNError(f"cut k: expected a positive number of sigmas or None, got {k}")
        keep = np.ones(n, dtype=bool)
        for name, v in zip(CUT_VARIABLES, (energy_out_MeV, dtheta_rad, dphi_rad)):
            f = self.fits[name]
            keep &= np.abs(np.asarray(v, dtype=np.float64) - f.mu) <= k * f.sigma
        return keep

    def mask_tracks(self, k: float | None, src: Any) -> np.ndarray:
        """``mask`` for a TrackSet or field dict."""
        a = _cut_arrays(src)
        return self.mask(k, a["energy_out_MeV"], a["dtheta_rad"], a["dphi_rad"])

    def to_json_dict(self) -> dict[str, Any]:
        """JSON-able dict of the three fits."""
        return {k: f.to_json_dict() for k, f in self.fits.items()}


def sigma_cut_mask(ts_or_arrays: Any, k: float | None, *, window_sigma: float = 2.5) -> np.ndarray:
    """Fit the cut on these tracks and return the keep mask (bool (N,)); k=None keeps all."""
    a = _cut_arrays(ts_or_arrays)
    if k is None:
        return np.ones(a["energy_out_MeV"].shape[0], dtype=bool)
    cut = SigmaCut.fit(a["energy_out_MeV"], a["dtheta_rad"], a["dphi_rad"], window_sigma=window_sigma)
    return cut.mask(k, a["energy_out_MeV"], a["dtheta_rad"], a["dphi_rad"])
