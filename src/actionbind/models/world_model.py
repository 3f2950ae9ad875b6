"""C-SWM world models with action binding (Biza et al., 2022, §3; Kipf et al., 2020, §2).

``binding`` selects how the action reaches the slots:

* ``copy``: every slot receives the same action vector (the paper's "C-SWM" baseline, §4).
* ``indexed``: slot ``a // 4`` receives ``one_hot(a % 4)`` (the original C-SWM setting).
* ``soft``: slot k receives ``alpha_k * value(a)`` (Eq. 4).
* ``hard``: the action goes to one slot m. Training takes the exact expectation of the energy over
  ``m ~ alpha`` (Eq. 5); inference uses ``m = argmax alpha``, recomputed at every rollout step.

Hard attention's exact expectation needs only one edge pass and two node passes. The messages do not
depend on the action; under "action to slot m" slot m's node input carries the action and every other slot's
carries zeros. With e0_k / e1_k the squared error of slot k predicted without / with the action,
``E_m = (sum_k e0_k - e0_m + e1_m) / K``. :meth:`WorldModel.positive_energy` with ``reference=True`` runs
the original K full GNN passes instead; tests check that both agree.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from actionbind.config import ModelConfig
from actionbind.models.attention import ActionAttention
from actionbind.models.encoders import Encoder, init_conv_xavier
from actionbind.models.gnn import TransitionGNN


class WorldModel(nn.Module):
    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        K, D = cfg.num_slots, cfg.embed_dim
        self.encoder = Encoder(cfg.encoder, cfg.in_channels, cfg.image_size, K, D, cfg.hidden, cfg.cnn_hidden)
        gnn_action = {"soft": cfg.value_dim, "indexed": 4}.get(cfg.binding, cfg.action_dim)
        self.gnn = TransitionGNN(D, gnn_action, K, cfg.hidden)
        self.attention = None
        if cfg.binding in ("soft", "hard"):
            keep_value = cfg.binding == "soft" or cfg.keep_unused_value
            self.attention = ActionAttention(D, cfg.action_dim, cfg.hidden,
                                             value_dim=cfg.value_dim if keep_value else None)
        init_conv_xavier(self)

    def encode(self, obs: torch.Tensor, reference: bool = False) -> torch.Tensor:
        """obs float [B, C, H, W] in [0, 1] or uint8 in [0, 255] -> slots [B, K, D] fp32 (``reference``: plain
        Conv2d path)."""
        return self.encoder(obs, reference=reference)

    def attention_weights(self, z: torch.Tensor, action: torch.Tensor, reference: bool = False) -> torch.Tensor:
        """[B, K] attention over slots (soft and hard binding only)."""
        if self.attention is None:
            raise ValueError(f"binding {self.cfg.binding!r} has no attention")
        return self.attention.weights(z, action, reference=reference)

    # -- routing -------------------------------------------------------------------------------------
    def route(self, z: torch.Tensor, action: torch.Tensor, reference: bool = False) -> torch.Tensor:
        """Per-slot action rows [B, K, A'] as the original code builds them (inference semantics)."""
        B, K = z.shape[:2]
        binding = self.cfg.binding
        if binding == "copy":
            return action[:, None].expand(B, K, action.shape[-1])     # [B, K, A]
        if binding == "indexed":
            return action.view(B, K, 4)                                # [B, K, 4]
        alpha = self.attention_weights(z, action, reference)          # [B, K]
        if binding == "soft":
            return alpha[:, :, None] * self.attention.value(action)[:, None]  # [B, K, V]
        onehot = F.one_hot(alpha.argmax(-1), K).to(action.dtype)      # [B, K]; first index on ties
        return onehot[:, :, None] * action[:, None]                   # [B, K, A]

    def step(self, z: torch.Tensor, action: torch.Tensor, reference: bool = False) -> torch.Tensor:
        """One predicted step: z [B, K, D], action [B, A] -> z' [B, K, D] (hard: argmax slot)."""
        if reference:
            return z + self.gnn.reference(z, self.route(z, action, reference=True))
        gnn, binding = self.gnn, self.cfg.binding
        pre = gnn.node_pre(z)                                         # [B, K, H]
        if binding == "copy":
            pre = pre + gnn.action_term(action)[:, None]               # same action row for every slot
        elif binding == "indexed":
            pre = pre + gnn.action_term(action.view(*z.shape[:2], 4))  # [B, K, H]
        else:
            alpha = self.attention_weights(z, action)                 # [B, K]
            if binding == "soft":
                # W_a (alpha_k v) = alpha_k (W_a v): one value projection per sample, not per slot.
                term = gnn.action_term(self.attention.value(action))  # [B, H]
                pre = pre + alpha[:, :, None].to(term.dtype) * term[:, None]
            else:
                onehot = F.one_hot(alpha.argmax(-1), z.shape[1])      # [B, K]
                pre = pre + onehot[:, :, None].to(pre.dtype) * gnn.action_term(action)[:, None]
        return z + gnn.node_out(pre)                                   # [B, K, D]

    def rollout(self, z: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Apply actions [B, h, A] one step at a time; returns the final predicted slots [B, K, D]."""
        for t in range(actions.shape[1]):
            z = self.step(z, actions[:, t])
        return z

    # -- training energy -----------------------------------------------------------------------------
    def positive_energy(self, z: torch.Tensor, action: torch.Tensor, z_next: torch.Tensor, norm: float,
                        reference: bool = False) -> torch.Tensor:
        """H_pos [B] = norm * mean_k ||z_k + dz_k - z'_k||^2; hard: its exact expectation over alpha."""
        if self.cfg.binding != "hard":
            pred = self.step(z, action, reference=reference)           # [B, K, D]
            return norm * (pred - z_next).pow(2).sum(-1).mean(-1)      # [B]
        alpha = self.attention_weights(z, action, reference)           # [B, K]
        a = action.detach()
        B, K = alpha.shape
        if reference:
            energies = []
            for m in range(K):
                rows = torch.zeros(B, K, a.shape[-1], dtype=a.dtype, device=a.device)
                rows[:, m] = a                                         # [B, K, A] action to slot m only
                pred = z + self.gnn.reference(z, rows)                 # [B, K, D]
                energies.append((pred - z_next).pow(2).sum(-1).mean(-1))  # [B]
            energy = torch.stack(energies, 1)                          # [B, M=K]
        else:
            gnn = self.gnn
            pre = gnn.node_pre(z)                                      # [B, K, H]
            both = torch.cat([pre, pre + gnn.action_term(a)[:, None]])  # [2B, K, H] without / with action
            dz0, dz1 = gnn.node_out(both).split(B)                     # [B, K, D] each
            e0 = (z + dz0 - z_next).pow(2).sum(-1)                     # [B, K] slot k, action elsewhere
            e1 = (z + dz1 - z_next).pow(2).sum(-1)                     # [B, K] slot k, action on k
            energy = (e0.sum(-1, keepdim=True) - e0 + e1) / K          # [B, M=K]
        return norm * (alpha * energy).sum(-1)                         # [B]
