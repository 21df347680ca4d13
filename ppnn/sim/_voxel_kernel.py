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

Energy deposit (``score_dose``; off: not one output changes): a step may cross several
voxels of one material (boundary mode ends steps at material changes only), so its
continuous loss is shared out over the voxels that the straight chord from the step's
start to its end point crosses, in proportion to the chord length in each (:func:`_deposit_segment`);
the energy of a proton that stops (below ``E_CUT_MeV``) and the recoil of a nuclear elastic
event are put in the voxel of the point; what the followed proton loses in a non-elastic or a
p-p elastic event is carried away by secondaries that are not followed (not deposited), and
so is the energy of a proton dropped at ``w < W_MIN`` (not followed either).  The grid ``edep`` holds integer multiples of
1 / ``DOSE_QUANTUM_PER_MeV`` MeV (integer sums do not depend on their order, so the same
seed gives the same grid for any split over threads); ``tally`` holds per proton its
entrance energy, the energy deposited in the grid and outside it, the energy carried away by
secondaries and the exit energy (the columns ``TALLY_*``), all MeV.
"""

from __future__ import annotations

import math

from numba import njit, uint64

from ppnn.sim.kernel_random import C_IDX, GOLDEN, mix64, normal2, uniform
from ppnn.sim.kernel_step import (
    E_CUT_MeV, EVENT_NONELASTIC, EVENT_NUCLEAR_ELASTIC, EVENT_PP_ELASTIC, W_MIN, continuous_step, discrete_event,
    event_channel,
)

__all__ = ["voxel_transport_kernel", "MODE_BOUNDARY", "MODE_STEP_LIMIT", "MODE_EVERY_FACE",
           "BEAM_PENCIL", "BEAM_FIELD", "BEAM_CONE", "DOSE_QUANTUM_PER_MeV", "TALLY_COLUMNS", "TALLY_ENTRANCE",
           "TALLY_DEPOSITED", "TALLY_OUTSIDE", "TALLY_SECONDARIES", "TALLY_EXIT"]

MODE_BOUNDARY = 0
MODE_STEP_LIMIT = 1
MODE_EVERY_FACE = 2
BEAM_PENCIL = 0
BEAM_FIELD = 1
BEAM_CONE = 2
#: energy deposits are stored as integer multiples of 1 / DOSE_QUANTUM_PER_MeV MeV (6e-8 MeV)
DOSE_QUANTUM_PER_MeV = float(2**24)
TALLY_ENTRANCE = 0  #: tally column: energy at the entrance plane, MeV
TALLY_DEPOSITED = 1  #: tally column: energy deposited inside the grid, MeV
TALLY_OUTSIDE = 2  #: tally column: energy deposited outside the grid (beyond its edges), MeV
TALLY_SECONDARIES = 3  #: tally column: energy carried away by particles not followed (secondaries, dropped protons), MeV
TALLY_EXIT = 4  #: tally column: energy at the exit plane (0 when the proton does not reach it), MeV
TALLY_COLUMNS = 5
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


@njit(inline="always", cache=True)
def _to_object(x, z, ca, sa, cx, cz):
    """Object-frame (X, Z) of the beam-frame point (x, z) (the object rotated by the angle of cos ca, sin sa)."""
    ox = x - cx
    oz = z - cz
    return cx + ca * ox + sa * oz, cz - sa * ox + ca * oz


@njit(inline="always", cache=True, nogil=True)
def _deposit_point(edep, x, y, z, de, x0, y0, z0, dx, dy, dz, ca, sa, cx, cz):
    """Add ``de`` MeV to the voxel of the beam-frame point; returns the part deposited inside the grid."""
    nz, ny, nx = edep.shape
    X, Z = _to_object(x, z, ca, sa, cx, cz)
    ix = _floor_idx(X, x0, 1.0 / dx)
    iz = _floor_idx(Z, z0, 1.0 / dz)
    iy = 0
    if ny > 1:
        iy = _floor_idx(y, y0, 1.0 / dy)
    if ix < 0 or ix >= nx or iz < 0 or iz >= nz or iy < 0 or iy >= ny:
        return 0.0
    edep[iz, iy, ix] += int(de * DOSE_QUANTUM_PER_MeV + 0.5)
    return de


@njit(inline="always", cache=True)
def _clip(t0, t1, a, d, lo, hi):
    """Parametric interval [t0, t1] of the segment a + t d clipped to lo <= a + t d < hi (t1 < t0: empty)."""
    if abs(d) < 1e-15:
        if a < lo or a >= hi:
            return 1.0, 0.0
        return t0, t1
    ta = (lo - a) / d
    tb = (hi - a) / d
    if ta > tb:
        ta, tb = tb, ta
    return max(t0, ta), min(t1, tb)


@njit(cache=True, nogil=True)
def _deposit_segment(edep, xa, ya, za, xb, yb, zb, de, x0, y0, z0, dx, dy, dz, ca, sa, cx, cz):
    """Share ``de`` MeV over the voxels crossed by the beam-frame chord a -> b, in proportion to the chord
    length in each (an Amanatides-Woo walk); returns the part deposited inside the grid."""
    nz, ny, nx = edep.shape
    XA, ZA = _to_object(xa, za, ca, sa, cx, cz)
    XB, ZB = _to_object(xb, zb, ca, sa, cx, cz)
    DX = XB - XA
    DZ = ZB - ZA
    DY = yb - ya
    if abs(DX) < 1e-12 and abs(DZ) < 1e-12 and (ny == 1 or abs(DY) < 1e-12):
        return _deposit_point(edep, 0.5 * (xa + xb), 0.5 * (ya + yb), 0.5 * (za + zb), de,
                              x0, y0, z0, dx, dy, dz, ca, sa, cx, cz)
    t0, t1 = _clip(0.0, 1.0, XA, DX, x0, x0 + nx * dx)
    t0, t1 = _clip(t0, t1, ZA, DZ, z0, z0 + nz * dz)
    if ny > 1:
        t0, t1 = _clip(t0, t1, ya, DY, y0, y0 + ny * dy)
    if t1 <= t0:
        return 0.0
    tm = t0 + 1e-9 * (t1 - t0)  # a point just inside, for the start voxel
    ix = _clampi(_floor_idx(XA + tm * DX, x0, 1.0 / dx), nx)
    iz = _clampi(_floor_idx(ZA + tm * DZ, z0, 1.0 / dz), nz)
    iy = 0
    if ny > 1:
        iy = _clampi(_floor_idx(ya + tm * DY, y0, 1.0 / dy), ny)
    # parametric t of the next face along each axis (the segment has t in [0, 1])
    tx, dtx, sx = _axis_setup(XA, DX, ix, x0, dx)
    tz, dtz, sz = _axis_setup(ZA, DZ, iz, z0, dz)
    ty, dty, sy = _INF, _INF, 0
    if ny > 1:
        ty, dty, sy = _axis_setup(ya, DY, iy, y0, dy)
    t = t0
    inside = 0.0
    while t < t1:
        tn = min(tx, ty, tz, t1)
        if tn > t:
            piece = de * (tn - t)
            edep[iz, iy, ix] += int(piece * DOSE_QUANTUM_PER_MeV + 0.5)
            inside += piece
            t = tn
        if t >= t1:
            break
        if tx <= ty and tx <= tz:
            ix += sx
            tx += dtx
        elif ty <= tz:
            iy += sy
            ty += dty
        else:
            iz += sz
            tz += dtz
        if ix < 0 or ix >= nx or iy < 0 or iy >= ny or iz < 0 or iz >= nz:
            break
    return inside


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
    src_x, src_y, src_z, use_init, init, stop_z, stop_plane, max_step, mode,
    grid, safety, safe_mm, x0, y0, z0, dx, dy, dz, ca, sa, cx, cz,
    ln_e0, inv_dln_e, stab, etab, tail_r2, tail_k,
    use_nuclear, nuc_grid, nonel_p_prob, nonel_eps_icdf, nonel_eps_edges, nonel_theta_icdf, el_theta_icdf, el_mass,
    x_out, y_out, e_plane, th_in, ph_in, th_out, ph_out, en_in, en_out, nuc_out, alive, n_steps,
    score_dose, edep, tally,
):  # fmt: skip
    """Transport ``n`` protons with global indices ``index0 .. index0 + n - 1`` through a voxel grid.

    Beam (``beam_kind``): 0 pencil at (0, 0) with Gaussian ``spot_sigma`` (mm) and
    ``div_sigma`` (rad) - the slab kernel's beam, same draws; 1 a parallel field uniform
    in ``[field_x0, field_x1] x [field_y0, field_y1]`` (mm) with ``div_sigma``; 2 a point
    source at ``(src_x, src_y, src_z)`` (mm, ``src_z < 0``): the entrance point drawn as the
    field's, the direction the unit vector from the source to it (no divergence draws).
    ``use_init``: take each proton's state at the entrance plane from ``init`` (n, 6)
    float64 rows ``(x, y, u, v, w, E)`` instead (a scanner's upstream stage,
    :func:`ppnn.sim._kernel.scanner_upstream_kernel`); only the beam draws are skipped, as
    in the slab kernel.
    ``stop_z`` (n_stops,) beam-frame stops (planes after 0), ``stop_plane`` their plane
    index; ``grid`` (nz, ny, nx) uint8 material indices and ``safety`` (see :func:`_step_geometry`,
    ``safe_mm`` the smallest voxel edge), lower corner (x0, y0, z0),
    voxel (dx, dy, dz) mm; the object is rotated by the angle of cosine ``ca``, sine
    ``sa`` about (cx, cz).  Outputs as the slab kernel plus ``n_steps`` (n,) int32.
    ``score_dose``: add the energy deposits to ``edep`` (the grid's shape, int64, see the
    module docstring) and fill ``tally`` (n, ``TALLY_COLUMNS``) float64; off, both are untouched
    (any shape).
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
            if beam_kind == BEAM_FIELD or beam_kind == BEAM_CONE:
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
            if beam_kind == BEAM_CONE:
                tx = (x - src_x) / (0.0 - src_z)
                ty = (y - src_y) / (0.0 - src_z)
            elif div_sigma > 0.0:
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
        if score_dose:
            for c in range(TALLY_COLUMNS):
                tally[i, c] = 0.0
            tally[i, TALLY_ENTRANCE] = e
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
                if score_dose:  # a dropped proton is not followed: its energy leaves as a secondary's
                    tally[i, TALLY_SECONDARIES] += e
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
            xa, ya, za, ea = x, y, z, e
            st, x, y, z, u, v, w, e, eta, s, event = continuous_step(
                st, x, y, z, u, v, w, e, eta, s_geo, m, ln_e0, inv_dln_e, kmax, stab
            )
            if score_dose:
                e_left = e if e > 0.0 else 0.0
                de = ea - e_left  # the continuous loss, along the chord
                d_in = _deposit_segment(edep, xa, ya, za, x, y, z, de, x0, y0, z0, dx, dy, dz, ca, sa, cx, cz)
                if e < E_CUT_MeV:  # a stopping proton: its residual energy at the step end
                    d_in += _deposit_point(edep, x, y, z, e_left, x0, y0, z0, dx, dy, dz, ca, sa, cx, cz)
                    de = ea
                tally[i, TALLY_DEPOSITED] += d_in
                tally[i, TALLY_OUTSIDE] += de - d_in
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
            eb = e
            channel = -1
            if score_dose:
                _st, ur = uniform(st)  # the event's first draw (its channel), peeked
                channel = event_channel(ur, e, m, ln_e0, inv_dln_e, kmax, etab, use_nuclear)
            st, u, v, w, e, code, ok, eta = discrete_event(
                st, u, v, w, e, code, m, ln_e0, inv_dln_e, kmax, etab, tail_r2, tail_k,
                use_nuclear, nuc_grid, nonel_p_prob, nonel_eps_icdf, nonel_eps_edges, nonel_theta_icdf,
                el_theta_icdf, el_mass,
            )
            if score_dose:
                if channel == EVENT_NONELASTIC:  # the other secondaries (all of them: no forward proton)
                    tally[i, TALLY_SECONDARIES] += eb - e if ok else eb
                elif channel == EVENT_PP_ELASTIC:  # the slower proton, not followed
                    tally[i, TALLY_SECONDARIES] += eb - e
                elif channel == EVENT_NUCLEAR_ELASTIC:  # the recoiling nucleus stops where it is
                    d_in = _deposit_point(edep, x, y, z, eb - e, x0, y0, z0, dx, dy, dz, ca, sa, cx, cz)
                    tally[i, TALLY_DEPOSITED] += d_in
                    tally[i, TALLY_OUTSIDE] += eb - e - d_in
            if not ok:
                break
        alive[i] = ok
        nuc_out[i] = code
        n_steps[i] = steps
        if ok:
            th_out[i] = math.atan2(u, w)
            ph_out[i] = math.atan2(v, w)
            en_out[i] = e
            if score_dose:
                tally[i, TALLY_EXIT] = e
        else:
            th_out[i] = 0.0
            ph_out[i] = 0.0
            en_out[i] = 0.0
