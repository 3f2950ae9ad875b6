"""LayerNorm pieces shared by the compiled kernels (:mod:`.edge`, :mod:`.mlp`, :mod:`.factored`): statistics, the
normalised rows with the mask of the ReLU that follows, the input gradient, and for edge rows summed over senders
the parameter gradients' per-sample parts and the receiver and sender sums. Statistics run in fp32 whatever the
compute dtype.
"""

from __future__ import annotations

import torch

from actionbind.models.layers import full_precision


def ln_stats(uf: torch.Tensor, eps: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-row mean and 1/std [..., 1] of fp32 rows [..., H] (LayerNorm's biased variance)."""
    mean = uf.mean(-1, keepdim=True)
    return mean, torch.rsqrt((uf - mean).square().mean(-1, keepdim=True) + eps)


def xhat_mask(u: torch.Tensor, mean: torch.Tensor, rstd: torch.Tensor, gamma: torch.Tensor, beta: torch.Tensor):
    """Normalised rows xhat (fp32, fp64 for fp64 rows) and where the ReLU after the LayerNorm lets the gradient
    through."""
    xhat = (full_precision(u) - mean) * rstd
    return xhat, xhat * gamma + beta > 0


def ln_input_grad(dx: torch.Tensor, xhat: torch.Tensor, rstd: torch.Tensor) -> torch.Tensor:
    """LayerNorm's input gradient from dx = d(output) * gamma."""
    return rstd * (dx - dx.mean(-1, keepdim=True) - xhat * (dx * xhat).mean(-1, keepdim=True))


def ln_relu_weight_grad_parts(x, mean, rstd, gamma, beta, g):
    """Per-sample part [B, H] of the gradient of a LayerNorm + ReLU's weight over edge rows x [B, S, K, H] whose
    outputs are summed over dim 1 (senders) before the incoming gradient g [B, K, H]: sum over edges of
    g * mask * xhat."""
    xhat, mask = xhat_mask(x, mean, rstd, gamma, beta)
    return (torch.where(mask, xhat, 0.0).sum(1) * full_precision(g)).sum(1)


def ln_relu_bias_grad_parts(x, mean, rstd, gamma, beta, g):
    """The same for the LayerNorm's bias: sum over edges of g * mask. (A kernel of its own: Inductor's CPU code
    for two such sums in one kernel was ~50x slower here.)"""
    _, mask = xhat_mask(x, mean, rstd, gamma, beta)
    return (torch.where(mask, 1.0, 0.0).sum(1) * full_precision(g)).sum(1)


def recv_send_sums(d: torch.Tensor):
    """Edge gradients d [B, S, K, H] in the sender-shift layout (edge (s, i) from slot (i + s + 1) % K) -> their
    sums onto receivers and onto senders [B, K, H] each (the latter as K - 1 rolled slices)."""
    return d.sum(1), sum(torch.roll(d[:, s], s + 1, 1) for s in range(d.shape[1]))
