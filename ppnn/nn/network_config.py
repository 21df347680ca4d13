"""The architecture of a PPNN (:class:`PPNNConfig`) and its tensors' names and shapes, without torch.

The torch module is :class:`ppnn.nn.network.PPNN`; this module holds what the
model loader (:func:`ppnn.nn.modelio.load_model`) and the torch-free inference
(:mod:`ppnn.nn.pwl`: the piecewise-affine and fused numba evaluations) need to read
and check a saved model without importing torch.
"""

from __future__ import annotations

from dataclasses import dataclass

from ppnn.core.errors import ModelError

__all__ = ["SEGMENT_ARCH_TYPE", "FEATURES", "PPNNConfig", "tensor_shapes"]

#: ``meta.json`` ``architecture.type`` of a segment model (:mod:`ppnn.nn.segment_net`); here, torch-free,
#: so that the model choice can tell one without importing torch
SEGMENT_ARCH_TYPE = "ppnn-plus-segment"

#: input features the network may be built with; the study's are ("dx", "dtheta")
FEATURES: tuple[str, ...] = ("dx", "dtheta", "theta_in", "theta_out")


@dataclass(frozen=True)
class PPNNConfig:
    """Architecture of a PPNN.

    Parameters
    ----------
    features : tuple of str
        Input features, in order, from :data:`FEATURES`. The study: ``("dx", "dtheta")``
        with dx in mm and dtheta in rad.
    hidden : tuple of int
        Widths of the hidden dense layers (each followed by a ReLU). The study: 24, 48, 96.
    n_outputs : int
        Interior planes predicted, P - 2 (the study: 201 planes at 1 mm -> 199).
    linear_baseline : bool
        False (the study): the network output, de-normalised, is the offset.
        True (this project's option): a fixed linear map of the normalised inputs,
        fitted by least squares on the training split and stored with the
        normalisation (tensor ``out_linear`` (n_inputs, n_outputs), mm), is added to
        the de-normalised output, so the dense layers (unchanged: 24, 48, 96, 199)
        learn only the non-linear remainder.  Near the exit plane the offset is an
        almost exact linear function of (dx, dtheta); the study's form leaves a
        ~0.03 mm floor there (documented in docs/ppnn.md).
    """

    features: tuple[str, ...] = ("dx", "dtheta")
    hidden: tuple[int, ...] = (24, 48, 96)
    n_outputs: int = 199
    linear_baseline: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "features", tuple(self.features))
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        if not self.features:
            raise ModelError("PPNNConfig.features: at least one input feature is needed")
        unknown = [f for f in self.features if f not in FEATURES]
        if unknown:
            raise ModelError(
                f"PPNNConfig.features: unknown feature(s) {unknown}; expected some of {list(FEATURES)}"
            )
        if len(set(self.features)) != len(self.features):
            raise ModelError(f"PPNNConfig.features: duplicated feature in {list(self.features)}")
        if any(h < 1 for h in self.hidden):
            raise ModelError(f"PPNNConfig.hidden: widths must be >= 1, got {list(self.hidden)}")
        if int(self.n_outputs) < 1:
            raise ModelError(f"PPNNConfig.n_outputs: must be >= 1, got {self.n_outputs}")

    @property
    def n_inputs(self) -> int:
        """Number of input features."""
        return len(self.features)

    def to_json_dict(self) -> dict:
        """JSON-able description (stored in ``meta.json`` under ``architecture``)."""
        return {
            "type": "dense-relu",
            "features": list(self.features),
            "hidden": list(self.hidden),
            "n_outputs": int(self.n_outputs),
            "activation": "relu after every hidden layer, none after the output layer",
            "linear_baseline": bool(self.linear_baseline),
        }

    @classmethod
    def from_json_dict(cls, d: dict) -> PPNNConfig:
        """Inverse of :meth:`to_json_dict`; raises :class:`ModelError` on a bad entry."""
        try:
            return cls(
                features=tuple(d["features"]),
                hidden=tuple(d["hidden"]),
                n_outputs=int(d["n_outputs"]),
                linear_baseline=bool(d.get("linear_baseline", False)),
            )
        except (KeyError, TypeError, ValueError) as exc:
            if isinstance(exc, ModelError):
                raise
            raise ModelError(f"meta.json architecture: missing or invalid field ({exc!r})") from None


def tensor_shapes(config: PPNNConfig) -> dict[str, tuple[int, ...]]:
    """Name -> shape of every tensor of a :class:`ppnn.nn.network.PPNN` of ``config``
    (its ``state_dict``): the dense layers ``layers.{i}.weight`` (out, in) and
    ``layers.{i}.bias`` (out,), the normalisation ``in_mean``/``in_std`` (n_inputs,) and
    ``out_mean``/``out_std`` (n_outputs,), and ``out_linear`` (n_inputs, n_outputs) with
    the linear baseline."""
    widths = (config.n_inputs, *config.hidden, config.n_outputs)
    shapes: dict[str, tuple[int, ...]] = {}
    for i, (a, b) in enumerate(zip(widths[:-1], widths[1:])):
        shapes[f"layers.{i}.weight"] = (b, a)
        shapes[f"layers.{i}.bias"] = (b,)
    shapes.update(in_mean=(config.n_inputs,), in_std=(config.n_inputs,), out_mean=(config.n_outputs,),
                  out_std=(config.n_outputs,))
    if config.linear_baseline:
        shapes["out_linear"] = (config.n_inputs, config.n_outputs)
    return shapes
