"""Selection and weighting policies: which protons of a block enter an image, and with what weight.

A policy maps a block of protons of one projection (:class:`ProtonBlock`: their WEPL, the
variables cut per detector bin, the detector bin where each path crosses the reference
plane, optional per-proton variances) to a per-proton weight array: 0 drops a proton, 1
keeps it, any other non-negative value weights it.  The distance-driven binning
(:func:`ppnn.imaging.distance_driven.bin_along_paths`) adds ``weight x WEPL`` and ``weight`` per bin,
so the projection is the weighted mean WEPL.

Registered (:data:`POLICIES`):

* ``none`` - every proton, weight 1;
* ``sigma-3``, ``sigma-2``, ``sigma-1`` - robust per-bin cuts at k = 3, 2, 1 sigmas on every
  cut variable (exactly the keep mask of :func:`ppnn.imaging.binning.robust_keep`);
  ``sigma-K`` for any other K > 0 is accepted by :func:`policy_info` too;
* ``inverse-variance`` - the 3-sigma keep mask times ``1 / var_WEPL`` of the proton's
  detector bin (:func:`wepl_bin_variance_mm2`);
* ``oracle`` - the Monte Carlo's truth: every proton without a nuclear interaction, weight 1
  (not available in a measurement; the selection bound of the dose study);
* ``path-variance`` - the 3-sigma keep mask times ``1 / var_path``: the inverse of the path's own
  predicted lateral variance (:meth:`ppnn.imaging.path_models.PathModel.positions_and_variance`,
  PPNN+), normalised to a mean weight of 1 over the kept protons;
* ``learned-filter`` (``learned-filter-F``) - PPNN+'s learned filter: a robust 3-sigma cut on the
  WEPL alone, then, of those, the fraction F (default :data:`LEARNED_FILTER_FRACTION`) with the
  smallest predicted path variance in the block, weight 1 (in place of the cuts on the angles).

* ``prior-likelihood`` - the likelihood of each proton's WEPL given a first-pass image: robust
  3-sigma per-bin cuts on ``WEPL - expected WEPL`` (:func:`ppnn.imaging.prior.wepl_through_image`
  along the proton's path) and on the exit-angle changes (as particleCT's PriorFilter).

``path-variance`` and ``learned-filter`` need per-proton variances (:attr:`PolicyInfo.needs_variance`),
``prior-likelihood`` the expected WEPLs (:attr:`PolicyInfo.needs_prior`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ppnn.core.errors import PPNNError
from ppnn.imaging.binning import robust_keep

__all__ = ["ProtonBlock", "PolicyInfo", "POLICIES", "DEFAULT_POLICY", "LEARNED_FILTER_FRACTION", "policy_info", "policy_for_sigma",
           "proton_weights", "cut_weights", "wepl_bin_variance_mm2"]

#: the policy of ``n_sigma = 3``, the default of every image
DEFAULT_POLICY = "sigma-3"
#: the fraction PPNN+'s learned filter keeps at the path RMSE of the MLP's 3-sigma cut on water200_full
#: (92.1 %, docs/ppnn_plus.md: its measured efficiency curve); ``learned-filter-F`` takes any other F
LEARNED_FILTER_FRACTION = 0.921


@dataclass(frozen=True)
class ProtonBlock:
    """A block of protons of one projection, as a policy sees it.

    Attributes
    ----------
    wepl_mm : (m,) float64
        Water-equivalent path length of each proton, mm.
    cuts : list of (m,) arrays
        The variables cut per detector bin (WEPL in mm, exit-angle changes in rad).
    bin_index : (m,) int64
        Detector bin where the path crosses the reference plane, in ``[0, n_bins)``.
    n_bins : int
        Detector bins.
    variance_mm2 : (m,) float64 or None
        Per-proton variance (e.g. lateral path variance at the reference depth), mm^2; None: unknown.
    nuclear : (m,) bool or None
        The Monte Carlo's truth: the proton had a nuclear interaction (None: not known, e.g. measured data).
    expected_wepl_mm : (m,) float64 or None
        The WEPL a first-pass image predicts along each proton's path, mm (None: no prior).
    """

    wepl_mm: np.ndarray
    cuts: list[np.ndarray]
    bin_index: np.ndarray
    n_bins: int
    variance_mm2: np.ndarray | None = None
    nuclear: np.ndarray | None = None
    expected_wepl_mm: np.ndarray | None = None


@dataclass(frozen=True)
class PolicyInfo:
    """One entry of the policy registry.

    Attributes
    ----------
    name : str
        Policy name (``--policy``).
    description : str
        One line for help texts and tables.
    weights : callable(ProtonBlock) -> (m,) float64
        Per-proton non-negative weights (0: dropped).
    n_sigma : float
        Width of the robust cut the policy applies, sigmas (0: none); the ``CTConfig.n_sigma``
        that goes with it.
    needs_variance : bool
        The policy reads :attr:`ProtonBlock.variance_mm2` (an estimator that predicts its sigma).
    needs_prior : bool
        The policy reads :attr:`ProtonBlock.expected_wepl_mm` (a first-pass image).
    """

    name: str
    description: str
    weights: Callable[[ProtonBlock], np.ndarray]
    n_sigma: float
    needs_variance: bool = False
    needs_prior: bool = False


def cut_weights(block: ProtonBlock, n_sigma: float) -> np.ndarray:
    """(m,) float64 1.0 where :func:`~ppnn.imaging.binning.robust_keep` keeps a proton at ``n_sigma``, else 0.0."""
    return robust_keep(block.bin_index, block.cuts, block.n_bins, n_sigma).astype(np.float64)


def wepl_bin_variance_mm2(block: ProtonBlock, keep: np.ndarray) -> np.ndarray:
    """(n_bins,) variance of the WEPL of the kept protons in each detector bin, mm^2.

    The unbiased sample variance ``sum (w - mean)^2 / (n - 1)`` over the protons of the bin
    that ``keep`` (m,) bool keeps (two passes: the bin's mean first).  A bin with fewer than two
    kept protons or a zero variance takes the median of the other bins' variances; NaN
    everywhere when no bin has one.
    """
    idx = block.bin_index[keep]
    w = np.asarray(block.wepl_mm, dtype=np.float64)[keep]
    n = np.bincount(idx, minlength=block.n_bins).astype(np.float64)
    s1 = np.bincount(idx, weights=w, minlength=block.n_bins)
    mean = s1 / np.maximum(n, 1.0)
    ss = np.bincount(idx, weights=(w - mean[idx]) ** 2, minlength=block.n_bins)
    var = np.full(block.n_bins, np.nan)
    ok = n > 1
    var[ok] = ss[ok] / (n[ok] - 1.0)
    good = np.isfinite(var) & (var > 0)
    var[~good] = np.median(var[good]) if good.any() else np.nan
    return var


def _inverse_variance(block: ProtonBlock) -> np.ndarray:
    """3-sigma keep mask times 1 / (its bin's WEPL variance, mm^2); all kept at weight 1 without any variance."""
    keep = robust_keep(block.bin_index, block.cuts, block.n_bins, 3.0)
    var = wepl_bin_variance_mm2(block, keep)
    if not np.isfinite(var).any():
        return keep.astype(np.float64)
    return np.where(keep, 1.0 / var[block.bin_index], 0.0)


def _oracle(block: ProtonBlock) -> np.ndarray:
    """1.0 for the protons without a nuclear interaction (the Monte Carlo's flag), 0.0 for the others."""
    if block.nuclear is None:
        raise PPNNError("policy oracle needs the Monte Carlo's nuclear-interaction flag (simulated protons only)")
    return np.where(np.asarray(block.nuclear, dtype=bool), 0.0, 1.0)


def _variance(block: ProtonBlock, name: str) -> np.ndarray:
    if block.variance_mm2 is None:
        raise PPNNError(f"policy {name} needs each proton's predicted path variance (method ppnn-plus)")
    return np.maximum(np.asarray(block.variance_mm2, dtype=np.float64), 1e-12)


def _path_variance(block: ProtonBlock) -> np.ndarray:
    """3-sigma keep mask times 1 / (predicted path variance), normalised to mean 1 over the kept protons."""
    var = _variance(block, "path-variance")
    keep = robust_keep(block.bin_index, block.cuts, block.n_bins, 3.0)
    w = np.where(keep, 1.0 / var, 0.0)
    return w / w[keep].mean() if keep.any() else w


def _learned_filter(fraction: float) -> Callable[[ProtonBlock], np.ndarray]:
    def weights(block: ProtonBlock) -> np.ndarray:
        var = _variance(block, "learned-filter")
        keep = robust_keep(block.bin_index, block.cuts[:1], block.n_bins, 3.0)  # the WEPL's cut alone
        out = np.zeros(var.shape[0])
        idx = np.flatnonzero(keep)
        n = int(round(fraction * idx.size))
        out[idx[np.argsort(var[idx], kind="stable")[:n]]] = 1.0
        return out

    return weights


def _prior_likelihood(block: ProtonBlock) -> np.ndarray:
    """Robust 3-sigma per-bin cuts on the WEPL residual against the prior and on the angle changes."""
    if block.expected_wepl_mm is None:
        raise PPNNError("policy prior-likelihood needs a first-pass image (the expected WEPL of each proton)")
    resid = np.asarray(block.wepl_mm, dtype=np.float64) - np.asarray(block.expected_wepl_mm, dtype=np.float64)
    return robust_keep(block.bin_index, [resid, *block.cuts[1:]], block.n_bins, 3.0).astype(np.float64)


def _filter_entry(f: float) -> PolicyInfo:
    name = "learned-filter" if f == LEARNED_FILTER_FRACTION else f"learned-filter-{f:g}"
    return PolicyInfo(name, f"PPNN+'s learned filter: 3-sigma WEPL cut, then the {100 * f:.1f} % of smallest "
                            "predicted path variance (needs ppnn-plus)", _learned_filter(f), 3.0, True)


def _sigma_entry(k: float) -> PolicyInfo:
    return PolicyInfo(f"sigma-{k:g}", f"robust per-bin {k:g}-sigma cuts on WEPL and exit-angle changes (weights 0/1)",
                      lambda block: cut_weights(block, k), float(k))


_ENTRIES: tuple[PolicyInfo, ...] = (
    PolicyInfo("none", "no cut: every exiting proton, weight 1", lambda block: np.ones(block.bin_index.shape[0]), 0.0),
    _sigma_entry(3.0),
    _sigma_entry(2.0),
    _sigma_entry(1.0),
    PolicyInfo("inverse-variance",
               "3-sigma cuts, then weights 1 / var(WEPL) of the proton's detector bin (inverse-variance mean)",
               _inverse_variance, 3.0),
    PolicyInfo("oracle", "Monte Carlo truth: every proton without a nuclear interaction (simulations only)",
               _oracle, 0.0),
    PolicyInfo("path-variance", "3-sigma cuts, then weights 1 / the path's predicted lateral variance (needs "
                                "ppnn-plus)", _path_variance, 3.0, True),
    _filter_entry(LEARNED_FILTER_FRACTION),
    PolicyInfo("prior-likelihood", "robust 3-sigma cuts on WEPL minus the WEPL a first-pass image expects along the "
                                   "path, and on the angle changes", _prior_likelihood, 3.0, needs_prior=True),
)

#: name -> entry, in the order of help texts
POLICIES: dict[str, PolicyInfo] = {p.name: p for p in _ENTRIES}


def policy_info(name: str) -> PolicyInfo:
    """The registry entry of ``name``; ``sigma-K`` with any K > 0 is a cut at K sigmas.

    Raises :class:`~ppnn.core.errors.PPNNError` (one line naming the known policies) for an unknown name.
    """
    if name in POLICIES:
        return POLICIES[name]
    if isinstance(name, str) and name.startswith("learned-filter-"):
        try:
            f = float(name[len("learned-filter-"):])
        except ValueError:
            f = float("nan")
        if math.isfinite(f) and 0 < f <= 1:
            return _filter_entry(f)
    if isinstance(name, str) and name.startswith("sigma-"):
        try:
            k = float(name[len("sigma-"):])
        except ValueError:
            k = float("nan")
        if math.isfinite(k) and k > 0:
            return _sigma_entry(k)
    raise PPNNError(f"unknown policy {name!r}; known: {', '.join(POLICIES)} (or sigma-K, K > 0; learned-filter-F, "
                    "0 < F <= 1)")


def policy_for_sigma(n_sigma: float) -> str:
    """The policy of a plain cut width: 0 -> ``none``, K > 0 -> ``sigma-K`` (3 -> ``sigma-3``)."""
    return "none" if float(n_sigma) == 0 else f"sigma-{float(n_sigma):g}"


def proton_weights(name: str, block: ProtonBlock) -> np.ndarray:
    """(m,) float64 non-negative weights of policy ``name`` for ``block`` (see :func:`policy_info`)."""
    wt = np.asarray(policy_info(name).weights(block), dtype=np.float64)
    if wt.shape != block.bin_index.shape or not np.all(wt >= 0):
        raise PPNNError(f"policy {name}: weights must be (m,) and >= 0")
    return wt
