"""One condensed-history step of the numba transport kernels, shared by the slab and voxel kernels.

Table layout (``stab``, ``etab``, uniform ln E grid) and the step itself: see
:mod:`ppnn.sim._kernel`.  Energies in MeV, lengths in mm, angles as direction cosines.
"""

from __future__ import annotations

import math

from numba import njit

from ppnn.core.constants import PROTON_MASS_MeV
from ppnn.physics.nuclear import sample_nonelastic, sample_o_elastic, sample_pp_elastic
from ppnn.sim.kernel_random import INV_SQRT3, TWO_PI, normal, uniform

__all__ = [
    "N_STAB",
    "N_ETAB",
    "E_CUT_MeV",
    "W_MIN",
    "rotate",
    "table_pos",
    "continuous_step",
    "EVENT_TAIL",
    "EVENT_NONELASTIC",
    "EVENT_NUCLEAR_ELASTIC",
    "EVENT_PP_ELASTIC",
    "EVENT_NONE",
    "event_channel",
    "discrete_event",
]


N_STAB = 6  #: quantities per energy of ``stab`` (S, dS/dE, T_dM, dT_dM/dE, kappa, Sigma_total)
N_ETAB = 4  #: quantities per energy of ``etab`` (Sigma_tail, Sigma_nonel, Sigma_el, Sigma_pp)
E_CUT_MeV = 1.0  # MeV: protons below are stopped (residual range < 0.03 mm of water)
W_MIN = 0.05  # direction cosine along z below which a proton is dropped (> 87 deg)


@njit(inline="always", cache=True)
def rotate(u, v, w, ct, st_, cphi, sphi):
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
def table_pos(e, ln_e0, inv_dln_e, kmax):
    """(k, f): table row and fraction of energy ``e`` (MeV) on the uniform ln E grid, k clamped to [0, kmax]."""
    le = (math.log(e) - ln_e0) * inv_dln_e
    k = int(le)
    if k > kmax:
        k = kmax
    if k < 0:
        k = 0
    return k, le - k


@njit(inline="always", cache=True)
def continuous_step(st, x, y, z, u, v, w, e, eta, s_geo, m, ln_e0, inv_dln_e, kmax, stab):
    """One condensed-history step of at most ``s_geo`` mm in material ``m`` (steps 1-2 of the module docstring).

    The step is limited to 10 % of E/S (at least 0.01 mm) and cut where the ``eta`` mean free
    paths to the next discrete event run out.  Returns ``(st, x, y, z, u, v, w, e, eta, s, event)``:
    the new random state, position (mm), direction cosines, energy (MeV), mean free paths left,
    the step length taken (mm) and whether it ends at a discrete event.  Shared by the slab
    and the voxel kernels (same draws in the same order).
    """
    # --- one table lookup at the step start (values and E-derivatives)
    k, f = table_pos(e, ln_e0, inv_dln_e, kmax)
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
    st, g1 = normal(st)
    e_new = e - sm * s + math.sqrt(kap * s) * g1
    if e_new > e:
        e_new = e
    # --- multiple scattering (frame: direction at the step start)
    st, g2 = normal(st)
    st, g3 = normal(st)
    st, g4 = normal(st)
    st, g5 = normal(st)
    a = math.sqrt(tdm * s)
    d1 = a * g2
    d2 = a * g3
    l1 = s * a * (0.5 * g2 + 0.5 * INV_SQRT3 * g4)
    l2 = s * a * (0.5 * g3 + 0.5 * INV_SQRT3 * g5)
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


EVENT_TAIL = 0  #: discrete-event channel: single Coulomb scatter (Rutherford tail)
EVENT_NONELASTIC = 1  #: channel: nuclear non-elastic (leading secondary proton followed)
EVENT_NUCLEAR_ELASTIC = 2  #: channel: nuclear elastic on A > 1 (the nucleus recoils)
EVENT_PP_ELASTIC = 3  #: channel: p-p elastic (the faster proton followed)
EVENT_NONE = 4  #: channel: a nuclear channel drawn with nuclear physics off (nothing happens)


