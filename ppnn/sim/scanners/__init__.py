"""Shipped scanner descriptions (TOML, read by :func:`ppnn.sim.scanner.load_scanner`)."""
