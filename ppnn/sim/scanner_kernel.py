"""Numba kernels of a scanner's stages around the phantom (internal; see :mod:`ppnn.sim.transport`).

A scanner (ppnn.sim.scanner) adds two stages around the phantom, each with its own
random stream (salted, so that it is independent of the phantom's stream): the beam
and the upstream tracker planes before z = 0, the downstream planes and the energy
detector after the exit face.  Tracker planes are thin scatterers at their centre
(Highland width, PDG 2022 eq. 34.15); air gaps scatter per drift segment.
Energies in MeV, lengths in mm.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, uint64

from ppnn.core.constants import HIGHLAND_E0_MeV, HIGHLAND_LOG, PROTON_MASS_MeV
from ppnn.sim.kernel_random import C_IDX, GOLDEN, INV_SQRT3, mix64, normal, normal2, uniform
from ppnn.sim.kernel_step import E_CUT_MeV, W_MIN

__all__ = [
    "scanner_upstream_kernel",
    "scanner_downstream_kernel",
    "BEAM_PENCIL",
    "BEAM_PARALLEL",
    "BEAM_CONE",
    "BEAM_SCANNED",
]


_SALT_UP = uint64(0x5CA77E6B3A1D0001)
_SALT_DOWN = uint64(0x5CA77E6B3A1D0002)
BEAM_PENCIL = 0
BEAM_PARALLEL = 1
BEAM_CONE = 2
BEAM_SCANNED = 3


@njit(inline="always", cache=True)
def _highland(xx0, e):
    """Highland theta0 (rad) for x/X0 = ``xx0`` at kinetic energy ``e`` (MeV); 0 for xx0 <= 0."""
    if xx0 <= 0.0 or e <= 0.0:
        return 0.0
    pv = e * (e + 2.0 * PROTON_MASS_MeV) / (e + PROTON_MASS_MeV)
    b2 = e * (e + 2.0 * PROTON_MASS_MeV) / ((e + PROTON_MASS_MeV) * (e + PROTON_MASS_MeV))
    th = HIGHLAND_E0_MeV / pv * math.sqrt(xx0) * (1.0 + HIGHLAND_LOG * math.log(xx0 / b2))
    return th if th > 0.0 else 0.0


@njit(inline="always", cache=True)
def _tab(tab, m, q, e, ln_e0, inv_dln_e):
    """Linear interpolation of ``tab[m, :, q]`` on the ln E grid at ``e`` (clamped to the grid)."""
    le = (math.log(e if e > 1e-3 else 1e-3) - ln_e0) * inv_dln_e
    k = int(le)
    kmax = tab.shape[1] - 2
    if k > kmax:
        k = kmax
    if k < 0:
        k = 0
    f = le - k
    return (1.0 - f) * tab[m, k, q] + f * tab[m, k + 1, q]


@njit(inline="always", cache=True)
def _kick(u, v, w, d1, d2):
    """Direction after small projected-angle kicks d1, d2 (the kernel's local frame)."""
    h = math.sqrt(u * u + w * w)
    e1x = w / h
    e1z = -u / h
    e2x = -v * u / h
    e2y = h
    e2z = -v * w / h
    un = u + d1 * e1x + d2 * e2x
    vn = v + d2 * e2y
    wn = w + d1 * e1z + d2 * e2z
    nrm = 1.0 / math.sqrt(un * un + vn * vn + wn * wn)
    return un * nrm, vn * nrm, wn * nrm


@njit(inline="always", cache=True)
def _drift(st, x, y, u, v, w, e, dz, air, air_x0, air_m, ttab, ln_e0, inv_dln_e):
    """Move by ``dz`` along z; in air scatter (Highland, continuous-medium correlation) and lose energy."""
    if dz <= 0.0:
        return st, x, y, u, v, w, e
    s = dz / w
    if not air:
        return st, x + s * u, y + s * v, u, v, w, e
    th0 = _highland(s / air_x0, e)
    st, g1 = normal(st)
    st, g2 = normal(st)
    st, g3 = normal(st)
    st, g4 = normal(st)
    st, g5 = normal(st)
    d1 = th0 * g1
    d2 = th0 * g2
    l1 = s * th0 * (0.5 * g1 + 0.5 * INV_SQRT3 * g3)
    l2 = s * th0 * (0.5 * g2 + 0.5 * INV_SQRT3 * g4)
    h = math.sqrt(u * u + w * w)
    x = x + s * u + l1 * w / h + l2 * (-v * u / h)
    y = y + s * v + l2 * h
    ds = _tab(ttab, air_m, 0, e, ln_e0, inv_dln_e) * s
    kap = _tab(ttab, air_m, 1, e, ln_e0, inv_dln_e)
    e = e - ds + math.sqrt(kap * s) * g5
    u, v, w = _kick(u, v, w, d1, d2)
    return st, x, y, u, v, w, e


@njit(inline="always", cache=True)
def _plane(st, u, v, w, e, t_mm, xx0, m, ttab, ln_e0, inv_dln_e):
    """Scatter and slow down in a plane of thickness ``t_mm`` (x/X0 ``xx0``) at its centre."""
    if t_mm <= 0.0:
        return st, u, v, w, e
    path = t_mm / w
    th0 = _highland(xx0 / w, e)
    st, g1, g2 = normal2(st)
    st, g3 = normal(st)
    u, v, w = _kick(u, v, w, th0 * g1, th0 * g2)
    s0 = _tab(ttab, m, 0, e, ln_e0, inv_dln_e)
    em = e - 0.5 * s0 * path
    if em < 0.5:
        em = 0.5
    sm = _tab(ttab, m, 0, em, ln_e0, inv_dln_e)
    kap = _tab(ttab, m, 1, em, ln_e0, inv_dln_e)
    e = e - sm * path + math.sqrt(kap * path) * g3
    return st, u, v, w, e


@njit(cache=True, nogil=True, fastmath=True)
def scanner_upstream_kernel(
    seed, index0, n, e0, e_sigma,
    beam_kind, spot_sigma, div_sigma, field_x, field_y, src_dist, spots,
    plane_z, plane_sigma, plane_t, plane_xx0, plane_m,
    air, air_x0, air_m, ttab, ln_e0, inv_dln_e,
    init, hits_x, hits_y, alive,
):  # fmt: skip
    """Beam and upstream tracker planes for protons ``index0 .. index0 + n - 1``.

    The beam point and direction are sampled at ``z = 0`` as if in vacuum
    (``beam_kind``: 0 pencil, 1 parallel, 2 cone, 3 scanned; ``spots`` (S, 2) mm), the
    proton is put on that line at the first plane (cone: at the source, ``z = -src_dist``)
    and transported through the planes (``plane_z`` (K,) < 0 in beam order) to ``z = 0``.
    Outputs: ``init`` (n, 6) = (x, y, u, v, w, E) at ``z = 0``; measured hits
    ``hits_x``, ``hits_y`` (n, K) (true hit + sigma_p Gaussian); ``alive`` (n,) False if the
    proton stopped or turned back before the phantom.
    """
    kp = plane_z.shape[0]
    n_spots = spots.shape[0]
    seed_mix = mix64(uint64(seed) + GOLDEN) ^ _SALT_UP
    for i in range(n):
        gi = index0 + i
        st = mix64(seed_mix ^ (uint64(gi) * C_IDX))
        # --- the beam at z = 0 (vacuum optics): point (x, y), slopes (tx, ty)
        cx = 0.0
        cy = 0.0
        if beam_kind == BEAM_SCANNED:
            k = gi % n_spots
            cx = spots[k, 0]
            cy = spots[k, 1]
        st, g1, g2 = normal2(st)
        st, g3, g4 = normal2(st)
        if beam_kind == BEAM_PARALLEL or beam_kind == BEAM_CONE:
            st, ua = uniform(st)
            st, ub = uniform(st)
            cx = (ua - 0.5) * field_x
            cy = (ub - 0.5) * field_y
        tx = math.tan(div_sigma * g3)
        ty = math.tan(div_sigma * g4)
        if beam_kind == BEAM_CONE:
            # from a source point (Gaussian of spot_sigma around the axis) to the field point
            sx = spot_sigma * g1
            sy = spot_sigma * g2
            tx = (cx - sx) / src_dist
            ty = (cy - sy) / src_dist
            x0 = cx
            y0 = cy
        else:
            x0 = cx + spot_sigma * g1
            y0 = cy + spot_sigma * g2
        st, g5 = normal(st)
        e = e0 + e_sigma * g5
        if e < 1.0:
            e = 1.0
        # --- start upstream of everything on that straight line
        if beam_kind == BEAM_CONE:
            z = -src_dist
        elif kp > 0:
            z = plane_z[0]
        else:
            z = 0.0
        x = x0 + tx * z
        y = y0 + ty * z
        nrm = 1.0 / math.sqrt(1.0 + tx * tx + ty * ty)
        u = tx * nrm
        v = ty * nrm
        w = nrm
        # air only from the first plane on (the beam line before it is vacuum)
        ok = True
        for k in range(kp):
            in_air = air and k > 0
            st, x, y, u, v, w, e = _drift(st, x, y, u, v, w, e, plane_z[k] - z, in_air, air_x0, air_m,
                                          ttab, ln_e0, inv_dln_e)
            z = plane_z[k]
            if e < E_CUT_MeV or w < W_MIN:
                ok = False
                break
            st, g1, g2 = normal2(st)
            hits_x[i, k] = x + plane_sigma[k] * g1
            hits_y[i, k] = y + plane_sigma[k] * g2
            st, u, v, w, e = _plane(st, u, v, w, e, plane_t[k], plane_xx0[k], plane_m[k], ttab, ln_e0, inv_dln_e)
            if e < E_CUT_MeV or w < W_MIN:
                ok = False
                break
        if ok:
            st, x, y, u, v, w, e = _drift(st, x, y, u, v, w, e, -z, air and kp > 0, air_x0, air_m,
                                          ttab, ln_e0, inv_dln_e)
            if e < E_CUT_MeV or w < W_MIN:
                ok = False
        alive[i] = ok
        init[i, 0] = x
        init[i, 1] = y
        init[i, 2] = u
        init[i, 3] = v
        init[i, 4] = w
        init[i, 5] = e if e > 0.5 else 0.5


@njit(cache=True, nogil=True, fastmath=True)
def scanner_downstream_kernel(
    seed, index0, n, z_exit, x_exit, y_exit, th_exit, ph_exit, e_exit, alive_in,
    plane_z, plane_sigma, plane_t, plane_xx0, plane_m,
    air, air_x0, air_m, ttab, ln_e0, inv_dln_e, det_rel, det_abs,
    hits_x, hits_y, e_det, e_meas, alive,
):  # fmt: skip
    """Downstream planes and the energy detector for protons ``index0 .. index0 + n - 1``.

    Starts from the exit-plane state (``z_exit`` mm, positions, projected angles,
    energy; rows with ``alive_in`` False are skipped) and transports through the
    planes (``plane_z`` (K,) > z_exit, beam order).  Outputs: measured ``hits_x``,
    ``hits_y`` (n, K); ``e_det`` (n,) true energy at the detector (after the last plane);
    ``e_meas`` (n,) the reading (Gaussian, sigma = hypot(det_rel E, det_abs), >= 0);
    ``alive`` (n,) True when the proton reached the detector.
    """
    kp = plane_z.shape[0]
    seed_mix = mix64(uint64(seed) + GOLDEN) ^ _SALT_DOWN
    for i in range(n):
        if not alive_in[i]:
            alive[i] = False
            e_det[i] = 0.0
            e_meas[i] = 0.0
            for k in range(kp):
                hits_x[i, k] = 0.0
                hits_y[i, k] = 0.0
            continue
        st = mix64(seed_mix ^ (uint64(index0 + i) * C_IDX))
        x = np.float64(x_exit[i])
        y = np.float64(y_exit[i])
        # the projected angles give the direction when it points forward; a proton turned
        # sideways or back by an event on its last step (|angle| near or above pi/2) is lost
        ta = np.float64(th_exit[i])
        pa = np.float64(ph_exit[i])
        ok = abs(ta) < 1.5 and abs(pa) < 1.5
        tx = math.tan(ta) if ok else 0.0
        ty = math.tan(pa) if ok else 0.0
        nrm = 1.0 / math.sqrt(1.0 + tx * tx + ty * ty)
        u = tx * nrm
        v = ty * nrm
        w = nrm
        if w < W_MIN:
            ok = False
        e = np.float64(e_exit[i])
        z = z_exit
        if not ok:
            alive[i] = False
            e_det[i] = 0.0
            e_meas[i] = 0.0
            for k in range(kp):
                hits_x[i, k] = 0.0
                hits_y[i, k] = 0.0
            continue
        for k in range(kp):
            st, x, y, u, v, w, e = _drift(st, x, y, u, v, w, e, plane_z[k] - z, air, air_x0, air_m,
                                          ttab, ln_e0, inv_dln_e)
            z = plane_z[k]
            if e < E_CUT_MeV or w < W_MIN:
                ok = False
                for kk in range(k, kp):
                    hits_x[i, kk] = 0.0
                    hits_y[i, kk] = 0.0
                break
            st, g1, g2 = normal2(st)
            hits_x[i, k] = x + plane_sigma[k] * g1
            hits_y[i, k] = y + plane_sigma[k] * g2
            st, u, v, w, e = _plane(st, u, v, w, e, plane_t[k], plane_xx0[k], plane_m[k], ttab, ln_e0, inv_dln_e)
            if e < E_CUT_MeV or w < W_MIN:
                ok = False
                for kk in range(k + 1, kp):
                    hits_x[i, kk] = 0.0
                    hits_y[i, kk] = 0.0
                break
        alive[i] = ok
        if ok:
            st, g1 = normal(st)
            sig = math.sqrt((det_rel * e) ** 2 + det_abs * det_abs)
            em = e + sig * g1
            e_det[i] = e
            e_meas[i] = em if em > 0.0 else 0.0
        else:
            e_det[i] = 0.0
            e_meas[i] = 0.0
