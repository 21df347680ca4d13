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

from ppnn.core.constants import HIGHLAND_E0_MeV, HIGHLAND_LOG, PROTON_MASS_MeV
from ppnn.physics.nuclear import sample_nonelastic, sample_o_elastic, sample_pp_elastic

__all__ = ["transport_kernel", "mean_inv_beta2p2_kernel", "scanner_upstream_kernel", "scanner_downstream_kernel",
           "N_STAB", "N_ETAB", "BEAM_PENCIL", "BEAM_PARALLEL", "BEAM_CONE", "BEAM_SCANNED"]

N_STAB = 6
N_ETAB = 4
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


@njit(inline="always", cache=True)
def _table_pos(e, ln_e0, inv_dln_e, kmax):
    """(k, f): table row and fraction of energy ``e`` (MeV) on the uniform ln E grid, k clamped to [0, kmax]."""
    le = (math.log(e) - ln_e0) * inv_dln_e
    k = int(le)
    if k > kmax:
        k = kmax
    if k < 0:
        k = 0
    return k, le - k


@njit(inline="always", cache=True)
def _continuous_step(st, x, y, z, u, v, w, e, eta, s_geo, m, ln_e0, inv_dln_e, kmax, stab):
    """One condensed-history step of at most ``s_geo`` mm in material ``m`` (steps 1-2 of the module docstring).

    The step is limited to 10 % of E/S (at least 0.01 mm) and cut where the ``eta`` mean free
    paths to the next discrete event run out.  Returns ``(st, x, y, z, u, v, w, e, eta, s, event)``:
    the new random state, position (mm), direction cosines, energy (MeV), mean free paths left,
    the step length taken (mm) and whether it ends at a discrete event.  Shared by the slab
    and the voxel kernels (same draws in the same order).
    """
    # --- one table lookup at the step start (values and E-derivatives)
    k, f = _table_pos(e, ln_e0, inv_dln_e, kmax)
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
    return st, x, y, z, un * nrm, vn * nrm, wn * nrm, e_new, eta, s, event


@njit(inline="always", cache=True)
def _discrete_event(
    st, u, v, w, e, code, m, ln_e0, inv_dln_e, kmax, etab, tail_r2, tail_k,
    use_nuclear, nuc_grid, nonel_p_prob, nonel_eps_icdf, nonel_eps_edges, nonel_theta_icdf, el_theta_icdf, el_mass,
):  # fmt: skip
    """Discrete event at a step end in material ``m`` (step 3 of the module docstring).

    Returns ``(st, u, v, w, e, code, ok, eta)``: the new random state, direction, energy (MeV),
    nuclear code (0 none, 1 elastic, 2 non-elastic), ``ok`` False when no forward proton is
    followed (then the proton stops and ``eta`` is meaningless), and the mean free paths to
    the next event.  Shared by the slab and the voxel kernels (same draws in the same order).
    """
    k, f = _table_pos(e, ln_e0, inv_dln_e, kmax)
    c_tail = etab[m, k, 0] + f * (etab[m, k + 1, 0] - etab[m, k, 0])
    c_non = etab[m, k, 1] + f * (etab[m, k + 1, 1] - etab[m, k, 1])
    c_el = etab[m, k, 2] + f * (etab[m, k + 1, 2] - etab[m, k, 2])
    c_pp = etab[m, k, 3] + f * (etab[m, k + 1, 3] - etab[m, k, 3])
    st, ur = _uniform(st)
    ur *= c_tail + c_non + c_el + c_pp
    st, uphi = _uniform(st)
    cphi = math.cos(_TWO_PI * uphi)
    sphi = math.sin(_TWO_PI * uphi)
    p2 = e * (e + 2.0 * PROTON_MASS_MeV)
    if ur < c_tail:
        # single Coulomb scatter above theta_c, form factor by rejection
        pv = p2 / (e + PROTON_MASS_MeV)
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
            return st, u, v, w, e, code, False, 0.0  # no forward proton followed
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
    return st, u, v, w, e, code, True, -math.log(un)


@njit(cache=True, nogil=True, fastmath=True)
def transport_kernel(
    seed, index0, n, e0, spot_sigma, div_sigma, use_init, init,
    stop_z, stop_plane, stop_mat,
    ln_e0, inv_dln_e, stab, etab, tail_r2, tail_k,
    use_nuclear, nuc_grid, nonel_p_prob, nonel_eps_icdf, nonel_eps_edges, nonel_theta_icdf, el_theta_icdf, el_mass,
    x_out, y_out, e_plane, th_in, ph_in, th_out, ph_out, en_in, en_out, nuc_out, alive,
):  # fmt: skip
    """Transport ``n`` protons with global indices ``index0 .. index0 + n - 1`` (see module docstring).

    ``use_init``: take each proton's state at the entrance plane from ``init`` (n, 6) float64
    rows ``(x, y, u, v, w, E)`` (a scanner's upstream stage, :func:`scanner_upstream_kernel`)
    instead of sampling the pencil beam from ``spot_sigma``/``div_sigma``; the phantom's
    random stream is the same either way (only the beam draws are skipped).
    Outputs (preallocated): ``x_out, y_out, e_plane`` (n, P) float32 at planes;
    angles/energies (n,) float32; ``nuc_out`` (n,) int8; ``alive`` (n,) bool (reached the exit plane).
    """
    n_stops = stop_z.shape[0]
    kmax = stab.shape[1] - 2
    seed_mix = _mix64(uint64(seed) + _GOLDEN)
    for i in range(n):
        st = _mix64(seed_mix ^ (uint64(index0 + i) * _C_IDX))
        # --- initial state
        if use_init:
            x = init[i, 0]
            y = init[i, 1]
            u = init[i, 2]
            v = init[i, 3]
            w = init[i, 4]
            e = init[i, 5]
        else:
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
            e = e0
        z = 0.0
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
            st, x, y, z, u, v, w, e, eta, s, event = _continuous_step(
                st, x, y, z, u, v, w, e, eta, s_geo, m, ln_e0, inv_dln_e, kmax, stab
            )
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
            st, u, v, w, e, code, ok, eta = _discrete_event(
                st, u, v, w, e, code, m, ln_e0, inv_dln_e, kmax, etab, tail_r2, tail_k,
                use_nuclear, nuc_grid, nonel_p_prob, nonel_eps_icdf, nonel_eps_edges, nonel_theta_icdf,
                el_theta_icdf, el_mass,
            )
            if not ok:
                break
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


