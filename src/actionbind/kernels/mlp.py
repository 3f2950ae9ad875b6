"""Fused CPU kernels for the hidden blocks of C-SWM's node, encoder and key MLPs (Kipf et al., 2020, §2.2; the
key MLP is the action attention's, Biza et al., 2022, §3), made by ``torch.compile`` like :mod:`.edge`.

A C-SWM MLP is Linear, ReLU, Linear, LayerNorm, ReLU, Linear. After the first Linear (computed by the caller,
often from folded weights), :class:`MLPHidden` keeps the second Linear's matmul and its backward matmuls in
oneDNN and fuses the bias, LayerNorm and ReLU of each direction into one kernel. Where the MLP ends in a narrow
Linear (the D = 2 slot embeddings of the encoder and node MLPs), :class:`MLPTail` computes that Linear inside
the LayerNorm kernels too, so neither the [N, H] hidden rows nor their gradient are written; :class:`MLPDot`
does the same for the key MLP, whose folded last Linear is a per-sample dot with the query. Column sums for
parameter gradients come out of the kernels as fp32 partial sums over blocks of rows.

Each ``mlp_*`` function is also the reference: without compiled kernels (or for small inputs, or without
autograd) it runs the eager modules, and the tests compare both.
"""

from __future__ import annotations

import math

import torch

from actionbind import kernels as switch
from actionbind.kernels import compiled, use_compiled
from actionbind.kernels.layernorm import ln_input_grad, ln_stats, xhat_mask
from actionbind.models.layers import MLP
from actionbind.precision import compute_dtype


# -- the kernels ------------------------------------------------------------------------------------
def _ln_relu_forward(u: torch.Tensor, b2: torch.Tensor, gamma: torch.Tensor, beta: torch.Tensor, eps: float,
                     out_dtype: torch.dtype):
    """u [N, H] (the matmul without its bias b2) -> (relu(LN(u + b2)) [N, H] in ``out_dtype``, mean, rstd
    [N, 1] fp32)."""
    uf = u.float() + b2
    mean, rstd = ln_stats(uf, eps)
    return torch.relu((uf - mean) * rstd * gamma + beta).to(out_dtype), mean, rstd


