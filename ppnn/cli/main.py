"""Command-line entry point: ``python -m ppnn <command> ...``.

Each command lives in its own module ``ppnn.cli.<name>`` that defines

* ``HELP: str`` - one line shown in ``python -m ppnn --help``;
* ``add_arguments(parser: argparse.ArgumentParser) -> None``;
* ``run(args: argparse.Namespace) -> int`` - the exit status.

Commands are imported lazily so that ``--help`` stays fast and a heavy import
(torch, plotly) is paid only by the command that needs it.  User errors are
raised as :class:`ppnn.core.errors.PPNNError` (or ``ValueError``) and printed as one
line on stderr with exit status 2, never as a traceback.  Paths are checked at the
top of each command by :mod:`ppnn.cli.pathcheck`; an ``OSError`` (h5py errors included)
that still escapes is the last resort, printed the same way with its text flattened.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from ppnn import __version__
from ppnn.core.errors import PPNNError

__all__ = ["COMMANDS", "build_parser", "main"]

#: command name -> module implementing it
COMMANDS: dict[str, str] = {
    "simulate": "ppnn.cli.simulate_command",
    "validate-physics": "ppnn.cli.validate_physics_command",
    "import-gate": "ppnn.cli.import_gate_command",
    "summary": "ppnn.cli.summary_command",
    "calibrate-mlp": "ppnn.cli.calibrate_mlp_command",
    "train": "ppnn.cli.train_command",
    "train-segment": "ppnn.cli.train_segment_command",
    "reconstruct": "ppnn.cli.reconstruct_command",
    "evaluate": "ppnn.cli.evaluate_command",
    "report": "ppnn.cli.report_command",
    "bench": "ppnn.cli.bench_command",
    "radiograph": "ppnn.cli.radiograph_command", "ct": "ppnn.cli.ct_command",
    "dose": "ppnn.cli.dose_command",
    "scan": "ppnn.cli.scan_command",
    "export-pct": "ppnn.cli.export_pct_command",
    "import-pct": "ppnn.cli.import_pct_command",
}


def _load(name: str):
    """The module of command ``name``, imported now: only the command being run (or all of them
    for ``--help``) pays its libraries (torch 4-5 s, pandas 1 s, numba 1 s; python -X importtime)."""
    return importlib.import_module(COMMANDS[name])


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """Build the argument parser; only ``command``'s module is imported."""
    parser = argparse.ArgumentParser(
        prog="python -m ppnn",
        description="PPNN Studio: proton path reconstruction for pCT (units: mm, MeV, rad).",
    )
    parser.add_argument("--version", action="version", version=f"ppnn {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        if command is not None and name != command:
            sub.add_parser(name)
            continue
        mod = _load(name)
        p = sub.add_parser(name, help=mod.HELP.replace("%", "%%"), description=mod.HELP)
        mod.add_arguments(p)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    command = next((a for a in argv if not a.startswith("-")), None)
    if command not in COMMANDS:
        command = None
    parser = build_parser(command)
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    mod = _load(args.command)
    try:
        return int(mod.run(args) or 0)
    except (PPNNError, ValueError, OSError) as exc:  # h5py errors are OSError subclasses
        print(f"ppnn {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return 2


def _one_line(exc: BaseException) -> str:
    """Last-resort message of an error a command did not check for: one line, multi-line text flattened."""
    if isinstance(exc, OSError) and exc.filename is not None and exc.strerror:
        text = f"{exc.filename}: {exc.strerror}"
        if exc.filename2 is not None:
            text += f" ({exc.filename2})"
    else:
        text = str(exc) or type(exc).__name__
    return " ".join(text.split())
