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

The outputs differ from the reference by float32 rounding only (the same products in
another association order; ``tests/test_reco_ppnn_plus_fused.py`` checks 1e-5 mm).  Units:
features as :func:`ppnn.nn.plus.plus_features` (mm, rad, MeV); outputs in mm.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import torch

from ppnn.core.errors import PPNNError
from ppnn.nn.plus import LOG_SIGMA_RANGE, PLUS_FEATURES, PPNNPlus

__all__ = ["FusedPlus", "DEFAULT_FUSED_BATCH", "flops_per_sample"]

#: samples per batch of the fused evaluation (activations of 1024 x 398 float32 = 1.6 MB)
DEFAULT_FUSED_BATCH = 1024


def flops_per_sample(net: PPNNPlus, *, sigma: bool = True) -> int:
    """Floating-point operations of one sample (one projection) in the matrix products.

    ``2 x`` the multiply-adds of the trunk (5 network inputs), the mean head, the sigma
    head (``sigma=True``) and the (3, P-2) baseline; the element-wise operations (bias,
    ReLU, exp: about 1 % more) are not counted.
    """
    widths = (net.config.n_inputs, *net.config.hidden)
    macs = sum(a * b for a, b in zip(widths[:-1], widths[1:]))
    o = net.config.n_outputs
    macs += widths[-1] * o * (2 if sigma else 1) + 3 * o
    return 2 * int(macs)


@dataclass(frozen=True)
class _Folded:
    weights: tuple[torch.Tensor, ...]   # (in, out) per trunk layer; the first takes all 6 raw features
    biases: tuple[torch.Tensor, ...]
    head_w: torch.Tensor                # (H, 2 O): [mean head * out_std * mu_scale | log-sigma head]
    head_b: torch.Tensor                # (2 O,)
    base: torch.Tensor                  # (3, O) baseline operator
    sigma_c: torch.Tensor               # (O,) out_std * sigma_scale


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
            w = [layer.weight.detach().T.to(torch.float32) for layer in net.layers]  # (in, out)
            b = [layer.bias.detach().to(torch.float32).clone() for layer in net.layers]
            w0 = torch.zeros(len(PLUS_FEATURES), w[0].shape[1])
            w0[net.net_inputs] = w[0] / net.in_std[:, None]
            b[0] = b[0] - (net.in_mean / net.in_std) @ w[0]
            w[0] = w0
            c_mu = net.out_std * net.mu_scale
            head_w = torch.cat([net.head_mu.weight.T * c_mu, net.head_s.weight.T], dim=1)
            head_b = torch.cat([net.head_mu.bias * c_mu + net.out_mean, net.head_s.bias])
            self._f = _Folded(weights=tuple(x.contiguous() for x in w), biases=tuple(b),
                              head_w=head_w.contiguous(), head_b=head_b.contiguous(),
                              base=net.base_op.detach().clone().contiguous(),
                              sigma_c=(net.out_std * net.sigma_scale).detach().clone())
            # paths only: the mean head alone (a contiguous copy: a column slice would be strided)
            self._mu_w = head_w[:, : self.n_outputs].contiguous()
            self._mu_b = head_b[: self.n_outputs].contiguous()

    def _part(self, feats: np.ndarray, pos_in: np.ndarray, out: np.ndarray, sigma: np.ndarray | None) -> None:
        """Rows of one worker: offsets + pos_in into ``out`` (M, O), sigmas into ``sigma`` (M, O)."""
        f = self._f
        o = self.n_outputs
        n, bs = feats.shape[0], self.batch_size
        head_w, head_b = (f.head_w, f.head_b) if sigma is not None else (self._mu_w, self._mu_b)
        lo, hi = LOG_SIGMA_RANGE
        with torch.inference_mode():  # thread-local: entered in each worker
            hidden = [torch.empty(min(bs, n), w.shape[1]) for w in f.weights]
            head = torch.empty(min(bs, n), head_w.shape[1])
            x_all = torch.from_numpy(feats)
            for s in range(0, n, bs):
                e = min(n, s + bs)
                m = e - s
                x = x_all[s:e]                                   # (m, 6) raw features
                a = x
                for w, b, h in zip(f.weights, f.biases, hidden):
                    torch.addmm(b, a, w, out=h[:m])              # (m, width)
                    a = h[:m].clamp_min_(0.0)                    # ReLU in place
                torch.addmm(head_b, a, head_w, out=head[:m])     # (m, O) or (m, 2 O)
                off = head[:m, :o]
                off.addmm_(x[:, :3], f.base)                     # + the fixed linear baseline, mm
                np.add(off.numpy(), pos_in[s:e, None], out=out[s:e], casting="unsafe")
                if sigma is not None:
                    sg = head[:m, o:].clamp_(lo, hi).exp_().mul_(f.sigma_c)
                    np.copyto(sigma[s:e], sg.numpy(), casting="unsafe")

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
        if n == 0:
            return
        w = max(1, min(int(workers), -(-n // self.batch_size)))
        old = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            if w == 1:
                self._part(feats, pos_in, out, sigma)
                return
            edges = np.linspace(0, n, w + 1).astype(np.int64)
            parts = [slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:])]
            with ThreadPoolExecutor(w) as pool:
                futures = [pool.submit(self._part, feats[p], pos_in[p], out[p],
                                       None if sigma is None else sigma[p]) for p in parts]
                for fu in futures:
                    fu.result()
        finally:
            torch.set_num_threads(old)
