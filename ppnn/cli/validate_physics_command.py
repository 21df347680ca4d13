"""``python -m ppnn validate-physics``: simulated vs reference physics figures, PASS/FAIL."""

from __future__ import annotations

import argparse

from ppnn.cli import pathcheck

__all__ = ["HELP", "add_arguments", "run"]

HELP = "validate the simulator against PSTAR, Gottschalk/Highland and ICRU 63 reference values"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the command's options."""
    parser.add_argument("--protons", type=int, default=100_000, help="primaries per run (default 100000)")
    parser.add_argument("--seed", type=int, default=20260, help="random seed (default 20260)")
    parser.add_argument("--json", metavar="OUT.json", default=None, help="also write the results as JSON")
    parser.add_argument("--write-docs", metavar="validation.md", default=None,
                        help="also write the Markdown report (e.g. docs/validation.md)")


def run(args: argparse.Namespace) -> int:
    """Run the checks, print the table; returns 0 if all pass, 1 otherwise."""
    import sys
    import time

    from ppnn.core.errors import PhysicsConfigError
    from ppnn.io.atomic import write_text_atomic
    from ppnn.sim.validation import checks_to_json, format_table, run_validation, write_markdown

    for option, value in (("--json", args.json), ("--write-docs", args.write_docs)):
        if value is not None:
            pathcheck.output_file(value, option=option)
    if args.protons < 1000:
        raise PhysicsConfigError(f"--protons must be >= 1000 for meaningful statistics, got {args.protons}")
    t0 = time.perf_counter()
    checks = run_validation(args.protons, seed=args.seed, progress=lambda m: print(f"... {m}", file=sys.stderr))
    dt = time.perf_counter() - t0
    print(format_table(checks))
    n_fail = sum(not c.passed for c in checks)
    print(f"{len(checks) - n_fail}/{len(checks)} passed ({args.protons} protons per run, seed {args.seed}, {dt:.0f} s)")
    info = {"n_protons": args.protons, "seed": args.seed, "seconds": dt}
    if args.json:
        write_text_atomic(args.json, checks_to_json(checks, **info))
    if args.write_docs:
        write_markdown(args.write_docs, checks, **info)
    return 0 if n_fail == 0 else 1
