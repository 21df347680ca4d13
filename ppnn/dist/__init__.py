"""Distributed scans on Dask (dask.distributed): simulate, reconstruct, bin, reduce, image."""

__all__: list[str] = []
