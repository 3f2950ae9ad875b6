"""Action bindings: how an action reaches the slots of a world model (Biza et al., 2022, §3-4).

A binding is one class with its fast and its reference computation, and an entry in :data:`BINDINGS`:

* ``copy``: every slot receives the same action vector (the paper's "C-SWM" baseline, §4; FWM's baseline);
* ``indexed``: slot ``a // 4`` receives ``one_hot(a % 4)`` (the original C-SWM setting);
* ``soft``: slot k receives ``alpha_k * value(a)`` (Eq. 4);
* ``hard``: the action goes to one slot m. Training takes the exact expectation of the energy over
  ``m ~ alpha`` (Eq. 5); inference uses ``m = argmax alpha``, recomputed at every rollout step.

Bindings hold no parameters: the model owns the attention module (``model.attention``) that
:meth:`Binding.attention` builds, so checkpoints keep one layout whatever the binding code does.

Each binding answers :meth:`~Binding.route` (per-slot action rows as the original code builds them: the
reference) and :meth:`~Binding.node_input` (the fast path: the action's contribution added to the node MLP's
first-Linear pre-activation, see :class:`~actionbind.models.gnn.TransitionGNN`). Hard attention's exact
expectation needs only one edge pass and two node passes, because the messages do not depend on the action:
under "action to slot m" slot m's node input carries the action and every other slot's carries zeros. With
e0_k / e1_k the squared error of slot k predicted without / with the action,
``E_m = (sum_k e0_k - e0_m + e1_m) / K``; the reference runs the original K full GNN passes.
"""

from __future__ import annotations

import torch
from torch.nn import functional as F

from actionbind.models.attention import ActionAttention


class Binding:
    """The copy binding, and the interface every binding implements."""

    name = "copy"
    uses_attention = False
    """Whether the model needs an :class:`ActionAttention` (keys from slots, a query from the action)."""

    def gnn_action_dim(self, cfg) -> int:
        """Size of the action row of each slot's node input."""
        return cfg.action_dim

    def attention(self, cfg) -> ActionAttention | None:
        """The attention module the model owns for this binding (None when it needs none)."""
        return None

    def route(self, model, z: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Per-slot action rows [B, K, A'] for slots z [B, K, D] and actions [B, A] (inference semantics)."""
        B, K = z.shape[:2]
        return action[:, None].expand(B, K, action.shape[-1])                  # [B, K, A]

    def node_input(self, model, z: torch.Tensor, action: torch.Tensor, pre: torch.Tensor) -> torch.Tensor:
        """The node MLP's first-Linear pre-activation with the action: ``pre`` [B, K, H] without it."""
        return pre + model.gnn.action_term(action)[:, None]                      # same row for every slot

    def positive_energy(self, model, z: torch.Tensor, action: torch.Tensor, z_next: torch.Tensor,
                        norm: float) -> torch.Tensor:
        """H_pos [B] = norm * mean_k ||z_k + dz_k - z'_k||^2."""
        pred = model.step(z, action)                                             # [B, K, D]
        return norm * (pred - z_next).pow(2).sum(-1).mean(-1)                    # [B]


class Indexed(Binding):
    name = "indexed"

    def gnn_action_dim(self, cfg) -> int:
        return 4

    def route(self, model, z, action):
        return action.view(*z.shape[:2], 4)                                      # [B, K, 4]

    def node_input(self, model, z, action, pre):
        return pre + model.gnn.action_term(action.view(*z.shape[:2], 4))        # [B, K, H]


class Soft(Binding):
    name = "soft"
    uses_attention = True

    def gnn_action_dim(self, cfg) -> int:
        return cfg.value_dim

    def attention(self, cfg) -> ActionAttention:
        return ActionAttention(cfg.embed_dim, cfg.action_dim, cfg.hidden, value_dim=cfg.value_dim)

    def route(self, model, z, action):
        alpha = model.attention_weights(z, action)                               # [B, K]
        value = model.attention.value(action)                                    # [B, V]
        return alpha[:, :, None].to(value.dtype) * value[:, None]               # [B, K, V]

    def node_input(self, model, z, action, pre):
        alpha = model.attention_weights(z, action)                               # [B, K]
        # W_a (alpha_k v) = alpha_k (W_a v): one value projection per sample, not per slot.
        term = model.gnn.action_term(model.attention.value(action))              # [B, H]
        return pre + alpha[:, :, None].to(term.dtype) * term[:, None]            # [B, K, H]


class Hard(Binding):
    name = "hard"
    uses_attention = True

    def attention(self, cfg) -> ActionAttention:
        return ActionAttention(cfg.embed_dim, cfg.action_dim, cfg.hidden,
                               value_dim=cfg.value_dim if cfg.keep_unused_value else None)

    def route(self, model, z, action):
        alpha = model.attention_weights(z, action)                               # [B, K]
        onehot = F.one_hot(alpha.argmax(-1), z.shape[1]).to(action.dtype)        # [B, K]; first index on ties
        return onehot[:, :, None] * action[:, None]                              # [B, K, A]

    def node_input(self, model, z, action, pre):
        alpha = model.attention_weights(z, action)                               # [B, K]
        onehot = F.one_hot(alpha.argmax(-1), z.shape[1])                         # [B, K]
        return pre + onehot[:, :, None].to(pre.dtype) * model.gnn.action_term(action)[:, None]

    def positive_energy(self, model, z, action, z_next, norm):
        """The exact expectation over ``m ~ alpha`` of the energy with the action on slot m only."""
        alpha = model.attention_weights(z, action)                               # [B, K]
        a = action.detach()
        B, K = alpha.shape
        gnn = model.gnn
        if model.kernels == "reference":
            energies = []
            for m in range(K):
                rows = torch.zeros(B, K, a.shape[-1], dtype=a.dtype, device=a.device)
                rows[:, m] = a                                                   # [B, K, A] action to slot m only
                pred = z + gnn.reference(z, rows)                                # [B, K, D]
                energies.append((pred - z_next).pow(2).sum(-1).mean(-1))         # [B]
            energy = torch.stack(energies, 1)                                    # [B, M=K]
        else:
            pre = gnn.node_pre(z)                                                # [B, K, H]
            both = torch.cat([pre, pre + gnn.action_term(a)[:, None]])          # [2B, K, H] without / with action
            dz0, dz1 = gnn.node_out(both).split(B)                               # [B, K, D] each
            e0 = (z + dz0 - z_next).pow(2).sum(-1)                               # [B, K] slot k, action elsewhere
            e1 = (z + dz1 - z_next).pow(2).sum(-1)                               # [B, K] slot k, action on k
            energy = (e0.sum(-1, keepdim=True) - e0 + e1) / K                    # [B, M=K]
        return norm * (alpha * energy).sum(-1)                                   # [B]


BINDINGS: dict[str, Binding] = {b.name: b for b in (Binding(), Indexed(), Soft(), Hard())}
"""The bindings by name: a new binding is one class and one entry here (and its tests)."""
