"""Compiled CPU kernels for C-SWM's edge MLP (Kipf et al., 2020, §2.2) and the small encoder's patch gather,
made by ``torch.compile`` (the switch is :mod:`actionbind.kernels`; the other MLPs' kernels are in
:mod:`.mlp`).

The edge MLP runs on all K(K-1) ordered slot pairs: at batch 1024 and K = 5 its hidden tensors are
[20480, 512]. The matmuls on them are fast (oneDNN, AMX in bf16), but eager PyTorch runs every elementwise
step (pair construction, ReLU, LayerNorm, the sum over senders and each of their backwards) as its own pass
over such a tensor, and on a 2-core CPU those passes cost twice the matmuls. :class:`EdgeHiddenSum` keeps the
three big matmuls (forward, input gradient, weight gradient) in oneDNN and fuses everything else into a few
Inductor-generated C++ kernels, each reading the big tensors about once (a further kernel, :func:`patches`,
gathers the small encoder's image patches):

* forward:  ``h1 = relu(P_i + Q_j)`` (P, Q: the first Linear's receiver and sender halves per slot), then after
  the matmul ``u = h1 W2^T``: bias, LayerNorm, ReLU and the sum over senders;
* backward: LayerNorm + ReLU backward of the broadcast incoming gradient, and after the matmul the first ReLU's
  backward with the sums onto receivers and senders. The LayerNorm's parameter gradients come from per-sample
  sums over senders and slots (two small kernels), so no column reduction over 20480 rows is needed.

Every matmul's bias is added inside the kernel that follows it: oneDNN's addmm was ~40% slower than its mm on
these shapes.

Edges are stored sender-shift-major, [B, S=K-1, K, H]: edge (s, i) goes from slot (i + s + 1) % K to slot i, so
the sum over senders is a sum over dim 1 and the sender gradient a sum of K-1 rolled slices; both fuse.
Maths and parameters are those of :func:`.cswm.edge_hidden_sum`'s eager path, which stays the
reference (tests compare losses and gradients). Statistics run in fp32 whatever the compute dtype.

Batches under :data:`~actionbind.kernels.MIN_EDGES` edges stay eager.
"""

from __future__ import annotations

import functools

import torch

from actionbind.kernels import compiled
from actionbind.kernels.layernorm import (ln_input_grad, ln_relu_bias_grad_parts, ln_relu_weight_grad_parts,
                                                 ln_stats, recv_send_sums, xhat_mask)


