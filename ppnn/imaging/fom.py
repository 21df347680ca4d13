"""Figures of merit of proton images: RSP per insert, MTF from an edge (MTF10), error maps, MetaImage export.

* :func:`insert_rsp_table` - mean and standard deviation of the reconstructed RSP in a
  circular ROI at the centre of every labelled insert (``insert:<material>``), against
  the truth averaged over the same ROI; :func:`mean_abs_rsp_error_percent`.
* :func:`mtf_from_esf` - the edge method: edge-spread function (ESF) sampled finely
  -> line-spread function (its derivative) -> Tukey window -> |FFT| normalised at zero
  frequency; :func:`mtf10_lp_cm` interpolates where it falls to 10 %.  The ESF comes
  from a radiograph's fine x profile across a straight edge
  (:func:`radiograph_edge_esf`) or, for a CT slice, from the pixels' values against
  their distance to a round insert's centre (the oversampled radial ESF,
  :func:`ct_radial_esf`).
* :func:`roi_noise_percent` - RSP noise: the relative standard deviation in a uniform disc.
* :func:`insert_edge_sigma_mm` - the erf-fit Gaussian blur of a round insert's edge;
  :func:`sigma_for_mtf10_mm` the blur of a Gaussian LSF with a given MTF10.
* :func:`blurred_disc_profile` / :func:`rod_fit` - a thin rod (a disc of known radius in the
  slice) blurred by an isotropic 2-D Gaussian, fitted to the pixels around it: the blur sigma
  (hence the MTF10, :func:`gaussian_mtf10_lp_cm`) at the rod's place in the image.
* :func:`uniform_roi_error` - RSP error in the pixels of one tissue class away from its edges.
* :func:`error_map` - image minus truth.
* :func:`mean_ci` - mean and a Student-t confidence interval over independent seeds;
  :func:`mean_ci_record` the same as a results-file record.
* :func:`write_mha` - MetaImage (``.mha``: text header + raw little-endian data in one
  file) for RTK, ITK-SNAP and 3D Slicer, written atomically.
"""

from __future__ import annotations

import math
import os
import warnings
from pathlib import Path

import numpy as np
from scipy import ndimage, optimize, special, stats

from ppnn.core.errors import PPNNError
from ppnn.io.atomic import atomic_write
from ppnn.sim.voxel_phantom import Cylinder, VoxelPhantom

__all__ = [
    "insert_rsp_table",
    "mean_abs_rsp_error_percent",
    "mtf_from_esf",
    "mtf10_lp_cm",
    "edge_fit_sigma_mm",
    "gaussian_mtf10_lp_cm",
    "sigma_for_mtf10_mm",
    "roi_noise_percent",
    "insert_edge_sigma_mm",
    "radiograph_edge_esf",
    "ct_radial_esf",
    "blurred_disc_profile",
    "rod_fit",
    "rod_fit_at_bound",
    "uniform_roi_error",
    "error_map",
    "mean_ci",
    "mean_ci_record",
    "write_mha",
]


def insert_rsp_table(rsp: np.ndarray, rsp_true: np.ndarray, x_mm: np.ndarray, z_mm: np.ndarray,
                     phantom: VoxelPhantom, *, roi_radius_mm: float | None = None) -> list[dict]:
    """One row per ``insert:*`` cylinder: material, ROI pixels, true/measured mean, std, error (%).

    ``rsp``, ``rsp_true`` (nz, nx) on pixel centres ``z_mm`` (nz,), ``x_mm`` (nx,); the ROI is
    a disc of ``roi_radius_mm`` (default 60 % of the insert radius) at the insert's centre.
    """
    zz, xx = np.meshgrid(z_mm, x_mm, indexing="ij")
    rows = []
    for p in phantom.labelled("insert:"):
        if not isinstance(p, Cylinder) or p.axis != "y":
            continue
        r = 0.6 * p.radius_mm if roi_radius_mm is None else float(roi_radius_mm)
        roi = (xx - p.center_mm[0]) ** 2 + (zz - p.center_mm[2]) ** 2 < r * r
        if not roi.any():
            raise PPNNError(f"insert {p.label}: its ROI holds no pixel of the image")
        t, v = float(rsp_true[roi].mean()), rsp[roi]
        rows.append({"insert": p.label.split(":", 1)[1], "material": p.material, "roi_pixels": int(roi.sum()),
                     "roi_radius_mm": r, "rsp_true": t, "rsp_mean": float(v.mean()), "rsp_std": float(v.std()),
                     "error_percent": 100.0 * (float(v.mean()) - t) / t})
    return rows


