"""A faster evaluation of a trained PPNN+: folded weights, cache-sized batches, one worker per thread.

:meth:`ppnn.nn.plus.PPNNPlus.predict` (the torch reference) runs, per batch, eleven
tensor operations over (B, 199) arrays besides the five matrix products: the input
normalisation, the bias copies of ``addmm``, the ReLUs, the two heads, ``addcmul``,
``clamp``, ``exp`` and the scalings.  At the estimator's batch of 32 768 samples every
activation is 16-26 MB, far larger than a core's cache, so each of those passes is
memory traffic.  :class:`FusedPlus` computes the same outputs with:

* **folded constants**: the normalisation ``(f - in_mean) / in_std`` folded into the
  first layer's weights and bias (the feature not read, ``ang_in_own``, gets a zero
  row); ``out_std * mu_scale`` and ``out_mean`` folded into the mean head; the two heads
  as one (128, 2 x 199) product; the baseline ``f[:, :3] @ base_op`` added onto the
  mean head's output in place (``addmm_``); ReLU, clamp and exp in place;
* **cache-sized batches** (default 1024 samples: every activation below 1.7 MB);
* **one worker per thread**: the rows are split into ``workers`` contiguous parts, each
  run by a Python thread with torch's intra-op threads set to 1 (torch and numpy
  release the GIL in their kernels), instead of every small product being split
  between threads;
* **no sigma head** when the caller does not want the sigmas (paths only: 2/3 of the
  multiply-adds).

The batched, per-worker evaluation of a folded trunk (:class:`FoldedTrunk`, built by
:func:`fold_trunk`) is shared with the learned path on segments
(:mod:`ppnn.reco.ppnn_segment`): each batch's head output goes to a caller's epilogue.

The outputs differ from the reference by float32 rounding only (the same products in
another association order; ``tests/test_reco_ppnn_plus_fused.py`` checks 1e-5 mm).  Units:
features as :func:`ppnn.nn.plus.plus_features` (mm, rad, MeV); outputs in mm.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import torch

from ppnn.core.errors import PPNNError
from ppnn.nn.plus import LOG_SIGMA_RANGE, PLUS_FEATURES, PPNNPlus

__all__ = ["FusedPlus", "FoldedTrunk", "DEFAULT_FUSED_BATCH", "flops_per_sample", "fold_trunk", "run_parts"]

#: samples per batch of the fused evaluation (activations of 1024 x 398 float32 = 1.6 MB)
DEFAULT_FUSED_BATCH = 1024


def flops_per_sample(net: torch.nn.Module, *, sigma: bool = True) -> int:
    """Floating-point operations of one sample (one projection) in the matrix products of a
    trunk network (:func:`ppnn.nn.plus.build_trunk`: a PPNN+ or a segment network).

    ``2 x`` the multiply-adds, from the actual layer shapes, of the trunk, the mean head,
    the sigma head (``sigma=True``) and, for a PPNN+, the (3, P-2) baseline ``base_op``; the
    element-wise operations (bias, ReLU, exp: about 1 % more) are not counted.
    """
    macs = sum(layer.in_features * layer.out_features for layer in net.layers)
    heads = (net.head_mu, net.head_s) if sigma else (net.head_mu,)
    macs += sum(h.in_features * h.out_features for h in heads)
    base = getattr(net, "base_op", None)
    if base is not None:
        macs += int(base.numel())
    return 2 * int(macs)


def run_parts(n: int, workers: int, part: Callable[[slice], None]) -> None:
    """``part(rows)`` on ``workers`` contiguous row ranges of ``n`` rows, one Python thread each,
    with torch's intra-op threads set to 1 meanwhile (restored; torch, numpy and ``nogil`` numba
    kernels release the GIL).  ``workers`` <= 1 runs one part in the calling thread."""
    if n <= 0:
        return
    w = max(1, min(int(workers), n))
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        if w == 1:
            part(slice(0, n))
            return
        edges = np.linspace(0, n, w + 1).astype(np.int64)
        with ThreadPoolExecutor(w) as pool:
            futures = [pool.submit(part, slice(int(a), int(b))) for a, b in zip(edges[:-1], edges[1:])]
            for fu in futures:
                fu.result()
    finally:
        torch.set_num_threads(old)


class FoldedTrunk:
    """A dense ReLU trunk and its two heads, constants folded in, evaluated in cache-sized batches.

    Parameters
    ----------
    weights : (in, out) float32 per trunk layer (the first reads the raw features)
    biases : (out,) float32 per trunk layer
    head_w : (H, 2 O) float32, ``[mean head | log-sigma head]``; head_b : (2 O,)
    batch_size : samples per batch and worker
    """

    def __init__(self, weights: Sequence[torch.Tensor], biases: Sequence[torch.Tensor], head_w: torch.Tensor,
                 head_b: torch.Tensor, *, batch_size: int) -> None:
        if int(batch_size) < 1:
            raise PPNNError(f"fused evaluation: batch_size must be >= 1, got {batch_size}")
        self.batch_size = int(batch_size)
        self.weights = tuple(w.contiguous() for w in weights)
        self.biases = tuple(b.contiguous() for b in biases)
        self.head_w, self.head_b = head_w.contiguous(), head_b.contiguous()
        self.n_outputs = int(head_w.shape[1]) // 2
        # paths only: the mean head alone (a contiguous copy: a column slice would be strided)
        self.mu_w = self.head_w[:, : self.n_outputs].contiguous()
        self.mu_b = self.head_b[: self.n_outputs].contiguous()

    @property
    def n_features(self) -> int:
        """Raw features read by the first layer."""
        return int(self.weights[0].shape[0])

    @property
    def gemm_shapes(self) -> tuple[tuple[int, int], ...]:
        """``(in, out)`` of the matrix products per batch with both heads (the trunk's, then the heads')."""
        return tuple((int(w.shape[0]), int(w.shape[1])) for w in (*self.weights, self.head_w))

    def _part(self, feats: np.ndarray, r0: int, epilogue, head_w: torch.Tensor, head_b: torch.Tensor) -> None:
        n, bs = feats.shape[0], self.batch_size
        with torch.inference_mode():  # thread-local: entered in each worker
            hidden = [torch.empty(min(bs, n), w.shape[1]) for w in self.weights]
            head = torch.empty(min(bs, n), head_w.shape[1])
            x_all = torch.from_numpy(feats)
            for s in range(0, n, bs):
                e = min(n, s + bs)
                m = e - s
                x = x_all[s:e]                                   # (m, F) raw features
                a = x
                for w, b, h in zip(self.weights, self.biases, hidden):
                    torch.addmm(b, a, w, out=h[:m])              # (m, width)
                    a = h[:m].clamp_min_(0.0)                    # ReLU in place
                torch.addmm(head_b, a, head_w, out=head[:m])     # (m, O) or (m, 2 O)
                epilogue(r0 + s, r0 + e, x, head[:m])

    def run(self, feats: np.ndarray, epilogue: Callable[[int, int, torch.Tensor, torch.Tensor], None], *,
            sigma: bool, workers: int = 1) -> None:
        """Evaluate the rows of ``feats`` (M, F) float32 C-contiguous and hand each batch to
        ``epilogue(r0, r1, x, head)`` in its worker: rows ``r0:r1`` of ``feats``, ``x`` their
        features (m, F) and ``head`` (m, 2 O) (``sigma``) or (m, O) (the mean head only), torch
        float32, in place to be modified; ``workers`` as :func:`run_parts`."""
        if feats.ndim != 2 or feats.shape[1] != self.n_features or feats.dtype != np.float32 \
                or not feats.flags.c_contiguous:
            raise PPNNError(f"fused evaluation: features must be C-contiguous float32 (M, {self.n_features}), "
                            f"got {feats.dtype} {feats.shape}")
        hw, hb = (self.head_w, self.head_b) if sigma else (self.mu_w, self.mu_b)
        n = feats.shape[0]
        w = max(1, min(int(workers), -(-n // self.batch_size))) if n else 1
        run_parts(n, w, lambda rows: self._part(feats[rows], rows.start, epilogue, hw, hb))


def fold_trunk(net: torch.nn.Module, *, columns: Sequence[int], n_features: int, mu_scale: torch.Tensor,
               mu_shift: torch.Tensor | None = None, batch_size: int = DEFAULT_FUSED_BATCH) -> FoldedTrunk:
    """The :class:`FoldedTrunk` of a trunk network (:func:`ppnn.nn.plus.build_trunk`) with buffers
    ``in_mean``, ``in_std``: the normalisation ``(f[:, columns] - in_mean) / in_std`` folded into
    the first layer (raw features of width ``n_features``; a column not read gets a zero row),
    the mean head multiplied by ``mu_scale`` (O,) and shifted by ``mu_shift`` (O,), the two heads
    as one product."""
    with torch.no_grad():
        w = [layer.weight.detach().T.to(torch.float32) for layer in net.layers]  # (in, out)
        b = [layer.bias.detach().to(torch.float32).clone() for layer in net.layers]
        w0 = torch.zeros(int(n_features), w[0].shape[1])
        w0[torch.as_tensor(list(columns), dtype=torch.int64)] = w[0] / net.in_std[:, None]
        b[0] = b[0] - (net.in_mean / net.in_std) @ w[0]
        w[0] = w0
        c = mu_scale.detach().to(torch.float32)
        mu_b = net.head_mu.bias * c if mu_shift is None else net.head_mu.bias * c + mu_shift
        head_w = torch.cat([net.head_mu.weight.T * c, net.head_s.weight.T], dim=1)
        head_b = torch.cat([mu_b, net.head_s.bias])
    return FoldedTrunk(w, b, head_w, head_b, batch_size=batch_size)


class FusedPlus:
    """The outputs of :meth:`PPNNPlus.predict`, computed faster (see the module docstring).

    Parameters
    ----------
    net : PPNNPlus
        A trained network (read once; later changes to it are not seen).
    batch_size : int
        Samples per batch and worker.
    """

    def __init__(self, net: PPNNPlus, *, batch_size: int = DEFAULT_FUSED_BATCH) -> None:
        if not isinstance(net, PPNNPlus):
            raise PPNNError(f"FusedPlus: expected a PPNNPlus network, got {type(net).__name__}")
        if int(batch_size) < 1:
            raise PPNNError(f"FusedPlus: batch_size must be >= 1, got {batch_size}")
        self.batch_size = int(batch_size)
        self.n_outputs = int(net.config.n_outputs)
        self.flops_per_sample = flops_per_sample(net, sigma=True)
        self.flops_per_sample_paths = flops_per_sample(net, sigma=False)
        with torch.no_grad():
            self.trunk = fold_trunk(net, columns=net.net_inputs.tolist(), n_features=len(PLUS_FEATURES),
                                    mu_scale=net.out_std * net.mu_scale, mu_shift=net.out_mean,
                                    batch_size=self.batch_size)
            self._base = net.base_op.detach().clone().contiguous()            # (3, O) baseline operator
            self._sigma_c = (net.out_std * net.sigma_scale).detach().clone()  # (O,)

    def run(self, feats: np.ndarray, pos_in: np.ndarray, out: np.ndarray, sigma: np.ndarray | None = None,
            *, workers: int = 1) -> None:
        """Positions ``pos_in + offset`` (M, O) into ``out`` and the sigmas (M, O) into ``sigma``.

        Parameters
        ----------
        feats : (M, 6) float32 C-contiguous features (:func:`ppnn.nn.plus.plus_features`)
        pos_in : (M,) entry positions, mm
        out : (M, O) float32/float64 view (e.g. the interior columns of a (M, P) buffer)
        sigma : (M, O) float32/float64, optional (None: the sigma head is skipped)
        workers : threads, each running a contiguous part with torch intra-op threads set to 1
            (restored afterwards)
        """
        feats = np.ascontiguousarray(feats, dtype=np.float32)
        n = feats.shape[0]
        if feats.ndim != 2 or feats.shape[1] != len(PLUS_FEATURES):
            raise PPNNError(f"FusedPlus.run: features must be (M, {len(PLUS_FEATURES)}), got {feats.shape}")
        if out.shape != (n, self.n_outputs) or (sigma is not None and sigma.shape != (n, self.n_outputs)):
            raise PPNNError(f"FusedPlus.run: outputs must be ({n}, {self.n_outputs})")
        o = self.n_outputs
        lo, hi = LOG_SIGMA_RANGE

        def epilogue(s: int, e: int, x: torch.Tensor, head: torch.Tensor) -> None:
            off = head[:, :o]
            off.addmm_(x[:, :3], self._base)                     # + the fixed linear baseline, mm
            np.add(off.numpy(), pos_in[s:e, None], out=out[s:e], casting="unsafe")
            if sigma is not None:
                sg = head[:, o:].clamp_(lo, hi).exp_().mul_(self._sigma_c)
                np.copyto(sigma[s:e], sg.numpy(), casting="unsafe")

        self.trunk.run(feats, epilogue, sigma=sigma is not None, workers=workers)
