"""Fused CPU kernels for C-SWM's edge MLP (Kipf et al., 2020, §2.2), made by ``torch.compile``, and the switch
that picks compiled or eager kernels for a model (the other MLPs' kernels are in :mod:`.fused_mlp`).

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
Maths and parameters are those of :meth:`TransitionGNN.edge_hidden_sum`'s eager path, which stays the
reference (tests compare losses and gradients). Statistics run in fp32 whatever the compute dtype.

Compilation needs a C++ compiler; :func:`compiled_kernels_available` probes once and the model falls back to the
eager path where it fails. Shapes are static, so each new batch size compiles once (cached on disk by Inductor);
batches under :data:`MIN_EDGES` edges stay eager.
"""

from __future__ import annotations

import functools
import warnings

import torch

from actionbind.errors import ActionbindError


MIN_EDGES = 8192
"""Batches with fewer edges (B * K * (K - 1)) stay eager: little to gain, and every new shape compiles."""
MIN_MLP_ROWS = 2048
"""Smaller inputs run the MLP blocks of :mod:`.fused_mlp` eagerly."""
MIN_PATCH_BATCH = 256
"""Smaller batches gather the small encoder's patches eagerly (same reason)."""


# -- the kernels (plain functions: torch.compile fuses each into one or two loops) ------------------
def ln_stats(uf: torch.Tensor, eps: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-row mean and 1/std [..., 1] of fp32 rows [..., H] (LayerNorm's biased variance)."""
    mean = uf.mean(-1, keepdim=True)
    return mean, torch.rsqrt((uf - mean).square().mean(-1, keepdim=True) + eps)


def xhat_mask(u: torch.Tensor, mean: torch.Tensor, rstd: torch.Tensor, gamma: torch.Tensor, beta: torch.Tensor):
    """Normalised rows xhat (fp32) and where the ReLU after the LayerNorm lets the gradient through."""
    xhat = (u.float() - mean) * rstd
    return xhat, xhat * gamma + beta > 0


def ln_input_grad(dx: torch.Tensor, xhat: torch.Tensor, rstd: torch.Tensor) -> torch.Tensor:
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
    mean, rstd = ln_stats(uf, eps)
    return torch.relu((uf - mean) * rstd * gamma + beta).sum(1).to(u.dtype), mean, rstd


def _ln_weight_grad_parts(g: torch.Tensor, u: torch.Tensor, b2: torch.Tensor, mean: torch.Tensor, rstd: torch.Tensor,
                          gamma: torch.Tensor, beta: torch.Tensor) -> torch.Tensor:
    """Per-sample part [B, H] fp32 of the LayerNorm weight's gradient: sum over senders and slots of
    g * [LN(u + b2) > 0] * xhat, for the incoming gradient g [B, K, H]."""
    xhat, mask = xhat_mask(u.float() + b2, mean, rstd, gamma, beta)
    return (torch.where(mask, xhat, 0.0).sum(1) * g.float()).sum(1)


def _ln_bias_grad_parts(g: torch.Tensor, u: torch.Tensor, b2: torch.Tensor, mean: torch.Tensor, rstd: torch.Tensor,
                        gamma: torch.Tensor, beta: torch.Tensor) -> torch.Tensor:
    """Per-sample part [B, H] fp32 of the LayerNorm bias's gradient: sum over senders and slots of
    g * [LN(u + b2) > 0]. (A kernel of its own: Inductor's CPU code for two such sums in one kernel was ~50x
    slower here.)"""
    _, mask = xhat_mask(u.float() + b2, mean, rstd, gamma, beta)
    return (torch.where(mask, 1.0, 0.0).sum(1) * g.float()).sum(1)


def _norm_backward(g: torch.Tensor, u: torch.Tensor, b2: torch.Tensor, mean: torch.Tensor, rstd: torch.Tensor,
                   gamma: torch.Tensor, beta: torch.Tensor) -> torch.Tensor:
    """Gradient of u from g = d sum_s relu(LN(u + b2)), already broadcast to [B, S, K, H] (contiguous; a
    broadcast inside the kernel was slower)."""
    xhat, mask = xhat_mask(u.float() + b2, mean, rstd, gamma, beta)
    return ln_input_grad(torch.where(mask, g.float(), 0.0) * gamma, xhat, rstd).to(u.dtype)


def _pairs_backward(dh1: torch.Tensor, h1: torch.Tensor):
    """dh1, h1 [B, S, K, H] -> gradients of P and Q [B, K, H] fp32 (receiver and sender sums)."""
    d = torch.where(h1 > 0, dh1.float(), 0.0)                  # [B, S, K, H]
    dP = d.sum(1)                                               # [B, K, H]
    dQ = sum(torch.roll(d[:, s], s + 1, 1) for s in range(d.shape[1]))  # [B, K, H] sender (i+s+1)%K
    return dP, dQ


def _patches(obs: torch.Tensor, k: int, dtype: torch.dtype) -> torch.Tensor:
    """Disjoint k x k patches of images [B, C, H, W] (uint8 or float) -> [B, H/k, W/k, C*k*k] in ``dtype``."""
    B, C, H, W = obs.shape
    p = obs.reshape(B, C, H // k, k, W // k, k).permute(0, 2, 4, 1, 3, 5).to(dtype)  # [B, h, w, C, k, k]
    return p.contiguous().reshape(B, H // k, W // k, C * k * k)


RECOMPILE_LIMIT = 64
"""Shapes and dtypes each kernel may be built for in one process. Dynamo's default (8) would, past that, run the
kernel as eager Python (about 10x slower) without an error: a process that trains at many batch sizes would
slow down silently."""


_LIMIT = "recompile_limit" if hasattr(torch._dynamo.config, "recompile_limit") else "cache_size_limit"  # older name


@functools.cache
def compiled(fn):
    """``fn`` built by Inductor for static shapes (one build per shape, dtype and constant argument, cached on
    disk), allowed :data:`RECOMPILE_LIMIT` builds."""
    kernel = torch.compile(fn, dynamic=False)

    @functools.wraps(fn)
    def run(*args):
        config = torch._dynamo.config         # set and restored by hand: config.patch cost 25 us a call, this 5
        default = getattr(config, _LIMIT)
        setattr(config, _LIMIT, RECOMPILE_LIMIT)
        try:
            return kernel(*args)
        finally:
            setattr(config, _LIMIT, default)
    return run


def patches(obs: torch.Tensor, k: int, dtype: torch.dtype) -> torch.Tensor:
    """:func:`_patches` as one compiled gather-and-cast kernel (~3x faster than eager's strided copy here)."""
    return compiled(_patches)(obs, k, dtype)


@functools.cache
def compiled_kernels_available() -> bool:
    """Whether torch.compile can build CPU kernels here (needs a working C++ compiler); probed once."""
    try:
        x = torch.randn(2, 4, 3, 8)
        compiled(_pairs_backward)(x, x)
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