def mean_abs_rsp_error_percent(table: list[dict]) -> float:
    """Mean over the inserts of |RSP error| in percent."""
    return float(np.mean([abs(r["error_percent"]) for r in table])) if table else float("nan")


def mtf_from_esf(x_mm: np.ndarray, esf: np.ndarray, *, window_mm: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """MTF of an edge-spread function sampled on equally spaced ``x_mm`` (increasing).

    Returns ``(f_lp_cm, mtf)``: frequencies in line pairs per cm (0 .. Nyquist of the
    ESF sampling) and the MTF normalised to 1 at f = 0.  The LSF is the ESF's central
    difference, its sign chosen so that its area is positive, Tukey-windowed over
    ``window_mm`` (default the widest range symmetric about its centroid).
    """
    x = np.asarray(x_mm, dtype=np.float64)
    e = np.asarray(esf, dtype=np.float64)
    ok = np.isfinite(e)
    if ok.sum() < 8:
        raise PPNNError("mtf_from_esf: fewer than 8 finite ESF samples")
    e = np.interp(x, x[ok], e[ok])
    dx = float(np.mean(np.diff(x)))
    lsf = np.gradient(e, dx)
    if lsf.sum() < 0:
        lsf = -lsf
    c = float(np.sum(x * lsf) / np.sum(lsf))
    half = min(c - x[0], x[-1] - c) if window_mm is None else window_mm / 2
    # Tukey window (flat over the central half, cosine tapers outside): suppresses the noise of the
    # tails without narrowing the LSF (a full Hann window raises the MTF10 of a 1.5 mm Gaussian by 8 %)
    a = np.abs(x - c) / half
    win = np.where(a <= 0.5, 1.0, np.where(a < 1.0, 0.5 * (1 + np.cos(np.pi * (2 * a - 1))), 0.0))
    lsf = lsf * win
    n = max(1024, int(2 ** math.ceil(math.log2(4 * x.size))))
    spec = np.abs(np.fft.rfft(lsf, n))
    f = np.fft.rfftfreq(n, dx) * 10.0  # cycles/mm -> lp/cm
    return f, spec / spec[0]


def mtf10_lp_cm(f_lp_cm: np.ndarray, mtf: np.ndarray, level: float = 0.1) -> float:
    """First frequency (lp/cm) where the MTF falls below ``level`` (linear interpolation); NaN if never."""
    below = np.nonzero(mtf < level)[0]
    if below.size == 0 or below[0] == 0:
        return float("nan")
    i = below[0]
    f0, f1, m0, m1 = f_lp_cm[i - 1], f_lp_cm[i], mtf[i - 1], mtf[i]
    return float(f0 + (m0 - level) * (f1 - f0) / (m0 - m1))


def edge_fit_sigma_mm(x_mm: np.ndarray, esf: np.ndarray) -> tuple[float, float]:
    """(sigma, edge position) in mm of an erf edge ``a + b Phi((x - x0) / sigma)`` fitted to an ESF.

    The parametric counterpart of :func:`mtf_from_esf` for noisy edges (a Gaussian LSF; the
    derivative of a noisy ESF amplifies its noise).  NaN samples are ignored.
    """
    x = np.asarray(x_mm, dtype=np.float64)
    e = np.asarray(esf, dtype=np.float64)
    ok = np.isfinite(e)
    x, e = x[ok], e[ok]
    if x.size < 6:
        raise PPNNError("edge_fit_sigma_mm: fewer than 6 finite ESF samples")
    lo, hi = np.median(e[: max(3, x.size // 5)]), np.median(e[-max(3, x.size // 5):])
    x0 = x[np.argmin(np.abs(e - 0.5 * (lo + hi)))]

    def model(xx, a, b, c, s):
        return a + b * 0.5 * (1 + special.erf((xx - c) / (abs(s) * math.sqrt(2))))

    try:
        p, _ = optimize.curve_fit(model, x, e, p0=[lo, hi - lo, x0, 0.5], maxfev=20000)
    except (RuntimeError, optimize.OptimizeWarning) as exc:
        raise PPNNError(f"edge_fit_sigma_mm: the fit did not converge ({exc})") from None
    return abs(float(p[3])), float(p[2])


def gaussian_mtf10_lp_cm(sigma_mm: float) -> float:
    """MTF10 (lp/cm) of a Gaussian LSF of ``sigma_mm``: ``sqrt(ln 10 / 2) / (pi sigma)``."""
    return 10.0 * math.sqrt(math.log(10.0) / 2.0) / (math.pi * sigma_mm)


def sigma_for_mtf10_mm(mtf10_lp_cm: float) -> float:
    """The Gaussian LSF sigma (mm) whose MTF10 is ``mtf10_lp_cm``: the inverse of :func:`gaussian_mtf10_lp_cm`."""
    if not (math.isfinite(mtf10_lp_cm) and mtf10_lp_cm > 0):
        raise PPNNError(f"MTF10 must be > 0 lp/cm, got {mtf10_lp_cm!r}")
    return 10.0 * math.sqrt(math.log(10.0) / 2.0) / (math.pi * mtf10_lp_cm)


def roi_noise_percent(image: np.ndarray, rsp_true: np.ndarray, x_mm: np.ndarray, z_mm: np.ndarray,
                      center_xz_mm: tuple[float, float], radius_mm: float) -> float:
    """RSP noise, %: ``100 x std / mean`` of ``image`` (nz, nx) in the disc of ``radius_mm`` at ``center_xz_mm``.

    The disc must hold pixels and be uniform in ``rsp_true`` (peak-to-peak below 1e-6); otherwise
    :class:`~ppnn.core.errors.PPNNError` (the standard deviation would measure structure, not noise).
    """
    zz, xx = np.meshgrid(z_mm, x_mm, indexing="ij")
    roi = (xx - center_xz_mm[0]) ** 2 + (zz - center_xz_mm[1]) ** 2 < radius_mm * radius_mm
    if not roi.any():
        raise PPNNError(f"noise ROI of {radius_mm:g} mm at {center_xz_mm} holds no pixel of the image")
    if float(np.ptp(rsp_true[roi])) > 1e-6:
        raise PPNNError(f"noise ROI of {radius_mm:g} mm at {center_xz_mm} is not uniform in the truth")
    v = np.asarray(image, dtype=np.float64)[roi]
    return float(100.0 * v.std(ddof=1) / v.mean())


def insert_edge_sigma_mm(image: np.ndarray, x_mm: np.ndarray, z_mm: np.ndarray, phantom: VoxelPhantom,
                         material: str) -> float:
    """The erf-fit Gaussian sigma (mm) of the radial edge of the insert of ``material``
    (:func:`ct_radial_esf` out to twice its radius in 0.1 mm bins, then :func:`edge_fit_sigma_mm`).

    Raises :class:`~ppnn.core.errors.PPNNError` when the phantom has no such insert.
    """
    ins = next((p for p in phantom.labelled("insert:") if isinstance(p, Cylinder) and p.material == material), None)
    if ins is None:
        raise PPNNError(f"phantom {phantom.name} has no insert of {material}")
    r, esf = ct_radial_esf(image, x_mm, z_mm, (ins.center_mm[0], ins.center_mm[2]), r_max_mm=2 * ins.radius_mm,
                           bin_mm=0.1)
    return edge_fit_sigma_mm(r, esf)[0]


def radiograph_edge_esf(profile_x_mm: np.ndarray, profile: np.ndarray, edge_x_mm: float,
                        half_width_mm: float = 8.0) -> tuple[np.ndarray, np.ndarray]:
    """(x, ESF) of a radiograph's fine profile within ``edge_x_mm +- half_width_mm``."""
    sel = np.abs(np.asarray(profile_x_mm) - edge_x_mm) <= half_width_mm
    return np.asarray(profile_x_mm)[sel], np.asarray(profile)[sel]


def ct_radial_esf(image: np.ndarray, x_mm: np.ndarray, z_mm: np.ndarray, center_xz_mm: tuple[float, float],
                  *, r_max_mm: float, bin_mm: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """(r, ESF): mean pixel value against distance to ``center_xz_mm`` in ``bin_mm`` bins up to ``r_max_mm``.

    The pixels sample the distance to a round edge at all sub-pixel offsets, so the
    radial profile is oversampled (the edge method for a circular insert).
    """
    zz, xx = np.meshgrid(z_mm, x_mm, indexing="ij")
    r = np.hypot(xx - center_xz_mm[0], zz - center_xz_mm[1]).ravel()
    v = np.asarray(image, dtype=np.float64).ravel()
    nb = int(round(r_max_mm / bin_mm))
    ib = np.floor(r / bin_mm).astype(np.int64)
    sel = ib < nb
    cnt = np.bincount(ib[sel], minlength=nb)
    s = np.bincount(ib[sel], weights=v[sel], minlength=nb)
    with np.errstate(invalid="ignore", divide="ignore"):
        esf = np.where(cnt > 0, s / np.maximum(cnt, 1), np.nan)
    return (np.arange(nb) + 0.5) * bin_mm, esf


def blurred_disc_profile(r_mm: np.ndarray, radius_mm: float, sigma_mm: float) -> np.ndarray:
    """A uniform disc of ``radius_mm`` (value 1) convolved with an isotropic 2-D Gaussian of ``sigma_mm``,
    at distances ``r_mm`` (any shape) from its centre.

    The value at ``r`` is the probability that a 2-D Gaussian point centred ``r`` away lies in the
    disc: ``(|p| / sigma)^2`` is non-central chi-square with 2 degrees of freedom and non-centrality
    ``(r / sigma)^2`` (a Marcum Q function), so ``ncx2.cdf((a / sigma)^2, 2, (r / sigma)^2)``.
    """
    if not (radius_mm > 0 and sigma_mm > 0):
        raise PPNNError(f"blurred_disc_profile: radius and sigma must be > 0 mm, got {radius_mm!r}, {sigma_mm!r}")
    r = np.asarray(r_mm, dtype=np.float64)
    return stats.ncx2.cdf((radius_mm / sigma_mm) ** 2, 2, (r / sigma_mm) ** 2)


def rod_fit(image: np.ndarray, x_mm: np.ndarray, z_mm: np.ndarray, center_xz_mm: tuple[float, float],
            radius_mm: float, *, r_max_mm: float = 5.0) -> dict:
    """Blur of a thin rod (a disc of ``radius_mm`` in the slice): ``b + A disc * G_sigma`` fitted to the pixels.

    ``image`` (nz, nx) on pixel centres ``z_mm`` (nz,), ``x_mm`` (nx,), mm.  The pixels within
    ``r_max_mm`` of ``center_xz_mm`` are fitted by least squares with
    ``b + A blurred_disc_profile(|p - c|, radius_mm, sigma)`` (:func:`blurred_disc_profile`), free:
    background ``b``, contrast ``A``, ``sigma`` (mm) and the centre ``c`` (starting at
    ``center_xz_mm``; a reconstruction that shifts the rod is not counted as blur).  The pixels
    sample each pixel's centre (the pixel's own width adds its blur, as in the truth image).
    Returns ``sigma_mm``, ``mtf10_lp_cm`` (:func:`gaussian_mtf10_lp_cm` of sigma), ``contrast``,
    ``background``, ``center_shift_mm`` (the fitted centre's distance from ``center_xz_mm``) and
    ``pixels``; bounds: sigma in [0.02 mm, ``r_max_mm``], contrast >= 0, the centre within ``radius_mm``.  Fewer than 12 pixels, or a fit that does not converge -> :class:`PPNNError`.
    """
    zz, xx = np.meshgrid(z_mm, x_mm, indexing="ij")
    cx, cz = float(center_xz_mm[0]), float(center_xz_mm[1])
    sel = (xx - cx) ** 2 + (zz - cz) ** 2 <= r_max_mm * r_max_mm
    v = np.asarray(image, dtype=np.float64)[sel]
    ok = np.isfinite(v)
    if ok.sum() < 12:
        raise PPNNError(f"rod_fit: fewer than 12 pixels within {r_max_mm:g} mm of {center_xz_mm}")
    px, pz, v = xx[sel][ok], zz[sel][ok], v[ok]

    def model(_, b, a, s, dx, dz):
        return b + a * blurred_disc_profile(np.hypot(px - cx - dx, pz - cz - dz), radius_mm, abs(s) + 1e-6)

    far = np.hypot(px - cx, pz - cz) > 0.7 * r_max_mm
    b0 = float(np.median(v[far])) if far.any() else float(np.median(v))
    near = np.hypot(px - cx, pz - cz) <= radius_mm
    peak = float(v[near].mean()) if near.any() else float(v.max())
    # bounds: sigma 0.02 mm .. r_max, contrast >= 0, the centre within one radius (noise cannot drive it off)
    lo = [-np.inf, 0.0, 0.02, -radius_mm, -radius_mm]
    hi = [np.inf, np.inf, float(r_max_mm), radius_mm, radius_mm]
    p0 = [b0, max(peak - b0, 1e-3), min(max(0.5 * radius_mm, 0.03), 0.9 * r_max_mm), 0.0, 0.0]
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optimize.OptimizeWarning)  # no covariance: the parameters still stand
            p, _ = optimize.curve_fit(model, None, v, p0=p0, bounds=(lo, hi), maxfev=20000)
    except (RuntimeError, ValueError) as exc:
        raise PPNNError(f"rod_fit: the fit did not converge ({exc})") from None
    sigma = abs(float(p[2])) + 1e-6
    fit = {"sigma_mm": sigma, "mtf10_lp_cm": gaussian_mtf10_lp_cm(sigma), "contrast": float(p[1]),
           "background": float(p[0]), "center_shift_mm": float(math.hypot(p[3], p[4])), "pixels": int(v.size)}
    fit["at_bound"] = rod_fit_at_bound(fit, radius_mm, r_max_mm)
    return fit


def rod_fit_at_bound(fit: dict, radius_mm: float, r_max_mm: float = 5.0) -> bool:
    """Whether a :func:`rod_fit` result stopped at a bound (sigma within 5 % of 0.02 mm or of ``r_max_mm``,
    or the fitted centre 95 % of ``radius_mm`` or more from the given one): noise or an artefact, not the rod's blur."""
    s = float(fit["sigma_mm"])
    return bool(s <= 0.021 or s >= 0.95 * r_max_mm or float(fit["center_shift_mm"]) >= 0.95 * radius_mm)


def uniform_roi_error(image: np.ndarray, truth: np.ndarray, lo: float, hi: float, *, margin_px: int = 2) -> dict:
    """RSP error in the pixels whose truth lies in ``[lo, hi)`` and stays constant (within 1e-3) over the
    ``(2 margin_px + 1)``-pixel square around them (a tissue class away from its edges).

    ``image``, ``truth`` (nz, nx).  Returns ``pixels``, ``rsp_true`` (mean), ``error_percent`` (the ROI's
    mean against the truth's, %) and ``mean_abs_error_percent`` (mean over the pixels of
    ``|image - truth| / truth``, %: noise included).  No such pixel -> :class:`PPNNError`.
    """
    t = np.asarray(truth, dtype=np.float64)
    a = np.asarray(image, dtype=np.float64)
    size = 2 * int(margin_px) + 1
    flat = ndimage.maximum_filter(t, size=size) - ndimage.minimum_filter(t, size=size) < 1e-3
    roi = flat & (t >= lo) & (t < hi)
    if not roi.any():
        raise PPNNError(f"uniform_roi_error: no pixel with truth in [{lo:g}, {hi:g}) {margin_px} pixels from an edge")
    tm = float(t[roi].mean())
    return {"pixels": int(roi.sum()), "rsp_true": tm, "error_percent": 100.0 * (float(a[roi].mean()) - tm) / tm,
            "mean_abs_error_percent": float(100.0 * np.mean(np.abs(a[roi] - t[roi]) / t[roi]))}


def error_map(image: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """``image - truth`` (same shape)."""
    a, b = np.asarray(image), np.asarray(truth)
    if a.shape != b.shape:
        raise PPNNError(f"error_map: shapes differ, {a.shape} vs {b.shape}")
    return a - b


def mean_ci(values: np.ndarray, level: float = 0.95) -> tuple[float, float, float]:
    """(mean, low, high): Student-t confidence interval of the mean of independent results (e.g. seeds)."""
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return float("nan"), float("nan"), float("nan")
    m = float(v.mean())
    if v.size < 2:
        return m, float("nan"), float("nan")
    h = float(stats.t.ppf(0.5 + level / 2, v.size - 1) * v.std(ddof=1) / math.sqrt(v.size))
    return m, m - h, m + h


def mean_ci_record(values) -> dict:
    """:func:`mean_ci` of ``values`` (one per seed) as ``{"values", "mean", "ci95": [low, high]}`` (plain floats;
    non-finite values are kept in ``values`` and left out of the mean and the interval)."""
    m, lo, hi = mean_ci(np.asarray(values, dtype=np.float64))
    return {"values": [float(v) for v in values], "mean": m, "ci95": [lo, hi]}


def write_mha(path: str | os.PathLike, image: np.ndarray, spacing_mm: tuple[float, ...],
              origin_mm: tuple[float, ...] | None = None) -> Path:
    """Write a 2-D or 3-D image as MetaImage ``.mha`` (header + raw float32 data, atomically).

    ``image`` is indexed (z, y, x) or (y, x) as numpy arrays are; MetaImage lists the fastest
    axis first, so ``DimSize``/``ElementSpacing``/``Offset`` are written reversed (x first).
    ``spacing_mm`` and ``origin_mm`` (the first voxel's centre) follow the array's axis order.
    """
    a = np.ascontiguousarray(image, dtype="<f4")
    if a.ndim not in (2, 3):
        raise PPNNError(f"write_mha: expected a 2-D or 3-D image, got {a.ndim}-D")
    sp = tuple(float(s) for s in spacing_mm)
    org = tuple(0.0 for _ in sp) if origin_mm is None else tuple(float(o) for o in origin_mm)
    if len(sp) != a.ndim or len(org) != a.ndim:
        raise PPNNError("write_mha: spacing_mm and origin_mm need one value per axis")
    header = "\n".join([
        "ObjectType = Image", f"NDims = {a.ndim}", "BinaryData = True", "BinaryDataByteOrderMSB = False",
        "CompressedData = False", f"Offset = {' '.join(f'{o:g}' for o in org[::-1])}",
        f"ElementSpacing = {' '.join(f'{s:g}' for s in sp[::-1])}",
        f"DimSize = {' '.join(str(n) for n in a.shape[::-1])}", "ElementType = MET_FLOAT",
        "ElementDataFile = LOCAL", "",
    ])  # fmt: skip
    with atomic_write(path, "wb") as fh:
        fh.write(header.encode("ascii"))
        fh.write(a.tobytes())
    return Path(path)
