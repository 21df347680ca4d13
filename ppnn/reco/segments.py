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
  plane (closed-form moments, the 2 x 2 gain inverted in closed form): no interpolation between
  segment lengths, so a segment equal to the whole box gives the plain MLP to rounding (~1e-12
  mm).  Per plane the moments are polynomials: ``Sigma1``'s in ``u`` with coefficients common to
  every proton (Beta integrals of the monomials), ``Sigma2``'s in ``s - u`` with coefficients
  from the Taylor series of the polynomial about ``s`` (once per proton); the log factors use a
  vectorised logarithm (fdlibm's, within 1 ulp of libm's).

Each proton's row is computed in compiled loops over its planes (the air before, the segment, the
air after; the planes innermost, so that they vectorise), proton blocks on numba's threads.

The positions are produced at the common planes ``z_mm`` (P,), whatever each proton's segment.
A plane within ``1e-9`` mm of ``z_a`` (``z_b``) takes ``x_a`` (``x_b``).
"""

from __future__ import annotations

import math
from math import comb

import numpy as np
from numba import njit, prange, uint64

from ppnn.core.constants import HIGHLAND_LOG
from ppnn.core.errors import PhysicsConfigError
from ppnn.core.parallel import BLOCK, dynamic_schedule
from ppnn.reco.base import check_inputs, check_z, prepare_out
from ppnn.reco.mlp_coefficients import MLPCoefficients

__all__ = ["SEGMENT_KINDS", "segment_paths"]

#: the estimators that run on segments (``kind`` of :func:`segment_paths`)
SEGMENT_KINDS: tuple[str, ...] = ("slp", "csp", "mlp")
_EPS_MM = 1e-9


#: fdlibm's ``e_log.c``: ln 2 in two parts and the minimax coefficients of its log kernel
_LN2_HI, _LN2_LO = 6.93147180369123816490e-01, 1.90821492927058770002e-10
_LG = (6.666666666666735130e-01, 3.999999999940941908e-01, 2.857142874366239149e-01, 2.222219843214978396e-01,
       1.818357216161805012e-01, 1.531383769920937332e-01, 1.479819860511658591e-01)
_SQRT_HALF_BITS = 0x3FE6A09E00000000  # the high bits of sqrt(2)/2: 1 + f is brought into [sqrt(2)/2, sqrt(2))
_ONE_BITS = 0x3FF0000000000000
_MANTISSA = 0x000FFFFFFFFFFFFF


@njit(inline="always")
def _log_into(x, xbits, j0, j1, out, mant, mbits):  # pragma: no cover - compiled
    """``out[j] = ln(x[j])``, j0 <= j < j1, for positive normal ``x`` (fdlibm's algorithm: within 1 ulp
    of libm), in loops that vectorise (libm's ``log`` is one call per value).  ``xbits`` and ``mbits``
    are int64 views of ``x`` and of the scratch ``mant``."""
    for j in range(j0, j1):
        q = uint64(j)  # unsigned: no negative-index wrap-around, so the loops vectorise
        hx = xbits[q] + (_ONE_BITS - _SQRT_HALF_BITS)
        out[q] = np.float64((hx >> 52) - 1023)  # the exponent k
        mbits[q] = (hx & _MANTISSA) + _SQRT_HALF_BITS  # 1 + f
    lg1, lg2, lg3, lg4, lg5, lg6, lg7 = _LG
    for j in range(j0, j1):
        q = uint64(j)
        k = out[q]
        f = mant[q] - 1.0
        s = f / (2.0 + f)
        z = s * s
        w = z * z
        r = z * (lg1 + w * (lg3 + w * (lg5 + w * lg7))) + w * (lg2 + w * (lg4 + w * lg6))
        hfsq = 0.5 * f * f
        out[q] = k * _LN2_HI - ((hfsq - (s * (hfsq + r) + k * _LN2_LO)) - f)


@njit(inline="always")
def _sigma2_coefficients(t2, inv, s, g2):  # pragma: no cover - compiled
    """``g2[m, k] = b_k(s) inv[m, k]`` with ``b_k(s) = sum_(j >= k) t2[k, j] s^(j - k)`` (Horner in ``s``):
    the coefficients of Sigma2's moments about the segment's end ``s`` (:func:`_moment_tables`)."""
    deg = t2.shape[1] - 1
    for k in range(deg + 1):
        acc = t2[k, deg]
        for j in range(deg - 1, k - 1, -1):
            acc = acc * s + t2[k, j]
        for m in range(3):
            g2[m, k] = acc * inv[m, k]


@njit(inline="always")
def _horner6(g, m, x):  # pragma: no cover - compiled
    """``sum_k g[m, k] x^k`` (6 coefficients: the MLP's degree-5 polynomial)."""
    return g[m, 0] + x * (g[m, 1] + x * (g[m, 2] + x * (g[m, 3] + x * (g[m, 4] + x * g[m, 5]))))


@njit(inline="always")
def _mlp_span(z, j0, j1, za, s, xa, ta, xb, tb, g1, g2, k0, x0, log_factor, o, w, wbits):  # pragma: no cover
    """Schulte MLP positions ``o[j]``, j0 <= j < j1, at depths ``u = z[j] - za`` of a segment of length ``s``.

    Gain form of :mod:`ppnn.reco.mlp`, closed-form moments: Sigma1 from ``g1`` (3, 6), the proton-
    independent coefficients of ``int_0^u (u - t)^m f(t) dt = u^(m+1) sum_k g1[m, k] u^k``; Sigma2
    from ``g2`` (3, 6), this segment's ``int_0^l v^m f(s - v) dv = l^(m+1) sum_k g2[m, k] l^k``
    (``l = s - u``, Taylor coefficients of f about s).  ``w`` (5, P) scratch, ``wbits`` its int64 view.
    """
    lu, ll, mant, xu, xl = w[0], w[1], w[2], w[3], w[4]
    inv_x0 = 1.0 / x0
    for j in range(j0, j1):
        q = uint64(j)
        u = z[q] - za
        xu[q] = u * inv_x0
        xl[q] = (s - u) * inv_x0
    if log_factor:
        _log_into(xu, wbits[3], j0, j1, lu, mant, wbits[2])
        _log_into(xl, wbits[4], j0, j1, ll, mant, wbits[2])
    for j in range(j0, j1):
        q = uint64(j)
        u = z[q] - za
        l2 = s - u
        f1 = k0
        f2 = k0
        if log_factor:
            h1 = 1.0 + HIGHLAND_LOG * lu[q]
            h2 = 1.0 + HIGHLAND_LOG * ll[q]
            f1 *= h1 * h1
            f2 *= h2 * h2
        q1 = f1 * u
        q2 = f2 * l2
        p11 = q1 * _horner6(g1, 0, u)          # Sigma1 = [[p00, p01], [p01, p11]]
        p01 = q1 * u * _horner6(g1, 1, u)
        p00 = q1 * u * u * _horner6(g1, 2, u)
        r11 = q2 * _horner6(g2, 0, l2)         # Sigma2
        r01 = q2 * l2 * _horner6(g2, 1, l2)
        r00 = q2 * l2 * l2 * _horner6(g2, 2, l2)
        # M = R1 Sigma1 with R1 = [[1, l2], [0, 1]]; S = M R1^T + Sigma2
        m00, m01 = p00 + l2 * p01, p01 + l2 * p11
        s00 = m00 + m01 * l2 + r00
        s01 = m01 + r01
        s11 = p11 + r11
        inv_det = 1.0 / (s00 * s11 - s01 * s01)
        # K = Sigma1 R1^T S^-1 = (S^-1 M)^T: row 0 of K is column 0 of S^-1 M
        k00 = (s11 * m00 - s01 * p01) * inv_det
        k01 = (s00 * p01 - s01 * m00) * inv_det
        # C_in = (I - K R1) R0, R0 = [[1, u], [0, 1]]: row 0 = (1 - k00, -k00 l2 - k01) @ R0
        c0 = 1.0 - k00
        o[q] = c0 * xa + (c0 * u - k00 * l2 - k01) * ta + k00 * xb + k01 * tb


@njit(inline="always")
def _csp_span(z, j0, j1, za, s, lam0, lam1, xa, ca, sa, xb, cb, sb, iters, o, t):  # pragma: no cover - compiled
    """CSP positions ``o[j]``, j0 <= j < j1 (Hermite curve of :mod:`ppnn.reco.csp`), at depths ``z[j] - za``
    of a segment of length ``s`` (``ca, sa``: cos and sin of the entry angle, ``cb, sb`` of the exit
    angle): Newton on z(t) from the linear fraction, the planes innermost (vectorised).  ``t`` (P,)
    scratch."""
    d = math.sqrt(s * s + (xb - xa) * (xb - xa))
    t0z, t0x = lam0 * d * ca, lam0 * d * sa
    t1z, t1x = lam1 * d * cb, lam1 * d * sb
    c1, c2, c3 = t0z, 3 * s - 2 * t0z - t1z, -2 * s + t0z + t1z
    for j in range(j0, j1):
        q = uint64(j)
        t[q] = (z[q] - za) / s
    for _ in range(iters):
        for j in range(j0, j1):
            q = uint64(j)
            tj = t[q]
            t[q] = tj - (((c3 * tj + c2) * tj + c1) * tj - (z[q] - za)) / ((3 * c3 * tj + 2 * c2) * tj + c1)
    for j in range(j0, j1):
        q = uint64(j)
        tj = min(max(t[q], 0.0), 1.0)
        t2 = tj * tj
        t3 = t2 * tj
        o[q] = (2 * t3 - 3 * t2 + 1) * xa + (t3 - 2 * t2 + tj) * t0x + (-2 * t3 + 3 * t2) * xb + (t3 - t2) * t1x


@njit(inline="always")
def _count_below(z, v, inclusive):  # pragma: no cover - compiled
    """The number of planes ``z[j] <= v`` (``inclusive``) or ``< v``: from the uniform-grid guess,
    stepped to the exact count (a step or two for near-uniform planes)."""
    p = z.size
    j = min(max(int((v - z[0]) / (z[p - 1] - z[0]) * (p - 1)), 0), p)
    while j < p and (z[j] <= v if inclusive else z[j] < v):
        j += 1
    while j > 0 and (z[j - 1] > v if inclusive else z[j - 1] >= v):
        j -= 1
    return j


@njit(cache=True, nogil=True, error_model="numpy")
def _segment_block(kind, z, x_in, th_in, x_out, th_out, z_a, z_b, lam0, lam1, iters, g1, t2, inv, k0, x0,
                   log_factor, out, r0, r1):  # pragma: no cover - compiled
    """Rows ``r0 .. r1`` of :func:`_segment_rows` (float64 arithmetic, stored in ``out``'s dtype)."""
    p = out.shape[1]
    ze, zx = z[0], z[p - 1]
    w = np.empty((5, p))
    wbits = w.view(np.int64)
    g2 = np.empty((3, g1.shape[1]))
    for i in range(r0, r1):
        za, zb = z_a[i], z_b[i]
        s = zb - za
        ta, tb = th_in[i], th_out[i]
        if kind == 1:  # the CSP's tangents need cos and sin: the air lines' slopes from them
            ca, cb, sin_a, sin_b = math.cos(ta), math.cos(tb), math.sin(ta), math.sin(tb)
            sa, sb = sin_a / ca, sin_b / cb
        else:
            sa, sb = math.tan(ta), math.tan(tb)
        xi, xo = x_in[i], x_out[i]
        xa = xi + sa * (za - ze)
        xb = xo - sb * (zx - zb)
        o = out[i]
        # planes within _EPS_MM of z_a (z_b) take x_a (x_b); before (after) them the air lines;
        # between them the SLP here (the CSP and the MLP overwrite it below)
        for j in range(p):
            zj = z[j]
            before = xa if zj >= za - _EPS_MM else xi + sa * (zj - ze)
            after = xb if zj <= zb + _EPS_MM else xo - sb * (zx - zj)
            inside = xa + (xb - xa) * ((zj - za) / s)
            o[j] = before if zj <= za + _EPS_MM else (after if zj >= zb - _EPS_MM else inside)
        if kind == 0:
            continue
        j0 = _count_below(z, za + _EPS_MM, True)
        j1 = max(j0, _count_below(z, zb - _EPS_MM, False))
        if kind == 1:
            _csp_span(z, j0, j1, za, s, lam0[i], lam1[i], xa, ca, sin_a, xb, cb, sin_b, iters, o, w[0])
        elif j1 > j0:
            _sigma2_coefficients(t2, inv, s, g2)
            _mlp_span(z, j0, j1, za, s, xa, ta, xb, tb, g1, g2, k0, x0, log_factor, o, w, wbits)


@njit(cache=True, parallel=True)
def _segment_rows(kind, z, x_in, th_in, x_out, th_out, z_a, z_b, lam0, lam1, iters, g1, t2, inv, k0, x0,
                  log_factor, out):  # pragma: no cover - compiled
    """Fill ``out`` (N, P): air lines outside [z_a, z_b], estimator ``kind`` (0 slp, 1 csp, 2 mlp) inside;
    blocks of ``BLOCK`` rows on numba's threads."""
    n = out.shape[0]
    for k in prange((n + BLOCK - 1) // BLOCK):
        _segment_block(kind, z, x_in, th_in, x_out, th_out, z_a, z_b, lam0, lam1, iters, g1, t2, inv, k0, x0,
                       log_factor, out, k * BLOCK, min(n, (k + 1) * BLOCK))


def _moment_tables(a: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The MLP moments' coefficient tables for ``f = sum_k a_k t^k`` (6 coefficients):

    ``g1`` (3, 6): ``int_0^u (u - t)^m f(t) dt = u^(m+1) sum_k g1[m, k] u^k`` (Beta integrals:
    ``g1[m, k] = a_k m! k! / (m + k + 1)!``), the same for every proton;
    ``t2`` (6, 6) and ``inv`` (3, 6): with ``b_k(s) = (-1)^k f^(k)(s) / k! = sum_(j >= k) t2[k, j] s^(j-k)``,
    ``t2[k, j] = (-1)^k C(j, k) a_j`` (``f(s - v) = sum_k b_k v^k``),
    ``int_0^l v^m f(s - v) dv = l^(m+1) sum_k b_k(s) inv[m, k] l^k``, ``inv[m, k] = 1 / (k + m + 1)``.
    """
    deg = a.size - 1
    g1 = np.array([[a[k] * math.factorial(m) * math.factorial(k) / math.factorial(m + k + 1)
                    for k in range(deg + 1)] for m in range(3)])
    t2 = np.array([[(-1.0) ** k * comb(j, k) * a[j] if j >= k else 0.0 for j in range(deg + 1)]
                   for k in range(deg + 1)])
    inv = np.array([[1.0 / (k + m + 1) for k in range(deg + 1)] for m in range(3)])
    return g1, t2, inv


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
    out : optional preallocated (N, P) float64 or float32 array (the arithmetic is float64 either way;
        default a new float64 array).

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
    g1, t2, inv = _moment_tables(a)
    target = out if out.flags.c_contiguous else np.empty((n, z.size), dtype=out.dtype)
    if n:
        with dynamic_schedule():
            _segment_rows(SEGMENT_KINDS.index(kind), z, x_in, th_in, x_out, th_out, z_a, z_b, lam0, lam1,
                          int(newton_iterations), g1, t2, inv, float(k0), float(x0), bool(log_factor), target)
    if target is not out:
        out[...] = target
    return out
