"""Training-mode BatchNorm + ReLU / LeakyReLU as compiled CPU kernels, for the medium (Atari) and large (Cubes)
encoders' 50 x 50 activations (the switch is :mod:`actionbind.kernels`).

At batch 256 a Cubes activation is [256, 32, 50, 50]: 41 MB in bf16. Eager PyTorch makes about 13 passes over
such a tensor for one BatchNorm + activation with their backwards (statistics, normalise, activation, its
backward, the two reductions and the input gradient of BatchNorm's backward), and on the AMX CPU that took as
long as the convolutions around it (``benchmarks/conv_bound.py --precision bf16``). :class:`BatchNormAct` makes
the fewest passes a fused pair can: forward, one read for the statistics and one read + write for
normalise-and-activate; backward, one read of the gradient and the input for the two parameter reductions and
one more (plus the write) for the input gradient. The activation is recomputed in the backward from the saved
input, so nothing but the input is kept, as BatchNorm itself keeps it.

The activations are channels-last, so each is a [M, C] matrix (M = B * H * W rows, C = 32 columns) and every
statistic is a column sum. The kernels sum blocks of :func:`block_rows` rows each and leave the few thousand
partial sums to ``torch.sum``: Inductor's CPU code for a plain column reduction over 640,000 rows with a mask
was about 4x slower than the blocked one here. Statistics and gradients run in fp32 whatever the input dtype;
the variance comes from sums of ``x - x[0]`` (per channel), so a mean far from zero costs no precision. The
running statistics are updated as ``nn.BatchNorm2d`` updates them (momentum, unbiased variance, batch count).

The reference is the module pair itself (``nn.BatchNorm2d`` then ``nn.ReLU`` / ``nn.LeakyReLU``), which the
``reference`` and ``eager`` kernels run and the tests compare against (outputs, all gradients, running
statistics). Evaluation mode and small inputs stay eager.
"""

from __future__ import annotations

import torch
from torch import nn

from actionbind.kernels import compiled


def block_rows(M: int) -> int:
    """Rows per partial sum: the largest of a few block sizes that divides ``M`` (1 if none does)."""
    return next(r for r in (64, 50, 32, 25, 16, 10, 8, 5, 4, 2, 1) if M % r == 0)


# -- the kernels (plain functions; each becomes one or two loops over the [M, C] matrix) ---------------
def _up(x: torch.Tensor) -> torch.Tensor:
    """The accumulation dtype: fp64 stays fp64 (the exact tests), everything else computes in fp32."""
    return x if x.dtype == torch.float64 else x.float()


def _stats_parts(x2: torch.Tensor, r: int) -> tuple[torch.Tensor, torch.Tensor]:
    """x2 [M, C] -> partial sums [M / r, C] fp32 of d and d^2, where d = x2 - x2[0] (the shift of each channel)."""
    d = _up(x2) - _up(x2[0])
    d = d.view(-1, r, x2.shape[1])                              # [M/r, r, C]
    return d.sum(1), (d * d).sum(1)


def _act(z: torch.Tensor, slope: float) -> torch.Tensor:
    """ReLU (slope 0) or LeakyReLU. (Inductor's CPU code for ``torch.relu`` here was 4x slower than for
    ``clamp_min``: 10 vs 2.7 ms on a [640000, 32] bf16 output.)"""
    return z.clamp_min(0.0) if slope == 0.0 else torch.where(z > 0, z, z * slope)


def _forward(x2: torch.Tensor, scale: torch.Tensor, shift: torch.Tensor, slope: float) -> torch.Tensor:
    """act(x2 * scale + shift) [M, C] in x2's dtype (scale, shift [C] fp32: BatchNorm's affine map folded)."""
    return _act(_up(x2) * scale + shift, slope).to(x2.dtype)


def _masked_grad(g2, x2, scale, shift, slope: float):
    """The gradient at the BatchNorm output, dz = g * act'(x2 * scale + shift), [M, C] fp32 (the mask computed
    exactly as :func:`_forward` computes the activation's input)."""
    g = _up(g2)
    return torch.where(_up(x2) * scale + shift > 0, g, g * slope)


def _grad_parts(g2, x2, scale, shift, mean, slope: float, r: int):
    """Partial sums [M / r, C] fp32 of dz and dz * (x - mean): the bias gradient and, times invstd, the weight
    gradient. (Written with the folded scale and shift: the same kernel computing xhat first and then
    xhat * gamma + beta ran 2-3x slower here.)"""
    dz = _masked_grad(g2, x2, scale, shift, slope)
    C = x2.shape[1]
    return dz.view(-1, r, C).sum(1), (dz * (_up(x2) - mean)).view(-1, r, C).sum(1)


