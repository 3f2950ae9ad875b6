"""Action bindings: how an action reaches the slots of a world model (Biza et al., 2022, §3-4).

A binding is one class implementing :class:`Binding` (at least :meth:`~Binding.route`), with its fast and its
reference computation, registered by name in :data:`actionbind.kinds.BINDINGS` with the model kinds it works
with (``register_binding(MyBinding())``):

* ``copy``: every slot receives the same action vector (the paper's "C-SWM" baseline, §4; FWM's baseline);
* ``indexed``: slot ``a // 4`` receives ``one_hot(a % 4)`` (the original C-SWM setting; image models only);
* ``soft``: slot k receives ``alpha_k * value(a)`` (Eq. 4);
* ``hard``: the action goes to one slot m. Training takes the exact expectation of the energy over
  ``m ~ alpha`` (Eq. 5); inference uses ``m = argmax alpha``, recomputed at every rollout step (image models only).

Bindings hold no parameters: the model owns the attention module (``model.attention``) that
:meth:`Binding.attention` builds, so checkpoints keep one layout whatever the binding code does.

Each binding answers :meth:`~Binding.route` (per-slot action rows as the original code builds them: the
reference), :meth:`~Binding.node_input` (the image model's fast path: the action's contribution added to the node
MLP's first-Linear pre-activation, see :class:`~actionbind.models.gnn.TransitionGNN`) and
:meth:`~Binding.factored_route` (what each layer of the factored model's GNN stack takes,
:class:`~actionbind.models.fwm.GNNLayer`); the last two default to forms of :meth:`~Binding.route`. Hard
attention's exact expectation needs only one edge pass and two node passes, because the messages do not depend on
the action: under "action to slot m" slot m's node input carries the action and every other slot's carries zeros.
With e0_k / e1_k the squared error of slot k predicted without / with the action,
``E_m = (sum_k e0_k - e0_m + e1_m) / K``; the reference runs the original K full GNN passes.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import torch
from torch.nn import functional as F

from actionbind.models.attention import ActionAttention


class Binding(ABC):
    """The interface every binding implements: :meth:`route`, and where the generic forms of the other methods
    do not fit (speed, attention, another training energy), those."""

    name: str = ""
    """The value of ``model.binding`` that selects the binding (:func:`actionbind.kinds.register_binding`)."""
    kinds: tuple[str, ...] = ("cswm", "fwm")
    """The model kinds it works with (``cswm`` image models, ``fwm`` factored models)."""

    def gnn_action_dim(self, cfg) -> int:
        """Size of the action row of each slot's node input."""
        return cfg.action_dim

    def attention(self, cfg) -> ActionAttention | None:
        """The attention module the model owns for this binding (None when it needs none)."""
        return None

    @abstractmethod
    def route(self, model, z: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Per-slot action rows [B, K, A'] for slots z [B, K, D] and actions [B, A] (inference semantics)."""

    def node_input(self, model, z: torch.Tensor, action: torch.Tensor, pre: torch.Tensor) -> torch.Tensor:
        """The image model's node-MLP first-Linear pre-activation with the action: ``pre`` [B, K, H] without it."""
        return pre + model.gnn.action_term(self.route(model, z, action))         # [B, K, H]

    def factored_route(self, model, z: torch.Tensor, action: torch.Tensor
                       ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """What each GNN layer of the factored model takes as the action for state z [B, K, Dz]: the per-slot
        rows ``(rows [B, K, An], None)``, or ``(row [B, An], weights [B, K])`` where slot k's row is
        ``weights_k * row`` and the layer forms it implicitly (``W (w_k v) = w_k (W v)``)."""
        return self.route(model, z, action), None

    def positive_energy(self, model, z: torch.Tensor, action: torch.Tensor, z_next: torch.Tensor,
                        norm: float) -> torch.Tensor:
        """H_pos [B] = norm * mean_k ||z_k + dz_k - z'_k||^2 (image models)."""
        pred = model.step(z, action)                                             # [B, K, D]
        return norm * (pred - z_next).pow(2).sum(-1).mean(-1)                    # [B]


class Copy(Binding):
    """Every slot receives the same action vector (C-SWM's and FWM's baseline)."""

    name = "copy"

    def route(self, model, z, action):
        B, K = z.shape[:2]
        return action[:, None].expand(B, K, action.shape[-1])                  # [B, K, A]

    def node_input(self, model, z, action, pre):
        return pre + model.gnn.action_term(action)[:, None]                      # same row for every slot


class Indexed(Binding):
    """Slot a // 4 receives one_hot(a % 4): the action vector is K rows of 4 (the original C-SWM setting)."""

    name = "indexed"
    kinds = ("cswm",)

    def gnn_action_dim(self, cfg) -> int:
        return 4

    def route(self, model, z, action):
        return action.view(*z.shape[:2], 4)                                      # [B, K, 4]


class Soft(Binding):
    """Slot k receives alpha_k * value(a) (soft action attention, Eq. 4)."""

    name = "soft"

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

    def factored_route(self, model, z, action):
        if model.kernels == "reference":
            return self.route(model, z, action), None                           # [B, K, V] rows per slot
        # one value per sample and alpha: the layer projects the value once, W (alpha_k v) = alpha_k (W v)
        return model.attention.value(action), model.attention_weights(z, action)  # [B, V], [B, K]


class Hard(Binding):
    """The action goes to one slot: argmax alpha at inference, the exact expectation over alpha in training."""

    name = "hard"
    kinds = ("cswm",)                # the factored model's config has no keep_unused_value; its energy is its own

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