@njit(inline="always", cache=True)
def event_channel(ur, e, m, ln_e0, inv_dln_e, kmax, etab, use_nuclear):
    """Channel (``EVENT_*``) of a discrete event in material ``m`` at ``e`` MeV drawn with the uniform ``ur``.

    The channels share the event's total cross section in proportion to their own
    (``etab``); :func:`discrete_event` draws ``ur`` first from its stream and calls this.
    """
    k, f = table_pos(e, ln_e0, inv_dln_e, kmax)
    c_tail = etab[m, k, 0] + f * (etab[m, k + 1, 0] - etab[m, k, 0])
    c_non = etab[m, k, 1] + f * (etab[m, k + 1, 1] - etab[m, k, 1])
    c_el = etab[m, k, 2] + f * (etab[m, k + 1, 2] - etab[m, k, 2])
    c_pp = etab[m, k, 3] + f * (etab[m, k + 1, 3] - etab[m, k, 3])
    ur *= c_tail + c_non + c_el + c_pp
    if ur < c_tail:
        return EVENT_TAIL
    if not use_nuclear:
        return EVENT_NONE
    if ur < c_tail + c_non:
        return EVENT_NONELASTIC
    if ur < c_tail + c_non + c_el:
        return EVENT_NUCLEAR_ELASTIC
    return EVENT_PP_ELASTIC


@njit(inline="always", cache=True)
def discrete_event(
    st, u, v, w, e, code, m, ln_e0, inv_dln_e, kmax, etab, tail_r2, tail_k,
    use_nuclear, nuc_grid, nonel_p_prob, nonel_eps_icdf, nonel_eps_edges, nonel_theta_icdf, el_theta_icdf, el_mass,
):  # fmt: skip
    """Discrete event at a step end in material ``m`` (step 3 of the module docstring).

    Returns ``(st, u, v, w, e, code, ok, eta)``: the new random state, direction, energy (MeV),
    nuclear code (0 none, 1 elastic, 2 non-elastic), ``ok`` False when no forward proton is
    followed (then the proton stops and ``eta`` is meaningless), and the mean free paths to
    the next event.  Shared by the slab and the voxel kernels (same draws in the same order).
    """
    st, ur = uniform(st)
    channel = event_channel(ur, e, m, ln_e0, inv_dln_e, kmax, etab, use_nuclear)
    st, uphi = uniform(st)
    cphi = math.cos(TWO_PI * uphi)
    sphi = math.sin(TWO_PI * uphi)
    p2 = e * (e + 2.0 * PROTON_MASS_MeV)
    if channel == EVENT_TAIL:
        # single Coulomb scatter above theta_c, form factor by rejection
        pv = p2 / (e + PROTON_MASS_MeV)
        thc = tail_k / pv
        st, ua = uniform(st)
        th = thc / math.sqrt(ua)
        st, ub = uniform(st)
        if th < 1.0 and ub < math.exp(-p2 * th * th * tail_r2[m] / 3.0):
            u, v, w = rotate(u, v, w, math.cos(th), math.sin(th), cphi, sphi)
    elif channel == EVENT_NONELASTIC:
        # non-elastic: follow the leading secondary proton (ppnn.physics.nuclear)
        st, ua = uniform(st)
        st, ub = uniform(st)
        st, uc = uniform(st)
        okn, e, th = sample_nonelastic(
            e, ua, ub, uc, nuc_grid, nonel_p_prob, nonel_eps_icdf, nonel_eps_edges, nonel_theta_icdf
        )
        code = 2
        if not okn or e < E_CUT_MeV:
            return st, u, v, w, e, code, False, 0.0  # no forward proton followed
        u, v, w = rotate(u, v, w, math.cos(th), math.sin(th), cphi, sphi)
    elif channel == EVENT_NUCLEAR_ELASTIC:
        # nuclear elastic on A > 1 (16O angular distribution, recoil of the material's target mass)
        st, ua = uniform(st)
        e, th = sample_o_elastic(e, ua, nuc_grid, el_theta_icdf, el_mass[m])
        if code < 1:
            code = 1
        u, v, w = rotate(u, v, w, math.cos(th), math.sin(th), cphi, sphi)
    elif channel == EVENT_PP_ELASTIC:
        # p-p elastic, isotropic in the CM, faster proton followed
        st, ua = uniform(st)
        e, th = sample_pp_elastic(e, ua)
        if code < 1:
            code = 1
        u, v, w = rotate(u, v, w, math.cos(th), math.sin(th), cphi, sphi)
    st, un = uniform(st)
    return st, u, v, w, e, code, True, -math.log(un)