# --------------------------------------------------------------------------- scanner stages
# A scanner (ppnn.sim.scanner) adds two stages around the phantom, each with its own
# random stream (salted, so that it is independent of the phantom's stream): the beam
# and the upstream tracker planes before z = 0, the downstream planes and the energy
# detector after the exit face.  Tracker planes are thin scatterers at their centre
# (Highland width, PDG 2022 eq. 34.15); air gaps scatter per drift segment.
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
    st, g1 = _normal(st)
    st, g2 = _normal(st)
    st, g3 = _normal(st)
    st, g4 = _normal(st)
    st, g5 = _normal(st)
    d1 = th0 * g1
    d2 = th0 * g2
    l1 = s * th0 * (0.5 * g1 + 0.5 * _INV_SQRT3 * g3)
    l2 = s * th0 * (0.5 * g2 + 0.5 * _INV_SQRT3 * g4)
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
    st, g1, g2 = _normal2(st)
    st, g3 = _normal(st)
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
    seed_mix = _mix64(uint64(seed) + _GOLDEN) ^ _SALT_UP
    for i in range(n):
        gi = index0 + i
        st = _mix64(seed_mix ^ (uint64(gi) * _C_IDX))
        # --- the beam at z = 0 (vacuum optics): point (x, y), slopes (tx, ty)
        cx = 0.0
        cy = 0.0
        if beam_kind == BEAM_SCANNED:
            k = gi % n_spots
            cx = spots[k, 0]
            cy = spots[k, 1]
        st, g1, g2 = _normal2(st)
        st, g3, g4 = _normal2(st)
        if beam_kind == BEAM_PARALLEL or beam_kind == BEAM_CONE:
            st, ua = _uniform(st)
            st, ub = _uniform(st)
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
        st, g5 = _normal(st)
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
            if e < _E_CUT or w < _W_MIN:
                ok = False
                break
            st, g1, g2 = _normal2(st)
            hits_x[i, k] = x + plane_sigma[k] * g1
            hits_y[i, k] = y + plane_sigma[k] * g2
            st, u, v, w, e = _plane(st, u, v, w, e, plane_t[k], plane_xx0[k], plane_m[k], ttab, ln_e0, inv_dln_e)
            if e < _E_CUT or w < _W_MIN:
                ok = False
                break
        if ok:
            st, x, y, u, v, w, e = _drift(st, x, y, u, v, w, e, -z, air and kp > 0, air_x0, air_m,
                                          ttab, ln_e0, inv_dln_e)
            if e < _E_CUT or w < _W_MIN:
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
    seed_mix = _mix64(uint64(seed) + _GOLDEN) ^ _SALT_DOWN
    for i in range(n):
        if not alive_in[i]:
            alive[i] = False
            e_det[i] = 0.0
            e_meas[i] = 0.0
            for k in range(kp):
                hits_x[i, k] = 0.0
                hits_y[i, k] = 0.0
            continue
        st = _mix64(seed_mix ^ (uint64(index0 + i) * _C_IDX))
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
        if w < _W_MIN:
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
            if e < _E_CUT or w < _W_MIN:
                ok = False
                for kk in range(k, kp):
                    hits_x[i, kk] = 0.0
                    hits_y[i, kk] = 0.0
                break
            st, g1, g2 = _normal2(st)
            hits_x[i, k] = x + plane_sigma[k] * g1
            hits_y[i, k] = y + plane_sigma[k] * g2
            st, u, v, w, e = _plane(st, u, v, w, e, plane_t[k], plane_xx0[k], plane_m[k], ttab, ln_e0, inv_dln_e)
            if e < _E_CUT or w < _W_MIN:
                ok = False
                for kk in range(k + 1, kp):
                    hits_x[i, kk] = 0.0
                    hits_y[i, kk] = 0.0
                break
        alive[i] = ok
        if ok:
            st, g1 = _normal(st)
            sig = math.sqrt((det_rel * e) ** 2 + det_abs * det_abs)
            em = e + sig * g1
            e_det[i] = e
            e_meas[i] = em if em > 0.0 else 0.0
        else:
            e_det[i] = 0.0
            e_meas[i] = 0.0
