"""Fused CPU kernels for C-SWM's MLPs (Kipf et al., 2020, §2.2), the edge MLP first, made by ``torch.compile``.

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
these shapes. The other MLPs' hidden blocks (ReLU, Linear, LayerNorm, ReLU) run as :class:`MLPHidden`; where the
MLP ends in a narrow Linear (the D = 2 slot embeddings of the encoder and node MLPs), :class:`MLPTail` computes
that Linear inside the LayerNorm kernels too, so neither the [N, H] hidden rows nor their gradient are written;
:class:`MLPDot` does the same for the key MLP, whose folded last Linear is a per-sample dot with the query.
Column sums for parameter gradients come out of the kernels as partial sums over blocks of rows.

Edges are stored sender-shift-major, [B, S=K-1, K, H]: edge (s, i) goes from slot (i + s + 1) % K to slot i, so
the sum over senders is a sum over dim 1 and the sender gradient a sum of K-1 rolled slices; both fuse.
Maths and parameters are those of :meth:`TransitionGNN.edge_hidden_sum`'s eager path, which stays the
reference (tests compare losses and gradients). Statistics run in fp32 whatever the compute dtype.

Compilation needs a C++ compiler; :func:`compiled_kernels_available` probes once and the model falls back to the
eager path where it fails. Shapes are static, so each new batch size compiles once (cached on disk by Inductor);
batches under :data:`MIN_EDGES` edges stay eager.
"""

from __future__ import annotations

import functools
import math
import warnings

import torch

from actionbind.errors import ActionbindError
from actionbind.precision import compute_dtype


MIN_EDGES = 8192
"""Batches with fewer edges (B * K * (K - 1)) stay eager: little to gain, and every new shape compiles."""
MIN_MLP_ROWS = 2048
"""Smaller inputs run :func:`mlp_hidden` eagerly."""
MIN_PATCH_BATCH = 256
"""Smaller batches gather the small encoder's patches eagerly (same reason)."""


