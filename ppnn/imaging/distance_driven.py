"""Distance-driven binning and filtered back-projection of one projection (Rit et al., Med. Phys. 40 (2013) 031103).

* :func:`bin_along_paths` - each proton's weighted WEPL into the lateral bin its path crosses at every
  depth plane (the policy's per-proton weights, :mod:`ppnn.imaging.policies`); with the paths in y too,
  into the pixel (row, column) of a 2-D detector (the volume's binning);
* :func:`mean_projection` - the weighted mean WEPL per plane and bin, less the background's;
* :func:`ramp_filter` - the ramp filter along u with the windows of :data:`FILTERS`;
* :func:`dd_backproject` - each pixel takes the filtered projection of its own depth (bilinear).

Used by the slice (:mod:`ppnn.imaging.ct`), the volume and the fluence series.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from skimage.transform import warp

from ppnn.imaging.policies import ProtonBlock, cut_weights, proton_weights
from ppnn.sim.voxel_phantom import object_to_beam

__all__ = ["FILTERS", "ramp_filter", "dd_backproject", "bin_along_paths", "mean_projection"]

FILTERS: tuple[str, ...] = ("ramp", "shepp-logan", "cosine", "hann")


def _window(name: str, f: np.ndarray) -> np.ndarray:
    """Apodisation of the ramp at normalised frequencies ``f`` (cycles/sample, |f| <= 0.5)."""
    if name == "ramp":
        return np.ones_like(f)
    if name == "shepp-logan":
        x = np.pi * f
        return np.where(f == 0, 1.0, np.sin(x) / np.where(f == 0, 1.0, x))
    if name == "cosine":
        return np.cos(np.pi * f)
    return 0.5 * (1 + np.cos(2 * np.pi * f))  # hann


def ramp_filter(q: np.ndarray, pixel_mm: float, filter_name: str = "ramp") -> np.ndarray:
    """Ramp-filter the rows of ``q`` (..., n_u) along the last axis (FBP convolution, zero padding).

    The discrete Ram-Lak kernel of Kak & Slaney ("Principles of Computerized Tomographic
    Imaging", eq. 3.61: h(0) = 1/(4 tau^2), h(n odd) = -1/(n pi tau)^2, h(n even) = 0),
    times an apodisation window; returns ``tau (q * h)`` so that the back-projection
    sums ``pi / n_angles`` times the filtered rows (180 degrees' worth of data).
    """
    n = q.shape[-1]
    size = max(64, int(2 ** math.ceil(math.log2(2 * n))))
    k = np.concatenate([np.arange(1, size // 2 + 1, 2), np.arange(size // 2 - 1, 0, -2)])
    h = np.zeros(size)
    h[0] = 0.25
    h[1::2] = -1.0 / (np.pi * k) ** 2
    filt = np.real(np.fft.fft(h))  # Kak & Slaney ramp (samples, tau = 1)
    filt *= _window(filter_name, np.fft.fftfreq(size))
    pad = np.zeros((*q.shape[:-1], size))
    pad[..., :n] = q
    out = np.real(np.fft.ifft(np.fft.fft(pad, axis=-1) * filt, axis=-1))[..., :n]
    return out / pixel_mm  # tau (q * h_tau) with h_tau = h / tau^2


def dd_backproject(filtered: np.ndarray, t_planes_mm: np.ndarray, u_centres_mm: np.ndarray, angle_rad: float,
                   x_mm: np.ndarray, z_mm: np.ndarray, center_mm: tuple[float, float]) -> np.ndarray:
    """Distance-driven back-projection of one projection onto the object-frame pixels.

    ``filtered`` (P, n_u): filtered projections at the beam-frame depths ``t_planes_mm`` (P,)
    (equally spaced) and lateral bins ``u_centres_mm`` (n_u,) (equally spaced); ``x_mm``
    (nx,), ``z_mm`` (nz,) pixel centres.  Each pixel takes the value at its own beam-frame
    (t, u) by bilinear interpolation (:func:`skimage.transform.warp`); (nz, nx).
    """
    Z, X = np.meshgrid(z_mm, x_mm, indexing="ij")
    ub, tb = object_to_beam(X, Z, angle_rad, center_mm)
    rows = (tb - t_planes_mm[0]) / (t_planes_mm[1] - t_planes_mm[0])
    cols = (ub - u_centres_mm[0]) / (u_centres_mm[1] - u_centres_mm[0])
    return warp(filtered, np.stack([rows, cols]), order=1, mode="constant", cval=0.0, preserve_range=True)


@njit(cache=True, nogil=True)
def _dd_accumulate(xs, ys, w, weight, u0, inv_du, v0, dv, s_w, s_n):  # pragma: no cover - compiled
    """Add ``weight[i] * w[i]`` to ``s_w`` and ``weight[i]`` to ``s_n`` (P, n_v, n_u) at every depth plane d, in
    column ``floor((xs[i, d] - u0) / du)`` and row ``floor((ys[i, d] - v0) / dv)`` (``ys`` with no columns: row 0);
    protons of weight 0 are skipped (weights 0/1: the plain sums and counts)."""
    m, p = xs.shape
    n_v = s_w.shape[1]
    n_u = s_w.shape[2]
    use_v = ys.shape[1] > 0
    for i in range(m):
        ai = weight[i]
        if ai == 0.0:
            continue
        wi = ai * w[i]
        for d in range(p):
            j = int(math.floor((xs[i, d] - u0) * inv_du))
            r = 0
            if use_v:
                r = int(math.floor((ys[i, d] - v0) / dv))
            if 0 <= j < n_u and 0 <= r < n_v:
                s_w[d, r, j] += wi
                s_n[d, r, j] += ai


def _block_weights(block: ProtonBlock, n_sigma: float, policy: str | None) -> np.ndarray:
    """(m,) per-proton weights of one block: the policy's, or the robust ``n_sigma`` cut's 1/0."""
    return cut_weights(block, n_sigma) if policy is None else proton_weights(policy, block)


def bin_along_paths(xs: np.ndarray, w: np.ndarray, cuts: list[np.ndarray], d_c: int, u0_mm: float, du_mm: float,
                    n_sigma: float, s_w: np.ndarray, s_n: np.ndarray, *, policy: str | None = None,
                    variance_mm2: np.ndarray | None = None, nuclear: np.ndarray | None = None,
                    expected_wepl_mm: np.ndarray | None = None, ys: np.ndarray | None = None,
                    v0_mm: float = 0.0) -> int:
    """Distance-driven binning of one block of protons of one projection; returns the protons kept (weight > 0).

    ``xs`` (m, P) path positions (beam-frame lateral, mm) at the P depth planes; ``w`` (m,) WEPL, mm;
    ``cuts`` the (m,) variables cut per detector bin (the bin where the path crosses plane ``d_c``);
    bins start at ``u0_mm``, ``du_mm`` wide.  Each proton's weight: policy ``policy``
    (:func:`ppnn.imaging.policies.proton_weights`, with the per-proton ``variance_mm2`` (m,) mm^2,
    the Monte Carlo's ``nuclear`` (m,) flags and a prior's ``expected_wepl_mm`` (m,) when given), or, with ``policy`` None, 1/0 from the robust ``n_sigma`` cut
    (:func:`ppnn.imaging.policies.cut_weights`).  Adds ``weight x WEPL`` to ``s_w`` (P, n_u) and
    ``weight`` to ``s_n`` (P, n_u) in place (weights 0/1: WEPL sums and counts, bit for bit).

    3-D (``ys`` (m, P) the paths' positions along y, mm): ``s_w``, ``s_n`` are (P, n_v, n_u), rows from
    ``v0_mm``, ``du_mm`` high; at every plane the proton goes to the pixel (row, column) its path crosses
    (Rit et al. 2013's binning in both projections).  The weights are those of the slice, row by row: the
    protons whose path crosses plane ``d_c`` in row r form one block of the policy, their columns there
    its bins (clipped into the edge columns); a proton that crosses ``d_c`` outside the rows takes weight 0.
    One row and one plane: each row binned as the slice's plane ``d_c``, to the byte.
    """
    n_u = s_w.shape[-1]
    ic = np.clip(np.floor((xs[:, d_c] - u0_mm) / du_mm).astype(np.int64), 0, n_u - 1)
    if ys is None:
        weight = _block_weights(ProtonBlock(w, cuts, ic, n_u, variance_mm2, nuclear, expected_wepl_mm), n_sigma, policy)
        _dd_accumulate(np.ascontiguousarray(xs), np.zeros((xs.shape[0], 0)), w, weight, u0_mm, 1.0 / du_mm, 0.0,
                       du_mm, s_w[:, None, :], s_n[:, None, :])
        return int(np.count_nonzero(weight))
    iv = np.floor((ys[:, d_c] - v0_mm) / du_mm).astype(np.int64)
    weight = np.zeros(w.shape[0])

    def part(a: np.ndarray | None, sel: np.ndarray) -> np.ndarray | None:
        return None if a is None else a[sel]

    for r in np.unique(iv[(iv >= 0) & (iv < s_w.shape[1])]):
        sel = np.flatnonzero(iv == r)
        block = ProtonBlock(w[sel], [c[sel] for c in cuts], ic[sel], n_u, part(variance_mm2, sel), part(nuclear, sel),
                            part(expected_wepl_mm, sel))
        weight[sel] = _block_weights(block, n_sigma, policy)
    _dd_accumulate(np.ascontiguousarray(xs), np.ascontiguousarray(ys), w, weight, u0_mm, 1.0 / du_mm, v0_mm, du_mm,
                   s_w, s_n)
    return int(np.count_nonzero(weight))


def mean_projection(s_w: np.ndarray, s_n: np.ndarray, background_wepl_mm: float) -> np.ndarray:
    """(P, n_u) weighted mean WEPL ``s_w / s_n`` per depth plane and bin less the background's (mm); empty bins
    (``s_n`` 0) 0 (background only)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(s_n > 0, s_w / np.where(s_n > 0, s_n, 1.0) - background_wepl_mm, 0.0)
