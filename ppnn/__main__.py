"""``python -m ppnn``: the command line."""

from ppnn.cli.main import main

if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
