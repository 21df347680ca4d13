"""Sigma cuts on exit energy and projected angle differences, under four definitions.

The study (and common pCT practice, Schulte et al. 2008) removes tracks whose
exit energy, dtheta = theta_out - theta_in or dphi = phi_out - phi_in lies more
than k sigma from the centre of its distribution.  The study does not say how
sigma was obtained nor exactly which variables enter, so a cut has a
:class:`CutDefinition` of two choices:

* ``sigma`` - ``"core"``: mu and sigma of a Gaussian fitted to the *core* of each
  distribution (the multiple-scattering core; the nuclear and single-scattering
  tails do not inflate sigma), or ``"rms"``: mean and standard deviation of the
  whole distribution (tails included).  Both from the project's one Gaussian fit,
  :func:`ppnn.core.gaussian.fit_gaussian`.
* ``variables`` - ``"all"``: a track is kept when its exit energy, dtheta *and*
  dphi are all within k sigma (its x and y projections are kept or cut together);
  ``"study"``: the variables the study names for the projection being evaluated,
  the exit energy and that projection's angle - the x projection is cut on
  (energy, dtheta), the y projection on (energy, dphi), so a track may be kept in
  x and cut in y.

A *sigma score* is ``max_v |v - mu_v| / sigma_v`` over a set of variables; the
``k``-sigma cut keeps exactly the samples with score <= k.  :meth:`SigmaCut.score`
is the score over every fitted variable (a track kept in both projections);
:meth:`SigmaCut.projection_scores` the score of each group of samples the cut
treats alike: one group (the track) for ``"all"``, two (x, y) for ``"study"``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ppnn.core.errors import PPNNError
from ppnn.core.gaussian import SIGMA_DEFINITIONS, GaussianFit, fit_gaussian

__all__ = [
    "CUT_VARIABLES",
    "CUT_SIGMAS",
    "CUT_VARIABLE_SETS",
    "PROJECTION_VARIABLES",
    "CutDefinition",
    "DEFAULT_CUT",
    "ALL_CUT_DEFINITIONS",
    "cut_label",
    "cut_deviations",
    "SigmaCut",
]

#: the three cut variables
CUT_VARIABLES: tuple[str, ...] = ("energy_out_MeV", "dtheta_rad", "dphi_rad")
#: the two sigma definitions (:func:`ppnn.core.gaussian.fit_gaussian`)
CUT_SIGMAS: tuple[str, ...] = SIGMA_DEFINITIONS
#: which variables a cut applies to: the study's (energy and the projection's angle) or all three
CUT_VARIABLE_SETS: tuple[str, ...] = ("study", "all")
#: variables of the cut of each projection, per variable set
PROJECTION_VARIABLES: Mapping[str, Mapping[str, tuple[str, ...]]] = {
    "study": {"x": ("energy_out_MeV", "dtheta_rad"), "y": ("energy_out_MeV", "dphi_rad")},
    "all": {"x": CUT_VARIABLES, "y": CUT_VARIABLES},
}


@dataclass(frozen=True)
class CutDefinition:
    """How sigma is obtained and which variables a sigma cut applies to.

    Attributes
    ----------
    sigma : ``"core"`` (fitted core Gaussian, the default) or ``"rms"`` (standard
        deviation of the whole distribution)
    variables : ``"all"`` (energy, dtheta and dphi for both projections, the
        default) or ``"study"`` (energy and dtheta for x, energy and dphi for y)
    """

    sigma: str = "core"
    variables: str = "all"

    def __post_init__(self) -> None:
        if self.sigma not in CUT_SIGMAS:
            raise PPNNError(f"cut sigma: expected one of {', '.join(CUT_SIGMAS)}, got {self.sigma!r}")
        if self.variables not in CUT_VARIABLE_SETS:
            raise PPNNError(f"cut variables: expected one of {', '.join(CUT_VARIABLE_SETS)}, "
                            f"got {self.variables!r}")

    @property
    def per_projection(self) -> bool:
        """True when the x and y projections of a track are cut separately (``"study"``)."""
        return self.variables == "study"

    @property
    def groups(self) -> tuple[str, ...]:
        """The groups of samples cut alike: ``("track",)`` or ``("x", "y")``."""
        return ("x", "y") if self.per_projection else ("track",)

    @property
    def key(self) -> str:
        """Short name, ``"core/all"``, ``"rms/study"`` (file names, table columns)."""
        return f"{self.sigma}/{self.variables}"

    @property
    def label(self) -> str:
        """Plain-text description, e.g. ``"rms sigma, study variables (E and the projection's angle)"``."""
        what = ("E and the projection's angle" if self.per_projection else "E, dtheta and dphi")
        return f"{self.sigma} sigma, {self.variables} variables ({what})"

    @classmethod
    def from_key(cls, key: str) -> CutDefinition:
        """The definition named ``"sigma/variables"`` (:attr:`key`)."""
        sigma, sep, variables = str(key).partition("/")
        if not sep:
            raise PPNNError(f"cut definition: expected 'sigma/variables' such as 'core/all', got {key!r}")
        return cls(sigma, variables)

    def to_json_dict(self) -> dict[str, str]:
        """``{"sigma", "variables", "key"}``."""
        return {"sigma": self.sigma, "variables": self.variables, "key": self.key}


#: today's cut: core fits, all three variables
DEFAULT_CUT = CutDefinition()
#: the four definitions, the default first
ALL_CUT_DEFINITIONS: tuple[CutDefinition, ...] = (
    CutDefinition("core", "all"), CutDefinition("rms", "all"),
    CutDefinition("core", "study"), CutDefinition("rms", "study"),
)


def cut_label(k: float | None) -> str:
    """``"no cut"`` or ``"2 sigma"`` (plain text, export-safe)."""
    if k is None or k != k:
        return "no cut"
    return f"{float(k):g} sigma"


def cut_deviations(src: Any) -> dict[str, np.ndarray]:
    """The cut variables (N,) float64 of a TrackSet or a dict: ``energy_out_MeV`` (MeV),
    ``dtheta_rad = theta_out - theta_in`` and ``dphi_rad = phi_out - phi_in`` (rad)."""
    get = (lambda k: src[k]) if isinstance(src, Mapping) else (lambda k: getattr(src, k))
    try:
        return {
            "energy_out_MeV": np.asarray(get("energy_out_MeV"), dtype=np.float64),
            "dtheta_rad": np.asarray(get("theta_out_rad"), dtype=np.float64)
            - np.asarray(get("theta_in_rad"), dtype=np.float64),
            "dphi_rad": np.asarray(get("phi_out_rad"), dtype=np.float64)
            - np.asarray(get("phi_in_rad"), dtype=np.float64),
        }
    except (KeyError, AttributeError) as exc:
        raise PPNNError(f"sigma cut: missing field {exc} (need energy_out_MeV and the angles)") from None


def _score(fits: Mapping[str, GaussianFit], variables: tuple[str, ...], deviations: Mapping[str, np.ndarray]
           ) -> np.ndarray:
    """``max_v |v - mu_v| / sigma_v`` (N,) float32 over ``variables``; non-finite -> inf."""
    score = None
    for v in variables:
        f = fits[v]
        s = np.abs(np.asarray(deviations[v], dtype=np.float64) - float(f.mu)) / float(f.sigma)
        s = np.where(np.isfinite(s), s, np.inf)
        score = s if score is None else np.maximum(score, s)
    return score.astype(np.float32)


@dataclass(frozen=True)
class SigmaCut:
    """Gaussian fits of the cut variables and a :class:`CutDefinition`; scores and masks from them.

    Attributes
    ----------
    fits : {variable: GaussianFit}
        One fit per name of :data:`CUT_VARIABLES` (or a subset: a projection's
        score then uses the fitted ones among its variables).
    definition : CutDefinition
        Which variables each projection is cut on (``definition.sigma`` records
        how the fits were made by :meth:`fit`; fits given directly are used as they are).
    """

    fits: dict[str, GaussianFit]
    definition: CutDefinition = field(default=DEFAULT_CUT)

    def __post_init__(self) -> None:
        if not self.fits:
            raise PPNNError("SigmaCut: no fits given")
        unknown = [v for v in self.fits if v not in CUT_VARIABLES]
        if unknown:
            raise PPNNError(f"SigmaCut: unknown variables {unknown}; expected some of {list(CUT_VARIABLES)}")
        if not isinstance(self.definition, CutDefinition):
            raise PPNNError(f"SigmaCut: definition must be a CutDefinition, got {type(self.definition).__name__}")
        for p in ("x", "y"):
            if not self._variables(p):
                raise PPNNError(f"SigmaCut: no fit of any {p} variable {list(PROJECTION_VARIABLES['study'][p])}")

    @classmethod
    def fit(cls, deviations: Mapping[str, np.ndarray], definition: CutDefinition = DEFAULT_CUT) -> SigmaCut:
        """Fit each cut variable (MeV, rad, rad; each (N,)) with ``definition.sigma``
        (:func:`ppnn.core.gaussian.fit_gaussian`)."""
        missing = [v for v in CUT_VARIABLES if v not in deviations]
        if missing:
            raise PPNNError(f"SigmaCut.fit: missing variables {missing}")
        return cls({v: fit_gaussian(deviations[v], sigma=definition.sigma) for v in CUT_VARIABLES}, definition)

    @classmethod
    def fit_tracks(cls, src: Any, definition: CutDefinition = DEFAULT_CUT) -> SigmaCut:
        """Fit from a TrackSet or a dict with ``energy_out_MeV`` and the four angles."""
        return cls.fit(cut_deviations(src), definition)

    def _variables(self, projection: str | None) -> tuple[str, ...]:
        if projection is None:
            return tuple(self.fits)
        if projection not in ("x", "y"):
            raise PPNNError(f"projection must be 'x', 'y' or None, got {projection!r}")
        return tuple(v for v in PROJECTION_VARIABLES[self.definition.variables][projection] if v in self.fits)

    def score(self, deviations: Mapping[str, np.ndarray], projection: str | None = None) -> np.ndarray:
        """Sigma score per track, float32 (N,); a non-finite variable gives inf.

        ``projection=None``: over every fitted variable (the track is kept in both
        projections iff score <= k); ``"x"`` / ``"y"``: over that projection's
        variables under :attr:`definition`.
        """
        return _score(self.fits, self._variables(projection), deviations)

    def projection_scores(self, deviations: Mapping[str, np.ndarray]) -> np.ndarray:
        """Scores of the groups the cut treats alike, float32 (G, N).

        G = 1 (the track: :meth:`score`) for ``variables="all"``; G = 2 (x, y
        projection scores) for ``"study"``.
        """
        if not self.definition.per_projection:
            return self.score(deviations)[None, :]
        return np.stack([self.score(deviations, "x"), self.score(deviations, "y")])

    def mask(self, k: float | None, deviations: Mapping[str, np.ndarray], projection: str | None = None
             ) -> np.ndarray:
        """Bool (N,): the tracks the ``k``-sigma cut keeps (``score <= k``); ``k=None`` keeps all.

        ``projection`` as in :meth:`score` (``None``: kept in both projections).
        """
        if k is None:
            return np.ones(np.asarray(next(iter(deviations.values()))).shape[0], dtype=bool)
        if not k > 0:
            raise PPNNError(f"cut k: expected a positive number of sigmas or None, got {k}")
        return self.score(deviations, projection) <= k

    def to_json_dict(self) -> dict[str, Any]:
        """JSON-able dict of the fits (by variable)."""
        return {k: f.to_json_dict() for k, f in self.fits.items()}
