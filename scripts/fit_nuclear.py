#!/usr/bin/env python
"""Derive the nuclear-model parameters of ppnn from the ICRU Report 63 p + 16O tables.

Developer tool, not run by the tests. It reads the ICRU 63 evaluated tables for protons
on 16O as distributed with MCsquare (``O_inel.dat``, ``O_el.dat``; their folder is
required: ``--data DIR`` or the environment variable ``PPNN_ICRU63_DIR``) and writes
``ppnn/physics/nuclear_params.py``: numbers only, so that a fresh clone works without the
tables (which must not be committed).

Usage::

    python scripts/fit_nuclear.py --data DIR [--out ppnn/physics/nuclear_params.py]
    PPNN_ICRU63_DIR=DIR python scripts/fit_nuclear.py

What is derived (see docs/nuclear.md):

* non-elastic cross section and proton multiplicity per incident energy (copied
  numbers), energy moments of the secondary-proton spectrum;
* leading-proton model: the distribution of the most energetic secondary proton of a
  non-elastic event, from the proton energy spectrum (``Int.`` column, b/MeV) and the
  double-differential spectra (b/MeV/sr) by the following construction, deterministic
  (no random numbers):

  - a proton above half the incident energy ("fast") occurs at most once per event
    (energy conservation), with probability ``P_f = int_{T/2}^{T} s(E) dE / sigma``;
  - the other ("slow", E < T/2) protons are independent with Poisson multiplicity of mean
    ``M_s = M - P_f`` (``M`` the ICRU multiplicity; the part of ``M`` missing from the
    tabulated spectrum, protons below the first energy row, goes to the lowest row);
  - the leading proton is the fast one if present, else the most energetic slow one:
    for eps = T'/T < 1/2 its density is
    ``(1 - P_f) g_s(eps) exp(-(M_s - G_s(eps)))``, above 1/2 it is ``g_f(eps)``;
  - its polar angle, given its energy, follows the angular shape of the DDX at that
    secondary energy (lab frame); tabulated as inverse CDFs in bins of eps;

* elastic: the cross section above 5 degrees and inverse CDFs of the centre-of-mass
  angle, for the full ICRU elastic (nuclear + Coulomb) and for the nuclear part alone
  (point-charge Rutherford subtracted, since the multiple-scattering model already
  contains Coulomb scattering on nuclei).
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np

from ppnn.core.constants import HBARC_MeV_fm, INVERSE_FINE_STRUCTURE, OXYGEN16_NUCLEUS_MASS_MeV, PROTON_MASS_MeV
from ppnn.io.atomic import write_text_atomic

#: environment variable naming the folder of the ICRU 63 tables (they are never committed)
DATA_ENV = "PPNN_ICRU63_DIR"
#: the generated module (in the checkout: this script is a developer tool, not part of the package)
DEFAULT_OUT = Path(__file__).resolve().parents[1] / "ppnn" / "physics" / "nuclear_params.py"

# Angles (degrees) of the DDX columns in O_inel.dat (header of each block).
DDX_ANGLES_DEG = np.array([0, 10, 20, 30, 40, 50, 60, 70, 90, 110, 130, 150, 180], float)

EPS_EDGES = np.array([0.0, 0.1, 0.25, 0.5, 0.75, 0.9, 1.0])  # J = 6 bins of T'/T


def quantile_levels(n_lin: int, n_tail: int) -> np.ndarray:
    """Probability levels of the stored inverse CDFs: uniform on [0, 0.9), then
    log-spaced towards 1 (1 - 0.1 ... 1 - 1e-4, then 1) so that tails are resolved
    with few numbers; ppnn.physics.nuclear resamples them to uniform levels."""
    lin = np.linspace(0.0, 0.9, n_lin, endpoint=False)
    tail = 1.0 - 0.1 * np.logspace(0.0, -3.0, n_tail)
    return np.concatenate([lin, tail, [1.0]])


U_EPS = quantile_levels(48, 15)  # levels of LEAD_EPS_ICDF
U_THETA = quantile_levels(24, 11)  # levels of LEAD_THETA_ICDF_RAD
U_EL = quantile_levels(40, 15)  # levels of the elastic angle ICDFs
EL_THETA_MIN_DEG = 5.0  # ICRU 63 elastic angular distributions start at 5 degrees

ALPHA_HBARC_MEV_FM = 1.0 / INVERSE_FINE_STRUCTURE * HBARC_MeV_fm  # e^2/(4 pi eps0) = 1.44 MeV fm
Z_OXYGEN = 8


def parse_inel(path: Path) -> list[dict]:
    """Parse O_inel.dat into one dict per incident energy."""
    blocks: list[dict] = []
    lines = path.read_text().splitlines()
    i = 0
    cur: dict = {}
    while i < len(lines):
        s = lines[i].split()
        if not s:
            i += 1
            continue
        if s[0] == "Energy":
            cur = {"T": float(s[1]), "part": {}}
            blocks.append(cur)
        elif s[0] == "Cross_section":
            cur["sigma_b"] = float(s[1])
        elif s[0] == "Multiplicity":
            cur["part"].setdefault(s[1], {})["mult"] = float(s[2])
        elif s[0] == "Differential_cross_section":
            name, n = s[1], int(s[2])
            rows = np.array([[float(x) for x in lines[i + 2 + k].split()] for k in range(n)])
            if rows.shape[1] != 2 + DDX_ANGLES_DEG.size:
                raise ValueError(f"{path}: unexpected DDX row width {rows.shape[1]}")
            d = cur["part"][name]
            d["E"], d["int"], d["ddx"] = rows[:, 0], rows[:, 1], rows[:, 2:]
            i += 2 + n
            continue
        elif s[0] == "Energy_fraction_recoils":
            cur["recoil"] = float(s[1])
        i += 1
    return blocks


def parse_el(path: Path) -> list[tuple[float, float, np.ndarray, np.ndarray]]:
    """Parse O_el.dat: (T_MeV, sigma_b, theta_deg, dsigma_dOmega_b_sr) per energy."""
    out = []
    lines = path.read_text().splitlines()
    i = 0
    T = sig = np.nan
    while i < len(lines):
        s = lines[i].split()
        if s and s[0] == "Energy":
            T = float(s[1])
        elif s and s[0] == "Cross_section":
            sig = float(s[1])
        elif s and s[0] == "Differential_cross_section":
            rows = []
            i += 1
            while i < len(lines) and lines[i].split():
                rows.append([float(x) for x in lines[i].split()])
                i += 1
            a = np.array(rows)
            out.append((T, sig, a[:, 0], a[:, 1]))
            continue
        i += 1
    return out


def _icdf(x: np.ndarray, pdf: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Inverse CDF at levels u of a piecewise-linear pdf on grid x."""
    cdf = np.concatenate([[0.0], np.cumsum(0.5 * (pdf[1:] + pdf[:-1]) * np.diff(x))])
    if cdf[-1] <= 0:
        raise ValueError("empty distribution")
    cdf /= cdf[-1]
    # Strictly increasing support: drop flat parts so that interp is well defined.
    keep = np.concatenate([[True], np.diff(cdf) > 0])
    xs, cs = x[keep], cdf[keep]
    # Start at the first point where the pdf is non-zero.
    q = np.interp(u, cs, xs)
    first = np.argmax(pdf > 0)
    q[0] = max(q[0], x[max(first - 1, 0)])
    return np.maximum.accumulate(q)


