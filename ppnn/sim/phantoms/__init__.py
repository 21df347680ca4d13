"""Shipped voxel phantoms (TOML, read by :func:`ppnn.sim.voxel_phantom.load_phantom`)."""
