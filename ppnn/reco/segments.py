"""Path estimators on a segment of any length per proton: straight lines in air, the estimator inside an object.

For an object standing in air (a hull, :mod:`ppnn.imaging.hull`), each proton crosses air from
the entrance plane ``z_mm[0]`` to its hull entry depth ``z_a``, the object from ``z_a`` to its
hull exit depth ``z_b``, and air again to the exit plane ``z_mm[-1]``.  In the air the path is
the measured line: ``x(z) = x_in + tan(theta_in) (z - z_mm[0])`` before ``z_a`` and
``x(z) = x_out - tan(theta_out) (z_mm[-1] - z)`` after ``z_b`` (mm; the angles are the
projected angles, ``dx/dz = tan(theta)``).  Between the two hull points the estimator runs on the
proton's own segment, of length ``s = z_b - z_a`` (mm), from the entry vector
``(x_a, theta_in)``, ``x_a = x_in + tan(theta_in) (z_a - z_mm[0])``, to the exit vector
``(x_b, theta_out)``, ``x_b = x_out - tan(theta_out) (z_mm[-1] - z_b)``:

* ``slp`` - the straight line from ``x_a`` to ``x_b``;
* ``csp`` - the cubic spline path of :mod:`ppnn.reco.csp` (Collins-Fekete et al. 2015: Hermite
  curve, tangents ``Lambda |P1 - P0|``, sampled by Newton on ``z(t)``) from ``(z_a, x_a)`` to
  ``(z_b, x_b)``, the per-proton Lambda factors given;
* ``mlp`` - the most likely path of Schulte et al. 2008 (:mod:`ppnn.reco.mlp`) with the
  scattering matrices of the segment: ``u = z - z_a`` is the depth from the hull entry (where
  the polynomial ``1/(beta^2 p^2) = sum a_k u^k`` starts: the air before it slows the
  proton by a negligible amount), ``Sigma1`` integrates from 0 to ``u``, ``Sigma2`` from ``u``
  to ``s``, each with its own log factor.  The matrices are computed exactly per proton and
  plane (closed-form moments as :func:`ppnn.reco.mlp.scattering_moments`, the 2 x 2 gain
  inverted in closed form), in one compiled loop: no interpolation between segment lengths, so
  a segment equal to the whole box gives the plain MLP to rounding (~1e-12 mm).

The positions are produced at the common planes ``z_mm`` (P,), whatever each proton's segment.
A plane within ``1e-9`` mm of ``z_a`` (``z_b``) takes ``x_a`` (``x_b``).
"""

from __future__ import annotations

import math
from math import comb

import numpy as np
from numba import njit, prange

from ppnn.core.constants import HIGHLAND_LOG
from ppnn.core.errors import PhysicsConfigError
from ppnn.reco.base import check_inputs, check_z, prepare_out
from ppnn.reco.mlp_coefficients import MLPCoefficients

__all__ = ["SEGMENT_KINDS", "segment_paths"]

#: the estimators that run on segments (``kind`` of :func:`segment_paths`)
SEGMENT_KINDS: tuple[str, ...] = ("slp", "csp", "mlp")
_EPS_MM = 1e-9


@njit(cache=True, nogil=True)
def _taylor(a, binom, c, b):  # pragma: no cover - compiled
    """``b[k] = (-1)^k f^(k)(c) / k!`` for ``f = sum a_j u^j``, so that ``f(c - v) = sum_k b_k v^k``."""
    deg = a.size - 1
    for k in range(deg + 1):
        bk = 0.0
        ck = 1.0
        for j in range(k, deg + 1):
            bk += binom[j, k] * a[j] * ck
            ck *= c
        b[k] = -bk if k % 2 == 1 else bk


@njit(cache=True, nogil=True)
def _moments(b, length, out):  # pragma: no cover - compiled
    """``out[m] = int_0^length v^m sum_k b_k v^k dv`` for m = 0, 1, 2."""
    out[0] = out[1] = out[2] = 0.0
    lp = length
    for k in range(b.size):
        for m in range(3):
            if m == 0:
                q = lp
            elif m == 1:
                q = lp * length
            else:
                q = lp * length * length
            out[m] += b[k] * q / (k + m + 1)
        lp *= length