def _ln_relu_backward(g: torch.Tensor, u: torch.Tensor, b2: torch.Tensor, mean: torch.Tensor, rstd: torch.Tensor,
                      gamma: torch.Tensor, beta: torch.Tensor, rows: int):
    """Gradient of u from g = d relu(LN(u + b2)) [N, H] (in u.dtype), with the column sums that make the
    parameter gradients of b2 (du), the LayerNorm bias (masked g) and weight (masked g * xhat) as fp32 partial
    sums over blocks of ``rows`` rows, [N / rows, H] each: Inductor reduces a middle dimension well, a column
    of N rows slowly, and writing the masked tensors out for eager sums cost three passes more."""
    xhat, mask = xhat_mask(u.float() + b2, mean, rstd, gamma, beta)
    dy = torch.where(mask, g.float(), 0.0)
    du = ln_input_grad(dy * gamma, xhat, rstd)
    N, H = u.shape
    blocks = (N // rows, rows, H)
    return (du.to(u.dtype), du.view(blocks).sum(1), dy.view(blocks).sum(1), (dy * xhat).view(blocks).sum(1))


def _ln_relu_proj_forward(u: torch.Tensor, b2: torch.Tensor, gamma: torch.Tensor, beta: torch.Tensor, eps: float,
                          w3: torch.Tensor, b3: torch.Tensor):
    """u [N, H] -> (relu(LN(u + b2)) W3^T + b3 [N, D] fp32, mean, rstd [N, 1]): the hidden rows never leave
    the kernel (D is small: each output is a row reduction)."""
    uf = u.float() + b2
    mean, rstd = ln_stats(uf, eps)
    h = torch.relu((uf - mean) * rstd * gamma + beta)           # [N, H] fp32, in registers
    return (h[:, None, :] * w3).sum(-1) + b3, mean, rstd


def _ln_relu_proj_backward(go: torch.Tensor, u: torch.Tensor, b2: torch.Tensor, mean: torch.Tensor,
                           rstd: torch.Tensor, gamma: torch.Tensor, beta: torch.Tensor, w3: torch.Tensor, rows: int):
    """:func:`_ln_relu_backward` from go = d(relu(LN(u + b2)) W3^T) [N, D] fp32: the hidden gradient go W3
    [N, H] stays in the kernel."""
    return _ln_relu_backward((go[:, :, None] * w3).sum(1), u, b2, mean, rstd, gamma, beta, rows)


def _proj_weight_grad(go: torch.Tensor, u: torch.Tensor, b2: torch.Tensor, mean: torch.Tensor, rstd: torch.Tensor,
                      gamma: torch.Tensor, beta: torch.Tensor, rows: int):
    """W3's gradient go^T relu(LN(u + b2)) as D partial sums [N / rows, H], the hidden rows recomputed from u (a
    kernel of its own: in :func:`_ln_relu_proj_backward` these sums made it ten times slower)."""
    xhat, mask = xhat_mask(u.float() + b2, mean, rstd, gamma, beta)
    h = torch.where(mask, xhat * gamma + beta, 0.0)             # [N, H]
    N, H = u.shape
    return tuple((go[:, d:d + 1] * h).view(N // rows, rows, H).sum(1) for d in range(go.shape[1]))


def _ln_relu_dot_forward(u: torch.Tensor, b2: torch.Tensor, gamma: torch.Tensor, beta: torch.Tensor, eps: float,
                         q: torch.Tensor):
    """u [B, K, H] -> (<relu(LN(u + b2))_bk, q_b> [B, K] fp32, mean, rstd [B, K, 1]): the attention logits of
    the key MLP's hidden rows against the folded query q [B, H] fp32, without writing the rows."""
    uf = u.float() + b2
    mean, rstd = ln_stats(uf, eps)
    return (torch.relu((uf - mean) * rstd * gamma + beta) * q[:, None, :]).sum(-1), mean, rstd


def _ln_relu_dot_backward(gl: torch.Tensor, u: torch.Tensor, b2: torch.Tensor, mean: torch.Tensor,
                          rstd: torch.Tensor, gamma: torch.Tensor, beta: torch.Tensor, q: torch.Tensor, rows: int):
    """:func:`_ln_relu_backward` of the rows [B*K, H] from the logits' gradient gl [B, K]."""
    B, K, H = u.shape
    g = (gl[:, :, None] * q[:, None, :]).view(B * K, H)
    return _ln_relu_backward(g, u.view(B * K, H), b2, mean.view(B * K, 1), rstd.view(B * K, 1), gamma, beta, rows)


def _dot_query_grad(gl: torch.Tensor, u: torch.Tensor, b2: torch.Tensor, mean: torch.Tensor, rstd: torch.Tensor,
                    gamma: torch.Tensor, beta: torch.Tensor) -> torch.Tensor:
    """The folded query's gradient sum_k gl_bk relu(LN(u + b2))_bk [B, H] fp32, the rows recomputed from u."""
    xhat, mask = xhat_mask(u.float() + b2, mean, rstd, gamma, beta)
    return (torch.where(mask, xhat * gamma + beta, 0.0) * gl[:, :, None]).sum(1)


def _relu_matmul(pre: torch.Tensor, w2: torch.Tensor, dtype: torch.dtype):
    """The eager start of :class:`MLPHidden` and :class:`MLPTail`: h1 = relu(pre) and u = h1 W2^T (no bias: the
    kernels add it) in ``dtype``, with W2 cast once."""
    w2c = w2.to(dtype)
    h1 = torch.relu(pre.to(dtype))                               # [N, H]
    return h1, w2c, torch.mm(h1, w2c.t())                        # [N, H] u


def _block_rows(n: int) -> int:
    """Rows per partial sum of the kernels' column sums: blocks of 32 (8-64 are equally fast, 128+ twice as slow),
    or what divides ``n`` (every kernel shape is static, so this is a constant per compiled kernel)."""
    return math.gcd(n, 32)


def _relu_matmul_backward(du: torch.Tensor, h1: torch.Tensor, w2c: torch.Tensor, pre_dtype: torch.dtype):
    """Gradients of pre ([N, H], ``pre_dtype``) and of W2 ([H, H] fp32) from du = d u."""
    d_w2 = (du.t() @ h1).float()                                 # [H, H]
    dh1 = du @ w2c                                               # [N, H]
    return torch.ops.aten.threshold_backward(dh1, h1, 0).to(pre_dtype), d_w2


class MLPHidden(torch.autograd.Function):
    """relu(LN(relu(pre) W2^T + b2)) for pre [N, H]: the hidden part of a C-SWM MLP after its first Linear."""

    @staticmethod
    def forward(ctx, pre, w2, b2, gamma, beta, eps, dtype, out_dtype):
        h1, w2c, u = _relu_matmul(pre, w2, dtype)                 # [N, H] each but w2c
        out, mean, rstd = compiled(_ln_relu_forward)(u, b2, gamma, beta, eps, out_dtype)
        ctx.save_for_backward(h1, u, b2, mean, rstd, w2c, gamma, beta)
        ctx.pre_dtype = pre.dtype
        return out

    @staticmethod
    def backward(ctx, g):
        h1, u, b2, mean, rstd, w2c, gamma, beta = ctx.saved_tensors
        du, d_b2, d_beta, d_gamma = compiled(_ln_relu_backward)(g.contiguous(), u, b2, mean, rstd, gamma, beta,
                                                                   _block_rows(u.shape[0]))  # [N, H], [N/r, H] x3
        d_pre, d_w2 = _relu_matmul_backward(du, h1, w2c, ctx.pre_dtype)
        return d_pre, d_w2, d_b2.sum(0), d_gamma.sum(0), d_beta.sum(0), None, None, None


def mlp_hidden(mlp: MLP, pre: torch.Tensor, kernels: str, full: bool = False) -> torch.Tensor:
    """``relu(LN(lin2(relu(pre))))`` of a C-SWM :class:`~actionbind.models.layers.MLP` from its first Linear's
    output pre [..., H] -> [..., H] in the compute dtype (``full``: upcast bf16/fp16 to fp32). With ``kernels``
    compiled, large CPU training inputs go through :class:`MLPHidden`; otherwise (and as its reference) the eager
    modules run."""
    lin2, norm = mlp.second, mlp.norm
    rows = pre.numel() // pre.shape[-1]
    if use_compiled(kernels, pre, rows, switch.MIN_MLP_ROWS):
        dtype = compute_dtype(pre, pre.dtype)
        out_dtype = torch.float32 if full and dtype in (torch.bfloat16, torch.float16) else dtype
        out = MLPHidden.apply(pre.reshape(rows, -1), lin2.weight, lin2.bias, norm.weight, norm.bias, norm.eps,
                              dtype, out_dtype)
        return out.view(*pre.shape[:-1], -1)
    h = torch.relu(norm(lin2(torch.relu(pre))))                  # [..., H]
    return h.float() if full and h.dtype in (torch.bfloat16, torch.float16) else h


class MLPTail(torch.autograd.Function):
    """relu(LN(relu(pre) W2^T + b2)) W3^T + b3 for pre [N, H] -> [N, D] fp32, D small: :class:`MLPHidden` with the
    last Linear inside the kernels, so neither the hidden rows nor their gradient ([N, H] fp32) are written."""

    @staticmethod
    def forward(ctx, pre, w2, b2, gamma, beta, w3, b3, eps, dtype):
        h1, w2c, u = _relu_matmul(pre, w2, dtype)                 # [N, H] each but w2c
        out, mean, rstd = compiled(_ln_relu_proj_forward)(u, b2, gamma, beta, eps, w3, b3)  # [N, D]
        ctx.save_for_backward(h1, u, b2, mean, rstd, w2c, gamma, beta, w3)
        ctx.pre_dtype = pre.dtype
        return out

    @staticmethod
    def backward(ctx, go):
        h1, u, b2, mean, rstd, w2c, gamma, beta, w3 = ctx.saved_tensors
        go = go.float().contiguous()                             # [N, D]
        rows = _block_rows(u.shape[0])
        du, d_b2, d_beta, d_gamma = compiled(_ln_relu_proj_backward)(go, u, b2, mean, rstd, gamma, beta, w3, rows)
        d_w3 = torch.stack([p.sum(0) for p in compiled(_proj_weight_grad)(go, u, b2, mean, rstd, gamma, beta,
                                                                            rows)])  # [D, H]
        d_pre, d_w2 = _relu_matmul_backward(du, h1, w2c, ctx.pre_dtype)
        return d_pre, d_w2, d_b2.sum(0), d_gamma.sum(0), d_beta.sum(0), d_w3, go.sum(0), None, None


MAX_TAIL_OUT = 8
""":func:`mlp_tail` fuses the last Linear into the kernels for outputs up to this width."""


def mlp_tail(mlp: MLP, pre: torch.Tensor, kernels: str) -> torch.Tensor:
    """The whole C-SWM MLP after its first Linear, with the last Linear in fp32: pre [..., H] -> [..., D] fp32.
    With ``kernels`` compiled, large CPU training inputs with a narrow output (the slot embeddings) run
    :class:`MLPTail`; otherwise :func:`mlp_hidden` and an fp32 Linear (also its reference)."""
    lin2, norm, lin3 = mlp.second, mlp.norm, mlp.last
    rows = pre.numel() // pre.shape[-1]
    if lin3.out_features <= MAX_TAIL_OUT and use_compiled(kernels, pre, rows, switch.MIN_MLP_ROWS):
        out = MLPTail.apply(pre.reshape(rows, -1), lin2.weight, lin2.bias, norm.weight, norm.bias, lin3.weight,
                            lin3.bias, norm.eps, compute_dtype(pre, pre.dtype))  # [N, D]
        return out.view(*pre.shape[:-1], -1)
    h = mlp_hidden(mlp, pre, kernels, full=True)                 # [..., H] fp32
    with torch.autocast(h.device.type, enabled=False):
        return torch.nn.functional.linear(h, lin3.weight, lin3.bias)  # [..., D] fp32


class MLPDot(torch.autograd.Function):
    """<relu(LN(relu(pre) W2^T + b2))_bk, q_b> for pre [B, K, H] and q [B, H] fp32 -> [B, K] fp32: the key MLP's
    hidden block and the attention logits against the folded query in the same kernels (:class:`MLPTail`'s idea
    with a per-sample last row)."""

    @staticmethod
    def forward(ctx, pre, q, w2, b2, gamma, beta, eps, dtype):
        B, K, H = pre.shape
        h1, w2c, u = _relu_matmul(pre.reshape(B * K, H), w2, dtype)  # [B*K, H] each but w2c
        out, mean, rstd = compiled(_ln_relu_dot_forward)(u.view(B, K, H), b2, gamma, beta, eps, q)  # [B, K]
        ctx.save_for_backward(h1, u, b2, mean, rstd, w2c, gamma, beta, q)
        ctx.pre_dtype = pre.dtype
        return out

    @staticmethod
    def backward(ctx, gl):
        h1, u, b2, mean, rstd, w2c, gamma, beta, q = ctx.saved_tensors
        B, K = gl.shape
        gl = gl.float().contiguous()                             # [B, K]
        uk = u.view(B, K, -1)
        du, d_b2, d_beta, d_gamma = compiled(_ln_relu_dot_backward)(gl, uk, b2, mean, rstd, gamma, beta, q,
                                                                       _block_rows(B * K))
        d_q = compiled(_dot_query_grad)(gl, uk, b2, mean, rstd, gamma, beta)  # [B, H]
        d_pre, d_w2 = _relu_matmul_backward(du, h1, w2c, ctx.pre_dtype)
        return (d_pre.view(B, K, -1), d_q, d_w2, d_b2.sum(0), d_gamma.sum(0), d_beta.sum(0), None, None)


def mlp_dot(mlp: MLP, pre: torch.Tensor, q: torch.Tensor, kernels: str) -> torch.Tensor:
    """<hidden(pre)_bk, q_b> [B, K] fp32 for pre [B, K, H] and q [B, H]: :func:`mlp_hidden` (upcast) dotted with
    q, through :class:`MLPDot` for large CPU training batches with compiled kernels."""
    lin2, norm = mlp.second, mlp.norm
    B, K, H = pre.shape
    if use_compiled(kernels, pre, B * K, switch.MIN_MLP_ROWS):
        return MLPDot.apply(pre, q.float(), lin2.weight, lin2.bias, norm.weight, norm.bias, norm.eps,
                            compute_dtype(pre, pre.dtype))
    h = mlp_hidden(mlp, pre, kernels, full=True)                 # [B, K, H]
    with torch.autocast(h.device.type, enabled=False):
        return torch.einsum("bkh,bh->bk", h, q.to(h.dtype))      # [B, K]
