"""Compiled CPU kernel for the factored world model's per-edge work (``actionbind.models.fwm``,
:meth:`GNNLayer.aggregate`; FWM, Biza et al., 2022b, §III), made by ``torch.compile`` (the switch is
:mod:`actionbind.kernels`).

The factored GNN's fast path moves both Linears of the edge MLP off the K(K-1) edges, so what stays per edge is
``relu(LN(R_i + S_j))`` summed over senders j != i, with R and S the first Linear's receiver and sender halves
per slot [B, K, H]. In eager PyTorch that is seven passes over [B, K, K-1, H] fp32 tensors forward and backward
(the sender gather and its scatter-add backward, the add, LayerNorm, ReLU and their backwards), which at batch
256, K = 6 and H = 512 (15.7 MB each) took about 90 of a 260 ms bf16 training step on a 2-core AVX512-BF16 host,
more than the whole encoder's convolutions. :class:`EdgeNormSum` computes the same function in three kernels that
never write an edge-sized tensor forward (per-edge statistics, then the normalised, rectified sum over senders)
and write one backward (the pre-activation gradient, from which the receiver and sender sums are taken):

* forward: ``pre = R_i + S_j`` recomputed from the [B, K, H] inputs, LayerNorm statistics per edge (fp32), then
  ``sum_j relu(LN(pre))``;
* backward: the LayerNorm + ReLU backward of the incoming gradient (the same for every sender), summed onto
  receivers and, as K - 1 rolled slices, onto senders; the LayerNorm's parameter gradients from per-sample sums
  (two small kernels: Inductor's CPU code for several such sums in one kernel was far slower, see :mod:`.edge`).

Edges are stored sender-shift-major, [B, S = K-1, K, H] (:func:`.edge.shift_senders`): edge (s, i) goes from slot
(i + s + 1) % K to slot i. The eager path stays the reference (tests compare outputs and gradients); only the
order of the sum over senders differs. Batches under :data:`~actionbind.kernels.MIN_FWM_EDGES` edges stay
eager.
"""

from __future__ import annotations

import torch

from actionbind.kernels import compiled
from actionbind.kernels.layernorm import (ln_input_grad, ln_relu_bias_grad_parts, ln_relu_weight_grad_parts,
                                                 ln_stats, recv_send_sums, xhat_mask)
from actionbind.models.layers import full_precision


def _pre(R: torch.Tensor, S: torch.Tensor, send: torch.Tensor) -> torch.Tensor:
    """R, S [B, K, H] -> pre = R_i + S_send [B, S=K-1, K, H] fp32 (fp64 for fp64 inputs; inside a kernel: never
    written)."""
    B, K, H = R.shape
    return full_precision(R)[:, None] + full_precision(S)[:, send].view(B, K - 1, K, H)


def _forward(R: torch.Tensor, S: torch.Tensor, send: torch.Tensor, gamma: torch.Tensor, beta: torch.Tensor,
             eps: float):
    """-> (sum over senders of relu(LN(pre)) [B, K, H] fp32, mean, rstd [B, S, K, 1] fp32)."""
    pre = _pre(R, S, send)
    mean, rstd = ln_stats(pre, eps)
    return torch.relu((pre - mean) * rstd * gamma + beta).sum(1), mean, rstd


def _gamma_parts(g, R, S, send, mean, rstd, gamma, beta) -> torch.Tensor:
    """Per-sample part [B, H] fp32 of the LayerNorm weight's gradient: sum over edges of g_i * mask * xhat."""
    return ln_relu_weight_grad_parts(_pre(R, S, send), mean, rstd, gamma, beta, g)


def _beta_parts(g, R, S, send, mean, rstd, gamma, beta) -> torch.Tensor:
    """Per-sample part [B, H] fp32 of the LayerNorm bias's gradient: sum over edges of g_i * mask."""
    return ln_relu_bias_grad_parts(_pre(R, S, send), mean, rstd, gamma, beta, g)


def _pre_grad(g, R, S, send, mean, rstd, gamma, beta) -> torch.Tensor:
    """Gradient [B, S, K, H] fp32 of pre from g = d sum_s relu(LN(pre)) [B, K, H] (broadcast over senders)."""
    xhat, mask = xhat_mask(_pre(R, S, send), mean, rstd, gamma, beta)
    return ln_input_grad(torch.where(mask, full_precision(g)[:, None], 0.0) * gamma, xhat, rstd)


def _sums(d: torch.Tensor, r_dtype: torch.dtype, s_dtype: torch.dtype):
    """d [B, S, K, H] -> gradients of R (sum over senders) and S (sender (i + s + 1) % K: rolled slices)."""
    dR, dS = recv_send_sums(d)                                           # [B, K, H] each
    return dR.to(r_dtype), dS.to(s_dtype)


class EdgeNormSum(torch.autograd.Function):
    """sum_{j != i} relu(LN(R_i + S_j)): R, S [B, K, H] (any float dtype) -> [B, K, H] fp32."""

    @staticmethod
    def forward(ctx, R, S, gamma, beta, eps, send):
        out, mean, rstd = compiled(_forward)(R, S, send, gamma, beta, eps)
        ctx.save_for_backward(R, S, send, mean, rstd, gamma, beta)
        return out

    @staticmethod
    def backward(ctx, g):
        args = (g.contiguous(), *ctx.saved_tensors)
        R, S = ctx.saved_tensors[:2]
        d_gamma = compiled(_gamma_parts)(*args).sum(0)                   # [B, H] -> [H]
        d_beta = compiled(_beta_parts)(*args).sum(0)                     # [B, H] -> [H]
        d = compiled(_pre_grad)(*args)                                   # [B, S, K, H]
        dR, dS = compiled(_sums)(d, R.dtype, S.dtype)                    # [B, K, H] each
        return dR, dS, d_gamma, d_beta, None, None


def edge_norm_sum(R: torch.Tensor, S: torch.Tensor, norm: torch.nn.LayerNorm, send: torch.Tensor) -> torch.Tensor:
    """:class:`EdgeNormSum` with the LayerNorm module's parameters; ``send`` from :func:`.edge.shift_senders`."""
    return EdgeNormSum.apply(R, S, norm.weight, norm.bias, norm.eps, send)