def _input_grad(g2, x2, scale, shift, p, q, slope: float) -> torch.Tensor:
    """BatchNorm's input gradient gamma * invstd * (dz - mean(dz) - xhat * mean(dz * xhat)), rewritten as
    scale * dz + x * p + q (p, q [C]: see :meth:`BatchNormAct.backward`), in x2's dtype."""
    dz = _masked_grad(g2, x2, scale, shift, slope)
    return (scale * dz + _up(x2) * p + q).to(x2.dtype)


def _rows(x: torch.Tensor) -> torch.Tensor:
    """A channels-last [B, C, H, W] tensor as its [B*H*W, C] matrix (a copy only if it is not channels-last)."""
    B, C, H, W = x.shape
    return x.contiguous(memory_format=torch.channels_last).permute(0, 2, 3, 1).reshape(B * H * W, C)


class BatchNormAct(torch.autograd.Function):
    """act(BatchNorm(x)) in training mode: x [B, C, H, W] -> [B, C, H, W] channels-last, x's dtype. Returns the
    batch mean and biased variance too (fp32 [C], not differentiable) for the running statistics."""

    @staticmethod
    def forward(ctx, x, gamma, beta, eps: float, slope: float):
        B, C, H, W = x.shape
        x2 = _rows(x)                                           # [M, C]
        M = x2.shape[0]
        r = block_rows(M)
        s, ss = compiled(_stats_parts)(x2, r)                   # [M/r, C] each
        d_mean = s.sum(0) / M                                   # [C] mean of x - x[0]
        var = (ss.sum(0) / M - d_mean * d_mean).clamp_min(0.0)  # [C] biased
        mean = _up(x2[0]) + d_mean
        invstd = torch.rsqrt(var + eps)
        gamma32, beta32 = gamma.to(mean.dtype), beta.to(mean.dtype)
        scale = gamma32 * invstd
        shift = beta32 - mean * scale
        y2 = compiled(_forward)(x2, scale, shift, slope)       # [M, C]
        ctx.save_for_backward(x2, mean, invstd, scale, shift)
        ctx.slope, ctx.shape, ctx.r, ctx.param_dtype = slope, (B, C, H, W), r, gamma.dtype
        ctx.mark_non_differentiable(mean, var)
        return y2.view(B, H, W, C).permute(0, 3, 1, 2), mean, var

    @staticmethod
    def backward(ctx, g, _g_mean, _g_var):
        x2, mean, invstd, scale, shift = ctx.saved_tensors
        B, C, H, W = ctx.shape
        g2 = _rows(g)                                           # [M, C]
        M = g2.shape[0]
        p_dz, p_dzc = compiled(_grad_parts)(g2, x2, scale, shift, mean, ctx.slope, ctx.r)   # [M/r, C] each
        d_beta, d_gamma = p_dz.sum(0), p_dzc.sum(0) * invstd   # [C] each: sum dz, sum dz * xhat
        # dx = scale * (dz - mean(dz) - xhat * mean(dz * xhat)) with xhat = (x - mean) * invstd:
        p = -scale * invstd * (d_gamma / M)                     # [C] coefficient of x
        q = -scale * (d_beta / M) - p * mean                    # [C]
        dx2 = compiled(_input_grad)(g2, x2, scale, shift, p, q, ctx.slope)
        dx = dx2.view(B, H, W, C).permute(0, 3, 1, 2)          # [B, C, H, W] channels-last
        return dx, d_gamma.to(ctx.param_dtype), d_beta.to(ctx.param_dtype), None, None


def fusable_slope(bn: nn.Module, act: nn.Module) -> float | None:
    """The activation's negative slope (ReLU 0, LeakyReLU its own) if (``bn``, ``act``) is a pair
    :func:`batchnorm_act` can run: an affine BatchNorm2d with running statistics; None otherwise."""
    if not (isinstance(bn, nn.BatchNorm2d) and bn.affine and bn.track_running_stats):
        return None
    if isinstance(act, nn.ReLU):
        return 0.0
    if isinstance(act, nn.LeakyReLU):
        return float(act.negative_slope)
    return None


def batchnorm_act(x: torch.Tensor, bn: nn.BatchNorm2d, slope: float) -> torch.Tensor:
    """``act(bn(x))`` for a BatchNorm in training mode with running statistics and affine parameters, through
    :class:`BatchNormAct`; updates ``bn``'s running statistics as its own forward would."""
    y, mean, var = BatchNormAct.apply(x, bn.weight, bn.bias, bn.eps, slope)
    with torch.no_grad():
        bn.num_batches_tracked.add_(1)
        f = 1.0 / float(bn.num_batches_tracked) if bn.momentum is None else bn.momentum
        n = x.numel() // x.shape[1]
        bn.running_mean.mul_(1 - f).add_(mean, alpha=f)
        bn.running_var.mul_(1 - f).add_(var * (n / max(n - 1, 1)), alpha=f)
    return y
