"""Layers shared by the world models: C-SWM's three-Linear MLP, FWM's one-hidden-layer MLP, C-SWM's conv
initialisation, and the upcast that keeps slot embeddings and energies in fp32 under autocast."""

from __future__ import annotations

import torch
from torch import nn


def mlp(inp: int, hidden: int, out: int) -> nn.Sequential:
    """The three-Linear block used throughout C-SWM: Linear-ReLU-Linear-LayerNorm-ReLU-Linear."""
    return nn.Sequential(nn.Linear(inp, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.LayerNorm(hidden),
                         nn.ReLU(), nn.Linear(hidden, out))


def mlp1(inp: int, hidden: int, out: int) -> nn.Sequential:
    """FWM's one-hidden-layer MLP: Linear -> LayerNorm -> ReLU -> Linear."""
    return nn.Sequential(nn.Linear(inp, hidden), nn.LayerNorm(hidden), nn.ReLU(), nn.Linear(hidden, out))


def full_precision(x: torch.Tensor) -> torch.Tensor:
    """Upcast half/bfloat16 tensors to fp32; leave fp32/fp64 alone."""
    return x if x.dtype in (torch.float32, torch.float64) else x.float()


def init_conv_xavier(module: nn.Module) -> None:
    """C-SWM's initialisation: Xavier-uniform conv weights (gain 1), zero conv bias; the rest default."""
    for m in module.modules():
        if isinstance(m, nn.Conv2d):
            nn.init.xavier_uniform_(m.weight)
            nn.init.zeros_(m.bias)
