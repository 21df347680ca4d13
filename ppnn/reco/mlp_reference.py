"""Most likely path (Schulte et al. 2008), reference form: the formula evaluated per depth.

A direct evaluation in the style of the optimised numpy MLP the study timed
(McAllister et al. 2009 ported to numpy): a loop over depths, each step
vectorised over the N protons,

    y_mlp(z) = (Sigma1^-1 + R1^T Sigma2^-1 R1)^-1 (Sigma1^-1 R0 y_in + R1^T Sigma2^-1 y_out),

with y = (t, theta).  The scattering moments use the textbook closed form of the
polynomial integrals expanded in powers of u (depth from the entrance, mm):

    int_a^b (c - u)^m u^k du = sum_j C(m, j) c^(m-j) (-1)^j (b^(k+j+1) - a^(k+j+1)) / (k+j+1),

a code path independent of the Taylor form used by the fast ``mlp``.
"""

from __future__ import annotations

from math import comb

import numpy as np

from ppnn.reco.base import check_inputs, check_z, prepare_out
from ppnn.reco.mlp import check_geometry
from ppnn.reco.mlp_coefficients import MLPCoefficients

__all__ = ["MLPReferenceEstimator", "reference_moments"]


def _poly_moment(a: tuple[float, ...], lo: float, hi: float, c: float, m: int) -> float:
    """int_lo^hi (c - u)^m f(u) du with f(u) = sum_k a_k u^k."""
    total = 0.0
    for k, ak in enumerate(a):
        for j in range(m + 1):
            p = k + j + 1
            total += ak * comb(m, j) * c ** (m - j) * (-1.0) ** j * (hi**p - lo**p) / p
    return total


def reference_moments(s_mm: float, total_mm: float, coeffs: MLPCoefficients):
    """Sigma1 (entrance to depth s) and Sigma2 (s to exit) as 2x2 arrays (mm, rad)."""
    k0 = coeffs.e0_MeV**2 / coeffs.x0_mm

    def factor(length: float) -> float:
        return (1.0 + 0.038 * np.log(length / coeffs.x0_mm)) ** 2 if coeffs.log_factor else 1.0

    def cov(lo: float, hi: float, c: float) -> np.ndarray:
        f = k0 * factor(hi - lo)
        st = f * _poly_moment(coeffs.a, lo, hi, c, 2)
        stt = f * _poly_moment(coeffs.a, lo, hi, c, 1)
        sth = f * _poly_moment(coeffs.a, lo, hi, c, 0)
        return np.array([[st, stt], [stt, sth]])

    return cov(0.0, s_mm, s_mm), cov(s_mm, total_mm, total_mm)


class MLPReferenceEstimator:
    """Reference MLP: Schulte's eq. per depth, vectorised over protons (float64).

    Parameters
    ----------
    z_mm : (P,) plane depths in mm.
    coefficients : MLPCoefficients (MeV^-2 mm^-k).
    """

    name = "mlp-reference"

    def __init__(self, z_mm: np.ndarray, coefficients: MLPCoefficients) -> None:
        self.z_mm = check_z(z_mm)
        check_geometry(self.z_mm, coefficients)
        self.coefficients = coefficients

    def predict(self, x_in_mm, theta_in_rad, x_out_mm, theta_out_rad, *,
                out: np.ndarray | None = None) -> np.ndarray:
        """(N,) inputs -> (N, P) MLP positions in mm (computed in float64)."""
        x_in, th_in, x_out, th_out = check_inputs(x_in_mm, theta_in_rad, x_out_mm, theta_out_rad)
        n, p = x_in.shape[0], self.z_mm.size
        out = prepare_out(out, n, p, np.float64)
        y_in = np.stack([x_in, th_in]).astype(np.float64)      # (2, N)
        y_out = np.stack([x_out, th_out]).astype(np.float64)   # (2, N)
        z0, z1 = self.z_mm[0], self.z_mm[-1]
        total = z1 - z0
        out[:, 0] = x_in
        out[:, -1] = x_out
        for j in range(1, p - 1):
            z = self.z_mm[j]
            sig1, sig2 = reference_moments(z - z0, total, self.coefficients)
            r0 = np.array([[1.0, z - z0], [0.0, 1.0]])
            r1 = np.array([[1.0, z1 - z], [0.0, 1.0]])
            s1i = np.linalg.inv(sig1)
            s2i = np.linalg.inv(sig2)
            a_inv = np.linalg.inv(s1i + r1.T @ s2i @ r1)
            y = a_inv @ ((s1i @ r0) @ y_in + (r1.T @ s2i) @ y_out)   # (2, N)
            out[:, j] = y[0]
        return out

    def metadata(self) -> dict:
        """Method, coefficients (MeV^-2 mm^-k) and whether the log factor was used."""
        return {"method": self.name, "mlp_coefficients": self.coefficients.to_json_dict(),
                "log_factor": self.coefficients.log_factor}
