"""LayerNorm pieces shared by the compiled kernels (:mod:`.edge`, :mod:`.mlp`): statistics, the normalised rows
with the mask of the ReLU that follows, and the input gradient. Statistics run in fp32 whatever the compute dtype.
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
