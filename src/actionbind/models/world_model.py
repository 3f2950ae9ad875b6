"""C-SWM world models with action binding (Biza et al., 2022, §3; Kipf et al., 2020, §2).

An encoder turns an image into K slot embeddings; a transition GNN predicts each slot's change from the slots
and the per-slot action rows that the binding (:mod:`actionbind.models.bindings`) provides::

    z = E(o),   z'_k = z_k + T(z, route(z, a))_k

This file holds the plain computation (the original code's structure). Where :mod:`actionbind.kernels` has a
faster form of a step, :func:`actionbind.models.dispatch.implementation` chooses it from the model's kernels mode
(:func:`actionbind.kernels.set_kernels`); the tests check each fast form against the plain one.
"""

from __future__ import annotations

import torch
from torch import nn

from actionbind.config import ModelConfig
from actionbind.kinds import get_binding
from actionbind.models import dispatch
from actionbind.models.bindings import BoundModel
from actionbind.models.encoders import Encoder
from actionbind.models.gnn import TransitionGNN
from actionbind.models.layers import init_conv_xavier


class WorldModel(BoundModel, nn.Module):
    """Encoder, binding and transition GNN of the grid-world and Atari models.

    Args:
        cfg: the model settings (encoder kind, K, D, action size, widths, binding).
    """

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        K, D = cfg.num_slots, cfg.embed_dim
        self.binding = get_binding(cfg.binding, cfg.kind)
        self.encoder = Encoder(cfg.encoder, cfg.in_channels, cfg.image_size, K, D, cfg.hidden, cfg.cnn_hidden)
        self.gnn = TransitionGNN(D, self.binding.gnn_action_dim(cfg), K, cfg.hidden)
        self.attention = self.binding.attention(cfg)
        self.kernels = "eager"
        """The kernels mode (:func:`actionbind.kernels.set_kernels`): ``reference`` runs the plain step and energy."""
        init_conv_xavier(self)

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        """obs float [B, C, H, W] in [0, 1] or uint8 in [0, 255] -> slots [B, K, D] fp32."""
        return self.encoder(obs)

    def step(self, z: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """One predicted step: z [B, K, D], action [B, A] -> z' [B, K, D] (hard: argmax slot)."""
        return dispatch.implementation(self, "cswm.step", self.plain_step)(z, action)

    def plain_step(self, z: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """:meth:`step` as written: ``z + T(z, route(z, a))``."""
        return z + self.gnn(z, self.route(z, action))                            # [B, K, D]

    def rollout(self, z: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Apply actions [B, h, A] one step at a time; returns the final predicted slots [B, K, D]."""
        for t in range(actions.shape[1]):
            z = self.step(z, actions[:, t])
        return z

    def positive_energy(self, z: torch.Tensor, action: torch.Tensor, z_next: torch.Tensor,
                        norm: float) -> torch.Tensor:
        """H_pos [B] = norm * mean_k ||z_k + dz_k - z'_k||^2; hard: its exact expectation over alpha."""
        energy = dispatch.implementation(self, "binding.positive_energy", self.binding.positive_energy)
        return energy(self, z, action, z_next, norm)
