"""The one Gaussian fit of the project: the sigma cuts, the deviation figures and tables,
the physics validation all call it.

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

from ppnn.core.errors import PPNNError

__all__ = ["GaussianFit", "fit_core_gaussian", "fit_rms_gaussian", "fit_gaussian", "SIGMA_DEFINITIONS"]

#: the two sigma definitions: the fitted core Gaussian, or the rms of the whole distribution
SIGMA_DEFINITIONS: tuple[str, ...] = ("core", "rms")


@dataclass(frozen=True)
class GaussianFit:
    """A Gaussian ``N(mu, sigma)`` fitted to a distribution (units of the fitted values).

    ``method`` is ``"core"`` (:func:`fit_core_gaussian`: the multiple-scattering core,
    tails excluded) or ``"rms"`` (:func:`fit_rms_gaussian`: mean and standard deviation of
    every value, tails included).
    """

    mu: float
    sigma: float
    mu_err: float
    sigma_err: float
    n_core: int
    n_total: int
    window_sigma: float
    iterations: int

    method: str = "core"

    @property
    def n_gaussian(self) -> float:
        """Size of the Gaussian population the fitted core belongs to (tracks).

        For a core fit ``n_core / P(|x| < w)``; for an ``rms`` fit every track.
        """
        if self.method == "rms":
            return float(self.n_total)
        return self.n_core / math.erf(self.window_sigma / math.sqrt(2))

    def counts_per_bin(self, v: np.ndarray, bin_width: float) -> np.ndarray:
        """The fitted Gaussian drawn as tracks per bin of width ``bin_width`` at ``v``."""
        x = (np.asarray(v, dtype=np.float64) - self.mu) / self.sigma
        return self.n_gaussian * bin_width * np.exp(-0.5 * x * x) / (self.sigma * math.sqrt(2 * math.pi))

    def fraction_outside(self, values: np.ndarray, k: float) -> float:
        """Fraction of the finite ``values`` with ``|v - mu| > k sigma``."""
        v = np.asarray(values, dtype=np.float64)
        v = v[np.isfinite(v)]
        if v.size == 0:
            return float("nan")
        return float(np.mean(np.abs(v - self.mu) > k * self.sigma))

    def to_json_dict(self) -> dict[str, Any]:
        """JSON-able dict of the fields."""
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


def fit_rms_gaussian(values: np.ndarray) -> GaussianFit:
    """Mean and standard deviation of every finite value (tails included).

    Uncertainties for Gaussian data: ``sigma / sqrt(n)`` and ``sigma / sqrt(2 (n - 1))``.
    """
    v = np.asarray(values, dtype=np.float64).ravel()
    v = v[np.isfinite(v)]
    if v.size < 10:
        raise PPNNError(f"fit_rms_gaussian: need at least 10 finite values, got {v.size}")
    mu = float(v.mean())
    sigma = float(v.std(ddof=1))
    return GaussianFit(mu, sigma, sigma / math.sqrt(v.size), sigma / math.sqrt(2 * (v.size - 1)),
                       int(v.size), int(v.size), math.inf, 1, "rms")


def fit_gaussian(values: np.ndarray, sigma: str = "core") -> GaussianFit:
    """The fit named by ``sigma``: ``"core"`` (:func:`fit_core_gaussian`) or ``"rms"``."""
    if sigma == "core":
        return fit_core_gaussian(values)
    if sigma == "rms":
        return fit_rms_gaussian(values)
    raise PPNNError(f"sigma definition: expected one of {', '.join(SIGMA_DEFINITIONS)}, got {sigma!r}")