def leading_proton_model(block: dict, n_eps: int = 801, n_theta: int = 721) -> dict:
    """Leading-proton distribution of one incident energy (see module docstring)."""
    T = block["T"]
    sigma = block["sigma_b"]
    p = block["part"]["proton"]
    E, spec, ddx = p["E"], p["int"], p["ddx"]
    mult = p["mult"]
    eps_rows = E / T
    eps = np.linspace(0.0, 1.0, n_eps)
    # Per-event single-proton density in eps (1/unit eps).
    g = np.interp(eps, eps_rows, spec) * T / sigma
    tab_mult = np.trapezoid(g, eps)
    deficit = max(mult - tab_mult, 0.0)
    # Energy moments of the tabulated spectrum (REFERENCE.md checks these).
    energy_fraction = float(np.trapezoid(g * eps, eps))
    fast = eps >= 0.5
    g_f = np.where(fast, g, 0.0)
    g_s = np.where(fast, 0.0, g)
    # Deficit spread uniformly below the first non-zero energy row.
    e1 = eps_rows[1]
    low = eps <= e1
    g_s = g_s + np.where(low, deficit / e1, 0.0)
    P_f = float(np.trapezoid(g_f, eps))
    fast_energy_fraction = float(np.trapezoid(g_f * eps, eps))
    if P_f > 1.0:
        raise ValueError(f"T={T}: fast-proton probability {P_f} > 1")
    M_s = float(np.trapezoid(g_s, eps))
    G_s = np.concatenate([[0.0], np.cumsum(0.5 * (g_s[1:] + g_s[:-1]) * np.diff(eps))])
    lead = np.where(fast, g_f, (1.0 - P_f) * g_s * np.exp(-(M_s - G_s)))
    p_prob = P_f + (1.0 - P_f) * (1.0 - np.exp(-M_s))
    norm = float(np.trapezoid(lead, eps))
    mean_eps = float(np.trapezoid(lead * eps, eps) / norm)
    eps_icdf = _icdf(eps, lead, U_EPS)

    # Angular shape at each fine eps: DDX interpolated linearly in E then in theta.
    th = np.deg2rad(np.linspace(0.0, 180.0, n_theta))
    ddx_th = np.array([np.interp(th, np.deg2rad(DDX_ANGLES_DEG), r) for r in ddx])  # (rows, n_th)
    ddx_f = np.array([np.interp(eps, eps_rows, ddx_th[:, j]) for j in range(n_theta)]).T
    shape = ddx_f * np.sin(th)[None, :]
    norms = np.trapezoid(shape, th, axis=1)
    ok = norms > 0
    shape[ok] /= norms[ok, None]
    theta_icdf = np.zeros((EPS_EDGES.size - 1, U_THETA.size))
    filled = np.zeros(EPS_EDGES.size - 1, bool)
    for j in range(EPS_EDGES.size - 1):
        inbin = (eps >= EPS_EDGES[j]) & (eps <= EPS_EDGES[j + 1]) & ok
        w = np.where(inbin, lead, 0.0)
        if w.sum() <= 0:
            w = np.where(inbin, 1.0, 0.0)  # no leading protons here: plain DDX shape
        if w.sum() <= 0:
            continue
        ang = (w[:, None] * shape).sum(axis=0)
        theta_icdf[j] = _icdf(th, ang, U_THETA)
        filled[j] = True
    # Bins without any DDX (above the kinematic end point): copy the nearest filled bin.
    for j in np.flatnonzero(~filled):
        near = np.flatnonzero(filled)
        theta_icdf[j] = theta_icdf[near[np.argmin(np.abs(near - j))]]
    return {
        "p_prob": p_prob,
        "P_f": P_f,
        "M_s": M_s,
        "mult": mult,
        "energy_fraction": energy_fraction,
        "fast_energy_fraction": fast_energy_fraction,
        "mean_eps": mean_eps,
        "eps_icdf": eps_icdf,
        "theta_icdf": theta_icdf,
    }


