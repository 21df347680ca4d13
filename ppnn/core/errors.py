"""Exceptions with messages meant for a user (the CLI and the app show them as is)."""

__all__ = ["PPNNError", "TrackSetError", "ModelError", "PhysicsConfigError"]


class PPNNError(ValueError):
    """Base class: a user-facing error whose message names the problem."""


class TrackSetError(PPNNError):
    """A track-set file (HDF5 or GATE ROOT) is malformed: the message names the field."""


class ModelError(PPNNError):
    """A model file is invalid, unsafe, or made for another geometry or energy."""


class PhysicsConfigError(PPNNError):
    """A simulation input is invalid (unknown material, non-positive energy, ...)."""
