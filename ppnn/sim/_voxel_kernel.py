"""Numba kernel of the voxel transport (internal; see :mod:`ppnn.sim.voxel_transport`).

The per-step physics is that of the slab kernel :func:`ppnn.sim._kernel.transport_kernel`
(same tables, same order of random draws: a step is its
:func:`~ppnn.sim._kernel._continuous_step` then, at an event, its
:func:`~ppnn.sim._kernel._discrete_event`): midpoint energy loss with Bohr
straggling, Gottschalk multiple scattering with correlated lateral offsets, discrete events by the
mean-free-path method (Rutherford tail, ICRU 63 nuclear stage).  What changes is the
geometry of a step:

* the material is looked up in a voxel grid in the *object frame* (the phantom
  rotated by the CT angle about the y axis through ``(cx, cz)``), the proton's
  state staying in the beam frame (scoring planes are beam-frame depths);
* ``mode`` 0 (voxel-boundary stepping): a step ends where the straight line first
  enters a voxel of another material (an Amanatides-Woo walk over the grid, capped
  at the step's other limits), so every step lies in one material, as the slab
  kernel's steps lie in one slab; a precomputed safety map (distance to the nearest
  other material) skips the walk, and the look-up itself, while a proton stays far
  from any material change;  ``mode`` 2: the same, but a step ends at every
  voxel face (for the comparison);
* ``mode`` 1 (step limit): no walk; steps are at most ``max_step`` and take the
  material at their start point;
* in every mode a step advances at most ``max_step`` mm in depth (the slab kernel's
  steps end at the scoring planes, 1 mm apart in the study: the multiple-scattering
  sampling is validated at that step length, not at the 10 %-of-E/S limit alone;
  longer steps widen the exit-angle spread, 48.6 instead of 39.0 mrad with one
  200 mm step limited by 10 % of E/S only).

Points outside the grid take the material of the nearest edge voxel; a grid with
``ny == 1`` is invariant along y.  A step that starts on a face looks the material up
``_NUDGE`` mm further along its direction.
"""

from __future__ import annotations

import math

from numba import njit, uint64

from ppnn.sim.kernel_random import C_IDX, GOLDEN, mix64, normal2, uniform
from ppnn.sim.kernel_step import E_CUT_MeV, W_MIN, continuous_step, discrete_event

__all__ = ["voxel_transport_kernel", "MODE_BOUNDARY", "MODE_STEP_LIMIT", "MODE_EVERY_FACE",
           "BEAM_PENCIL", "BEAM_FIELD"]

MODE_BOUNDARY = 0
MODE_STEP_LIMIT = 1
MODE_EVERY_FACE = 2
BEAM_PENCIL = 0
BEAM_FIELD = 1
_NUDGE = 1e-7  # mm: look-up point ahead of a step start on a face
_INF = 1e300


@njit(inline="always", cache=True)
def _clampi(i, n):
    if i < 0:
        return 0
    if i >= n:
        return n - 1
    return i


@njit(inline="always", cache=True)
def _floor_idx(a, a0, inv_d):
    f = (a - a0) * inv_d
    if f > 1e9:
        f = 1e9
    if f < -1e9:
        f = -1e9
    return int(math.floor(f))


@njit(inline="always", cache=True)
def _axis_setup(pos, d, i, a0, da):
    """(t to the next face, t between faces, index step) along one axis for direction component ``d``."""
    if d > 1e-12:
        return ((i + 1) * da + a0 - pos) / d, da / d, 1
    if d < -1e-12:
        return (i * da + a0 - pos) / d, -da / d, -1
    return _INF, _INF, 0


@njit(inline="always", cache=True, nogil=True)
def _step_geometry(x, y, z, u, v, w, s_cap, mode, grid, safety, safe_mm, x0, y0, z0, dx, dy, dz, ca, sa, cx, cz):
    """(material index at the step start, geometric step length <= s_cap, safe distance mm) for a beam-frame state.

    ``safety`` (nz, ny, nx): Chebyshev distance (voxels) from each voxel to the nearest voxel of
    another material; a point in a voxel of safety k is at least (k - 1) ``safe_mm`` from any
    material change, so a step shorter than that needs no walk (Geant4's "safety"); the third
    value is that distance (-1 outside boundary mode), which the caller spends step by step.
    """
    nz, ny, nx = grid.shape
    # object frame: rotate the offset from the rotation centre by -angle
    ox = x - cx
    oz = z - cz
    X = cx + ca * ox + sa * oz
    Z = cz - sa * ox + ca * oz
    U = ca * u + sa * w
    W = -sa * u + ca * w
    ix = _floor_idx(X + _NUDGE * U, x0, 1.0 / dx)
    iz = _floor_idx(Z + _NUDGE * W, z0, 1.0 / dz)
    iy = 0
    if ny > 1:
        iy = _floor_idx(y + _NUDGE * v, y0, 1.0 / dy)
    jz = _clampi(iz, nz)
    jy = _clampi(iy, ny)
    jx = _clampi(ix, nx)
    m0 = grid[jz, jy, jx]
    if mode == MODE_STEP_LIMIT:
        return m0, s_cap, -1.0
    safe = -1.0
    if mode == MODE_BOUNDARY:
        safe = (safety[jz, jy, jx] - 1.0) * safe_mm
        if safe >= s_cap:
            return m0, s_cap, safe
    tx, dtx, sx = _axis_setup(X, U, ix, x0, dx)
    tz, dtz, sz = _axis_setup(Z, W, iz, z0, dz)
    ty, dty, sy = _INF, _INF, 0
    if ny > 1:
        ty, dty, sy = _axis_setup(y, v, iy, y0, dy)
    while True:
        if tx <= ty and tx <= tz:
            t = tx
            if t >= s_cap:
                return m0, s_cap, safe
            ix += sx
            tx += dtx
        elif ty <= tz:
            t = ty
            if t >= s_cap:
                return m0, s_cap, safe
            iy += sy
            ty += dty
        else:
            t = tz
            if t >= s_cap:
                return m0, s_cap, safe
            iz += sz
            tz += dtz
        if mode == MODE_EVERY_FACE:
            return m0, t, safe
        if grid[_clampi(iz, nz), _clampi(iy, ny), _clampi(ix, nx)] != m0:
            return m0, t, safe


