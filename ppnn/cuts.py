"""Sigma cuts on exit energy and projected angle differences.

The study (and common pCT practice, Schulte et al. 2008) removes tracks whose
exit energy, dtheta = theta_out - theta_in or dphi = phi_out - phi_in lies more
than k sigma from the centre of its distribution; mu and sigma come from a
Gaussian fit to the *core* of each distribution, so the nuclear and
single-scattering tails do not inflate sigma.

Core fit (``fit_core_gaussian``): start from the median and 1.4826 x MAD, then
iterate a truncated-Gaussian moment fit in the window |v - mu| < w sigma
(w = 2.5 by default): mu = mean of the window, sigma = window std / sqrt(c(w)),
with c(w) = 1 - 2 w phi(w) / (2 Phi(w) - 1) the variance ratio of a Gaussian
truncated at +-w sigma, until mu and sigma change by < 1e-6 sigma.  The
uncertainties are the asymptotic (sandwich) standard errors of this fixed-point
M-estimator for Gaussian data (derivation in docs/estimators.md), with
n_eff = n_window / P(|x| < w) tracks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ppnn.errors import PPNNError

__all__ = ["GaussianFit", "fit_core_gaussian", "SigmaCut", "sigma_cut_mask", "CUT_VARIABLES"]

#: the three cut variables
CUT_VARIABLES: tuple[str, ...] = ("energy_out_MeV", "dtheta_rad", "dphi_rad")


@dataclass(frozen=True)
class GaussianFit:
    """Result of a core Gaussian fit (units of the fitted values)."""

    mu: float
    sigma: float
    mu_err: float
    sigma_err: float
    n_core: int
    n_total: int
    window_sigma: float
    iterations: int

    def to_json_dict(self) -> dict[str, Any]:
        """JSON-able dict."""
        return dict(self.__dict__)


def _phi(w: float) -> float:
    return math.exp(-0.5 * w * w) / math.sqrt(2 * math.pi)


def _truncation(w: float) -> tuple[float, float]:
    """Variance ratio c(w) and fourth-moment ratio m4/sigma^4 of N(0,1) truncated to +-w."""
    z = math.erf(w / math.sqrt(2))            # 2 Phi(w) - 1
    c = 1 - 2 * w * _phi(w) / z
    m4 = 3 - (2 * w**3 * _phi(w) + 6 * w * _phi(w)) / z
    return c, m4


def fit_core_gaussian(values: np.ndarray, *, window_sigma: float = 2.5,
                      max_iterations: int = 100, tol: float = 1e-6) -> GaussianFit:
    """Iterated truncated-Gaussian fit of the core of a distribution.

    Parameters
    ----------
    values : (N,) finite floats (any unit).
    window_sigma : half-width of the fit window in units of the fitted sigma.

    Returns
    -------
    GaussianFit with mu, sigma and their asymptotic uncertainties.
    """
    v = np.asarray(values, dtype=np.float64).ravel()
    v = v[np.isfinite(v)]
    if v.size < 10:
        raise PPNNError(f"fit_core_gaussian: need at least 10 finite values, got {v.size}")
    if not window_sigma > 0.5:
        raise PPNNError(f"window_sigma: expected > 0.5, got {window_sigma}")
    c, m4 = _truncation(window_sigma)
    mu = float(np.median(v))
    sigma = float(1.4826 * np.median(np.abs(v - mu)))
    if sigma == 0:
        sigma = float(np.std(v)) or 1e-300
    it = 0
    n_w = v.size
    for it in range(1, max_iterations + 1):
        w = v[np.abs(v - mu) < window_sigma * sigma]
        n_w = w.size
        if n_w < 3:
            break
        new_mu = float(w.mean())
        new_sigma = float(w.std() / math.sqrt(c))
        done = abs(new_mu - mu) < tol * sigma and abs(new_sigma - sigma) < tol * sigma
        mu, sigma = new_mu, new_sigma
        if done or sigma == 0:
            break
    # Sandwich (M-estimator) variances of the fixed point for Gaussian data,
    # n_eff = n_w / z the size of the Gaussian population the core belongs to.
    z = math.erf(window_sigma / math.sqrt(2))
    ph = _phi(window_sigma)
    n_eff = max(n_w, 1) / z
    mu_err = sigma * math.sqrt(c * z) / (z - 2 * window_sigma * ph) / math.sqrt(n_eff)
    a22 = 2 * c * z - 2 * window_sigma * (window_sigma**2 - c) * ph
    sigma_err = sigma * math.sqrt(z * max(m4 - c * c, 0.0)) / a22 / math.sqrt(n_eff)
    return GaussianFit(mu, sigma, mu_err, sigma_err, int(n_w), int(v.size), window_sigma, it)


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