def rutherford_cm_b_sr(T_MeV: float, theta_cm_rad: np.ndarray) -> np.ndarray:
    """Point-charge Rutherford dsigma/dOmega (b/sr, CM) for p + 16O.

    (Z alpha hbar c / (2 p* beta c))^2 / sin^4(theta/2) with p* the CM momentum and
    beta the lab velocity of the proton (relativistic small-angle form); no screening
    (negligible above 5 degrees), no Mott factor (< 1 % below 30 degrees).
    """
    m, M = PROTON_MASS_MeV, OXYGEN16_NUCLEUS_MASS_MeV
    p_lab = np.sqrt(T_MeV * (T_MeV + 2 * m))
    s = m * m + M * M + 2 * (T_MeV + m) * M
    p_cm = p_lab * M / np.sqrt(s)
    beta = p_lab / (T_MeV + m)
    k_fm = Z_OXYGEN * ALPHA_HBARC_MEV_FM / (2 * p_cm * beta)
    return (k_fm**2 / np.sin(theta_cm_rad / 2) ** 4) * 0.01  # fm^2 -> b


def elastic_model(T: float, sig_b: float, th_deg: np.ndarray, ds: np.ndarray) -> dict:
    """Elastic ICDFs (CM angle above 5 degrees), full and Coulomb-subtracted."""
    fine = np.deg2rad(np.linspace(EL_THETA_MIN_DEG, 180.0, 7001))
    d_full = np.interp(fine, np.deg2rad(th_deg), ds)  # linear in theta (closest to sigma)
    integ = float(np.trapezoid(2 * np.pi * np.sin(fine) * d_full, fine))
    d_nuc = np.maximum(d_full - rutherford_cm_b_sr(T, fine), 0.0)
    integ_nuc = float(np.trapezoid(2 * np.pi * np.sin(fine) * d_nuc, fine))
    return {
        "sigma_b": sig_b,
        "norm": sig_b / integ,  # tabulated sigma / integral of the tabulated shape
        "nuclear_fraction": integ_nuc / integ,
        "icdf_full": _icdf(fine, np.sin(fine) * d_full, U_EL),
        "icdf_nuc": _icdf(fine, np.sin(fine) * d_nuc, U_EL),
    }