@njit(cache=True, nogil=True, fastmath=True)
def voxel_transport_kernel(
    seed, index0, n, e0, beam_kind, spot_sigma, div_sigma, field_x0, field_x1, field_y0, field_y1,
    use_init, init, stop_z, stop_plane, max_step, mode,
    grid, safety, safe_mm, x0, y0, z0, dx, dy, dz, ca, sa, cx, cz,
    ln_e0, inv_dln_e, stab, etab, tail_r2, tail_k,
    use_nuclear, nuc_grid, nonel_p_prob, nonel_eps_icdf, nonel_eps_edges, nonel_theta_icdf, el_theta_icdf, el_mass,
    x_out, y_out, e_plane, th_in, ph_in, th_out, ph_out, en_in, en_out, nuc_out, alive, n_steps,
):  # fmt: skip
    """Transport ``n`` protons with global indices ``index0 .. index0 + n - 1`` through a voxel grid.

    Beam (``beam_kind``): 0 pencil at (0, 0) with Gaussian ``spot_sigma`` (mm) and
    ``div_sigma`` (rad) - the slab kernel's beam, same draws; 1 a parallel field uniform
    in ``[field_x0, field_x1] x [field_y0, field_y1]`` (mm) with ``div_sigma``.
    ``use_init``: take each proton's state at the entrance plane from ``init`` (n, 6)
    float64 rows ``(x, y, u, v, w, E)`` instead (a scanner's upstream stage,
    :func:`ppnn.sim._kernel.scanner_upstream_kernel`); only the beam draws are skipped, as
    in the slab kernel.
    ``stop_z`` (n_stops,) beam-frame stops (planes after 0), ``stop_plane`` their plane
    index; ``grid`` (nz, ny, nx) uint8 material indices and ``safety`` (see :func:`_step_geometry`,
    ``safe_mm`` the smallest voxel edge), lower corner (x0, y0, z0),
    voxel (dx, dy, dz) mm; the object is rotated by the angle of cosine ``ca``, sine
    ``sa`` about (cx, cz).  Outputs as the slab kernel plus ``n_steps`` (n,) int32.
    """
    n_stops = stop_z.shape[0]
    kmax = stab.shape[1] - 2
    seed_mix = mix64(uint64(seed) + GOLDEN)
    for i in range(n):
        st = mix64(seed_mix ^ (uint64(index0 + i) * C_IDX))
        # --- initial state (pencil: the slab kernel's draws, in its order)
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
            if beam_kind == BEAM_FIELD:
                st, ua = uniform(st)
                st, ub = uniform(st)
                x = field_x0 + (field_x1 - field_x0) * ua
                y = field_y0 + (field_y1 - field_y0) * ub
            elif spot_sigma > 0.0:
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
        steps = 0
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
        m = 0
        safe_left = -1.0  # mm the proton may still move without a material look-up
        while j < n_stops:
            dzp = stop_z[j] - z
            if w < W_MIN:
                ok = False
                break
            s_plane = dzp / w
            s_cap = s_plane
            if max_step < w * s_cap:  # max_step limits the depth advance (planes 1 mm apart: the slab's steps)
                s_cap = max_step / w
            if s_cap <= safe_left:  # still inside the material's safety region of the last look-up
                s_geo = s_cap
            else:
                m, s_geo, safe_left = _step_geometry(x, y, z, u, v, w, s_cap, mode, grid, safety, safe_mm,
                                                     x0, y0, z0, dx, dy, dz, ca, sa, cx, cz)
            steps += 1
            st, x, y, z, u, v, w, e, eta, s, event = continuous_step(
                st, x, y, z, u, v, w, e, eta, s_geo, m, ln_e0, inv_dln_e, kmax, stab
            )
            # the displacement is at most s (1 + l^2 / 2 s^2) with lateral offsets l ~ 1e-3 s
            safe_left -= 1.001 * s
            if e < E_CUT_MeV:
                ok = False
                break
            if not event and s >= s_plane:
                # full step to the stop (a plane)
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
        n_steps[i] = steps
        if ok:
            th_out[i] = math.atan2(u, w)
            ph_out[i] = math.atan2(v, w)
            en_out[i] = e
        else:
            th_out[i] = 0.0
            ph_out[i] = 0.0
            en_out[i] = 0.0