@njit(cache=True, nogil=True)
def _mlp_point(a, binom, k0, x0, log_factor, u, s, b2, xa, ta, xb, tb, b1, i1, i2):  # pragma: no cover - compiled
    """Schulte MLP position at depth ``u`` of a segment of length ``s`` (gain form of :mod:`ppnn.reco.mlp`);
    ``b2``: the Taylor coefficients about ``s`` (:func:`_taylor`), ``b1``, ``i1``, ``i2`` scratch."""
    l2 = s - u
    _taylor(a, binom, u, b1)
    _moments(b1, u, i1)
    _moments(b2, l2, i2)
    f1 = k0
    f2 = k0
    if log_factor:
        f1 *= (1.0 + HIGHLAND_LOG * math.log(u / x0)) ** 2
        f2 *= (1.0 + HIGHLAND_LOG * math.log(l2 / x0)) ** 2
    p00, p01, p11 = f1 * i1[2], f1 * i1[1], f1 * i1[0]  # Sigma1
    # M = R1 Sigma1 with R1 = [[1, l2], [0, 1]]; S = M R1^T + Sigma2
    m00, m01 = p00 + l2 * p01, p01 + l2 * p11
    m10, m11 = p01, p11
    s00 = m00 + m01 * l2 + f2 * i2[2]
    s01 = m01 + f2 * i2[1]
    s11 = m11 + f2 * i2[0]
    det = s00 * s11 - s01 * s01
    # K = Sigma1 R1^T S^-1 = (S^-1 M)^T: row 0 of K is column 0 of S^-1 M
    k00 = (s11 * m00 - s01 * m10) / det
    k01 = (s00 * m10 - s01 * m00) / det
    # C_in = (I - K R1) R0, R0 = [[1, u], [0, 1]]: row 0 = (1 - k00, -k00 l2 - k01) @ R0
    c0 = 1.0 - k00
    c1 = -k00 * l2 - k01
    return c0 * xa + (c0 * u + c1) * ta + k00 * xb + k01 * tb


@njit(cache=True, nogil=True)
def _csp_point(lam0, lam1, s, dz, xa, ta, xb, tb, iters):  # pragma: no cover - compiled
    """CSP position at depth ``dz`` from the segment's start (Hermite curve of :mod:`ppnn.reco.csp`)."""
    d = math.sqrt(s * s + (xb - xa) * (xb - xa))
    t0z, t0x = lam0 * d * math.cos(ta), lam0 * d * math.sin(ta)
    t1z, t1x = lam1 * d * math.cos(tb), lam1 * d * math.sin(tb)
    c1, c2, c3 = t0z, 3 * s - 2 * t0z - t1z, -2 * s + t0z + t1z
    t = dz / s
    for _ in range(iters):
        t = t - (((c3 * t + c2) * t + c1) * t - dz) / ((3 * c3 * t + 2 * c2) * t + c1)
    t = min(max(t, 0.0), 1.0)
    t2 = t * t
    t3 = t2 * t
    return (2 * t3 - 3 * t2 + 1) * xa + (t3 - 2 * t2 + t) * t0x + (-2 * t3 + 3 * t2) * xb + (t3 - t2) * t1x


@njit(cache=True, nogil=True)
def _segment_block(kind, z, x_in, th_in, x_out, th_out, z_a, z_b, lam0, lam1, iters, a, binom, k0, x0, log_factor,
                   out, r0, r1):  # pragma: no cover - compiled
    """Rows ``r0 .. r1`` of :func:`_segment_rows`."""
    p = out.shape[1]
    ze, zx = z[0], z[p - 1]
    i1 = np.empty(3)
    i2 = np.empty(3)
    b1 = np.empty(a.size)
    b2 = np.empty(a.size)
    for i in range(r0, r1):
        za, zb = z_a[i], z_b[i]
        s = zb - za
        ta, tb = th_in[i], th_out[i]
        sa, sb = math.tan(ta), math.tan(tb)
        xa = x_in[i] + sa * (za - ze)
        xb = x_out[i] - sb * (zx - zb)
        o = out[i]
        if kind == 2:
            _taylor(a, binom, s, b2)
        for j in range(p):
            zj = z[j]
            if zj <= za + _EPS_MM:
                o[j] = xa if zj >= za - _EPS_MM else x_in[i] + sa * (zj - ze)
            elif zj >= zb - _EPS_MM:
                o[j] = xb if zj <= zb + _EPS_MM else x_out[i] - sb * (zx - zj)
            elif kind == 0:
                o[j] = xa + (xb - xa) * ((zj - za) / s)
            elif kind == 1:
                o[j] = _csp_point(lam0[i], lam1[i], s, zj - za, xa, ta, xb, tb, iters)
            else:
                o[j] = _mlp_point(a, binom, k0, x0, log_factor, zj - za, s, b2, xa, ta, xb, tb, b1, i1, i2)


@njit(cache=True, parallel=True)
def _segment_rows(kind, z, x_in, th_in, x_out, th_out, z_a, z_b, lam0, lam1, iters, a, binom, k0, x0, log_factor,
                  out):  # pragma: no cover - compiled
    """Fill ``out`` (N, P): air lines outside [z_a, z_b], estimator ``kind`` (0 slp, 1 csp, 2 mlp) inside;
    blocks of 512 rows on numba's threads."""
    n = out.shape[0]
    nb = (n + 511) // 512
    for k in prange(nb):
        _segment_block(kind, z, x_in, th_in, x_out, th_out, z_a, z_b, lam0, lam1, iters, a, binom, k0, x0,
                       log_factor, out, k * 512, min(n, (k + 1) * 512))


