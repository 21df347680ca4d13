"""Proton imaging: phantoms on voxel grids, WEPL, radiographs and CT slices along estimated paths, figures of merit."""

__all__: list[str] = []
