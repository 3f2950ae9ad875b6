"""Layers shared by the world models: C-SWM's three-Linear MLP, FWM's one-hidden-layer MLP, a conv stack with
named ends, C-SWM's conv initialisation, and the upcast that keeps slot embeddings and energies in fp32 under
autocast.

The blocks are ``nn.Sequential`` subclasses, so their parameters keep the positional names checkpoints, the
shipped weights and the golden hashes use (``edge.0.weight``, ``node.5.bias``); only these classes know which
position holds which layer, and every other module reads the layers by name (``mlp.first``, ``mlp.norm``).
"""

from __future__ import annotations

import torch
from torch import nn


class Stack(nn.Sequential):
    """An ``nn.Sequential`` whose end layers have names: :attr:`first`, :attr:`last`."""

    @property
    def first(self) -> nn.Module:
        """The first layer."""
        return self[0]

    @property
    def last(self) -> nn.Module:
        """The last layer."""
        return self[-1]

    def after_first(self, x: torch.Tensor) -> torch.Tensor:
        """Every layer but the first, in order, applied to ``x``."""
        for layer in list(self)[1:]:
            x = layer(x)
        return x

    def before_last(self, x: torch.Tensor) -> torch.Tensor:
        """Every layer but the last, in order, applied to ``x``."""
        for layer in list(self)[:-1]:
            x = layer(x)
        return x


class MLP(Stack):
    """C-SWM's three-Linear block: first Linear, ReLU, second Linear, LayerNorm, ReLU, last Linear."""

    @property
    def second(self) -> nn.Linear:
        """The hidden Linear (H -> H)."""
        return self[2]

    @property
    def norm(self) -> nn.LayerNorm:
        """The LayerNorm after the hidden Linear."""
        return self[3]

    def hidden(self, x: torch.Tensor) -> torch.Tensor:
        """Everything but the last Linear: ``relu(norm(second(relu(first(x)))))`` [..., H]."""
        return torch.relu(self.norm(self.second(torch.relu(self.first(x)))))


class MLP1(Stack):
    """FWM's one-hidden-layer block: first Linear, LayerNorm, ReLU, last Linear."""

    @property
    def norm(self) -> nn.LayerNorm:
        """The LayerNorm after the first Linear."""
        return self[1]

    @property
    def act(self) -> nn.ReLU:
        """The ReLU after the LayerNorm."""
        return self[2]


def mlp(inp: int, hidden: int, out: int) -> MLP:
    """The three-Linear block used throughout C-SWM: Linear-ReLU-Linear-LayerNorm-ReLU-Linear."""
    return MLP(nn.Linear(inp, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.LayerNorm(hidden), nn.ReLU(),
               nn.Linear(hidden, out))


def mlp1(inp: int, hidden: int, out: int) -> MLP1:
    """FWM's one-hidden-layer MLP: Linear -> LayerNorm -> ReLU -> Linear."""
    return MLP1(nn.Linear(inp, hidden), nn.LayerNorm(hidden), nn.ReLU(), nn.Linear(hidden, out))


def full_precision(x: torch.Tensor) -> torch.Tensor:
    """Upcast half/bfloat16 tensors to fp32; leave fp32/fp64 alone."""
    return x if x.dtype in (torch.float32, torch.float64) else x.float()


def init_conv_xavier(module: nn.Module) -> None:
    """C-SWM's initialisation: Xavier-uniform conv weights (gain 1), zero conv bias; the rest default."""
    for m in module.modules():
        if isinstance(m, nn.Conv2d):
            nn.init.xavier_uniform_(m.weight)
            nn.init.zeros_(m.bias)