def _fmt(a: np.ndarray, digits: int = 5) -> str:
    """Python literal of a (nested) array, compact."""
    a = np.asarray(a)
    if a.ndim == 1:
        vals = [f"{v:.{digits}g}" for v in a]
        lines = [", ".join(vals[i : i + 10]) for i in range(0, len(vals), 10)]
        return "[" + ",\n  ".join(lines) + "]"
    inner = ",\n ".join(_fmt(r, digits) for r in a)
    return "[\n " + inner + "]"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    env_data = os.environ.get(DATA_ENV, "").strip()
    ap.add_argument("--data", type=Path, default=Path(env_data) if env_data else None, required=not env_data,
                    help=f"folder of O_inel.dat and O_el.dat (default: ${DATA_ENV}); not part of the repository")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = ap.parse_args(argv)

    inel = parse_inel(args.data / "O_inel.dat")
    el = parse_el(args.data / "O_el.dat")
    lp = [leading_proton_model(b) for b in inel]
    em = [elastic_model(*e) for e in el]

    T_inel = np.array([b["T"] for b in inel])
    T_el = np.array([e[0] for e in el])
    d = {
        "NONEL_ENERGY_MEV": T_inel,
        "NONEL_SIGMA_MB": np.array([b["sigma_b"] for b in inel]) * 1e3,
        "PROTON_MULTIPLICITY": np.array([x["mult"] for x in lp]),
        "PROTON_ENERGY_FRACTION": np.array([x["energy_fraction"] for x in lp]),
        "FAST_PROTON_PROB": np.array([x["P_f"] for x in lp]),
        "FAST_PROTON_ENERGY_FRACTION": np.array([x["fast_energy_fraction"] for x in lp]),
        "LEAD_P_PROB": np.array([x["p_prob"] for x in lp]),
        "LEAD_MEAN_EPS": np.array([x["mean_eps"] for x in lp]),
        "LEAD_EPS_EDGES": EPS_EDGES,
        "U_LEVELS_EPS": U_EPS,
        "U_LEVELS_THETA": U_THETA,
        "U_LEVELS_EL": U_EL,
        "LEAD_EPS_ICDF": np.array([x["eps_icdf"] for x in lp]),
        "LEAD_THETA_ICDF_RAD": np.array([x["theta_icdf"] for x in lp]),
        "EL_ENERGY_MEV": T_el,
        "EL_SIGMA_MB": np.array([x["sigma_b"] for x in em]) * 1e3,
        "EL_SHAPE_NORM": np.array([x["norm"] for x in em]),
        "EL_NUCLEAR_FRACTION": np.array([x["nuclear_fraction"] for x in em]),
        "EL_THETA_CM_ICDF_RAD": np.array([x["icdf_full"] for x in em]),
        "EL_NUC_THETA_CM_ICDF_RAD": np.array([x["icdf_nuc"] for x in em]),
    }
    doc = {
        "NONEL_ENERGY_MEV": "incident proton kinetic energies of the non-elastic tables (MeV)",
        "NONEL_SIGMA_MB": "p + 16O non-elastic cross section (mb)",
        "PROTON_MULTIPLICITY": "mean number of secondary protons per non-elastic event",
        "PROTON_ENERGY_FRACTION": "mean total kinetic energy of secondary protons / T "
        "(tabulated spectrum, per event)",
        "FAST_PROTON_PROB": "probability of a secondary proton with T' > T/2 per event",
        "FAST_PROTON_ENERGY_FRACTION": "mean energy of protons with T' > T/2 per event / T",
        "LEAD_P_PROB": "probability that an event has at least one secondary proton",
        "LEAD_MEAN_EPS": "mean T'/T of the leading proton, given that there is one",
        "LEAD_EPS_EDGES": "bin edges in T'/T of the conditional angle tables (J+1,)",
        "U_LEVELS_EPS": "probability levels of LEAD_EPS_ICDF",
        "U_LEVELS_THETA": "probability levels of LEAD_THETA_ICDF_RAD",
        "U_LEVELS_EL": "probability levels of the elastic ICDFs",
        "LEAD_EPS_ICDF": "inverse CDF of T'/T of the leading proton at "
        "U_LEVELS_EPS, (n_E, M)",
        "LEAD_THETA_ICDF_RAD": "inverse CDF of the leading proton's lab polar angle (rad) "
        "per T'/T bin, (n_E, J, M)",
        "EL_ENERGY_MEV": "incident energies of the elastic tables (MeV)",
        "EL_SIGMA_MB": "p + 16O elastic cross section above 5 degrees (mb), as tabulated",
        "EL_SHAPE_NORM": "tabulated sigma / integral of the angular distribution "
        "(linear in theta) above 5 degrees",
        "EL_NUCLEAR_FRACTION": "fraction of the elastic cross section above 5 degrees left "
        "after subtracting point-charge Rutherford scattering",
        "EL_THETA_CM_ICDF_RAD": "inverse CDF of the CM angle (rad) above 5 degrees, full "
        "elastic, at U_LEVELS_EL",
        "EL_NUC_THETA_CM_ICDF_RAD": "same, Coulomb (Rutherford) part subtracted",
    }
    out = [
        '"""Nuclear-model parameters derived from ICRU Report 63 (p + 16O).',
        "",
        "GENERATED by scripts/fit_nuclear.py from the ICRU 63 evaluated tables for protons on",
        "16O (ICRU Report 63, 'Nuclear Data for Neutron and Proton Radiotherapy and for",
        "Radiation Protection', 2000), as distributed with MCsquare (UCLouvain, Apache-2.0).",
        "Do not edit by hand; see docs/nuclear.md for the model.",
        '"""',
        "",
        "import numpy as np",
        "",
        "__all__ = [\n" + "".join(f'    "{k}",\n' for k in d) + "]",
        "",
    ]
    for k, v in d.items():
        out.append(f"# {doc[k]}")
        out.append(f"{k} = np.array({_fmt(v)})")
        out.append("")
    text = "\n".join(out)
    write_text_atomic(args.out, text)
    print(f"wrote {args.out} ({len(text) / 1024:.0f} KiB)")
    i200 = int(np.argmin(np.abs(T_inel - 200)))
    print(
        f"200 MeV: mult {d['PROTON_MULTIPLICITY'][i200]:.3f}, proton energy fraction "
        f"{d['PROTON_ENERGY_FRACTION'][i200]:.3f}, P_fast {d['FAST_PROTON_PROB'][i200]:.3f}, "
        f"p_prob {d['LEAD_P_PROB'][i200]:.3f}, lead mean eps {d['LEAD_MEAN_EPS'][i200]:.3f}"
    )
    j200 = int(np.argmin(np.abs(T_el - 200)))
    print(f"elastic 200 MeV: nuclear fraction {d['EL_NUCLEAR_FRACTION'][j200]:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