# -- the kernels (plain functions: torch.compile fuses each into one or two loops) ------------------
def _pairs_forward(P: torch.Tensor, Q: torch.Tensor, send: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    """P, Q [B, K, H] fp32 -> h1 = relu(P_recv + Q_send) [B, S, K, H] in ``dtype``."""
    B, K, H = P.shape
    return torch.relu(P[:, None] + Q[:, send].view(B, K - 1, K, H)).to(dtype)


def _norm_forward(u: torch.Tensor, b2: torch.Tensor, gamma: torch.Tensor, beta: torch.Tensor, eps: float):
    """u [B, S, K, H] (the matmul without its bias b2) -> (sum_s relu(LN(u + b2)) [B, K, H] in u.dtype, mean,
    rstd [B, S, K, 1] fp32)."""
    uf = u.float() + b2
    mean, rstd = ln_stats(uf, eps)
    return torch.relu((uf - mean) * rstd * gamma + beta).sum(1).to(u.dtype), mean, rstd


def _ln_weight_grad_parts(g: torch.Tensor, u: torch.Tensor, b2: torch.Tensor, mean: torch.Tensor, rstd: torch.Tensor,
                          gamma: torch.Tensor, beta: torch.Tensor) -> torch.Tensor:
    """Per-sample part [B, H] fp32 of the LayerNorm weight's gradient: sum over senders and slots of
    g * [LN(u + b2) > 0] * xhat, for the incoming gradient g [B, K, H]."""
    return ln_relu_weight_grad_parts(u.float() + b2, mean, rstd, gamma, beta, g)


def _ln_bias_grad_parts(g: torch.Tensor, u: torch.Tensor, b2: torch.Tensor, mean: torch.Tensor, rstd: torch.Tensor,
                        gamma: torch.Tensor, beta: torch.Tensor) -> torch.Tensor:
    """Per-sample part [B, H] fp32 of the LayerNorm bias's gradient: sum over senders and slots of
    g * [LN(u + b2) > 0]."""
    return ln_relu_bias_grad_parts(u.float() + b2, mean, rstd, gamma, beta, g)


def _norm_backward(g: torch.Tensor, u: torch.Tensor, b2: torch.Tensor, mean: torch.Tensor, rstd: torch.Tensor,
                   gamma: torch.Tensor, beta: torch.Tensor) -> torch.Tensor:
    """Gradient of u from g = d sum_s relu(LN(u + b2)), already broadcast to [B, S, K, H] (contiguous; a
    broadcast inside the kernel was slower)."""
    xhat, mask = xhat_mask(u.float() + b2, mean, rstd, gamma, beta)
    return ln_input_grad(torch.where(mask, g.float(), 0.0) * gamma, xhat, rstd).to(u.dtype)


def _pairs_backward(dh1: torch.Tensor, h1: torch.Tensor):
    """dh1, h1 [B, S, K, H] -> gradients of P and Q [B, K, H] fp32 (receiver and sender sums)."""
    return recv_send_sums(torch.where(h1 > 0, dh1.float(), 0.0))   # [B, K, H] each


def _patches(obs: torch.Tensor, k: int, dtype: torch.dtype) -> torch.Tensor:
    """Disjoint k x k patches of images [B, C, H, W] (uint8 or float) -> [B, H/k, W/k, C*k*k] in ``dtype``."""
    B, C, H, W = obs.shape
    p = obs.reshape(B, C, H // k, k, W // k, k).permute(0, 2, 4, 1, 3, 5).to(dtype)  # [B, h, w, C, k, k]
    return p.contiguous().reshape(B, H // k, W // k, C * k * k)


def patches(obs: torch.Tensor, k: int, dtype: torch.dtype) -> torch.Tensor:
    """:func:`_patches` as one compiled gather-and-cast kernel (~3x faster than eager's strided copy here)."""
    return compiled(_patches)(obs, k, dtype)


def shift_senders(K: int, device: torch.device | None = None) -> torch.Tensor:
    """Sender of each edge in the [S, K] layout, flattened: edge (s, i) comes from slot (i + s + 1) % K."""
    return torch.tensor([(i + s + 1) % K for s in range(K - 1) for i in range(K)], device=device)


@functools.cache
def shift_layout(K: int, device: torch.device) -> torch.Tensor:
    """:func:`shift_senders` on ``device``, built once per (K, device) and shared (never written to)."""
    return shift_senders(K, device)


class EdgeHiddenSum(torch.autograd.Function):
    """sum_j relu(LN(relu(P_i + Q_j) W2^T + b2)) over senders j != i: [B, K, H] x2 -> [B, K, H] (compute dtype)."""

    @staticmethod
    def forward(ctx, P, Q, w2, b2, gamma, beta, eps, dtype, send):
        B, K, H = P.shape
        h1 = compiled(_pairs_forward)(P, Q, send, dtype)       # [B, S, K, H]
        w2c = w2.to(dtype)
        u = torch.mm(h1.view(-1, H), w2c.t()).view(B, K - 1, K, H)  # [B, S, K, H] bias added in the kernels
        out, mean, rstd = compiled(_norm_forward)(u, b2, gamma, beta, eps)
        ctx.save_for_backward(h1, u, b2, mean, rstd, w2c, gamma, beta)
        return out                                               # [B, K, H]

    @staticmethod
    def backward(ctx, g):
        h1, u, b2, mean, rstd, w2c, gamma, beta = ctx.saved_tensors
        B, S, K, H = u.shape
        d_gamma = compiled(_ln_weight_grad_parts)(g, u, b2, mean, rstd, gamma, beta).sum(0)  # [B, H] -> [H]
        d_beta = compiled(_ln_bias_grad_parts)(g, u, b2, mean, rstd, gamma, beta).sum(0)      # [B, H] -> [H]
        g_edges = g.to(u.dtype)[:, None].expand(B, S, K, H).contiguous()  # [B, S, K, H] same for every sender
        du = compiled(_norm_backward)(g_edges, u, b2, mean, rstd, gamma, beta).view(-1, H)  # [B*S*K, H]
        d_w2 = (du.t() @ h1.view(-1, H)).float()                 # [H, H]
        d_b2 = du.sum(0).float()                                 # [H] (fp32 accumulation inside)
        dh1 = (du @ w2c).view(B, S, K, H)
        dP, dQ = compiled(_pairs_backward)(dh1, h1)            # [B, K, H] each
        return dP, dQ, d_w2, d_b2, d_gamma, d_beta, None, None, None
