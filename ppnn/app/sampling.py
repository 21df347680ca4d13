"""Subsampling of what is sent to the browser: :func:`ppnn.analysis.sampling.subsample_indices`."""

from __future__ import annotations

from ppnn.analysis.sampling import subsample_indices

__all__ = ["subsample_indices"]