def segment_paths(kind: str, z_mm: np.ndarray, x_in_mm: np.ndarray, theta_in_rad: np.ndarray, x_out_mm: np.ndarray,
                  theta_out_rad: np.ndarray, z_a_mm: np.ndarray, z_b_mm: np.ndarray, *,
                  coefficients: MLPCoefficients | None = None, lambdas: tuple[np.ndarray, np.ndarray] | None = None,
                  newton_iterations: int = 4, out: np.ndarray | None = None) -> np.ndarray:
    """(N, P) positions (mm) at the planes ``z_mm`` of paths that run estimator ``kind`` on [z_a, z_b] only.

    Parameters
    ----------
    kind : {"slp", "csp", "mlp"}
    z_mm : (P,) plane depths, mm: ``z_mm[0]`` the entrance face (where ``x_in_mm``, ``theta_in_rad``
        are measured), ``z_mm[-1]`` the exit face (``x_out_mm``, ``theta_out_rad``).
    x_in_mm, theta_in_rad, x_out_mm, theta_out_rad : (N,) the measured entry and exit (mm, rad).
    z_a_mm, z_b_mm : (N,) per-proton segment ends, mm: ``z_mm[0] <= z_a < z_b <= z_mm[-1]``.
    coefficients : the MLP's (``kind`` "mlp"); every segment must lie within their fitted depth range.
    lambdas : (Lambda0, Lambda1), (N,) each, the CSP's tangent factors (``kind`` "csp";
        :func:`ppnn.reco.csp.lambda_factors`).
    newton_iterations : the CSP's iterations on ``z(t)``.
    out : optional preallocated (N, P) float64 array.

    Raises
    ------
    PhysicsConfigError
        An unknown kind, a missing parameter, segments out of order or outside the planes, a
        segment longer than the MLP coefficients' fitted depth range.
    """
    if kind not in SEGMENT_KINDS:
        raise PhysicsConfigError(f"segment estimator: expected one of {', '.join(SEGMENT_KINDS)}, got {kind!r}")
    z = check_z(z_mm)
    x_in, th_in, x_out, th_out, z_a, z_b = (np.ascontiguousarray(v, dtype=np.float64) for v in check_inputs(
        x_in_mm, theta_in_rad, x_out_mm, theta_out_rad, z_a_mm, z_b_mm,
        names=("x_in_mm", "theta_in_rad", "x_out_mm", "theta_out_rad", "z_a_mm", "z_b_mm")))
    n = x_in.size
    if n and not (np.all(z_a >= z[0] - _EPS_MM) and np.all(z_b <= z[-1] + _EPS_MM) and np.all(z_b > z_a)):
        raise PhysicsConfigError(f"segments: expected {z[0]:g} <= z_a < z_b <= {z[-1]:g} mm for every proton")
    out = prepare_out(out, n, z.size, np.float64)
    if out.dtype != np.float64:
        raise PhysicsConfigError("segments: out must be float64")
    lam0 = lam1 = np.zeros(1)
    a = np.zeros(6)
    k0 = x0 = 1.0
    log_factor = False
    if kind == "csp":
        if lambdas is None:
            raise PhysicsConfigError("segments: the CSP needs its Lambda factors (lambdas)")
        lam0, lam1 = (np.ascontiguousarray(np.broadcast_to(v, (n,)), dtype=np.float64) for v in lambdas)
    elif kind == "mlp":
        if coefficients is None:
            raise PhysicsConfigError("segments: the MLP needs its coefficients")
        hi = coefficients.depth_range_mm[1]
        if n and float(np.max(z_b - z_a)) > hi + 1e-6:
            raise PhysicsConfigError(f"MLP coefficients ({coefficients.source}) were fitted over depths up to {hi:g} "
                                     f"mm but a segment spans {float(np.max(z_b - z_a)):.1f} mm: fit coefficients "
                                     "for this thickness (calibrate-mlp)")
        a = np.asarray(coefficients.a, dtype=np.float64)
        k0, x0, log_factor = coefficients.e0_MeV**2 / coefficients.x0_mm, coefficients.x0_mm, coefficients.log_factor
    binom = np.array([[comb(j, k) for k in range(6)] for j in range(6)], dtype=np.float64)
    target = out if out.flags.c_contiguous else np.empty((n, z.size))
    if n:
        _segment_rows(SEGMENT_KINDS.index(kind), z, x_in, th_in, x_out, th_out, z_a, z_b, lam0, lam1,
                      int(newton_iterations), a, binom, float(k0), float(x0), bool(log_factor), target)
    if target is not out:
        out[...] = target
    return out
