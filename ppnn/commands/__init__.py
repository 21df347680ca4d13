"""One module per ``python -m ppnn`` command (see :mod:`ppnn.cli`)."""
