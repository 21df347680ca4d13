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

The random streams are :mod:`ppnn.sim.kernel_random`, one step is
:mod:`ppnn.sim.kernel_step`, the scanner stages are :mod:`ppnn.sim.scanner_kernel`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, uint64

from ppnn.sim.kernel_random import C_IDX, GOLDEN, mix64, normal2, uniform
from ppnn.sim.kernel_step import E_CUT_MeV, W_MIN, continuous_step, discrete_event

__all__ = [
    "transport_kernel",
    "mean_inv_beta2p2_kernel",
]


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
    seed_mix = mix64(uint64(seed) + GOLDEN)
    for i in range(n):
        st = mix64(seed_mix ^ (uint64(index0 + i) * C_IDX))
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
                st, g1, g2 = normal2(st)
                x = spot_sigma * g1
                y = spot_sigma * g2
            tx = 0.0
            ty = 0.0
            if div_sigma > 0.0:
                st, g1, g2 = normal2(st)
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
        st, un = uniform(st)
        eta = -math.log(un)  # mean free paths to the next discrete event
        ok = True
        j = 0  # index of the next stop
        while j < n_stops:
            m = stop_mat[j]
            dz = stop_z[j] - z
            if w < W_MIN:
                ok = False
                break
            s_geo = dz / w
            st, x, y, z, u, v, w, e, eta, s, event = continuous_step(
                st, x, y, z, u, v, w, e, eta, s_geo, m, ln_e0, inv_dln_e, kmax, stab
            )
            if e < E_CUT_MeV:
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
            st, u, v, w, e, code, ok, eta = discrete_event(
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
