"""The command line: ``ppnn <command>`` / ``python -m ppnn <command>``, one module per command."""

from ppnn.cli.main import main

__all__ = ["main"]
