"""Validation of the simulator against published and computed reference values.

:func:`run_validation` simulates the study's set-ups and compares each figure
with its reference (``ppnn/physics/data/REFERENCE.md``; NIST PSTAR; Gottschalk
2010; Schulte et al. 2008; ICRU 63) within a stated tolerance.  It backs
``python -m ppnn validate-physics`` and ``docs/validation.md``.

Widths are core-Gaussian sigmas (:func:`ppnn.core.gaussian.fit_core_gaussian`, iterated
+-2.5 sigma truncated fit), so that the single-scattering and nuclear tails do
not enter them; tail fractions are counted beyond 3 core sigmas.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ppnn.core.gaussian import fit_core_gaussian
from ppnn.io.atomic import write_text_atomic
from ppnn.physics.materials import get_material
from ppnn.sim.phantom import Phantom, slab_phantom, water_phantom
from ppnn.physics.stopping import csda_energy_after_MeV, csda_range_mm, load_pstar_water
from ppnn.sim.transport import SimulationConfig, build_kernel_tables, run_chunk

__all__ = ["Check", "run_validation", "format_table", "to_markdown", "write_markdown", "checks_to_json", "run_sample"]


@dataclass(frozen=True)
class Check:
    """One validated quantity: simulated value vs reference with tolerance."""

    group: str
    quantity: str
    unit: str
    simulated: float
    reference: str  # shown as text (a value or a band)
    tolerance: str
    passed: bool
    source: str

    def __post_init__(self) -> None:
        object.__setattr__(self, "simulated", float(self.simulated))
        object.__setattr__(self, "passed", bool(self.passed))

    def to_json_dict(self) -> dict:
        return asdict(self)


def run_sample(config: SimulationConfig) -> dict[str, np.ndarray]:
    """All primaries of ``config`` (kept or not), concatenated over chunks: kernel output fields + ``alive``."""
    tables = build_kernel_tables(config)
    parts: list[dict[str, np.ndarray]] = []
    done = 0
    while done < config.n_protons:
        n = min(config.chunk_size, config.n_protons - done)
        out = run_chunk(config, tables, done, n)
        parts.append({k: out[k][:, -1] if out[k].ndim == 2 else out[k] for k in out if k not in ("inv_b2p2_sum",)})
        done += n
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def _rel(sim: float, ref: float, tol: float) -> bool:
    return abs(sim / ref - 1.0) <= tol


def _pstar_range_mm(e_MeV: float) -> float:
    d = load_pstar_water()
    return float(np.exp(np.interp(np.log(e_MeV), np.log(d[:, 0]), np.log(d[:, 2])))) * 10.0


def _tail_fraction(values: np.ndarray) -> tuple[float, float]:
    fit = fit_core_gaussian(values)
    return float(np.mean(np.abs(values - fit.mu) > 3.0 * fit.sigma)), float(fit.sigma)


def _csda_exit_energy(phantom: Phantom, e_MeV: float) -> float:
    e = e_MeV
    for s in phantom.slabs:
        e = float(csda_energy_after_MeV(e, s.thickness_mm, get_material(s.material)))
    return e


def run_validation(
    n_protons: int = 100_000,
    *,
    seed: int = 20260,
    progress: Callable[[str], None] | None = None,
) -> list[Check]:
    """Simulate and compare; returns the checks (see module docstring)."""
    say = progress or (lambda _msg: None)
    checks: list[Check] = []
    pstar = "NIST PSTAR (liquid water, I = 75 eV)"
    water75 = get_material("G4_WATER").with_I(75.0)
    for e in (100.0, 200.0, 230.0):
        sim = float(csda_range_mm(e, water75))
        ref = _pstar_range_mm(e)
        checks.append(Check("CSDA range, water I = 75 eV", f"R_CSDA({e:g} MeV)", "mm", sim, f"{ref:.2f}",
                            "0.5 %", _rel(sim, ref, 0.005), pstar + (" (log-log interpolated)" if e == 230 else "")))

    # --- EM, 200 MeV, 200 mm water (G4_WATER, I = 78 eV)
    say("EM 200 MeV / 200 mm water")
    em = run_sample(SimulationConfig(water_phantom(200.0), 200.0, "em", n_protons, seed))
    k = em["alive"]
    g = "EM, 200 MeV, 200 mm G4_WATER (I = 78 eV)"
    e_out = em["energy_out_MeV"][k].astype(np.float64)
    e_ref = _csda_exit_energy(water_phantom(200.0), 200.0)
    checks.append(Check(g, "mean exit energy", "MeV", float(e_out.mean()), "87.3", "0.5 MeV",
                        abs(e_out.mean() - 87.3) <= 0.5, "CSDA with I = 78 eV (REFERENCE.md 1; ours: %.2f)" % e_ref))
    checks.append(Check(g, "exit-energy spread (std)", "MeV", float(e_out.std()), "2.1", "10 %",
                        _rel(float(e_out.std()), 2.1, 0.10), "Bohr + thick-absorber propagation (REFERENCE.md 1)"))
    th = np.concatenate([em["theta_out_rad"][k], em["phi_out_rad"][k]]).astype(np.float64)
    xs = np.concatenate([em["x_mm"][k], em["y_mm"][k]]).astype(np.float64)
    em_tail_th, sig_th = _tail_fraction(th)
    em_tail_x, sig_x = _tail_fraction(xs)
    checks.append(Check(g, "projected exit-angle sigma (core fit)", "mrad", sig_th * 1e3, "38.3-38.5", "3 %",
                        38.3 * 0.97 <= sig_th * 1e3 <= 38.5 * 1.03, "Gottschalk 2010 T_dM; Schulte 2008 eq. 8"))
    checks.append(Check(g, "exit lateral sigma (core fit)", "mm", sig_x, "3.51-3.60", "3 %",
                        3.51 * 0.97 <= sig_x <= 3.60 * 1.03, "Gottschalk 2010 T_dM; Schulte 2008; RTK PCT MC 3.56"))
    corr = float(0.5 * (np.corrcoef(em["x_mm"][k], em["theta_out_rad"][k])[0, 1]
                        + np.corrcoef(em["y_mm"][k], em["phi_out_rad"][k])[0, 1]))  # fmt: skip
    checks.append(Check(g, "x-theta correlation at exit", "", corr, "0.80", "0.03", abs(corr - 0.80) <= 0.03,
                        "Fermi-Eyges moments with T_dM (REFERENCE.md 3)"))

    # --- full, 200 MeV, 200 mm water
    say("full 200 MeV / 200 mm water")
    fu = run_sample(SimulationConfig(water_phantom(200.0), 200.0, "full", n_protons, seed + 1))
    k = fu["alive"]
    g = "full, 200 MeV, 200 mm G4_WATER"
    f_nonel = float(np.mean(fu["nuclear"] == 2))
    checks.append(Check(g, "primaries with a non-elastic event", "%", 100 * f_nonel, "17.9", "10 %",
                        _rel(f_nonel, 0.179, 0.10), "ICRU 63 p+O sigma over the CSDA path (REFERENCE.md 6)"))
    f_exit = float(k.mean())
    checks.append(Check(g, "primaries reaching the exit", "%", 100 * f_exit, "79-88 (plausibility)", "band",
                        0.79 <= f_exit <= 0.88,
                        "1 - 17.9 % non-elastic + leading secondaries that exit (no published value)"))
    thf = np.concatenate([fu["theta_out_rad"][k], fu["phi_out_rad"][k]]).astype(np.float64)
    xf = np.concatenate([fu["x_mm"][k], fu["y_mm"][k]]).astype(np.float64)
    fu_tail_th, _ = _tail_fraction(thf)
    fu_tail_x, _ = _tail_fraction(xf)
    checks.append(Check(g, "exit-angle fraction beyond 3 core sigma: full / EM", "ratio",
                        fu_tail_th / max(em_tail_th, 1e-12), ">= 5", "", fu_tail_th >= 5 * em_tail_th,
                        f"heavy tails (full {100*fu_tail_th:.2f} %, EM {100*em_tail_th:.2f} %)"))
    checks.append(Check(g, "displacement fraction beyond 3 core sigma: full / EM", "ratio",
                        fu_tail_x / max(em_tail_x, 1e-12), ">= 5", "", fu_tail_x >= 5 * em_tail_x,
                        f"heavy tails (full {100*fu_tail_x:.2f} %, EM {100*em_tail_x:.2f} %)"))

    # --- slab phantom, 230 MeV, full
    say("full 230 MeV slab phantom")
    ph = slab_phantom()
    sl = run_sample(SimulationConfig(ph, 230.0, "full", n_protons, seed + 2))
    k = sl["alive"]
    g = "full, 230 MeV, slab phantom (2 W, 7 Skull, 2 ICRU49 bone, 7 Skull, 2 W cm)"
    f_exit = float(k.mean())
    checks.append(Check(g, "primaries reaching the exit", "%", 100 * f_exit, "70-85 (plausibility)", "band",
                        0.70 <= f_exit <= 0.85, "ICRU 63 removal over 20 cm of bone-like material (no published value)"))
    e_ref = _csda_exit_energy(ph, 230.0)
    e_mean = float(np.mean(sl["energy_out_MeV"][k & (sl["nuclear"] == 0)]))
    checks.append(Check(g, "mean exit energy (no nuclear event)", "MeV", e_mean, f"{e_ref:.1f}", "1 MeV",
                        abs(e_mean - e_ref) <= 1.0,
                        "CSDA along z through the slabs (Bethe, each material's I; ignores scattering detours)"))
    e_all = float(np.mean(sl["energy_out_MeV"][k]))
    checks.append(Check(g, "mean exit energy (all exiting)", "MeV", e_all, f"<= {e_ref:.1f}", "", e_all <= e_ref,
                        "nuclear events only remove energy"))
    return checks


def format_table(checks: Sequence[Check]) -> str:
    """Plain-text side-by-side table (one line per check)."""
    rows = [("group / quantity", "simulated", "reference", "tolerance", "result")]
    for c in checks:
        unit = f" {c.unit}" if c.unit else ""
        rows.append((f"{c.group}: {c.quantity}", f"{c.simulated:.4g}{unit}", c.reference + unit, c.tolerance,
                     "PASS" if c.passed else "FAIL"))
    w = [max(len(r[i]) for r in rows) for i in range(5)]
    return "\n".join("  ".join(r[i].ljust(w[i]) for i in range(5)).rstrip() for r in rows)


def to_markdown(checks: Sequence[Check], *, n_protons: int, seed: int, seconds: float) -> str:
    """Markdown report (the body of ``docs/validation.md``)."""
    lines = [
        "# Physics validation of the simulator",
        "",
        "Measured by `python -m ppnn validate-physics --protons %d --write-docs docs/validation.md`" % n_protons,
        f"(seed {seed}, {n_protons} primaries per run, {seconds:.0f} s on the 2-core machine).",
        "Reference values and their sources: `ppnn/physics/data/REFERENCE.md` (NIST PSTAR; Gottschalk 2010,",
        "arXiv:0908.1413; Schulte et al. 2008, Med. Phys. 35, 4849; ICRU Report 63).",
        "Widths are core-Gaussian sigmas (iterated +-2.5 sigma truncated fit, `ppnn.core.gaussian.fit_core_gaussian`),",
        "x and y pooled; tail fractions count |v - mu| > 3 sigma. G4_WATER uses I = 78 eV (ICRU 90),",
        "the PSTAR comparison I = 75 eV (PSTAR's value).",
        "",
    ]
    group = None
    for c in checks:
        if c.group != group:
            group = c.group
            lines += ["", f"## {group}", "", "| quantity | simulated | reference | tolerance | result | source |",
                      "|---|---|---|---|---|---|"]  # fmt: skip
        unit = f" {c.unit}" if c.unit else ""
        lines.append(f"| {c.quantity} | {c.simulated:.4g}{unit} | {c.reference}{unit} | {c.tolerance} | "
                     f"{'PASS' if c.passed else 'FAIL'} | {c.source} |")
    return "\n".join(lines) + "\n"


def write_markdown(path: str | Path, checks: Sequence[Check], **kw) -> Path:
    """Write :func:`to_markdown` atomically to ``path``."""
    return write_text_atomic(path, to_markdown(checks, **kw))


def checks_to_json(checks: Sequence[Check], **info) -> str:
    """JSON text of the checks plus ``info`` (n_protons, seed, seconds)."""
    return json.dumps({**info, "all_passed": all(c.passed for c in checks),
                       "checks": [c.to_json_dict() for c in checks]}, indent=2)  # fmt: skip


