"""Most likely path with tracker uncertainties (Krah et al. 2018, Phys. Med. Biol. 63 135013).

The plain MLP (Schulte et al. 2008) takes the entry and exit vectors y = (x, theta)
as exact.  A real tracker measures them with errors: position resolution sigma_p
at each plane of a pair of spacing d, the scattering in the plane nearest the
phantom, and the drift over the distance from that plane to the phantom surface.
Krah et al. 2018 (eqs. 14-15) fold these errors into the MLP; the form used here
is the one of RTKConsortium/PCT ``SchulteMLPFunction::InitUncertain`` and
``Evaluate`` (docs/scanner.md names the version read):

    Sigma_in  = sigma_p^2 [[1, 1/d], [1/d, 2/d^2]] + [[0, 0], [0, theta_kick_in^2]]
    Sigma_out = sigma_p^2 [[1, -1/d], [-1/d, 2/d^2]] + [[0, 0], [0, theta_kick_out^2]]
    S_in = [[1, d_entry], [0, 1]],  S_out = [[1, d_exit], [0, 1]]
    C1 = R0 S_in Sigma_in S_in^T R0^T + Sigma1
    C2 = R1^-1 S_out^-1 Sigma_out S_out^-T R1^-T + R1^-1 Sigma2 R1^-T
    y_mlp(u) = C2 (C1 + C2)^-1 R0 y_in + C1 (C1 + C2)^-1 R1^-1 y_out

with y_in, y_out the measured vectors extrapolated to the phantom surfaces (the
``*_meas`` fields of a track set), Sigma1, Sigma2 the scattering moments of
:func:`ppnn.reco.mlp.scattering_moments` and R0, R1 the drift matrices.  Two
deliberate differences from PCT's code: PCT multiplies ``m_SigmaOut`` by sigma_p^2
twice (sigma_p^4 in the exit covariance: a slip, as Sigma_out copies the already
scaled Sigma_in); and PCT's tracker kick is the Schulte polynomial integrated over
a water-equivalent tracker thickness without Highland's log term, where this module
uses Highland's width for the plane's own material (:meth:`ppnn.sim.scanner.Scanner.tracker_uncertainty`).

The estimate is linear in (x_in, theta_in, x_out, theta_out) at every depth, so as
for the fast ``mlp`` one (4, P) operator per geometry does the work; unlike the
plain MLP, the endpoint columns are estimates too (not the measured values): the
gain over the plain MLP is largest there.
"""

from __future__ import annotations

import numpy as np

from ppnn.reco.base import check_inputs, check_z, prepare_out
from ppnn.reco.mlp import check_geometry, scattering_moments
from ppnn.reco.mlp_coefficients import MLPCoefficients
from ppnn.sim.scanner import TrackerUncertainty

__all__ = ["TrackerMLPEstimator", "tracker_mlp_operator", "tracker_measurement_covariances"]


def _drift(length_mm: np.ndarray) -> np.ndarray:
    """(M, 2, 2) matrices [[1, L], [0, 1]]."""
    r = np.zeros((np.size(length_mm), 2, 2))
    r[:, 0, 0] = r[:, 1, 1] = 1.0
    r[:, 0, 1] = length_mm
    return r


def tracker_measurement_covariances(tracker: TrackerUncertainty) -> tuple[np.ndarray, np.ndarray]:
    """(2, 2) covariances of the measured (x, theta) extrapolated to the entrance and exit faces.

    ``S_in Sigma_in S_in^T`` and ``S_out^-1 Sigma_out S_out^-T`` (mm^2, mm rad, rad^2).
    """
    sig_in, sig_out = tracker.tracker_covariances()
    s_in = _drift(np.array([tracker.distance_in_mm]))[0]
    s_out_inv = _drift(np.array([-tracker.distance_out_mm]))[0]
    return s_in @ sig_in @ s_in.T, s_out_inv @ sig_out @ s_out_inv.T


