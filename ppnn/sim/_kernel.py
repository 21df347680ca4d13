"""Numba kernel of the condensed-history proton transport (internal; see :mod:`ppnn.sim.transport`).

A serial, GIL-free (``nogil``) loop over protons; :func:`ppnn.sim.transport.run_chunk`
runs it on slices of a chunk in a thread pool (one thread per core; a serial
kernel compiles in half the time of a ``parallel=True`` one).  Every proton has its own SplitMix64
random stream seeded by ``mix64(mix64(seed) ^ (global_index * C))``, so results
depend only on (seed, global proton index): not on threads or chunking.

Per step (a step never crosses a scoring plane or a slab face; it is also
limited to 10 % of E/S and cut at discrete events):

1. energy loss by the midpoint rule ``dE = S(E - S(E) s/2) s`` plus Gaussian
   Bohr straggling with variance ``kappa(E_mid) s`` (thick-absorber behaviour
   follows because later steps lose energy at the straggled energy);
2. Gaussian multiple scattering with ``T_dM(E_mid)``: per projected plane
   ``dtheta = sqrt(T s) z1``, lateral offset ``s sqrt(T s) (z1/2 + z2/(2 sqrt 3))``
   (correlated as ``<theta^2> = T s``, ``<x theta> = T s^2/2``, ``<x^2> = T s^3/3``),
   applied in the frame of the direction at the step start;
3. discrete events by the mean-free-path method (an exponential number of
   mean free paths, decremented by ``Sigma_total(E_mid) s``): single Coulomb
   scatter (tail, with form-factor rejection), nuclear non-elastic,
   nuclear elastic on nuclei heavier than H, p-p elastic.

Tables on a uniform ln E grid (``lnE0 + k dlnE``), linear interpolation:
``stab[m, k, q]``, q = 0 S (MeV/mm), 1 dS/dE (1/mm), 2 T_dM (rad^2/mm),
3 dT_dM/dE, 4 kappa (MeV^2/mm), 5 Sigma_total of discrete events (1/mm);
``etab[m, k, q]``, q = 0 Sigma_tail, 1 Sigma_nonel, 2 Sigma_el, 3 Sigma_pp (1/mm).
One lookup per step at the step-start energy; the mid-step S and T_dM are
extrapolated linearly with the tabulated derivatives (second-order accurate).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, uint64

from ppnn.physics.nuclear import sample_nonelastic, sample_o_elastic, sample_pp_elastic

__all__ = ["transport_kernel", "mean_inv_beta2p2_kernel", "N_STAB", "N_ETAB"]

N_STAB = 6
N_ETAB = 4
_M_P = 938.27208816  # proton mass, MeV (CODATA 2018)
_E_CUT = 1.0  # MeV: protons below are stopped (residual range < 0.03 mm of water)
_W_MIN = 0.05  # direction cosine along z below which a proton is dropped (> 87 deg)
_TWO_PI = 2.0 * math.pi
_INV_SQRT3 = 1.0 / math.sqrt(3.0)

_GOLDEN = uint64(0x9E3779B97F4A7C15)
_M1 = uint64(0xBF58476D1CE4E5B9)
_M2 = uint64(0x94D049BB133111EB)
_C_IDX = uint64(0xD1B54A32D192ED03)


@njit(inline="always", cache=True)
def _mix64(z):
    z = (z ^ (z >> uint64(30))) * _M1
    z = (z ^ (z >> uint64(27))) * _M2
    return z ^ (z >> uint64(31))


@njit(inline="always", cache=True)
def _uniform(st):
    """(new state, u in (0, 1))."""
    st = st + _GOLDEN
    z = _mix64(st)
    return st, ((z >> uint64(11)) + 0.5) * (1.0 / 9007199254740992.0)


@njit(inline="always", cache=True)
def _normal2(st):
    """(new state, n1, n2): two standard normals (Marsaglia polar method: no trigonometry)."""
    while True:
        st = st + _GOLDEN
        z = _mix64(st)
        a = ((z >> uint64(11)) + 0.5) * (2.0 / 9007199254740992.0) - 1.0
        st = st + _GOLDEN
        z = _mix64(st)
        b = ((z >> uint64(11)) + 0.5) * (2.0 / 9007199254740992.0) - 1.0
        r2 = a * a + b * b
        if r2 < 1.0 and r2 > 0.0:
            f = math.sqrt(-2.0 * math.log(r2) / r2)
            return st, a * f, b * f


def _ziggurat_tables(c: int = 128, r: float = 3.442619855899, v: float = 9.91256303526217e-3):
    """Marsaglia-Tsang ziggurat for the standard normal, 128 layers (Doornik 2005, "An improved
    ziggurat method to generate normal random samples"): layer abscissae x (c+1,) and ratios x[i+1]/x[i]."""
    x = np.zeros(c + 1)
    x[0] = v / math.exp(-0.5 * r * r)
    x[1] = r
    for k in range(2, c):
        x[k] = math.sqrt(-2.0 * math.log(v / x[k - 1] + math.exp(-0.5 * x[k - 1] ** 2)))
    x[c] = 0.0
    return x, x[1:] / x[:-1]


_ZIG_X, _ZIG_R = _ziggurat_tables()
_ZIG_TAIL = 3.442619855899


@njit(inline="always", cache=True)
def _normal(st):
    """(new state, n): one standard normal (ziggurat; one 64-bit draw in 98.8 % of calls)."""
    while True:
        st = st + _GOLDEN
        z = _mix64(st)
        k = int(z & uint64(127))
        u = ((z >> uint64(11)) + 0.5) * (2.0 / 9007199254740992.0) - 1.0
        if abs(u) < _ZIG_R[k]:
            return st, u * _ZIG_X[k]
        if k == 0:
            # tail beyond r (Marsaglia 1964)
            while True:
                st, u1 = _uniform(st)
                st, u2 = _uniform(st)
                a = math.log(u1) / _ZIG_TAIL
                b = math.log(u2)
                if -2.0 * b >= a * a:
                    break
            return st, (a - _ZIG_TAIL) if u < 0.0 else (_ZIG_TAIL - a)
        xx = u * _ZIG_X[k]
        f0 = math.exp(-0.5 * (_ZIG_X[k] * _ZIG_X[k] - xx * xx))
        f1 = math.exp(-0.5 * (_ZIG_X[k + 1] * _ZIG_X[k + 1] - xx * xx))
        st, u3 = _uniform(st)
        if f1 + u3 * (f0 - f1) < 1.0:
            return st, xx


@njit(inline="always", cache=True)
def _rotate(u, v, w, ct, st_, cphi, sphi):
    """Rotate direction (u, v, w) by polar angle (cos ct, sin st_) and azimuth (cphi, sphi)."""
    if abs(w) < 0.99999999:
        s = math.sqrt(1.0 - w * w)
        un = u * ct + st_ * (u * w * cphi - v * sphi) / s
        vn = v * ct + st_ * (v * w * cphi + u * sphi) / s
        wn = w * ct - st_ * s * cphi
    else:
        sgn = 1.0 if w > 0 else -1.0
        un = st_ * cphi
        vn = st_ * sphi
        wn = sgn * ct
    n = 1.0 / math.sqrt(un * un + vn * vn + wn * wn)
    return un * n, vn * n, wn * n


@njit(cache=True, nogil=True, fastmath=True)
def transport_kernel(
    seed, index0, n, e0, spot_sigma, div_sigma,
    stop_z, stop_plane, stop_mat,
    ln_e0, inv_dln_e, stab, etab, tail_r2, tail_k,
    use_nuclear, nuc_grid, nonel_p_prob, nonel_eps_icdf, nonel_eps_edges, nonel_theta_icdf, el_theta_icdf, el_mass,
    x_out, y_out, e_plane, th_in, ph_in, th_out, ph_out, en_in, en_out, nuc_out, alive,
):  # fmt: skip
    """Transport ``n`` protons with global indices ``index0 .. index0 + n - 1`` (see module docstring).

    Outputs (preallocated): ``x_out, y_out, e_plane`` (n, P) float32 at planes;
    angles/energies (n,) float32; ``nuc_out`` (n,) int8; ``alive`` (n,) bool (reached the exit plane).
    """
    n_stops = stop_z.shape[0]
    kmax = stab.shape[1] - 2
    seed_mix = _mix64(uint64(seed) + _GOLDEN)
    for i in range(n):
        st = _mix64(seed_mix ^ (uint64(index0 + i) * _C_IDX))
        # --- initial state
        x = 0.0
        y = 0.0
        if spot_sigma > 0.0:
            st, g1, g2 = _normal2(st)
            x = spot_sigma * g1
            y = spot_sigma * g2
        tx = 0.0
        ty = 0.0
        if div_sigma > 0.0:
            st, g1, g2 = _normal2(st)
            tx = math.tan(div_sigma * g1)
            ty = math.tan(div_sigma * g2)
        nrm = 1.0 / math.sqrt(1.0 + tx * tx + ty * ty)
        u = tx * nrm
        v = ty * nrm
        w = nrm
        z = 0.0
        e = e0
        code = 0
        x_out[i, 0] = x
        y_out[i, 0] = y
        e_plane[i, 0] = e
        th_in[i] = math.atan2(u, w)
        ph_in[i] = math.atan2(v, w)
        en_in[i] = e
        st, un = _uniform(st)
        eta = -math.log(un)  # mean free paths to the next discrete event
        ok = True
        j = 0  # index of the next stop
        while j < n_stops:
            m = stop_mat[j]
            dz = stop_z[j] - z
            if w < _W_MIN:
                ok = False
                break
            s_geo = dz / w
            # --- one table lookup at the step start (values and E-derivatives)
            le = (math.log(e) - ln_e0) * inv_dln_e
            k = int(le)
            if k > kmax:
                k = kmax
            if k < 0:
                k = 0
            f = le - k
            g = 1.0 - f
            s0 = g * stab[m, k, 0] + f * stab[m, k + 1, 0]
            ds0 = g * stab[m, k, 1] + f * stab[m, k + 1, 1]
            t0 = g * stab[m, k, 2] + f * stab[m, k + 1, 2]
            dt0 = g * stab[m, k, 3] + f * stab[m, k + 1, 3]
            kap = g * stab[m, k, 4] + f * stab[m, k + 1, 4]
            sig = g * stab[m, k, 5] + f * stab[m, k + 1, 5]
            s = s_geo
            s_lim = 0.1 * e / s0
            if s_lim < 0.01:
                s_lim = 0.01
            if s > s_lim:
                s = s_lim
            event = False
            if sig > 0.0 and sig * s > eta:
                s = eta / sig
                event = True
            eta -= sig * s
            if eta < 0.0:  # rounding (fused multiply-add) guard
                eta = 0.0
            # --- mid-step quantities by linear extrapolation in E
            de = -0.5 * s0 * s
            sm = s0 + ds0 * de
            tdm = t0 + dt0 * de
            if tdm < 0.0:
                tdm = 0.0
            # --- energy loss + straggling
            st, g1 = _normal(st)
            e_new = e - sm * s + math.sqrt(kap * s) * g1
            if e_new > e:
                e_new = e
            # --- multiple scattering (frame: direction at the step start)
            st, g2 = _normal(st)
            st, g3 = _normal(st)
            st, g4 = _normal(st)
            st, g5 = _normal(st)
            a = math.sqrt(tdm * s)
            d1 = a * g2
            d2 = a * g3
            l1 = s * a * (0.5 * g2 + 0.5 * _INV_SQRT3 * g4)
            l2 = s * a * (0.5 * g3 + 0.5 * _INV_SQRT3 * g5)
            # local frame e1 = (w, 0, -u)/h, e2 = d x e1
            h = math.sqrt(u * u + w * w)
            e1x = w / h
            e1z = -u / h
            e2x = -v * u / h
            e2y = h
            e2z = -v * w / h
            x += s * u + l1 * e1x + l2 * e2x
            y += s * v + l2 * e2y
            z += s * w + l1 * e1z + l2 * e2z
            # d' = normalise(d + d1 e1 + d2 e2): same frame as the lateral offsets
            # (tan(theta) for theta: relative error theta^2/3 < 1e-4 for the per-step angles)
            un = u + d1 * e1x + d2 * e2x
            vn = v + d2 * e2y
            wn = w + d1 * e1z + d2 * e2z
            nrm = 1.0 / math.sqrt(un * un + vn * vn + wn * wn)
            u = un * nrm
            v = vn * nrm
            w = wn * nrm
            e = e_new
            if e < _E_CUT:
                ok = False
                break
            if not event and s >= s_geo:
                # full geometric step: we are on the stop
                z = stop_z[j]
                p = stop_plane[j]
                if p >= 0:
                    x_out[i, p] = x
                    y_out[i, p] = y
                    e_plane[i, p] = e
                j += 1
                continue
            # a shortened step ends before the stop (the lateral offsets may move z by ~1e-6 mm)
            if z > stop_z[j] - 1e-9:
                z = stop_z[j] - 1e-9
            if not event:
                continue
            # --- discrete event at the step end
            le = (math.log(e) - ln_e0) * inv_dln_e
            k = int(le)
            if k > kmax:
                k = kmax
            if k < 0:
                k = 0
            f = le - k
            c_tail = etab[m, k, 0] + f * (etab[m, k + 1, 0] - etab[m, k, 0])
            c_non = etab[m, k, 1] + f * (etab[m, k + 1, 1] - etab[m, k, 1])
            c_el = etab[m, k, 2] + f * (etab[m, k + 1, 2] - etab[m, k, 2])
            c_pp = etab[m, k, 3] + f * (etab[m, k + 1, 3] - etab[m, k, 3])
            st, ur = _uniform(st)
            ur *= c_tail + c_non + c_el + c_pp
            st, uphi = _uniform(st)
            cphi = math.cos(_TWO_PI * uphi)
            sphi = math.sin(_TWO_PI * uphi)
            p2 = e * (e + 2.0 * _M_P)
            if ur < c_tail:
                # single Coulomb scatter above theta_c, form factor by rejection
                pv = p2 / (e + _M_P)
                thc = tail_k / pv
                st, ua = _uniform(st)
                th = thc / math.sqrt(ua)
                st, ub = _uniform(st)
                if th < 1.0 and ub < math.exp(-p2 * th * th * tail_r2[m] / 3.0):
                    u, v, w = _rotate(u, v, w, math.cos(th), math.sin(th), cphi, sphi)
            elif ur < c_tail + c_non and use_nuclear:
                # non-elastic: follow the leading secondary proton (ppnn.physics.nuclear)
                st, ua = _uniform(st)
                st, ub = _uniform(st)
                st, uc = _uniform(st)
                okn, e, th = sample_nonelastic(
                    e, ua, ub, uc, nuc_grid, nonel_p_prob, nonel_eps_icdf, nonel_eps_edges, nonel_theta_icdf
                )
                code = 2
                if not okn or e < _E_CUT:
                    ok = False  # no forward proton followed
                    break
                u, v, w = _rotate(u, v, w, math.cos(th), math.sin(th), cphi, sphi)
            elif ur < c_tail + c_non + c_el and use_nuclear:
                # nuclear elastic on A > 1 (16O angular distribution, recoil of the material's target mass)
                st, ua = _uniform(st)
                e, th = sample_o_elastic(e, ua, nuc_grid, el_theta_icdf, el_mass[m])
                if code < 1:
                    code = 1
                u, v, w = _rotate(u, v, w, math.cos(th), math.sin(th), cphi, sphi)
            elif use_nuclear:
                # p-p elastic, isotropic in the CM, faster proton followed
                st, ua = _uniform(st)
                e, th = sample_pp_elastic(e, ua)
                if code < 1:
                    code = 1
                u, v, w = _rotate(u, v, w, math.cos(th), math.sin(th), cphi, sphi)
            st, un = _uniform(st)
            eta = -math.log(un)
        alive[i] = ok
        nuc_out[i] = code
        if ok:
            th_out[i] = math.atan2(u, w)
            ph_out[i] = math.atan2(v, w)
            en_out[i] = e
        else:
            th_out[i] = 0.0
            ph_out[i] = 0.0
            en_out[i] = 0.0


@njit(cache=True, nogil=True)
def mean_inv_beta2p2_kernel(e_plane, alive, m_p):
    """(P,) sum over alive rows of 1/(beta^2 p^2) at each plane, MeV^-2 (divide by the count)."""
    n, p_count = e_plane.shape
    out = np.zeros(p_count)
    for i in range(n):  # row-major: contiguous reads
        if alive[i]:
            for p in range(p_count):
                t = np.float64(e_plane[i, p])
                out[p] += (t + m_p) ** 2 / (t * (t + 2.0 * m_p)) ** 2
    return out
