"""Most likely path (Schulte et al. 2008), fast form: one 4 x P operator per geometry.

For a fixed geometry the MLP position at depth z is linear in the four measured
numbers (x_in, theta_in, x_out, theta_out).  This module builds that (4, P)
operator once (float64) and applies it to N tracks, writing each output row once
straight into the output array: a compiled numba row kernel (default; threads
over row blocks) or one (c, 4) @ (4, P) BLAS product per cache-sized chunk.

Scattering moments (Schulte eqs. 8-10, u = depth from the entrance, mm):

    sigma^2_{m}(a, b; c) = E0^2 F(L)^2 / X0 * int_a^b (c - u)^m f(u) du,  m = 0, 1, 2,
    f(u) = sum_k a_k u^k  [MeV^-2],   F(L) = 1 + 0.038 ln(L / X0)  (or 1 if switched off),

Sigma1 from the entrance to z (c = z, L = z - z_in), Sigma2 from z to the exit
(c = z_out, L = z_out - z).  The integrals are done in closed form, without
cancellation, by expanding f in a Taylor series about c:
f(c - v) = sum_k b_k v^k with b_k = (-1)^k f^(k)(c) / k!, so
int (c - u)^m f(u) du = sum_k b_k L^(k+m+1) / (k+m+1).

Posterior mean in the gain form (algebraically equal to Schulte's eq. 21):
K = Sigma1 R1^T (R1 Sigma1 R1^T + Sigma2)^-1,
y_mlp(z) = (I - K R1) R0 y_in + K y_out,  R0 = [[1, z - z_in], [0, 1]], R1 = [[1, z_out - z], [0, 1]].
Angles enter as slopes (small-angle approximation of the formalism).
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from math import comb

import numpy as np
from numba import njit

from ppnn.core.errors import PhysicsConfigError
from ppnn.reco.base import check_inputs, check_z, chunk_rows, prepare_out
from ppnn.reco.mlp_coefficients import MLPCoefficients

__all__ = [
    "MLPEstimator",
    "scattering_moments",
    "mlp_operator",
    "mlp_posterior_sigma_mm",
    "check_geometry",
    "apply_operator",
]


def _taylor_coefficients(a: np.ndarray, c: np.ndarray) -> np.ndarray:
    """b_k(c) = (-1)^k f^(k)(c)/k! for f = sum a_j u^j, so f(c - v) = sum_k b_k v^k.

    a : (6,), c : (M,) -> (M, 6)."""
    deg = a.size - 1
    b = np.zeros((c.size, deg + 1))
    for k in range(deg + 1):
        for j in range(k, deg + 1):
            b[:, k] += comb(j, k) * a[j] * c ** (j - k)
        b[:, k] *= (-1.0) ** k
    return b


def _interval_moments(b: np.ndarray, length_mm: np.ndarray) -> np.ndarray:
    """I_m = int_0^L v^m g(v) dv, g(v) = sum_k b_k v^k, for m = 0, 1, 2 -> (M, 3)."""
    k = np.arange(b.shape[1])
    out = np.empty((length_mm.size, 3))
    for m in range(3):
        out[:, m] = np.sum(b * length_mm[:, None] ** (k + m + 1) / (k + m + 1), axis=1)
    return out


def _log_factor_sq(length_mm: np.ndarray, coeffs: MLPCoefficients) -> np.ndarray:
    if not coeffs.log_factor:
        return np.ones_like(length_mm)
    return (1.0 + 0.038 * np.log(length_mm / coeffs.x0_mm)) ** 2


def check_geometry(z_mm: np.ndarray, coeffs: MLPCoefficients, tol_mm: float = 1e-6) -> None:
    """Refuse a phantom thicker than the depth range the polynomial was fitted over."""
    span = float(z_mm[-1] - z_mm[0])
    lo, hi = coeffs.depth_range_mm
    if span > hi + tol_mm:
        raise PhysicsConfigError(
            f"MLP coefficients ({coeffs.source}) were fitted over depths {lo:g}-{hi:g} mm but the "
            f"geometry spans {span:g} mm: fit coefficients for this thickness (calibrate-mlp)"
        )


def scattering_moments(z_mm: np.ndarray, coeffs: MLPCoefficients) -> tuple[np.ndarray, np.ndarray]:
    """Sigma1 and Sigma2 at the interior planes.

    Returns
    -------
    sigma1, sigma2 : (P-2, 2, 2) float64 covariance matrices of (t [mm], theta [rad]).
    """
    z = check_z(z_mm)
    s = z[1:-1] - z[0]                 # depth of each interior plane from the entrance
    total = z[-1] - z[0]
    a = np.asarray(coeffs.a, dtype=np.float64)
    k0 = coeffs.e0_MeV**2 / coeffs.x0_mm
    l1, l2 = s, total - s
    i1 = _interval_moments(_taylor_coefficients(a, s), l1)
    i2 = _interval_moments(_taylor_coefficients(a, np.full_like(s, total)), l2)
    f1 = k0 * _log_factor_sq(l1, coeffs)
    f2 = k0 * _log_factor_sq(l2, coeffs)

    def build(i: np.ndarray, f: np.ndarray) -> np.ndarray:
        m = np.empty((i.shape[0], 2, 2))
        m[:, 0, 0] = f * i[:, 2]
        m[:, 0, 1] = m[:, 1, 0] = f * i[:, 1]
        m[:, 1, 1] = f * i[:, 0]
        return m

    return build(i1, f1), build(i2, f2)


def _gain(z: np.ndarray, coeffs: MLPCoefficients):
    sig1, sig2 = scattering_moments(z, coeffs)
    n = z.size - 2
    r1 = np.zeros((n, 2, 2))
    r1[:, 0, 0] = r1[:, 1, 1] = 1.0
    r1[:, 0, 1] = z[-1] - z[1:-1]
    r0 = r1.copy()
    r0[:, 0, 1] = z[1:-1] - z[0]
    s_mat = r1 @ sig1 @ r1.transpose(0, 2, 1) + sig2           # (n, 2, 2)
    gain = np.linalg.solve(s_mat, r1 @ sig1).transpose(0, 2, 1)  # Sigma1 R1^T S^-1 (S symmetric)
    return sig1, r0, r1, gain


def mlp_operator(z_mm: np.ndarray, coeffs: MLPCoefficients) -> np.ndarray:
    """The (4, P) float64 operator M with x(z_j) = [x_in, theta_in, x_out, theta_out] @ M[:, j].

    Columns 0 and P-1 are the unit vectors selecting x_in and x_out exactly.
    """
    z = check_z(z_mm)
    check_geometry(z, coeffs)
    op = np.zeros((4, z.size))
    op[0, 0] = 1.0
    op[2, -1] = 1.0
    if z.size > 2:
        _, r0, r1, gain = _gain(z, coeffs)
        c_in = (np.eye(2) - gain @ r1) @ r0                  # (n, 2, 2)
        op[0:2, 1:-1] = c_in[:, 0, :].T
        op[2:4, 1:-1] = gain[:, 0, :].T
    return op


def mlp_posterior_sigma_mm(z_mm: np.ndarray, coeffs: MLPCoefficients) -> np.ndarray:
    """Posterior standard deviation of the position (mm) at each plane (0 at the ends).

    Posterior covariance (Sigma1^-1 + R1^T Sigma2^-1 R1)^-1 = (I - K R1) Sigma1.
    """
    z = check_z(z_mm)
    out = np.zeros(z.size)
    if z.size > 2:
        sig1, _, r1, gain = _gain(z, coeffs)
        post = (np.eye(2) - gain @ r1) @ sig1
        out[1:-1] = np.sqrt(np.maximum(post[:, 0, 0], 0.0))
    return out


def _apply_rows_py(x0, x1, x2, x3, op, out, s0, s1):  # pragma: no cover - compiled
    """out[i, j] = x0[i] op[0, j] + x1[i] op[1, j] + x2[i] op[2, j] + x3[i] op[3, j], rows s0..s1."""
    m0, m1, m2, m3 = op[0], op[1], op[2], op[3]
    for i in range(s0, s1):
        a0, a1, a2, a3 = x0[i], x1[i], x2[i], x3[i]
        o = out[i]
        for j in range(op.shape[1]):
            o[j] = a0 * m0[j] + a1 * m1[j] + a2 * m2[j] + a3 * m3[j]


_apply_rows = njit(nogil=True, cache=True)(_apply_rows_py)


def apply_operator(op: np.ndarray, x_in: np.ndarray, th_in: np.ndarray, x_out: np.ndarray,
                   th_out: np.ndarray, out: np.ndarray, *, backend: str = "numba",
                   threads: int = 1, chunk_bytes: int = 1 << 20) -> np.ndarray:
    """out = [x_in, th_in, x_out, th_out] @ op for a linear estimator; returns ``out``.

    op : (4, P') C-contiguous in ``out.dtype``; inputs (N,); out (N, P') preallocated.
    """
    n, p = out.shape
    if backend == "numba" and out.flags.c_contiguous and n > 0:  # else one BLAS product per chunk
        xs = [np.ascontiguousarray(a, dtype=out.dtype) for a in (x_in, th_in, x_out, th_out)]
        nt = max(1, min(threads, n // 4096))
        bounds = np.linspace(0, n, nt + 1).astype(np.int64)
        if nt == 1:
            _apply_rows(*xs, op, out, 0, n)
        else:
            with ThreadPoolExecutor(nt) as pool:
                list(pool.map(lambda i: _apply_rows(*xs, op, out, bounds[i], bounds[i + 1]),
                              range(nt)))
        return out
    step = chunk_rows(p, out.dtype.itemsize, chunk_bytes)
    buf = np.empty((min(step, max(n, 1)), 4), dtype=out.dtype)
    direct = out.flags.c_contiguous
    for s in range(0, n, step):
        e = min(n, s + step)
        xb = buf[: e - s]
        xb[:, 0] = x_in[s:e]
        xb[:, 1] = th_in[s:e]
        xb[:, 2] = x_out[s:e]
        xb[:, 3] = th_out[s:e]
        if direct:
            np.matmul(xb, op, out=out[s:e])
        else:
            out[s:e] = xb @ op
    return out


class MLPEstimator:
    """Fast MLP: precomputed (4, P) operator applied with one BLAS product per chunk.

    Parameters
    ----------
    z_mm : (P,) plane depths in mm.
    coefficients : MLPCoefficients (MeV^-2 mm^-k).
    dtype : default output dtype when ``out`` is not given (float64; float32 is
        about twice as fast and exact to ~1e-5 mm at 100 mm offsets).
    backend : "numba" (default): a compiled row kernel
        (4 multiply-adds per output value, each output row written once, the loop
        over planes SIMD-vectorised), run on ``threads`` threads over contiguous
        row blocks; "blas": one (c, 4) @ (4, P) numpy/BLAS product per ~1 MiB
        chunk.  Both compute the same sums in the output dtype.
    threads : threads of the numba backend (default ``os.cpu_count()``).
    """

    name = "mlp"

    def __init__(self, z_mm: np.ndarray, coefficients: MLPCoefficients,
                 dtype: type = np.float64, *, backend: str | None = None,
                 threads: int | None = None) -> None:
        self.z_mm = check_z(z_mm)
        backend = backend or "numba"
        if backend not in ("numba", "blas"):
            raise PhysicsConfigError(f"backend: expected 'numba' or 'blas', got {backend!r}")
        self.backend = backend
        self.threads = int(threads or os.cpu_count() or 1)
        if self.threads < 1:
            raise PhysicsConfigError(f"threads: expected >= 1, got {threads}")
        self.coefficients = coefficients
        self.dtype = np.dtype(dtype)
        #: output bytes per BLAS call: ~1 MiB keeps the chunk in L2
        self.chunk_bytes = 1 << 20
        self.operator = mlp_operator(self.z_mm, coefficients)          # (4, P) float64
        self._ops = {
            (np.dtype(np.float64), False): np.ascontiguousarray(self.operator),
            (np.dtype(np.float32), False): np.ascontiguousarray(self.operator, dtype=np.float32),
        }

    def _op(self, dtype: np.dtype, interior: bool) -> np.ndarray:
        key = (np.dtype(dtype), interior)
        if key not in self._ops:
            self._ops[key] = np.ascontiguousarray(self._op(dtype, False)[:, 1:-1])
        return self._ops[key]

    def _apply(self, arrays, out, interior: bool) -> np.ndarray:
        x_in, th_in, x_out, th_out = check_inputs(*arrays)
        n = x_in.shape[0]
        p = self.z_mm.size - (2 if interior else 0)
        out = prepare_out(out, n, p, self.dtype)
        op = self._op(out.dtype, interior)
        return apply_operator(op, x_in, th_in, x_out, th_out, out, backend=self.backend,
                              threads=self.threads, chunk_bytes=self.chunk_bytes)

    def predict(self, x_in_mm, theta_in_rad, x_out_mm, theta_out_rad, *,
                out: np.ndarray | None = None) -> np.ndarray:
        """(N,) inputs -> (N, P) MLP positions in mm (endpoint columns = x_in, x_out).

        ``out``: optional preallocated (N, P) float32/float64 array (its dtype sets the
        arithmetic precision)."""
        return self._apply((x_in_mm, theta_in_rad, x_out_mm, theta_out_rad), out, False)

    def predict_interior(self, x_in_mm, theta_in_rad, x_out_mm, theta_out_rad, *,
                         out: np.ndarray | None = None) -> np.ndarray:
        """Like :meth:`predict` for the P-2 interior planes only: (N, P-2)."""
        return self._apply((x_in_mm, theta_in_rad, x_out_mm, theta_out_rad), out, True)

    def metadata(self) -> dict:
        """Method, coefficients (MeV^-2 mm^-k) and whether the log factor was used."""
        return {"method": self.name, "mlp_coefficients": self.coefficients.to_json_dict(),
                "log_factor": self.coefficients.log_factor, "backend": self.backend}