# -- the kernels (plain functions: torch.compile fuses each into one or two loops) ------------------
def _ln_stats(uf: torch.Tensor, eps: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-row mean and 1/std [..., 1] of fp32 rows [..., H] (LayerNorm's biased variance)."""
    mean = uf.mean(-1, keepdim=True)
    return mean, torch.rsqrt((uf - mean).square().mean(-1, keepdim=True) + eps)


def _xhat_mask(u: torch.Tensor, mean: torch.Tensor, rstd: torch.Tensor, gamma: torch.Tensor, beta: torch.Tensor):
    """Normalised rows xhat (fp32) and where the ReLU after the LayerNorm lets the gradient through."""
    xhat = (u.float() - mean) * rstd
    return xhat, xhat * gamma + beta > 0


def _ln_input_grad(dx: torch.Tensor, xhat: torch.Tensor, rstd: torch.Tensor) -> torch.Tensor:
    """LayerNorm's input gradient from dx = d(output) * gamma."""
    return rstd * (dx - dx.mean(-1, keepdim=True) - xhat * (dx * xhat).mean(-1, keepdim=True))


def _pairs_forward(P: torch.Tensor, Q: torch.Tensor, send: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    """P, Q [B, K, H] fp32 -> h1 = relu(P_recv + Q_send) [B, S, K, H] in ``dtype``."""
    B, K, H = P.shape
    return torch.relu(P[:, None] + Q[:, send].view(B, K - 1, K, H)).to(dtype)


def _norm_forward(u: torch.Tensor, b2: torch.Tensor, gamma: torch.Tensor, beta: torch.Tensor, eps: float):
    """u [B, S, K, H] (the matmul without its bias b2) -> (sum_s relu(LN(u + b2)) [B, K, H] in u.dtype, mean,
    rstd [B, S, K, 1] fp32)."""
    uf = u.float() + b2
    mean, rstd = _ln_stats(uf, eps)
    return torch.relu((uf - mean) * rstd * gamma + beta).sum(1).to(u.dtype), mean, rstd


def _ln_weight_grad_parts(g: torch.Tensor, u: torch.Tensor, b2: torch.Tensor, mean: torch.Tensor, rstd: torch.Tensor,
                          gamma: torch.Tensor, beta: torch.Tensor) -> torch.Tensor:
    """Per-sample part [B, H] fp32 of the LayerNorm weight's gradient: sum over senders and slots of
    g * [LN(u + b2) > 0] * xhat, for the incoming gradient g [B, K, H]."""
    xhat, mask = _xhat_mask(u.float() + b2, mean, rstd, gamma, beta)
    return (torch.where(mask, xhat, 0.0).sum(1) * g.float()).sum(1)


def _ln_bias_grad_parts(g: torch.Tensor, u: torch.Tensor, b2: torch.Tensor, mean: torch.Tensor, rstd: torch.Tensor,
                        gamma: torch.Tensor, beta: torch.Tensor) -> torch.Tensor:
    """Per-sample part [B, H] fp32 of the LayerNorm bias's gradient: sum over senders and slots of
    g * [LN(u + b2) > 0]. (A kernel of its own: Inductor's CPU code for two such sums in one kernel was ~50x
    slower here.)"""
    _, mask = _xhat_mask(u.float() + b2, mean, rstd, gamma, beta)
    return (torch.where(mask, 1.0, 0.0).sum(1) * g.float()).sum(1)


def _norm_backward(g: torch.Tensor, u: torch.Tensor, b2: torch.Tensor, mean: torch.Tensor, rstd: torch.Tensor,
                   gamma: torch.Tensor, beta: torch.Tensor) -> torch.Tensor:
    """Gradient of u from g = d sum_s relu(LN(u + b2)), already broadcast to [B, S, K, H] (contiguous; a
    broadcast inside the kernel was slower)."""
    xhat, mask = _xhat_mask(u.float() + b2, mean, rstd, gamma, beta)
    return _ln_input_grad(torch.where(mask, g.float(), 0.0) * gamma, xhat, rstd).to(u.dtype)


def _pairs_backward(dh1: torch.Tensor, h1: torch.Tensor):
    """dh1, h1 [B, S, K, H] -> gradients of P and Q [B, K, H] fp32 (receiver and sender sums)."""
    d = torch.where(h1 > 0, dh1.float(), 0.0)                  # [B, S, K, H]
    dP = d.sum(1)                                               # [B, K, H]
    dQ = sum(torch.roll(d[:, s], s + 1, 1) for s in range(d.shape[1]))  # [B, K, H] sender (i+s+1)%K
    return dP, dQ


def _ln_relu_forward(u: torch.Tensor, b2: torch.Tensor, gamma: torch.Tensor, beta: torch.Tensor, eps: float,
                     out_dtype: torch.dtype):
    """u [N, H] (the matmul without its bias b2) -> (relu(LN(u + b2)) [N, H] in ``out_dtype``, mean, rstd
    [N, 1] fp32)."""
    uf = u.float() + b2
    mean, rstd = _ln_stats(uf, eps)
    return torch.relu((uf - mean) * rstd * gamma + beta).to(out_dtype), mean, rstd


def _ln_relu_backward(g: torch.Tensor, u: torch.Tensor, b2: torch.Tensor, mean: torch.Tensor, rstd: torch.Tensor,
                      gamma: torch.Tensor, beta: torch.Tensor, rows: int):
    """Gradient of u from g = d relu(LN(u + b2)) [N, H] (in u.dtype), with the column sums that make the
    parameter gradients of b2 (du), the LayerNorm bias (masked g) and weight (masked g * xhat) as fp32 partial
    sums over blocks of ``rows`` rows, [N / rows, H] each: Inductor reduces a middle dimension well, a column
    of N rows slowly, and writing the masked tensors out for eager sums cost three passes more."""
    xhat, mask = _xhat_mask(u.float() + b2, mean, rstd, gamma, beta)
    dy = torch.where(mask, g.float(), 0.0)
    du = _ln_input_grad(dy * gamma, xhat, rstd)
    N, H = u.shape
    blocks = (N // rows, rows, H)
    return (du.to(u.dtype), du.view(blocks).sum(1), dy.view(blocks).sum(1), (dy * xhat).view(blocks).sum(1))


def _ln_relu_proj_forward(u: torch.Tensor, b2: torch.Tensor, gamma: torch.Tensor, beta: torch.Tensor, eps: float,
                          w3: torch.Tensor, b3: torch.Tensor):
    """u [N, H] -> (relu(LN(u + b2)) W3^T + b3 [N, D] fp32, mean, rstd [N, 1]): the hidden rows never leave
    the kernel (D is small: each output is a row reduction)."""
    uf = u.float() + b2
    mean, rstd = _ln_stats(uf, eps)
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
    xhat, mask = _xhat_mask(u.float() + b2, mean, rstd, gamma, beta)
    h = torch.where(mask, xhat * gamma + beta, 0.0)             # [N, H]
    N, H = u.shape
    return tuple((go[:, d:d + 1] * h).view(N // rows, rows, H).sum(1) for d in range(go.shape[1]))


def _ln_relu_dot_forward(u: torch.Tensor, b2: torch.Tensor, gamma: torch.Tensor, beta: torch.Tensor, eps: float,
                         q: torch.Tensor):
    """u [B, K, H] -> (<relu(LN(u + b2))_bk, q_b> [B, K] fp32, mean, rstd [B, K, 1]): the attention logits of
    the key MLP's hidden rows against the folded query q [B, H] fp32, without writing the rows."""
    uf = u.float() + b2
    mean, rstd = _ln_stats(uf, eps)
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
    xhat, mask = _xhat_mask(u.float() + b2, mean, rstd, gamma, beta)
    return (torch.where(mask, xhat * gamma + beta, 0.0) * gl[:, :, None]).sum(1)


def _patches(obs: torch.Tensor, k: int, dtype: torch.dtype) -> torch.Tensor:
    """Disjoint k x k patches of images [B, C, H, W] (uint8 or float) -> [B, H/k, W/k, C*k*k] in ``dtype``."""
    B, C, H, W = obs.shape
    p = obs.reshape(B, C, H // k, k, W // k, k).permute(0, 2, 4, 1, 3, 5).to(dtype)  # [B, h, w, C, k, k]
    return p.contiguous().reshape(B, H // k, W // k, C * k * k)


_KERNELS = {f.__name__[1:]: f for f in (_pairs_forward, _norm_forward, _ln_weight_grad_parts, _ln_bias_grad_parts,
                                        _norm_backward, _pairs_backward, _ln_relu_forward, _ln_relu_backward,
                                        _ln_relu_proj_forward, _ln_relu_proj_backward, _proj_weight_grad,
                                        _ln_relu_dot_forward, _ln_relu_dot_backward, _dot_query_grad,
                                        _patches)}


@functools.cache
def _compiled(name: str):
    return torch.compile(_KERNELS[name], dynamic=False)


def patches(obs: torch.Tensor, k: int, dtype: torch.dtype) -> torch.Tensor:
    """:func:`_patches` as one compiled gather-and-cast kernel (~3x faster than eager's strided copy here)."""
    return _compiled("patches")(obs, k, dtype)


@functools.cache
def compiled_kernels_available() -> bool:
    """Whether torch.compile can build CPU kernels here (needs a working C++ compiler); probed once."""
    try:
        x = torch.randn(2, 4, 3, 8)
        _compiled("pairs_backward")(x, x)
        return True
    except Exception as e:  # noqa: BLE001 - any compiler/toolchain failure means "use the eager path"
        warnings.warn(f"torch.compile is not usable here ({type(e).__name__}: {str(e).splitlines()[0][:200]}); "
                      "using eager kernels", stacklevel=2)
        return False


def resolve_kernels(requested: str, device: torch.device) -> str:
    """The kernels actually used: ``compiled`` or ``eager`` (see ``TrainConfig.kernels``)."""
    if requested not in ("auto", "compiled", "eager"):
        raise ActionbindError(f"kernels must be auto, compiled or eager, got {requested!r}")
    if requested == "eager" or (requested == "auto" and device.type != "cpu"):
        return "eager"
    if device.type != "cpu":
        raise ActionbindError("kernels=compiled is for CPU training; use auto or eager on CUDA")
    if compiled_kernels_available():
        return "compiled"
    if requested == "compiled":
        raise ActionbindError("kernels=compiled, but torch.compile cannot build CPU kernels here "
                              "(is a C++ compiler installed?); use --kernels eager")
    return "eager"


def use_compiled(kernels: str, x: torch.Tensor, size: int, minimum: int) -> bool:
    """Whether a compiled kernel runs on ``x``: compiled kernels chosen, a CPU tensor, autograd recording (a
    training step) and ``size`` (edges, rows or images) at least ``minimum``."""
    return kernels == "compiled" and x.device.type == "cpu" and torch.is_grad_enabled() and size >= minimum


def engages(batch: int, num_slots: int, patch_encoder: bool = True) -> bool:
    """Whether a C-SWM training batch of this size reaches any compiled kernel's size threshold
    (``patch_encoder``: the encoder gathers patches, as the small one does)."""
    return ((patch_encoder and batch >= MIN_PATCH_BATCH) or batch * num_slots >= MIN_MLP_ROWS
            or batch * num_slots * (num_slots - 1) >= MIN_EDGES)


def set_kernels(model: torch.nn.Module, kernels: str) -> None:
    """Switch every transition GNN and encoder inside ``model`` to ``compiled`` or ``eager`` kernels."""
    for m in model.modules():
        if hasattr(m, "kernels"):
            m.kernels = kernels


def shift_senders(K: int, device: torch.device | None = None) -> torch.Tensor:
    """Sender of each edge in the [S, K] layout, flattened: edge (s, i) comes from slot (i + s + 1) % K."""
    return torch.tensor([(i + s + 1) % K for s in range(K - 1) for i in range(K)], device=device)


class EdgeHiddenSum(torch.autograd.Function):
    """sum_j relu(LN(relu(P_i + Q_j) W2^T + b2)) over senders j != i: [B, K, H] x2 -> [B, K, H] (compute dtype)."""

    @staticmethod
    def forward(ctx, P, Q, w2, b2, gamma, beta, eps, dtype, send):
        B, K, H = P.shape
        h1 = _compiled("pairs_forward")(P, Q, send, dtype)       # [B, S, K, H]
        w2c = w2.to(dtype)
        u = torch.mm(h1.view(-1, H), w2c.t()).view(B, K - 1, K, H)  # [B, S, K, H] bias added in the kernels
        out, mean, rstd = _compiled("norm_forward")(u, b2, gamma, beta, eps)
        ctx.save_for_backward(h1, u, b2, mean, rstd, w2c, gamma, beta)
        return out                                               # [B, K, H]

    @staticmethod
    def backward(ctx, g):
        h1, u, b2, mean, rstd, w2c, gamma, beta = ctx.saved_tensors
        B, S, K, H = u.shape
        d_gamma = _compiled("ln_weight_grad_parts")(g, u, b2, mean, rstd, gamma, beta).sum(0)  # [B, H] -> [H]
        d_beta = _compiled("ln_bias_grad_parts")(g, u, b2, mean, rstd, gamma, beta).sum(0)      # [B, H] -> [H]
        g_edges = g.to(u.dtype)[:, None].expand(B, S, K, H).contiguous()  # [B, S, K, H] same for every sender
        du = _compiled("norm_backward")(g_edges, u, b2, mean, rstd, gamma, beta).view(-1, H)  # [B*S*K, H]
        d_w2 = (du.t() @ h1.view(-1, H)).float()                 # [H, H]
        d_b2 = du.sum(0).float()                                 # [H] (fp32 accumulation inside)
        dh1 = (du @ w2c).view(B, S, K, H)
        dP, dQ = _compiled("pairs_backward")(dh1, h1)            # [B, K, H] each
        return dP, dQ, d_w2, d_b2, d_gamma, d_beta, None, None, None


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
        out, mean, rstd = _compiled("ln_relu_forward")(u, b2, gamma, beta, eps, out_dtype)
        ctx.save_for_backward(h1, u, b2, mean, rstd, w2c, gamma, beta)
        ctx.pre_dtype = pre.dtype
        return out

    @staticmethod
    def backward(ctx, g):
        h1, u, b2, mean, rstd, w2c, gamma, beta = ctx.saved_tensors
        du, d_b2, d_beta, d_gamma = _compiled("ln_relu_backward")(g.contiguous(), u, b2, mean, rstd, gamma, beta,
                                                                   _block_rows(u.shape[0]))  # [N, H], [N/r, H] x3
        d_pre, d_w2 = _relu_matmul_backward(du, h1, w2c, ctx.pre_dtype)
        return d_pre, d_w2, d_b2.sum(0), d_gamma.sum(0), d_beta.sum(0), None, None, None


def mlp_hidden(mlp: torch.nn.Sequential, pre: torch.Tensor, kernels: str, full: bool = False) -> torch.Tensor:
    """``relu(LN(lin2(relu(pre))))`` of a C-SWM :func:`~actionbind.models.encoders.mlp` from its first Linear's
    output pre [..., H] -> [..., H] in the compute dtype (``full``: upcast bf16/fp16 to fp32). With ``kernels``
    compiled, large CPU training inputs go through :class:`MLPHidden`; otherwise (and as its reference) the eager
    modules run."""
    _, _, lin2, norm, _, _ = mlp
    rows = pre.numel() // pre.shape[-1]
    if use_compiled(kernels, pre, rows, MIN_MLP_ROWS):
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
        out, mean, rstd = _compiled("ln_relu_proj_forward")(u, b2, gamma, beta, eps, w3, b3)  # [N, D]
        ctx.save_for_backward(h1, u, b2, mean, rstd, w2c, gamma, beta, w3)
        ctx.pre_dtype = pre.dtype
        return out

    @staticmethod
    def backward(ctx, go):
        h1, u, b2, mean, rstd, w2c, gamma, beta, w3 = ctx.saved_tensors
        go = go.float().contiguous()                             # [N, D]
        rows = _block_rows(u.shape[0])
        du, d_b2, d_beta, d_gamma = _compiled("ln_relu_proj_backward")(go, u, b2, mean, rstd, gamma, beta, w3, rows)
        d_w3 = torch.stack([p.sum(0) for p in _compiled("proj_weight_grad")(go, u, b2, mean, rstd, gamma, beta,
                                                                            rows)])  # [D, H]
        d_pre, d_w2 = _relu_matmul_backward(du, h1, w2c, ctx.pre_dtype)
        return d_pre, d_w2, d_b2.sum(0), d_gamma.sum(0), d_beta.sum(0), d_w3, go.sum(0), None, None


MAX_TAIL_OUT = 8
""":func:`mlp_tail` fuses the last Linear into the kernels for outputs up to this width."""


def mlp_tail(mlp: torch.nn.Sequential, pre: torch.Tensor, kernels: str) -> torch.Tensor:
    """The whole C-SWM MLP after its first Linear, with the last Linear in fp32: pre [..., H] -> [..., D] fp32.
    With ``kernels`` compiled, large CPU training inputs with a narrow output (the slot embeddings) run
    :class:`MLPTail`; otherwise :func:`mlp_hidden` and an fp32 Linear (also its reference)."""
    _, _, lin2, norm, _, lin3 = mlp
    rows = pre.numel() // pre.shape[-1]
    if lin3.out_features <= MAX_TAIL_OUT and use_compiled(kernels, pre, rows, MIN_MLP_ROWS):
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
        out, mean, rstd = _compiled("ln_relu_dot_forward")(u.view(B, K, H), b2, gamma, beta, eps, q)  # [B, K]
        ctx.save_for_backward(h1, u, b2, mean, rstd, w2c, gamma, beta, q)
        ctx.pre_dtype = pre.dtype
        return out

    @staticmethod
    def backward(ctx, gl):
        h1, u, b2, mean, rstd, w2c, gamma, beta, q = ctx.saved_tensors
        B, K = gl.shape
        gl = gl.float().contiguous()                             # [B, K]
        uk = u.view(B, K, -1)
        du, d_b2, d_beta, d_gamma = _compiled("ln_relu_dot_backward")(gl, uk, b2, mean, rstd, gamma, beta, q,
                                                                       _block_rows(B * K))
        d_q = _compiled("dot_query_grad")(gl, uk, b2, mean, rstd, gamma, beta)  # [B, H]
        d_pre, d_w2 = _relu_matmul_backward(du, h1, w2c, ctx.pre_dtype)
        return (d_pre.view(B, K, -1), d_q, d_w2, d_b2.sum(0), d_gamma.sum(0), d_beta.sum(0), None, None)


def mlp_dot(mlp: torch.nn.Sequential, pre: torch.Tensor, q: torch.Tensor, kernels: str) -> torch.Tensor:
    """<hidden(pre)_bk, q_b> [B, K] fp32 for pre [B, K, H] and q [B, H]: :func:`mlp_hidden` (upcast) dotted with
    q, through :class:`MLPDot` for large CPU training batches with compiled kernels."""
    _, _, lin2, norm, _, _ = mlp
    B, K, H = pre.shape
    if use_compiled(kernels, pre, B * K, MIN_MLP_ROWS):
        return MLPDot.apply(pre, q.float(), lin2.weight, lin2.bias, norm.weight, norm.bias, norm.eps,
                            compute_dtype(pre, pre.dtype))
    h = mlp_hidden(mlp, pre, kernels, full=True)                 # [B, K, H]
    with torch.autocast(h.device.type, enabled=False):
        return torch.einsum("bkh,bh->bk", h, q.to(h.dtype))      # [B, K]