def tracker_mlp_operator(z_mm: np.ndarray, coefficients: MLPCoefficients,
                         tracker: TrackerUncertainty) -> np.ndarray:
    """The (4, P) operator: positions at every plane = [x_in, theta_in, x_out, theta_out] @ op.

    Parameters
    ----------
    z_mm : (P,) plane depths, mm (entrance and exit included).
    coefficients : MLPCoefficients of 1/(beta^2 p^2) (MeV^-2 mm^-k).
    tracker : TrackerUncertainty (sigma_p, pair spacings, distances, plane kicks).
    """
    z = check_z(z_mm)
    p = z.size
    length = z[-1] - z[0]
    u = z - z[0]
    sig1 = np.zeros((p, 2, 2))
    sig2 = np.zeros((p, 2, 2))
    s1, s2 = scattering_moments(z, coefficients)
    sig1[1:-1], sig2[1:-1] = s1, s2
    # the end planes: nothing scattered yet (entrance) or any more (exit); the other side
    # holds the moments of the whole depth
    sig1[-1] = _moments_over(z[0], z[-1], coefficients, about_end=False)
    sig2[0] = _moments_over(z[0], z[-1], coefficients, about_end=True)
    e0, e2 = tracker_measurement_covariances(tracker)
    r0 = _drift(u)
    r1_inv = _drift(-(length - u))
    c1 = r0 @ e0 @ np.swapaxes(r0, 1, 2) + sig1
    c2 = r1_inv @ (e2 + sig2) @ np.swapaxes(r1_inv, 1, 2)
    s_inv = np.linalg.inv(c1 + c2)
    f_in = c2 @ s_inv @ r0          # (P, 2, 2)
    f_out = c1 @ s_inv @ r1_inv
    op = np.empty((4, p))
    op[0], op[1] = f_in[:, 0, 0], f_in[:, 0, 1]
    op[2], op[3] = f_out[:, 0, 0], f_out[:, 0, 1]
    return op


def _moments_over(z0: float, z1: float, coefficients: MLPCoefficients, about_end: bool) -> np.ndarray:
    """(2, 2) moments over the whole [z0, z1]: Sigma1 at z1 (``about_end`` False) or Sigma2 at z0."""
    # scattering_moments over planes (z0, m, z1) gives Sigma1 at m over [z0, m] about m and
    # Sigma2 at m over [m, z1] about z1; the whole interval is reached by putting m at the end
    # (Sigma1) or at the start (Sigma2) of a slightly longer grid that keeps z strictly increasing
    length = z1 - z0
    eps = 1e-9 * max(1.0, length)
    if not about_end:
        s1, _ = scattering_moments(np.array([z0, z1, z1 + eps]), coefficients)
        return s1[0]
    _, s2 = scattering_moments(np.array([z0 - eps, z0, z1]), coefficients)
    return s2[0]


class TrackerMLPEstimator:
    """MLP with tracker uncertainties (Krah 2018; RTKConsortium/PCT ``InitUncertain``).

    Parameters
    ----------
    z_mm : (P,) plane depths in mm.
    coefficients : MLPCoefficients (MeV^-2 mm^-k) of the phantom's 1/(beta^2 p^2).
    tracker : TrackerUncertainty, e.g. ``scanner.tracker_uncertainty(E_in, E_out)``.
    dtype : default output dtype.

    Inputs to :meth:`predict` are the measured entry/exit vectors extrapolated to the
    phantom surfaces (``inputs = "measured"``).
    """

    name = "mlp-tracker"
    inputs = "measured"

    def __init__(self, z_mm: np.ndarray, coefficients: MLPCoefficients, tracker: TrackerUncertainty, *,
                 dtype: np.dtype | type = np.float64) -> None:
        self.z_mm = check_z(z_mm)
        check_geometry(self.z_mm, coefficients)
        if not isinstance(tracker, TrackerUncertainty):
            from ppnn.core.errors import PhysicsConfigError

            raise PhysicsConfigError(f"tracker: expected a TrackerUncertainty, got {type(tracker).__name__}")
        self.coefficients = coefficients
        self.tracker = tracker
        self.dtype = np.dtype(dtype)
        self.operator = tracker_mlp_operator(self.z_mm, coefficients, tracker)

    def predict(self, x_in_mm, theta_in_rad, x_out_mm, theta_out_rad, *,
                out: np.ndarray | None = None) -> np.ndarray:
        """(N,) measured inputs -> (N, P) positions in mm (float64 sums), endpoints estimated too."""
        x_in, th_in, x_out, th_out = check_inputs(x_in_mm, theta_in_rad, x_out_mm, theta_out_rad)
        n, p = x_in.shape[0], self.z_mm.size
        out = prepare_out(out, n, p, self.dtype)
        step = 65_536
        for s in range(0, n, step):
            e = min(n, s + step)
            y = np.stack([x_in[s:e], th_in[s:e], x_out[s:e], th_out[s:e]], axis=1).astype(np.float64)
            out[s:e] = y @ self.operator
        return out

    def metadata(self) -> dict:
        """Method, coefficients and the tracker model."""
        return {"method": self.name, "mlp_coefficients": self.coefficients.to_json_dict(),
                "tracker": self.tracker.to_json_dict(),
                "form": "Krah et al. 2018 PMB 63 135013; RTKConsortium/PCT SchulteMLPFunction::InitUncertain"}
